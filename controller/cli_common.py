"""The ``laserfold`` typer app and the conventions every command follows (DESIGN.md).

- Exit status 0 on success, 2 on bad input (one-line reason on stderr), 1 on a failure
  during work. Commands raise; :func:`command` maps the exception to the status.
- ``--json`` prints exactly one JSON object on stdout; human output and progress bars go to
  a terminal only, never in ``--json`` mode.

Commands live in ``cli_*`` modules next to this one, one module per concern, each
registering itself with :func:`command`.
"""

from __future__ import annotations

import functools
import json
import sys
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from typing import Any, TypeVar

import typer

from laserfold.hw.interfaces import CameraError, MarkerError
from laserfold.planner.errors import InputError

app = typer.Typer(
    name="laserfold",
    help="Plan and run laser-forming origami: unfold, plan with a thermal model, run, review.",
    no_args_is_help=True,
    add_completion=False,
    pretty_exceptions_enable=False,
)

F = TypeVar("F", bound=Callable[..., Any])

JsonOption = typer.Option(False, "--json", help="Print one JSON object on stdout.")


def fail(message: str, status: int) -> typer.Exit:
    """Print ``laserfold: message`` on stderr and return the Exit to raise."""
    print(f"laserfold: {message}", file=sys.stderr)
    return typer.Exit(status)


def command(name: str | None = None, **kwargs: Any) -> Callable[[F], F]:
    """Register a command whose exceptions become the documented exit statuses."""

    def wrap(fn: F) -> F:
        @functools.wraps(fn)
        def run(*args: Any, **kw: Any) -> Any:
            try:
                return fn(*args, **kw)
            except typer.Exit:
                raise
            except InputError as e:
                raise fail(str(e), 2) from None
            except (MarkerError, CameraError) as e:
                raise fail(str(e), 1) from None
            except KeyboardInterrupt:
                raise fail("interrupted", 130) from None

        app.command(name, **kwargs)(run)
        return fn

    return wrap


def emit(result: dict[str, Any], as_json: bool, human: str | None = None) -> None:
    """Print a command's result: one JSON object with ``--json``, else the human text."""
    if as_json:
        sys.stdout.write(json.dumps(result, default=_json_default) + "\n")
    elif human is not None:
        print(human)
    else:
        for key, value in result.items():
            print(f"{key}: {value}")


def _json_default(value: Any) -> Any:
    if hasattr(value, "tolist"):
        return value.tolist()
    if hasattr(value, "model_dump"):
        return value.model_dump(mode="json")
    return str(value)


@contextmanager
def progress(total: float, description: str, quiet: bool) -> Iterator[Callable[..., None]]:
    """A progress bar on a terminal (stderr); silent with ``--json`` or when not a TTY.

    Yields ``advance(amount=1.0, description=None)``.
    """
    if quiet or not sys.stderr.isatty():
        yield lambda *a, **k: None
        return
    from rich.console import Console
    from rich.progress import BarColumn, Progress, TextColumn, TimeRemainingColumn

    with Progress(
        TextColumn("{task.description}"),
        BarColumn(),
        TextColumn("{task.percentage:>3.0f}%"),
        TimeRemainingColumn(),
        console=Console(stderr=True),
        transient=True,
    ) as bar:
        task = bar.add_task(description, total=total)

        def advance(amount: float = 1.0, description: str | None = None) -> None:
            bar.update(task, advance=amount, description=description or bar.tasks[0].description)

        yield advance

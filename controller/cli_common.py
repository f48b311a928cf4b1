"""The ``laserfold`` typer app and the conventions every command follows (DESIGN.md).

- Exit status 0 on success, 2 on bad input (one-line reason on stderr), 1 on a failure
  during work. Commands raise; :func:`command` maps the exception to the status.
- ``--json`` prints exactly one JSON object on stdout; human output and progress bars go to
  a terminal only, never in ``--json`` mode.
- Every file a command writes is named by ``-o/--output`` (its main output) or an option
  named after the file (``--svg``, ``--plot``), and the command says which files it wrote.
- Help shows words, not Python types: ``--samples INTEGER``, ``--output PATH``, flags bare.
- Start-up stays light (``laserfold --help`` in well under half a second): a ``cli_*`` module
  imports only typer and this module at its top; numpy, pydantic, rerun and the planner are
  imported inside the command that needs them (``tests/test_cli_habits.py`` checks).

Commands live in ``cli_*`` modules next to this one, one module per concern, each
registering itself with :func:`command`; :data:`WORKFLOW` orders and groups them in
``--help``.
"""

from __future__ import annotations

import functools
import json
import sys
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from typing import Any, TypeVar

import typer
from typer.core import TyperArgument, TyperCommand, TyperGroup

from laserfold.planner.errors import InputError

#: ``--help`` lists the commands in the order a user needs them, under these headings;
#: a command not named here is listed last, under "Other"
WORKFLOW: tuple[tuple[str, tuple[str, ...]], ...] = (
    ("Design a part", ("models", "net", "plan", "compare", "simulate")),
    ("Prepare the machine", ("export-gcode", "export-job", "camera", "frame", "simhw")),
    ("Make a part", ("demo", "run")),
    ("The daemon", ("serve", "submit", "status", "jobs", "pause", "resume", "abort")),
    ("After a run", ("review", "calibrate")),
)
_ORDER = {
    name: (i, panel)
    for i, (panel, name) in enumerate((p, n) for p, names in WORKFLOW for n in names)
}


def _shown_type(param: Any) -> Callable[[Any], str | None]:
    """What the help shows after an option: its metavar, or nothing (flags, arguments)."""
    shown = None if isinstance(param, TyperArgument) or param.is_flag else param.metavar
    return lambda ctx: shown


def _metavar(param: Any) -> str:
    """A word for what an option takes: PATH, INTEGER, NUMBER, TEXT, or its choices."""
    desc = param.type_descriptor
    if desc.is_choice:
        word = "|".join(str(getattr(c, "value", c)) for c in desc.choices or ())
    elif desc.is_path:
        word = "PATH"
    else:
        inner = desc.annotation.__args__[0] if desc.is_list else desc.annotation
        word = {int: "INTEGER", float: "NUMBER"}.get(inner, "TEXT")
    return f"{word}..." if desc.is_list else word


def _humanize(command: Any) -> None:
    """Give every parameter of ``command`` a word for a metavar (typer 0.29 shows Python
    types such as ``<bool>`` or ``<list[Path]>`` otherwise), and drop the reST quotes of
    docstrings from its help."""
    for param in command.params:
        if param.metavar is None:
            if isinstance(param, TyperArgument):
                param.metavar = (param.name or "value").upper()
            elif not param.is_flag:
                param.metavar = _metavar(param)
        # typer's help asks the parameter for a type label and ignores metavars on arguments
        param.display_type_rich = _shown_type(param)
    if command.help:
        command.help = command.help.replace("``", "'")


class _HumaneHelp:
    """``-h/--help`` shown as the flag it is (typer labels it ``<bool>``)."""

    def get_help_option(self, ctx: Any) -> Any:
        option = super().get_help_option(ctx)  # type: ignore[misc]
        if option is not None:
            option.display_type_rich = _shown_type(option)
        return option


class _Command(_HumaneHelp, TyperCommand):
    """A command with humane metavars (:func:`_humanize`)."""

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        super().__init__(*args, **kwargs)
        _humanize(self)


class _WorkflowGroup(_HumaneHelp, TyperGroup):
    """The command group: commands in :data:`WORKFLOW` order, under its headings."""

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        super().__init__(*args, **kwargs)
        for name, cmd in self.commands.items():
            cmd.rich_help_panel = _ORDER.get(name, (0, "Other"))[1]  # type: ignore[attr-defined]
        _humanize(self)

    def list_commands(self, ctx: Any) -> list[str]:
        names = list(self.commands)
        return sorted(names, key=lambda n: (_ORDER.get(n, (len(_ORDER), ""))[0], names.index(n)))


app = typer.Typer(
    name="laserfold",
    help="Plan and run laser-forming origami: unfold, plan with a thermal model, run, review.",
    cls=_WorkflowGroup,
    no_args_is_help=True,
    add_completion=False,
    pretty_exceptions_enable=False,
    context_settings={"help_option_names": ["-h", "--help"]},
)


def _print_version(value: bool) -> None:
    if value:
        from importlib.metadata import version

        print(f"laserfold {version('laserfold')}")
        raise typer.Exit()


@app.callback()
def _main(
    version: bool = typer.Option(
        False, "--version", is_eager=True, callback=_print_version, help="Print the version."
    ),
) -> None:
    """Plan and run laser-forming origami: unfold, plan with a thermal model, run, review."""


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
            except KeyboardInterrupt:
                raise fail("interrupted", 130) from None
            except Exception as e:
                if _is_device_error(e):
                    raise fail(str(e), 1) from None
                raise

        app.command(name, cls=_Command, **kwargs)(run)
        return fn

    return wrap


def _is_device_error(e: Exception) -> bool:
    """Whether ``e`` is a marker or camera failure (exit 1 with its message). The interfaces
    module (and numpy with it) is only looked at when something failed: an exception of
    its classes can only exist once it was imported."""
    interfaces = sys.modules.get("laserfold.hw.interfaces")
    return interfaces is not None and isinstance(
        e, (interfaces.MarkerError, interfaces.CameraError)
    )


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

"""Shared building blocks of the file schemas: strict models, bounded numbers and points, and
the reading of a versioned JSON file.

Every file model forbids unknown keys and non-finite numbers, so that a typo or a NaN in a
hand-edited file is an error naming the field rather than a silent default. Files are
validated in pydantic's strict JSON mode: ``true`` is not the number 1, ``2.0`` is not the
integer 2. Before that, the JSON text itself is held to what a plan can mean: no ``NaN`` or
``Infinity`` tokens, no float that overflows, no integer longer than :data:`MAX_INT_DIGITS`
digits (anywhere, even in free-form ``parameters``), and no file that is not a regular file
or is larger than the caller's bound.
"""

import json
import math
import os
import stat
from pathlib import Path
from typing import Annotated, Any, TypeVar

from pydantic import BaseModel, ConfigDict, Field, ValidationError

from .errors import InputError

#: every coordinate of a file lies within a kilometre of the origin (mm): far beyond any
#: marker's field, and small enough that lengths, areas and times computed from it stay finite
MAX_COORD_MM = 1e6
#: no file of ours is larger: a plan of the 190-triangle antenna is a few MB
MAX_FILE_BYTES = 64 * 1024 * 1024
#: longer integers are refused while the JSON is read (int64 has 19 digits; Python would
#: otherwise build arbitrarily long integers or fail with its own 4300-digit limit)
MAX_INT_DIGITS = 18

FiniteFloat = Annotated[float, Field(allow_inf_nan=False)]
Millimetres = Annotated[float, Field(ge=-MAX_COORD_MM, le=MAX_COORD_MM, allow_inf_nan=False)]
Point2 = tuple[Millimetres, Millimetres]
Point3 = tuple[Millimetres, Millimetres, Millimetres]
Segment2 = tuple[Point2, Point2]


class StrictModel(BaseModel):
    """Base of every file model: unknown keys and NaN/inf are validation errors."""

    model_config = ConfigDict(extra="forbid", allow_inf_nan=False, frozen=False)


ModelT = TypeVar("ModelT", bound=BaseModel)


def describe_validation_error(error: Exception, source: str) -> str:
    """One line naming the first invalid field of a pydantic error, for exit-2 messages."""
    if isinstance(error, ValidationError) and error.errors():
        first = error.errors()[0]
        where = ".".join(str(p) for p in first["loc"]) or "(top level)"
        more = len(error.errors()) - 1
        tail = f" (and {more} more problem{'s' if more > 1 else ''})" if more else ""
        return f"{source}: {where}: {first['msg']}{tail}"
    return f"{source}: {error}"


def read_text_file(path: Path, kind: str, max_bytes: int = MAX_FILE_BYTES) -> str:
    """The text of the ``kind`` file ("net", "plan") at ``path``; a missing, unreadable,
    non-regular (FIFO, device), oversized or non-UTF-8 file is an :class:`InputError` saying
    so in one line.

    The file is opened without blocking (a FIFO with no writer would otherwise hang the
    open), must be a regular file, and is read at most ``max_bytes + 1`` bytes, so that a file
    growing while it is read is still bounded.
    """
    try:
        fd = os.open(path, os.O_RDONLY | os.O_NONBLOCK | getattr(os, "O_CLOEXEC", 0))
    except OSError as e:
        raise InputError(f"{path}: cannot read {kind} file ({e.strerror})") from e
    try:
        info = os.fstat(fd)
        if not stat.S_ISREG(info.st_mode):
            raise InputError(f"{path}: {kind} file is not a regular file")
        if info.st_size > max_bytes:
            raise InputError(f"{path}: {kind} file is larger than {_size(max_bytes)}")
        with os.fdopen(fd, "rb") as f:
            fd = -1
            data = f.read(max_bytes + 1)
    except OSError as e:
        raise InputError(f"{path}: cannot read {kind} file ({e.strerror})") from e
    finally:
        if fd >= 0:
            os.close(fd)
    if len(data) > max_bytes:
        raise InputError(f"{path}: {kind} file is larger than {_size(max_bytes)}")
    try:
        return data.decode()
    except UnicodeDecodeError as e:
        raise InputError(f"{path}: {kind} file is not UTF-8 text") from e


def _size(n: int) -> str:
    return f"{n // 2**20} MB" if n >= 2**20 else f"{n} bytes"


class JsonLimitError(ValueError):
    """A JSON number the file formats never allow; ``loc`` is where it is (keys and indices)."""

    def __init__(self, loc: tuple[str | int, ...], message: str) -> None:
        self.loc = loc
        where = ".".join(map(str, loc)) or "(top level)"
        super().__init__(f"{where}: {message}")


class _LongInt(str):
    """An integer literal too long to be a number of ours, kept as its text to be reported."""


def _bounded_int(text: str) -> int | _LongInt:
    return _LongInt(text) if len(text.lstrip("-")) > MAX_INT_DIGITS else int(text)


def load_json(text: str | bytes) -> Any:
    """``json.loads`` holding numbers to the files' limits: every float finite (no ``NaN``,
    ``Infinity`` or overflowing literal) and every integer at most :data:`MAX_INT_DIGITS`
    digits long, wherever it is. Raises :class:`JsonLimitError` naming the place, or
    ``json.JSONDecodeError``, ``UnicodeDecodeError``, ``RecursionError``."""
    data = json.loads(text, parse_int=_bounded_int)
    stack: list[tuple[tuple[str | int, ...], Any]] = [((), data)]
    while stack:
        loc, node = stack.pop()
        if isinstance(node, dict):
            stack.extend(((*loc, k), v) for k, v in reversed(node.items()))
        elif isinstance(node, list):
            stack.extend(((*loc, i), v) for i, v in reversed(list(enumerate(node))))
        elif isinstance(node, _LongInt):
            digits = len(node.lstrip("-"))
            raise JsonLimitError(loc, f"an integer of {digits} digits (at most {MAX_INT_DIGITS})")
        elif isinstance(node, float) and not math.isfinite(node):
            raise JsonLimitError(loc, f"{node} is not a finite number")
    return data


def parse_versioned(text: str, source: str, model: type[ModelT], fmt: str, kind: str) -> ModelT:
    """Validate the JSON text of a ``kind`` file whose ``format`` key must be ``fmt``.

    Every file format is versioned by that key, so a file of another kind or version is refused
    by name before its fields are; each way the text can be wrong is one :class:`InputError`
    line starting with ``source``.
    """
    try:
        data = load_json(text)
    except json.JSONDecodeError as e:
        raise InputError(f"{source}: not valid JSON ({e.msg} at line {e.lineno})") from e
    except RecursionError as e:
        raise InputError(f"{source}: JSON nested too deeply") from e
    except JsonLimitError as e:
        raise InputError(f"{source}: {e}") from e
    if not isinstance(data, dict) or data.get("format") != fmt:
        found = data.get("format") if isinstance(data, dict) else type(data).__name__
        raise InputError(f"{source}: not a {kind} file (format {found!r}, expected {fmt!r})")
    try:
        # strict JSON mode: no bool or string taken as a number, no float as an integer
        return model.model_validate_json(text, strict=True)
    except ValidationError as e:
        raise InputError(describe_validation_error(e, source)) from e

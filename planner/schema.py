"""Shared building blocks of the file schemas: strict models, finite 2D/3D points and the
reading of a versioned JSON file.

Every file model forbids unknown keys and non-finite numbers, so that a typo or a NaN in a
hand-edited file is an error naming the field rather than a silent default.
"""

import json
from pathlib import Path
from typing import Annotated, TypeVar

from pydantic import BaseModel, ConfigDict, Field, ValidationError

from .errors import InputError

FiniteFloat = Annotated[float, Field(allow_inf_nan=False)]
Point2 = tuple[FiniteFloat, FiniteFloat]
Point3 = tuple[FiniteFloat, FiniteFloat, FiniteFloat]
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


def read_text_file(path: Path, kind: str) -> str:
    """The text of the ``kind`` file ("net", "plan") at ``path``; a missing, unreadable or
    non-UTF-8 file is an :class:`InputError` saying so in one line."""
    try:
        return path.read_text()
    except OSError as e:
        raise InputError(f"{path}: cannot read {kind} file ({e.strerror})") from e
    except UnicodeDecodeError as e:
        raise InputError(f"{path}: {kind} file is not UTF-8 text") from e


def parse_versioned(text: str, source: str, model: type[ModelT], fmt: str, kind: str) -> ModelT:
    """Validate the JSON text of a ``kind`` file whose ``format`` key must be ``fmt``.

    Every file format is versioned by that key, so a file of another kind or version is refused
    by name before its fields are; each way the text can be wrong is one :class:`InputError`
    line starting with ``source``.
    """
    try:
        data = json.loads(text)
    except json.JSONDecodeError as e:
        raise InputError(f"{source}: not valid JSON ({e.msg} at line {e.lineno})") from e
    except RecursionError as e:
        raise InputError(f"{source}: JSON nested too deeply") from e
    if not isinstance(data, dict) or data.get("format") != fmt:
        found = data.get("format") if isinstance(data, dict) else type(data).__name__
        raise InputError(f"{source}: not a {kind} file (format {found!r}, expected {fmt!r})")
    try:
        return model.model_validate(data)
    except ValidationError as e:
        raise InputError(describe_validation_error(e, source)) from e

"""Shared building blocks of the file schemas: strict models and finite 2D/3D points.

Every file model forbids unknown keys and non-finite numbers, so that a typo or a NaN in a
hand-edited file is an error naming the field rather than a silent default.
"""

from typing import Annotated

from pydantic import BaseModel, ConfigDict, Field

FiniteFloat = Annotated[float, Field(allow_inf_nan=False)]
Point2 = tuple[FiniteFloat, FiniteFloat]
Point3 = tuple[FiniteFloat, FiniteFloat, FiniteFloat]
Segment2 = tuple[Point2, Point2]


class StrictModel(BaseModel):
    """Base of every file model: unknown keys and NaN/inf are validation errors."""

    model_config = ConfigDict(extra="forbid", allow_inf_nan=False, frozen=False)


def describe_validation_error(error: Exception, source: str) -> str:
    """One line naming the first invalid field of a pydantic error, for exit-2 messages."""
    from pydantic import ValidationError

    if isinstance(error, ValidationError) and error.errors():
        first = error.errors()[0]
        where = ".".join(str(p) for p in first["loc"]) or "(top level)"
        more = len(error.errors()) - 1
        tail = f" (and {more} more problem{'s' if more > 1 else ''})" if more else ""
        return f"{source}: {where}: {first['msg']}{tail}"
    return f"{source}: {error}"

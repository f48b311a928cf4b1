"""The plan file (``laserfold.plan/1``): what the controller executes, as DESIGN.md fixes it.

A plan is an ordered list of cut, fold and delay commands on the plan's own timeline, each with
the predicted sheet maximum at its end, together with everything needed to re-check and re-run
it: the net, the material and machine profiles, and the thermal grid the predictions used.
"""

from __future__ import annotations

from pathlib import Path
from typing import Annotated, Any, Final, Literal

from pydantic import Field

from .netfile import Net
from .profiles import Machine, Material
from .schema import (
    FiniteFloat,
    Point2,
    Segment2,
    StrictModel,
    parse_versioned,
    read_text_file,
)

PLAN_FORMAT: Final = "laserfold.plan/1"

NonNegative = Annotated[float, Field(ge=0, allow_inf_nan=False)]
Positive = Annotated[float, Field(gt=0, allow_inf_nan=False)]


class _Timed(StrictModel):
    index: int = Field(ge=0)
    start_s: NonNegative
    duration_s: NonNegative
    #: the sheet's maximum temperature at the end of this command (°C)
    predicted_max_c: FiniteFloat


class CutCommand(_Timed):
    op: Literal["cut"] = "cut"
    cut: int = Field(ge=0)
    segment: Segment2
    power_w: Positive
    speed_mm_s: Positive


class FoldCommand(_Timed):
    op: Literal["fold"] = "fold"
    crease: int = Field(ge=0)
    segment: Segment2
    power_w: Positive
    speed_mm_s: Positive
    #: fold angle this pass adds (rad, signed like the crease's target)
    angle_delta: FiniteFloat


class DelayCommand(_Timed):
    op: Literal["delay"] = "delay"
    seconds: NonNegative


Command = Annotated[CutCommand | FoldCommand | DelayCommand, Field(discriminator="op")]


class ThermalGridSpec(StrictModel):
    #: lower-left corner of the lower-left cell (mm)
    origin_mm: Point2
    cell_mm: Positive
    #: [ny, nx]
    shape: tuple[Annotated[int, Field(ge=1, le=4096)], Annotated[int, Field(ge=1, le=4096)]]


class PlanSummary(StrictModel):
    fabrication_time_s: NonNegative
    #: the paper's measure: fabrication time converted to radians at the fold rate
    path_length_rad: NonNegative
    peak_temp_c: FiniteFloat
    #: time average of the sheet maximum
    avg_max_temp_c: FiniteFloat
    planning_time_s: NonNegative
    cuts: int = Field(ge=0)
    folds: int = Field(ge=0)
    delays: int = Field(ge=0)


class Plan(StrictModel):
    format: Literal["laserfold.plan/1"] = PLAN_FORMAT
    #: ISO 8601 creation time
    created: str
    #: adaptive | uniform | no-delay | …
    strategy: str
    #: planner parameters (search, samples, k, grid, seed, …) as given
    parameters: dict[str, Any] = {}
    net: Net
    material: Material
    machine: Machine
    thermal: ThermalGridSpec
    commands: list[Command]
    summary: PlanSummary


def load_plan(path: str | Path) -> Plan:
    """Read and validate a plan file against the schema; problems are :class:`InputError`.

    Schema validation only: the plan checker (geometry, order, limits) is a separate step.
    """
    return parse_plan(read_text_file(Path(path), "plan"), str(path))


def parse_plan(text: str, source: str) -> Plan:
    """Validate the text of a plan file (as :func:`load_plan`) that did not come from a file,
    such as a plan submitted to the daemon; ``source`` names it in error messages."""
    return parse_versioned(text, source, Plan, PLAN_FORMAT, "plan")


def save_plan(plan: Plan, path: str | Path) -> None:
    Path(path).write_text(plan.model_dump_json(indent=1))

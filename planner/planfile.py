"""The plan file (``laserfold.plan/1``): what the controller executes, as DESIGN.md fixes it.

A plan is an ordered list of cut, fold and delay commands on the plan's own timeline, each with
the predicted sheet maximum at its end, together with everything needed to re-check and re-run
it: the net, the material and machine profiles, and the thermal grid the predictions used.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Annotated, Any, Final, Literal

from pydantic import Field

from .errors import InputError
from .netfile import Net
from .profiles import Machine, Material
from .schema import (
    MAX_FILE_BYTES,
    Point2,
    Segment2,
    StrictModel,
    parse_versioned,
    read_text_file,
)

PLAN_FORMAT: Final = "laserfold.plan/1"

# Physical bounds of every number in a plan: generous for any real job, but finite, so that a
# hostile or corrupted file is refused by the schema naming the field, before any arithmetic.
MAX_PLAN_BYTES = MAX_FILE_BYTES
#: far more commands than any net needs (hundreds of creases × ~80 passes)
MAX_COMMANDS = 500_000
#: a timeline longer than this (about 116 days) is not a laser job (s)
MAX_SECONDS = 1e7
#: laser power (W) and scan speed (mm/s) no marker reaches
MAX_POWER_W = 1e5
MAX_SPEED_MM_S = 1e6
#: temperatures between absolute zero and far above the melting point of any sheet (°C)
MIN_CELSIUS, MAX_CELSIUS = -273.15, 1e4
#: ids of faces, creases and cuts
MAX_ID = 10**9

NonNegative = Annotated[float, Field(ge=0, le=MAX_SECONDS, allow_inf_nan=False)]
Positive = Annotated[float, Field(gt=0, allow_inf_nan=False)]
Seconds = NonNegative
Celsius = Annotated[float, Field(ge=MIN_CELSIUS, le=MAX_CELSIUS, allow_inf_nan=False)]
Power = Annotated[float, Field(gt=0, le=MAX_POWER_W, allow_inf_nan=False)]
Speed = Annotated[float, Field(gt=0, le=MAX_SPEED_MM_S, allow_inf_nan=False)]
Ident = Annotated[int, Field(ge=0, le=MAX_ID)]
Count = Annotated[int, Field(ge=0, le=MAX_COMMANDS)]
Label = Annotated[str, Field(max_length=200)]


class _Timed(StrictModel):
    index: int = Field(ge=0, lt=MAX_COMMANDS)
    start_s: Seconds
    duration_s: Seconds
    #: the sheet's maximum temperature at the end of this command (°C)
    predicted_max_c: Celsius


class CutCommand(_Timed):
    op: Literal["cut"] = "cut"
    cut: Ident
    segment: Segment2
    power_w: Power
    speed_mm_s: Speed


class FoldCommand(_Timed):
    op: Literal["fold"] = "fold"
    crease: Ident
    segment: Segment2
    power_w: Power
    speed_mm_s: Speed
    #: fold angle this pass adds (rad, signed like the crease's target)
    angle_delta: float = Field(ge=-math.pi, le=math.pi, allow_inf_nan=False)


class DelayCommand(_Timed):
    op: Literal["delay"] = "delay"
    seconds: Seconds


Command = Annotated[CutCommand | FoldCommand | DelayCommand, Field(discriminator="op")]


class ThermalGridSpec(StrictModel):
    #: lower-left corner of the lower-left cell (mm)
    origin_mm: Point2
    cell_mm: float = Field(gt=0, le=1000, allow_inf_nan=False)
    #: [ny, nx]
    shape: tuple[Annotated[int, Field(ge=1, le=4096)], Annotated[int, Field(ge=1, le=4096)]]


class PlanSummary(StrictModel):
    fabrication_time_s: Seconds
    #: the paper's measure: fabrication time converted to radians at the fold rate
    path_length_rad: float = Field(ge=0, le=1e9, allow_inf_nan=False)
    peak_temp_c: Celsius
    #: time average of the sheet maximum
    avg_max_temp_c: Celsius
    planning_time_s: Seconds
    cuts: Count
    folds: Count
    delays: Count


class Plan(StrictModel):
    format: Literal["laserfold.plan/1"] = PLAN_FORMAT
    #: ISO 8601 creation time
    created: Label
    #: adaptive | uniform | no-delay | …
    strategy: Label
    #: planner parameters (search, samples, k, grid, seed, …) as given; free-form, but its
    #: numbers are held to the file's limits when it is read (schema.load_json)
    parameters: dict[str, Any] = {}
    net: Net
    material: Material
    machine: Machine
    thermal: ThermalGridSpec
    commands: list[Command] = Field(max_length=MAX_COMMANDS)
    summary: PlanSummary


def load_plan(path: str | Path) -> Plan:
    """Read and validate a plan file against the schema; problems are :class:`InputError`.

    Schema validation only: the plan checker (geometry, order, limits) is a separate step.
    """
    return parse_plan(read_text_file(Path(path), "plan", MAX_PLAN_BYTES), str(path))


def parse_plan(text: str, source: str) -> Plan:
    """Validate the text of a plan file (as :func:`load_plan`) that did not come from a file,
    such as a plan submitted to the daemon; ``source`` names it in error messages."""
    if len(text) > MAX_PLAN_BYTES:
        raise InputError(f"{source}: plan is larger than {MAX_PLAN_BYTES // 2**20} MB")
    return parse_versioned(text, source, Plan, PLAN_FORMAT, "plan")


def save_plan(plan: Plan, path: str | Path) -> None:
    Path(path).write_text(plan.model_dump_json(indent=1))

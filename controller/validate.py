"""Everything a plan must pass before a single byte reaches the marker.

In order, cheapest first, the first failure wins and becomes one :class:`InputError` line
naming the first offending command:

1. size and file type: only a regular file is read, and at most :data:`MAX_PLAN_BYTES` of it
   (a FIFO, ``/dev/zero`` or a huge file is refused, not read);
2. format version and schema (``parse_plan``: strict types, finite and bounded numbers,
   unknown keys);
3. the command count is bounded, and the plan's thresholds are no looser than this machine's
   (a plan made for a higher T_u would heat the sheet past what this machine allows);
4. the independent plan checker (order, angles, cut passes, timeline), run against *this*
   machine's profile so the work area, power and speed limits are the real machine's, not the
   ones written into the file;
5. the process: every pass at the plan material's power and speed for its kind (within
   :data:`PROCESS_RTOL`), each fold pass adding what the fold calibration gives for that pass
   of its crease, no cut given more passes than the material's, every pass lasting what the
   planner's own process model says it lasts on this machine;
6. the thermal replay: the plan's commands replayed by the planner's own replay
   (``thermal.replay``: the plan's grid, material and part mask) must reproduce every recorded
   ``predicted_max_c`` (the part's maximum) within :data:`PREDICTION_TOL_C`, keep the part at
   or under this machine's T_u, and keep the part and the scrap the hard limit covers under
   this machine's ``t_limit_c``;
7. what the marker's wire format needs (an LMC board: its lens field, correction file, and
   speeds and powers it can express; ``marker_urls.check_plan_for_marker``).

Validation is pure: it never opens a device, so refusal costs no traffic.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from laserfold.planner.errors import InputError
from laserfold.planner.plan_check import check_plan
from laserfold.planner.planfile import (
    MAX_COMMANDS,
    MAX_PLAN_BYTES,
    CutCommand,
    FoldCommand,
    Plan,
    parse_plan,
)
from laserfold.planner.process import ProcessModel
from laserfold.planner.profiles import Machine
from laserfold.planner.schema import read_text_file
from laserfold.planner.tolerances import tol

__all__ = ["MAX_COMMANDS", "MAX_PLAN_BYTES", "validate_plan_file", "validate_plan_text"]

#: a pass's power and speed may differ from the material's by this fraction: the planner
#: writes the material's values themselves, so this only absorbs decimal round trips
PROCESS_RTOL = 1e-6
#: a pass's recorded angle may differ from the calibration's by this (rad)
ANGLE_TOL_RAD = 1e-9
#: recorded predictions and the replay agree within this (°C): the replay of a planner's plan
#: reproduces its predictions to ~1e-11 °C (antenna, 3154 commands: 7e-12)
PREDICTION_TOL_C = 0.01
#: the replay's grid is bounded so that a plan cannot make validation itself the attack
#: (the planner's grids are 50² to 200² cells)
MAX_REPLAY_CELLS = 512 * 512


def validate_plan_text(text: str, source: str, machine: Machine) -> Plan:
    """The plan in ``text`` if it may run on ``machine``; else :class:`InputError`."""
    plan = parse_plan(text, source)
    if not plan.commands:
        raise InputError(f"{source}: plan has no commands")
    for key in ("t_upper_c", "t_lower_c", "t_limit_c"):
        planned, here = getattr(plan.machine, key), getattr(machine, key)
        if planned > here:
            raise InputError(
                f"{source}: planned with {key} = {planned} °C, above this machine's {here} °C"
            )
    problems = check_plan(plan.model_copy(update={"machine": machine}))
    if problems:
        more = f" (and {len(problems) - 1} more)" if len(problems) > 1 else ""
        raise InputError(f"{source}: plan check failed: {problems[0]}{more}")
    for check in (_process_problem, _replay_problem):
        problem = check(plan, machine)
        if problem is not None:
            raise InputError(f"{source}: {problem}")
    from .marker_urls import check_plan_for_marker

    check_plan_for_marker(plan, machine)
    return plan


def validate_plan_file(path: str | Path, machine: Machine) -> tuple[Plan, str]:
    """The plan at ``path`` and its text (kept by the journal), validated for ``machine``."""
    text = read_text_file(Path(path), "plan", MAX_PLAN_BYTES)
    return validate_plan_text(text, str(path), machine), text


def _close(value: float, expected: float) -> bool:
    return math.isclose(value, expected, rel_tol=PROCESS_RTOL, abs_tol=0.0)


def _process_problem(plan: Plan, machine: Machine) -> str | None:
    """The first pass that is not what the plan's material does on this machine."""
    material = plan.material
    process = ProcessModel(material, machine)
    deltas = {c.id: process.fold_angle_deltas(c.target_angle) for c in plan.net.creases}
    folds_done: dict[int, int] = {}
    cuts_done: dict[int, int] = {}
    for cmd in plan.commands:
        where = f"command {cmd.index} ({cmd.op})"
        if isinstance(cmd, CutCommand):
            power, speed = material.cut_power_w, material.cut_speed_mm_s
            seconds = process.cut_pass_seconds(cmd.segment)
            cuts_done[cmd.cut] = n = cuts_done.get(cmd.cut, 0) + 1
            if n > process.cut_passes:
                return (
                    f"{where}: pass {n} on cut {cmd.cut}, the material cuts in {process.cut_passes}"
                )
        elif isinstance(cmd, FoldCommand):
            power, speed = material.fold_power_w, material.fold_speed_mm_s
            seconds = process.fold_pass_seconds(cmd.segment)
            k = folds_done.get(cmd.crease, 0)
            folds_done[cmd.crease] = k + 1
            expected = deltas[cmd.crease]
            if k >= len(expected):
                return (
                    f"{where}: pass {k + 1} on crease {cmd.crease}, whose target the fold "
                    f"calibration reaches in {len(expected)}"
                )
            if abs(cmd.angle_delta - expected[k]) > ANGLE_TOL_RAD:
                return (
                    f"{where}: pass {k + 1} on crease {cmd.crease} adds {cmd.angle_delta:.9f} rad, "
                    f"the fold calibration gives {expected[k]:.9f} rad"
                )
        else:
            continue
        if not _close(cmd.power_w, power):
            return f"{where}: {cmd.power_w:g} W, the material's {cmd.op} power is {power:g} W"
        if not _close(cmd.speed_mm_s, speed):
            return (
                f"{where}: {cmd.speed_mm_s:g} mm/s, the material's {cmd.op} speed is {speed:g} mm/s"
            )
        if abs(cmd.duration_s - seconds) > tol.timeline_s * max(1.0, seconds):
            return (
                f"{where}: lasts {cmd.duration_s:.6f} s, the pass takes {seconds:.6f} s "
                "on this machine"
            )
    return None


def _replay_problem(plan: Plan, machine: Machine) -> str | None:
    """The first command whose recorded prediction the thermal replay does not reproduce, or
    during which the replay passes this machine's T_u (on the part) or its hard limit (on
    the part and the scrap pieces it covers)."""
    from laserfold.planner.thermal import replay

    spec = plan.thermal
    ny, nx = spec.shape
    if ny * nx > MAX_REPLAY_CELLS:
        return f"thermal grid of {ny} x {nx} cells, more than {MAX_REPLAY_CELLS} to replay"
    (x0, y0), cell = spec.origin_mm, spec.cell_mm
    x1, y1 = x0 + nx * cell, y0 + ny * cell
    # heat outside the grid would be lost to the replay: every pass must lie on it
    for cmd in plan.commands:
        if isinstance(cmd, CutCommand | FoldCommand):
            pts = np.asarray(cmd.segment)
            if not ((x0 <= pts[:, 0]).all() and (pts[:, 0] <= x1).all()
                    and (y0 <= pts[:, 1]).all() and (pts[:, 1] <= y1).all()):  # fmt: skip
                return f"command {cmd.index} ({cmd.op}): pass lies outside the plan's thermal grid"
    try:
        history = replay(plan)
    except ValueError as e:
        return f"thermal replay: {e}"
    # the first moment the guarded sheet (part and large scrap) passes the hard limit
    guarded = np.maximum(history.max_c, history.guarded_scrap_max_c)
    over = np.flatnonzero(guarded > machine.t_limit_c)
    hot = (
        min(
            int(np.searchsorted(history.command_end_s, history.times[over[0]])),
            len(plan.commands) - 1,
        )
        if len(over)
        else None
    )
    for i, (cmd, end_c, peak_c) in enumerate(
        zip(plan.commands, history.command_end_c, history.command_peak_c, strict=True)
    ):
        where = f"command {cmd.index} ({cmd.op})"
        if i == hot:
            return (
                f"{where}: the thermal replay reaches {float(guarded[over[0]]):.2f} °C, above the "
                f"hard limit {machine.t_limit_c:g} °C"
            )
        if peak_c > machine.t_upper_c + PREDICTION_TOL_C:
            return (
                f"{where}: the thermal replay reaches {peak_c:.2f} °C on the part, above T_u "
                f"{machine.t_upper_c:g} °C"
            )
        if abs(cmd.predicted_max_c - end_c) > PREDICTION_TOL_C:
            return (
                f"{where}: predicted_max_c {cmd.predicted_max_c:.4f} °C, the thermal replay "
                f"gives {end_c:.4f} °C"
            )
    if abs(plan.summary.peak_temp_c - history.peak_c) > PREDICTION_TOL_C:
        return (
            f"summary: peak_temp_c {plan.summary.peak_temp_c:.4f} °C, the thermal replay "
            f"peaks at {history.peak_c:.4f} °C"
        )
    return None

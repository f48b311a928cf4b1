"""Plan commands → G-code: the one place where a plan becomes what the marker executes.

``export-gcode`` writes :func:`program_text`; the controller streams :func:`blocks_for_plan`;
both are built from :func:`block_for_command`, so the file a user inspects is exactly what a
run sends (less the ``N`` numbers the driver adds, and the comments).

Power is scaled by GRBL's ``$30`` (the machine profile's ``spindle_max_s`` means
``max_power_w``); speeds become ``F`` in mm/min. Each lit pass is split into pieces of at most a
quarter of the marker's ``max_queued_laser_s``, so that the driver can keep the firmware's
queue of laser-on motion under its bound while still having a few pieces in the planner.
"""

from __future__ import annotations

from laserfold.hw import gcode
from laserfold.hw.interfaces import MarkerBlock
from laserfold.planner.errors import InputError
from laserfold.planner.planfile import Command, DelayCommand, Plan
from laserfold.planner.profiles import Machine

#: fraction of the queued-laser bound one G1 piece may take
PIECE_FRACTION = 0.25


def power_s(power_w: float, machine: Machine) -> float:
    """The ``S`` word for ``power_w`` on this machine (``$30`` = ``max_power_w``)."""
    if not 0 <= power_w <= machine.max_power_w:
        raise InputError(
            f"power {power_w:g} W is outside 0..{machine.max_power_w:g} W of {machine.name}"
        )
    return power_w / machine.max_power_w * machine.spindle_max_s


def block_for_command(command: Command, machine: Machine, *, dry_run: bool = False) -> MarkerBlock:
    """The G-code of one plan command, tagged with its index."""
    if isinstance(command, DelayCommand):
        return MarkerBlock(command.index, tuple(gcode.dwell_lines(command.seconds)), 0.0)
    if not 0 < command.speed_mm_s <= machine.max_speed_mm_s:
        raise InputError(
            f"command {command.index}: speed {command.speed_mm_s:g} mm/s is outside "
            f"0..{machine.max_speed_mm_s:g} mm/s of {machine.name}"
        )
    start, end = command.segment
    lines, laser_on = gcode.pass_lines(
        start,
        end,
        power_s(command.power_w, machine),
        command.speed_mm_s,
        max_piece_s=machine.marker.max_queued_laser_s * PIECE_FRACTION,
        dry_run=dry_run,
    )
    return MarkerBlock(command.index, tuple(lines), laser_on)


def blocks_for_plan(plan: Plan, *, dry_run: bool = False) -> list[MarkerBlock]:
    """One block per plan command, in order; a dry run moves identically with the beam off."""
    return [block_for_command(c, plan.machine, dry_run=dry_run) for c in plan.commands]


def _describe(command: Command) -> str:
    if isinstance(command, DelayCommand):
        return f"; #{command.index} delay {command.seconds:g} s"
    what = f"fold crease {command.crease}" if command.op == "fold" else f"cut {command.cut}"
    return f"; #{command.index} {what} {command.power_w:g} W {command.speed_mm_s:g} mm/s"


def program_text(plan: Plan, *, dry_run: bool = False) -> str:
    """The whole job as one G-code program for GRBL 1.1 in laser mode, ``\\n`` line ends only."""
    machine = plan.machine
    blocks = blocks_for_plan(plan, dry_run=dry_run)
    laser_on = sum(b.laser_on_s for b in blocks)
    out = [
        f"; laserfold job: strategy {plan.strategy}, {len(plan.commands)} commands, "
        f"{plan.summary.fabrication_time_s:.1f} s planned, {laser_on:.1f} s laser on"
        + (", DRY RUN (beam off)" if dry_run else ""),
        f"; needs GRBL 1.1 laser mode $32=1 and $30={gcode.fmt(machine.spindle_max_s)} "
        f"(S{gcode.fmt(machine.spindle_max_s)} = {machine.max_power_w:g} W)",
        "G17 G21 G90 G94",
        "M5 S0",
    ]
    for command, block in zip(plan.commands, blocks, strict=True):
        out.append(_describe(command))
        out.extend(block.lines)
    out += ["M5 S0", "M2"]
    return "\n".join(out) + "\n"

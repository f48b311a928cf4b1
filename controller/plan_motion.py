"""Plan commands → motion blocks: the one place where a plan becomes what a marker receives.

:func:`motion_blocks` is pure and backend-neutral (mm, W, mm/s, s). The run hands its blocks to
the marker, which encodes them in its wire format; ``export-job`` / ``export-gcode`` encode the
same blocks with the same encoder (:mod:`.encoders`), so the file is the bytes a run sends.

Two things are decided here because they are motion, not encoding:

- **Pieces.** Each mark is split into equal pieces of at most ``PIECE_FRACTION`` of the
  machine's ``max_queued_laser_s``, so that a backend can keep the device's queue of laser-on
  motion under its bound while still having a few pieces queued (GRBL runs consecutive G1
  pieces without stopping, so the split costs nothing at the work piece).
- **Signatures.** Every block ends with a laser-off travel to a point of its own: block ``i``
  steps aside along x from where its pass ended by ``(1 + i mod SIGNATURE_WINDOW) ×
  SIGNATURE_MM`` (0.02 to 0.32 mm; a delay steps aside before it dwells). Blocks within a
  window then end at distinct points, and never where a pass ends, so a device whose only
  evidence after a crash is its position (GRBL, ``hw.grbl_resume``) can tell how many of the
  blocks in flight ran, even when they repeat the same pass. The step changes nothing on the
  sheet; a backend with better evidence (a list index) simply ignores it.

A dry run is the same motion with every mark at 0 W (the encoders keep the beam off).
"""

from __future__ import annotations

import math
from collections.abc import Sequence

from laserfold.hw.interfaces import Dwell, Mark, MotionBlock, Move, Travel
from laserfold.planner.errors import InputError
from laserfold.planner.planfile import Command, CutCommand, DelayCommand, FoldCommand
from laserfold.planner.profiles import Machine

from .lookahead import SIGNATURE_MM, SIGNATURE_WINDOW

#: fraction of the queued-laser bound one mark piece may take
PIECE_FRACTION = 0.25


def motion_blocks(
    commands: Sequence[Command], machine: Machine, *, dry_run: bool = False
) -> list[MotionBlock]:
    """One block per command, in order, for ``machine``'s limits; :class:`InputError` names
    the first command whose power or speed the machine cannot run."""
    x_max = machine.work_area_origin_mm[0] + machine.work_area_size_mm[0]
    max_piece_s = machine.marker.max_queued_laser_s * PIECE_FRACTION
    blocks: list[MotionBlock] = []
    base: tuple[float, float] | None = None  # where the last pass ended
    for cmd in commands:
        moves: list[Move] = []
        laser_on = 0.0
        if not isinstance(cmd, DelayCommand):
            _check_limits(cmd, machine)
            start, end = cmd.segment
            power = 0.0 if dry_run else float(cmd.power_w)
            pass_moves, laser_on = mark_moves(start, end, power, cmd.speed_mm_s, max_piece_s)
            moves += pass_moves
            base = (float(end[0]), float(end[1]))
        if base is not None:
            dx = SIGNATURE_MM * (1 + cmd.index % SIGNATURE_WINDOW)
            if base[0] + dx > x_max:
                dx = -dx
            moves.append(Travel(base[0] + dx, base[1]))
        if isinstance(cmd, DelayCommand):
            moves.append(Dwell(float(cmd.seconds)))
        blocks.append(MotionBlock(cmd.index, tuple(moves), laser_on))
    return blocks


def mark_moves(
    start: Sequence[float],
    end: Sequence[float],
    power_w: float,
    speed_mm_s: float,
    max_piece_s: float,
) -> tuple[list[Move], float]:
    """A pass: travel to ``start``, then marks to ``end`` in equal pieces of at most
    ``max_piece_s`` of motion each; returns the moves and their laser-on seconds."""
    if not (speed_mm_s > 0 and max_piece_s > 0 and power_w >= 0):
        raise ValueError("a pass needs speed > 0, max_piece_s > 0 and power >= 0")
    (x0, y0), (x1, y1) = (float(v) for v in start[:2]), (float(v) for v in end[:2])
    length = math.hypot(x1 - x0, y1 - y0)
    pieces = max(1, math.ceil(length / speed_mm_s / max_piece_s - 1e-9))
    moves: list[Move] = [Travel(x0, y0)]
    for k in range(1, pieces + 1):
        x, y = x0 + (x1 - x0) * k / pieces, y0 + (y1 - y0) * k / pieces
        moves.append(Mark(x, y, float(power_w), float(speed_mm_s)))
    return moves, (length / speed_mm_s if power_w > 0 else 0.0)


def _check_limits(cmd: CutCommand | FoldCommand, machine: Machine) -> None:
    if not 0 <= cmd.power_w <= machine.max_power_w:
        raise InputError(
            f"command {cmd.index}: power {cmd.power_w:g} W is outside "
            f"0..{machine.max_power_w:g} W of {machine.name}"
        )
    if not 0 < cmd.speed_mm_s <= machine.max_speed_mm_s:
        raise InputError(
            f"command {cmd.index}: speed {cmd.speed_mm_s:g} mm/s is outside "
            f"0..{machine.max_speed_mm_s:g} mm/s of {machine.name}"
        )

"""Can this firmware run the plan as planned? GRBL's ``$110``/``$111`` and ``$120``/``$121`` against
the plan's timeline, read at connect and checked before any motion is sent.

A GRBL controller never refuses a feed above its max rate: it runs the line at the rate, and
under ``M4`` scales the beam down with the speed, so the sheet gets a different pass than the
plan's thermal model was given. Nor does it say that its acceleration turns a plan's 0.5 s pass
into 0.8 s. With the firmware defaults (``$110=500`` mm/min, ``$120=10`` mm/s²) a plan made for a
galvo runs many times slower than planned. So the run is refused, naming the setting, when

- a pass's speed is above the max rate along its direction (the firmware would slow it down), or
- the plan's motion, timed as this firmware runs it (:mod:`laserfold.planner.machine_motion`:
  trapezoids, junctions, a stop at every delay), differs by more than :data:`TOLERANCE` from
  the same motion on the machine the plan was made for (its profile's ``[grbl]`` settings, or
  a galvo's: rapids at ``travel_speed_mm_s``, no acceleration to speak of). Slower: the passes
  are not the planned ones; faster: the sheet has less time to cool than the plan gave it.
  Both sides are timed by the same rules on the same moves, so only the settings differ; how
  closely the plan's own timeline follows its machine is the process model's business
  (measured against grbl-sim in the issue's note).

Controllers that report no such settings (an LMC board) are not checked here.
"""

from __future__ import annotations

import math
from collections.abc import Mapping

from laserfold.planner.errors import InputError
from laserfold.planner.machine_motion import MotionLimits, Move, plan_moves
from laserfold.planner.planfile import DelayCommand, Plan

#: how far the firmware's motion time may be from the plan's (the planned-vs-run target)
TOLERANCE = 0.05
_SETTINGS = (110, 111, 120, 121, 11)
#: a galvo's acceleration for the comparison (mm/s²): its ramps are far below a millisecond
_INSTANT = 1e12


def planned_limits(plan: Plan) -> MotionLimits:
    """The motion settings of the machine ``plan`` was made for."""
    grbl = plan.machine.grbl
    if grbl is None:
        travel = plan.machine.travel_speed_mm_s
        return MotionLimits((travel, travel), (_INSTANT, _INSTANT), 0.0)
    return MotionLimits(grbl.max_rate_mm_s, grbl.acceleration_mm_s2, grbl.junction_deviation_mm)


def plan_motion(plan: Plan) -> tuple[list[Move], float]:
    """The plan's motion as the firmware receives it, and the plan's own time for it.

    Each pass is a travel from where the last one ended and the lit line; a delay makes the
    firmware drain its planner (``M5``, ``G4``), so the next move starts from rest. The plan's
    time is its timeline less its delays, from the first pass's start (the travel to it from
    wherever the machine stands is in neither).
    """
    moves: list[Move] = []
    here: tuple[float, float] | None = None
    first_start: float | None = None
    end = delays = waiting = 0.0
    after_delay = False
    for cmd in plan.commands:
        if isinstance(cmd, DelayCommand):
            after_delay = True
            waiting += cmd.duration_s
            continue
        start = (float(cmd.segment[0][0]), float(cmd.segment[0][1]))
        stop = (float(cmd.segment[1][0]), float(cmd.segment[1][1]))
        if here is not None:
            moves.append(Move(here, start, None, after_delay))
            delays += waiting
        else:
            first_start = cmd.start_s
        moves.append(Move(start, stop, cmd.speed_mm_s))
        after_delay, waiting, here = False, 0.0, stop
        end = cmd.start_s + cmd.duration_s
    if first_start is None:
        return moves, 0.0
    return moves, end - first_start - delays


def firmware_seconds(moves: list[Move], limits: MotionLimits) -> float:
    """How long the firmware takes for ``moves``."""
    return sum(p.duration_s for p in plan_moves(moves, limits))


def check_firmware_motion(plan: Plan, settings: Mapping[int, float]) -> None:
    """Raise :class:`InputError` naming the setting when this firmware cannot run ``plan`` as
    planned; return quietly for a controller without GRBL's motion settings."""
    if not all(k in settings for k in _SETTINGS):
        return
    limits = MotionLimits.from_settings(dict(settings))
    moves, _ = plan_motion(plan)
    for cmd, move in zip(
        (c for c in plan.commands if not isinstance(c, DelayCommand)),
        (m for m in moves if m.feed_mm_s is not None),
        strict=True,
    ):
        if move.length_mm <= 0:
            continue
        rate = limits.rate_along(move.unit)
        if cmd.speed_mm_s > rate * (1 + 1e-6):
            axis = _limiting_axis(limits.max_rate_mm_s, move.unit)
            raise InputError(
                f"the marker's ${110 + axis}={settings[110 + axis]:g} mm/min caps command "
                f"{cmd.index}'s {cmd.speed_mm_s:g} mm/s ({cmd.speed_mm_s * 60:g} mm/min) at "
                f"{rate:.4g} mm/s: GRBL would run it slower and scale the M4 power down; raise "
                f"${110 + axis} or plan for this machine"
            )
    planned = firmware_seconds(moves, planned_limits(plan))
    if planned <= 0:
        return
    actual = firmware_seconds(moves, limits)
    off = actual / planned - 1
    if abs(off) <= TOLERANCE:
        return
    profile = plan.machine.grbl
    if profile is None:
        wanted = {
            110: plan.machine.travel_speed_mm_s * 60,
            111: plan.machine.travel_speed_mm_s * 60,
        }
        differing = [k for k in (110, 111) if settings[k] < wanted[k] * (1 - 1e-6)] + [120, 121]
        meant = "the plan's timeline has no stepper acceleration (a galvo profile)"
    else:
        (r0, r1), (a0, a1) = profile.max_rate_mm_s, profile.acceleration_mm_s2
        wanted = {110: r0 * 60, 111: r1 * 60, 120: a0, 121: a1, 11: profile.junction_deviation_mm}
        differing = [k for k in _SETTINGS if not math.isclose(settings[k], wanted[k], rel_tol=1e-3)]
        differing = differing or list(_SETTINGS)
        meant = "the plan was made for " + ", ".join(f"${k}={wanted[k]:g}" for k in _SETTINGS)
    named = ", ".join(f"${k}={settings[k]:g}" for k in differing)
    raise InputError(
        f"the marker's {named} would run the plan's motion in {actual:.1f} s, "
        f"{abs(off) * 100:.0f} % {'slower' if off > 0 else 'faster'} than the "
        f"{planned:.1f} s it takes on the machine the plan was made for ({meant}): set the "
        "firmware to the machine profile's values or plan for this machine"
    )


def _limiting_axis(rates: tuple[float, float], unit: tuple[float, float]) -> int:
    """The axis (0 = x, 1 = y) whose max rate caps a line along ``unit``."""
    ratios = [r / abs(u) if u != 0 else math.inf for r, u in zip(rates, unit, strict=True)]
    return 0 if ratios[0] <= ratios[1] else 1

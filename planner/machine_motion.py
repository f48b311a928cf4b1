"""How a GRBL 1.1 stepper machine moves: trapezoids, junction speeds and dwells, by the firmware's rules.

The plan's timeline for a GRBL machine and the simulated GRBL device both time motion with this
module, so that the plan, the simulator and the firmware agree. The rules are read from gnea/grbl
1.1h (``planner.c``, ``stepper.c``, ``nuts_bolts.c``, ``gcode.c``):

- a line's nominal speed is its feed (a ``G0`` its rapid rate), capped by the max rates ``$110``
  / ``$111`` along its direction: ``min(max_rate[i] / |u[i]|)`` over the axes it moves (so a
  diagonal rapid runs faster than either axis' rate); its acceleration is the same limit of
  ``$120`` / ``$121``;
- the speed at a junction is at most ``v² = a·δ·sin(θ/2) / (1 − sin(θ/2))`` (``δ`` the junction
  deviation ``$11``, ``θ`` the angle between the two directions, ``a`` the acceleration along the
  difference of the unit vectors), and at most the smaller nominal speed of the two lines; a
  straight continuation is unlimited, a reversal stops;
- a line that enters an empty planner starts from rest, and the last line planned ends at rest:
  ``G4``, ``M3``/``M4``/``M5`` changes and program end wait for the planner to empty, so every
  motion before them comes to a stop;
- between those, the planner's reverse and forward passes give every junction the highest
  speed from which the line can still brake to the next (and that it can reach from the last);
  each line then accelerates at ``a`` to its nominal speed, cruises, and brakes: a trapezoid;
- under ``M4`` in laser mode the power is ``S · v / v_nominal`` at every instant, so the energy
  per millimetre is the programmed one while the speed ramps;
- ``G4 P`` dwells ``ceil(20 · P)`` steps of 50 ms, computed in the AVR's 32-bit floats on the
  ``P`` the parser read (``read_float``): ``P1.3`` dwells 1.35 s on the chip.

Exact when the planner holds the whole lookahead (a line is planned knowing the next ones): this
module plans a sequence knowing all of it, as the firmware does when the host keeps its 15
blocks filled. The stepper's 10 ms segments and whole steps are below the 5 % this is used at.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

#: GRBL's DWELL_TIME_STEP (config.h): dwells are whole numbers of 50 ms
DWELL_STEP_S = 0.05
#: GRBL's MINIMUM_FEED_RATE (config.h, 1 mm/min): no line is planned slower
MIN_SPEED_MM_S = 1.0 / 60.0
#: planner.c treats junctions within this of straight or reversed as exactly so
_COS_EPS = 0.999999

Point = Sequence[float]


@dataclass(frozen=True)
class MotionLimits:
    """The firmware settings that shape motion: ``$110``/``$111`` (given here in mm/s),
    ``$120``/``$121`` (mm/s²) and ``$11`` (mm)."""

    max_rate_mm_s: tuple[float, float]
    acceleration_mm_s2: tuple[float, float]
    junction_deviation_mm: float

    def __post_init__(self) -> None:
        values = (*self.max_rate_mm_s, *self.acceleration_mm_s2)
        if not all(math.isfinite(v) and v > 0 for v in values):
            raise ValueError("max rates and accelerations must be positive and finite")
        if not (math.isfinite(self.junction_deviation_mm) and self.junction_deviation_mm >= 0):
            raise ValueError("junction deviation must be finite and not negative")

    @classmethod
    def from_settings(cls, settings: dict[int, float]) -> MotionLimits:
        """From a GRBL ``$$`` listing (``$110`` in mm/min, ``$120`` in mm/s², ``$11`` in mm)."""
        return cls(
            (settings[110] / 60.0, settings[111] / 60.0),
            (settings[120], settings[121]),
            settings[11],
        )

    def rate_along(self, unit: Point) -> float:
        """The max rate (mm/s) of a line along the unit vector ``unit``."""
        return _limit_by_axes(self.max_rate_mm_s, unit)

    def accel_along(self, unit: Point) -> float:
        """The acceleration (mm/s²) of a line along the unit vector ``unit``."""
        return _limit_by_axes(self.acceleration_mm_s2, unit)


def _limit_by_axes(limits: Sequence[float], unit: Point) -> float:
    """planner.c's ``limit_value_by_axis_maximum``: no axis goes beyond its own limit."""
    best = math.inf
    for limit, u in zip(limits, unit, strict=False):
        if u != 0.0:
            best = min(best, limit / abs(u))
    return best


@dataclass(frozen=True)
class Move:
    """One straight line the firmware plans: to ``end`` from the previous move's end.

    ``feed_mm_s`` None is a ``G0`` (rapid rate); ``from_rest`` says the planner was empty when it
    entered (after a dwell or a laser mode change), so the machine stopped before it.
    """

    start: tuple[float, float]
    end: tuple[float, float]
    feed_mm_s: float | None = None
    from_rest: bool = False

    @property
    def length_mm(self) -> float:
        return math.hypot(self.end[0] - self.start[0], self.end[1] - self.start[1])

    @property
    def unit(self) -> tuple[float, float]:
        n = self.length_mm
        return ((self.end[0] - self.start[0]) / n, (self.end[1] - self.start[1]) / n)


@dataclass(frozen=True)
class Trapezoid:
    """A line's speed over time: accelerate from ``entry`` to ``peak``, cruise, brake to ``exit``.

    ``nominal`` is the programmed (rate-capped) speed the laser's M4 power is scaled against.
    """

    length_mm: float
    entry_mm_s: float
    peak_mm_s: float
    exit_mm_s: float
    accel_mm_s2: float
    nominal_mm_s: float

    @property
    def accel_s(self) -> float:
        return (self.peak_mm_s - self.entry_mm_s) / self.accel_mm_s2

    @property
    def decel_s(self) -> float:
        return (self.peak_mm_s - self.exit_mm_s) / self.accel_mm_s2

    @property
    def cruise_s(self) -> float:
        ramps = (2 * self.peak_mm_s**2 - self.entry_mm_s**2 - self.exit_mm_s**2) / (
            2 * self.accel_mm_s2
        )
        if self.peak_mm_s <= 0:
            return 0.0
        return max(self.length_mm - ramps, 0.0) / self.peak_mm_s

    @property
    def duration_s(self) -> float:
        return self.accel_s + self.cruise_s + self.decel_s

    def distance_at(self, t: float) -> float:
        """Millimetres along the line ``t`` seconds after it began (clamped to the line)."""
        if t <= 0:
            return 0.0
        a, v0, vp = self.accel_mm_s2, self.entry_mm_s, self.peak_mm_s
        t1, t2 = self.accel_s, self.accel_s + self.cruise_s
        if t < t1:
            return v0 * t + 0.5 * a * t * t
        d1 = (vp * vp - v0 * v0) / (2 * a)
        if t < t2:
            return d1 + vp * (t - t1)
        dt = min(t - t2, self.decel_s)
        return min(d1 + vp * self.cruise_s + vp * dt - 0.5 * a * dt * dt, self.length_mm)

    def speed_at(self, t: float) -> float:
        """Speed (mm/s) ``t`` seconds after the line began."""
        t1, t2 = self.accel_s, self.accel_s + self.cruise_s
        if t < t1:
            return self.entry_mm_s + self.accel_mm_s2 * max(t, 0.0)
        if t < t2:
            return self.peak_mm_s
        return max(self.peak_mm_s - self.accel_mm_s2 * (t - t2), self.exit_mm_s)


def trapezoid(
    length_mm: float, entry_mm_s: float, nominal_mm_s: float, exit_mm_s: float, accel_mm_s2: float
) -> Trapezoid:
    """The fastest profile over ``length_mm`` between the given entry and exit speeds.

    The entry and exit must be reachable from each other over the line (the planner's passes
    guarantee it); the peak is the nominal speed, or where the two ramps meet.
    """
    a = accel_mm_s2
    v0, v1 = entry_mm_s, exit_mm_s
    peak_sqr = a * length_mm + 0.5 * (v0 * v0 + v1 * v1)
    peak = min(nominal_mm_s, math.sqrt(peak_sqr))
    return Trapezoid(length_mm, v0, max(peak, v0, v1), v1, a, nominal_mm_s)


def move_seconds(length_mm: float, speed_mm_s: float, accel_mm_s2: float) -> float:
    """Time of a line from rest to rest (what a pass repeated on one segment does: a reversal
    at each end stops the machine)."""
    if length_mm <= 0:
        return 0.0
    if length_mm >= speed_mm_s * speed_mm_s / accel_mm_s2:
        return length_mm / speed_mm_s + speed_mm_s / accel_mm_s2
    return 2.0 * math.sqrt(length_mm / accel_mm_s2)


def nominal_speed(move: Move, limits: MotionLimits) -> float:
    """planner.c's ``plan_compute_profile_nominal_speed`` at 100 % overrides."""
    rate = limits.rate_along(move.unit)
    speed = rate if move.feed_mm_s is None else min(move.feed_mm_s, rate)
    return max(speed, MIN_SPEED_MM_S)


def junction_speed_sqr(
    previous: tuple[float, float], unit: tuple[float, float], limits: MotionLimits
) -> float:
    """Square of the highest speed (mm/s) through the corner from ``previous`` into ``unit``."""
    cos_theta = -(previous[0] * unit[0] + previous[1] * unit[1])
    if cos_theta > _COS_EPS:
        return 0.0  # a reversal: MINIMUM_JUNCTION_SPEED is 0
    if cos_theta < -_COS_EPS:
        return math.inf  # straight on
    jx, jy = unit[0] - previous[0], unit[1] - previous[1]
    n = math.hypot(jx, jy)
    accel = limits.accel_along((jx / n, jy / n))
    sin_half = math.sqrt(0.5 * (1.0 - cos_theta))
    return accel * limits.junction_deviation_mm * sin_half / (1.0 - sin_half)


def max_entry_sqr(
    previous_unit: tuple[float, float],
    previous_nominal: float,
    unit: tuple[float, float],
    nominal: float,
    limits: MotionLimits,
) -> float:
    """planner.c's ``max_entry_speed_sqr`` of a line that follows another in the planner: the
    junction speed, and no faster than either line's nominal speed."""
    cap = min(nominal, previous_nominal) ** 2
    return min(cap, junction_speed_sqr(previous_unit, unit, limits))


def plan_moves(moves: Sequence[Move], limits: MotionLimits) -> list[Trapezoid]:
    """Every move's trapezoid, planned as the firmware plans a sequence it can see whole.

    Moves of no length are dropped by the firmware and get a zero-length trapezoid here (they do
    not break the junction between their neighbours, as they never enter the planner).
    """
    n = len(moves)
    lengths = [m.length_mm for m in moves]
    real = [i for i in range(n) if lengths[i] > 0]
    nominal = {i: nominal_speed(moves[i], limits) for i in real}
    accel = {i: limits.accel_along(moves[i].unit) for i in real}
    max_entry: dict[int, float] = {}
    previous: int | None = None
    for i in real:
        if previous is None or moves[i].from_rest:
            max_entry[i] = 0.0
        else:
            max_entry[i] = max_entry_sqr(
                moves[previous].unit, nominal[previous], moves[i].unit, nominal[i], limits
            )
        previous = i
    planned = plan_entries(
        [max_entry[i] for i in real], [accel[i] for i in real], [lengths[i] for i in real]
    )
    entry = dict(zip(real, planned, strict=True))
    out: list[Trapezoid] = []
    by_index = {i: k for k, i in enumerate(real)}
    for i in range(n):
        if i not in by_index:
            out.append(Trapezoid(0.0, 0.0, 0.0, 0.0, 1.0, 0.0))
            continue
        k = by_index[i]
        exit_sqr = entry[real[k + 1]] if k + 1 < len(real) else 0.0
        out.append(
            trapezoid(lengths[i], math.sqrt(entry[i]), nominal[i], math.sqrt(exit_sqr), accel[i])
        )
    return out


def plan_entries(
    max_entry_sqr: Sequence[float],
    accel_mm_s2: Sequence[float],
    length_mm: Sequence[float],
    first_entry_sqr: float | None = None,
) -> list[float]:
    """Squared entry speeds of a run of lines that ends at rest: planner.c's reverse pass (each
    entry as high as still lets the line brake to the next) and forward pass (no higher than
    the previous line can accelerate to). ``first_entry_sqr`` fixes the first line's entry, as
    the firmware does for the line that is executing."""
    n = len(length_mm)
    entry = [0.0] * n
    following = 0.0
    for i in range(n - 1, -1, -1):
        entry[i] = min(max_entry_sqr[i], following + 2 * accel_mm_s2[i] * length_mm[i])
        following = entry[i]
    if n and first_entry_sqr is not None:
        entry[0] = first_entry_sqr
    for i in range(n - 1):
        entry[i + 1] = min(entry[i + 1], entry[i] + 2 * accel_mm_s2[i] * length_mm[i])
    return entry


def grbl_read_float(text: str) -> float:
    """The value GRBL's ``read_float`` makes of a decimal number, in the AVR's 32-bit floats.

    It reads the digits into an integer and scales it by 0.01 and 0.1 (float products), so a
    number is not always the nearest float to its decimal (``1.3`` becomes 1.3000001).
    """
    body = text.strip()
    negative = body.startswith("-")
    body = body.lstrip("+-")
    if not body or body.count(".") > 1 or not body.replace(".", "").isdigit():
        raise ValueError(f"not a G-code number: {text!r}")
    kept, exponent, decimal = 0, 0, False
    count = 0
    for c in body:
        if c == ".":
            decimal = True
            continue
        count += 1
        if count <= 8:  # MAX_INT_DIGITS: later digits are dropped (a whole one still counts)
            exponent -= 1 if decimal else 0
            kept = kept * 10 + int(c)
        elif not decimal:
            exponent += 1
    f32 = np.float32
    value = f32(kept)
    if value != 0:
        while exponent <= -2:
            value = f32(value * f32(0.01))
            exponent += 2
        if exponent < 0:
            value = f32(value * f32(0.1))
        while exponent > 0:
            value = f32(value * f32(10.0))
            exponent -= 1
    return -float(value) if negative else float(value)


def dwell_steps(p_text: str) -> int:
    """How many 50 ms steps ``G4 P<p_text>`` dwells: ``ceil(20 · P)`` in 32-bit floats."""
    seconds = np.float32(grbl_read_float(p_text))
    if seconds <= 0:
        return 0
    steps = math.ceil(float(np.float32(20) * seconds))
    if steps > 0xFFFF:
        raise ValueError(
            f"G4 P{p_text}: the firmware counts dwell steps in 16 bits (at most 3276.75 s)"
        )
    return steps


def dwell_seconds(p_text: str) -> float:
    """How long ``G4 P<p_text>`` dwells on the firmware (after the planner has emptied)."""
    return dwell_steps(p_text) * DWELL_STEP_S

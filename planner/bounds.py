"""A lower bound on any plan's fabrication time: beam time plus the least travel possible.

Whatever the order and the delays, every pass of the net is run once (its beam-on time, from
the process model), and before every pass but the first the beam travels from the end of some
pass to the start of this one (passes run along their segments in one direction). Mass that
ends and starts at the same point (a vertex where as many passes end as start) needs no
travel; every pass starting at a point with more starts than ends must come from another
point, at least as far as the nearest point with more ends than starts, and likewise the other
way round. The larger of the two sums, less one move (the first pass has no predecessor, the
last no successor), bounds the travel of every plan from below: it relaxes the transportation
problem between those points to "each unit goes to the nearest", so it is cheap (a k-d tree)
at any size, where the exact transportation optimum took 18 s at 1007 triangles. Travel is
timed at the machine's fastest speed (a galvo's travel speed; a GRBL machine's diagonal of
its axis rates, no acceleration), so the bound holds for either timing.

A plan's fabrication time over this bound says how far it is from the best conceivable one;
the bound knows nothing of heat, so even a perfect thermal planner stays above it.
"""

from __future__ import annotations

import math
from collections import Counter
from dataclasses import dataclass

import numpy as np

from .configuration import ConfigurationSpace
from .process import ProcessModel

Point = tuple[float, float]
#: coordinates are rounded to this many decimals (mm) to find the passes that meet at a point
SAME_POINT_DIGITS = 6


@dataclass(frozen=True)
class LowerBound:
    """The bound's two parts (s)."""

    beam_s: float
    travel_s: float

    @property
    def seconds(self) -> float:
        return self.beam_s + self.travel_s


def fabrication_lower_bound(space: ConfigurationSpace, process: ProcessModel) -> LowerBound:
    """The bound for every plan of ``space``'s net with ``process``'s passes and timings."""
    passes: list[tuple[tuple[Point, Point], int, float]] = [
        (crease.segment, int(space.passes[i]), process.fold_pass_seconds(crease.segment))
        for i, crease in enumerate(space.creases)
    ]
    passes += [
        (cut.segment, process.cut_passes, process.cut_pass_seconds(cut.segment))
        for cut in space.net.cuts
    ]
    beam = math.fsum(n * s for _, n, s in passes)
    balance: Counter[Point] = Counter()
    for (a, b), n, _ in passes:
        balance[_key(b)] += n  # n passes end here ...
        balance[_key(a)] -= n  # ... and n start there
    return LowerBound(beam, _nearest_travel(balance) / _fastest_mm_s(process))


def _key(p: Point) -> Point:
    return (round(float(p[0]), SAME_POINT_DIGITS), round(float(p[1]), SAME_POINT_DIGITS))


def _nearest_travel(balance: Counter[Point]) -> float:
    """Millimetres: every unbalanced unit moved to the nearest point of the other kind."""
    ends = [(p, n) for p, n in balance.items() if n > 0]
    starts = [(p, -n) for p, n in balance.items() if n < 0]
    if not ends or not starts:
        return 0.0
    from scipy.spatial import cKDTree  # only when a bound is asked for

    best = 0.0
    for here, there in ((ends, starts), (starts, ends)):
        distance, _ = cKDTree(np.array([p for p, _ in there])).query(np.array([p for p, _ in here]))
        mass = np.array([n for _, n in here], dtype=float)
        best = max(best, float(distance @ mass - distance.max()))
    return max(best, 0.0)


def _fastest_mm_s(process: ProcessModel) -> float:
    """No travel move is faster than this (mm/s)."""
    motion = process.motion
    if motion is None:
        return process.machine.travel_speed_mm_s
    return math.hypot(*motion.max_rate_mm_s)

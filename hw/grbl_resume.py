"""GRBL's part of crash recovery: which blocks in flight ran, told from where the firmware stands.

GRBL keeps running what it received when the host dies, and afterwards reports only its
position. That is enough because the driver hands the firmware whole blocks (only a block too
long for the receive buffer or the laser bound goes line by line) and every block ends at a
point of its own (the signature step aside, ``controller.plan_motion``). So the firmware stands
at the end of the last block it ran; when a block went line by line it may also stand where
that block's marking began (its travel ran, not its lit motion) or ended (its lit motion ran,
not its step aside). This module reads that back; ``GrblMarker.executed_prefix`` calls it with
the status the firmware reported on connecting.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

from .interfaces import MotionBlock

#: the firmware stands at a point when within this (mm): G-code has 3 decimals and GRBL
#: positions are whole steps (4 µm at 250 steps/mm)
POSITION_TOL_MM = 0.005


def executed_prefix(
    uncertain: Sequence[MotionBlock],
    before: MotionBlock | None,
    here: tuple[float, ...] | None,
) -> int:
    """How many of ``uncertain`` (consecutive blocks after ``before``) the firmware ran, given
    that it stands at ``here``: the prefix whose last block leaves it there, the one before a
    block whose travel to its mark ran but not the mark, or the one through a block whose marks
    ran but not its step aside. When nothing fits (a lost position, no position) or several
    prefixes do, the longest is taken: skipped, never repeated."""
    if here is None:
        return len(uncertain)

    def at(point: tuple[float, float] | None) -> bool:
        return point is not None and math.dist(point, here[:2]) <= POSITION_TOL_MM

    start = before.end_mm if before is not None else None
    fits = [0] if start is None or at(start) else []
    for j, block in enumerate(uncertain):
        span = block.lit_span_mm
        if span is not None and at(span[0]):
            fits.append(j)
        if at(block.end_mm) or span is not None and at(span[1]):
            fits.append(j + 1)
    return max(fits) if fits else len(uncertain)

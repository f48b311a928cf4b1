"""Machine time for simulated hardware: a monotonic clock running ``time_scale`` times faster.

The simulated marker, the driver talking to it and the simulated camera share one
:class:`SimClock`, so every time they report (motion segments, execution events, frame stamps) is
in the same machine seconds, and a job simulated 20× faster than real still looks, in its logs,
exactly like the real one.
"""

from __future__ import annotations

import math
import time


class SimClock:
    """``now()`` (or calling the clock) gives machine seconds since the clock was made."""

    def __init__(self, time_scale: float = 1.0) -> None:
        if not (math.isfinite(time_scale) and time_scale > 0):
            raise ValueError(f"time_scale must be a positive finite number, got {time_scale}")
        self.time_scale = float(time_scale)
        self._origin = time.monotonic()

    def now(self) -> float:
        return (time.monotonic() - self._origin) * self.time_scale

    __call__ = now

    def at(self, monotonic_s: float) -> float:
        """The machine time of a ``time.monotonic()`` instant."""
        return (monotonic_s - self._origin) * self.time_scale

    def to_real(self, machine_s: float) -> float:
        """Wall-clock seconds that ``machine_s`` of machine time take."""
        return machine_s / self.time_scale

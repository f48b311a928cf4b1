"""The guard: decides from temperatures alone when a running job must stop. Pure logic.

Where it looks: the hard limit holds on the part and on the isolated scrap pieces large enough
to matter (``thermal_mask``: the twin's ``guarded_mask``); a hot sliver of scrap the cuts have
freed is not the part's business, so :func:`watched_maximum` leaves out the cells it was told to
ignore, in the measured frame and in the prediction alike. It trips when

- the measured maximum over the watched cells exceeds the machine's hard limit ``t_limit_c``
  (one frame is enough: the camera saw it),
- the twin's predicted maximum there exceeds the hard limit (the model says the sheet is too hot
  even if the camera is blind there),
- the measured maximum is above the predicted one by more than ``margin_c`` for ``frames``
  consecutive frames: the model no longer describes the sheet, so its waits are not to be
  trusted (a single noisy frame does not trip it),
- no camera frame arrived for ``camera_timeout_s`` while the job runs: flying blind.

The executor reacts (hold, laser off, then pause or abort per the profile); the guard only says
why, in a sentence for the journal and the log. A trip is latched until :meth:`Guard.reset`,
so one bad reading cannot be overwritten by a good one before the executor has acted.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from laserfold.planner.profiles import GuardProfile


def watched_maximum(
    field_c: np.ndarray,
    measured: np.ndarray,
    watched: np.ndarray,
    saturated: np.ndarray | None = None,
    saturated_elsewhere: bool = False,
    saturation_c: float = float("inf"),
) -> float | None:
    """The measured maximum the guard judges: over the cells both ``measured`` and
    ``watched`` (all (ny, nx)); None when no such cell was measured.

    Saturated pixels are invalid, so they are in no cell's average, yet certainly hot: a
    watched cell they touch (``saturated``, (ny, nx) bool) reads at least ``saturation_c``,
    and so does ``saturated_elsewhere`` (saturated pixels that fall on no grid cell: nobody
    told the guard to ignore them). Saturated pixels only on ignored cells do not count.
    """
    seen = measured & watched
    values = [float(np.max(field_c[seen]))] if seen.any() else []
    if saturated_elsewhere or (saturated is not None and bool((saturated & watched).any())):
        values.append(saturation_c)
    return max(values) if values else None


@dataclass(frozen=True)
class Trip:
    reason: str
    #: ``pause`` or ``abort``
    action: str
    #: job time (fab_time, s) at which it tripped
    at_s: float


class Guard:
    def __init__(self, limit_c: float, profile: GuardProfile) -> None:
        self.limit_c = limit_c
        self.profile = profile
        self.trip: Trip | None = None
        self._over_margin = 0
        self._last_frame_s: float | None = None

    def reset(self, now_s: float) -> None:
        """Clear a trip (the operator resumed); the camera timeout restarts from ``now_s``."""
        self.trip = None
        self._over_margin = 0
        self._last_frame_s = now_s

    def _trip(self, reason: str, at_s: float) -> Trip:
        if self.trip is None:
            self.trip = Trip(reason, self.profile.action, at_s)
        return self.trip

    def predicted(self, predicted_max_c: float, at_s: float) -> Trip | None:
        if predicted_max_c > self.limit_c:
            return self._trip(
                f"predicted sheet maximum {predicted_max_c:.1f} °C over the hard limit "
                f"{self.limit_c:.1f} °C",
                at_s,
            )
        return self.trip

    def measured(self, measured_max_c: float | None, at_s: float) -> Trip | None:
        """A registered frame arrived (``measured_max_c`` None when no cell of it was valid):
        the camera is alive, and the hard limit holds on what it saw. Needs no prediction, so
        the executor calls it the moment the frame arrives, and :meth:`compare` later."""
        self._last_frame_s = at_s
        if measured_max_c is not None and measured_max_c > self.limit_c:
            return self._trip(
                f"measured sheet maximum {measured_max_c:.1f} °C over the hard limit "
                f"{self.limit_c:.1f} °C",
                at_s,
            )
        return self.trip

    def compare(
        self, measured_max_c: float | None, predicted_max_c: float, at_s: float
    ) -> Trip | None:
        """A frame against the twin's prediction for the frame's own time. The caller waits
        until the twin knows every pass that ran up to ``at_s`` (see ``executor``): compared
        earlier, a host that lags the machine reads as a model that no longer fits."""
        if measured_max_c is None:
            return self.trip
        if measured_max_c - predicted_max_c > self.profile.margin_c:
            self._over_margin += 1
            if self._over_margin >= self.profile.frames:
                return self._trip(
                    f"measured {measured_max_c:.1f} °C above predicted {predicted_max_c:.1f} °C "
                    f"by more than {self.profile.margin_c:.0f} °C for {self._over_margin} frames",
                    at_s,
                )
        else:
            self._over_margin = 0
        return self.trip

    def camera_alive(self, now_s: float) -> Trip | None:
        """Call while the job runs with a camera; trips when frames stopped coming."""
        if self._last_frame_s is None:
            self._last_frame_s = now_s
        silent = now_s - self._last_frame_s
        if silent > self.profile.camera_timeout_s:
            return self._trip(f"camera stopped: no frame for {silent:.1f} s", now_s)
        return self.trip

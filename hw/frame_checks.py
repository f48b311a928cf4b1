"""Dropped and frozen frames: is the camera still showing the present?

A guard that trusts a stale image can miss a hot spot, so the controller runs every frame
through a :class:`FrameMonitor`:

- **dropped**: a gap in ``Frame.index`` (the source's sequence numbers) means frames were lost
  between the sensor and us; replay and the simulated camera keep the original numbering, and
  the live camera numbers what it grabbed, so a reader that falls behind sees gaps too.
- **frozen**: a sensor or bridge that hangs tends to repeat its last buffer, and a Lepton repeats
  frames during its flat-field correction. Real sensor noise makes two identical radiometric
  frames practically impossible, so bit-identical data is a repeat; ``frozen_after`` repeats in
  a row mean the image no longer follows the sheet.
- **out of order**: an index or timestamp that goes backwards (a restarted source).
"""

from __future__ import annotations

import hashlib
from dataclasses import dataclass

from .interfaces import Frame


@dataclass(frozen=True)
class FrameCheck:
    """What one frame says about the camera."""

    index: int
    #: frames missing between the previous frame and this one
    dropped: int
    #: how many frames in a row (this one included) repeat the same data; 0 for fresh data
    repeats: int
    #: ``repeats`` reached the monitor's ``frozen_after``
    frozen: bool
    #: the index or the timestamp went backwards
    out_of_order: bool
    #: seconds since the previous frame (0 for the first)
    gap_s: float


class FrameMonitor:
    """Checks a stream of frames; keeps running totals for the job's report."""

    def __init__(self, frozen_after: int = 3) -> None:
        if frozen_after < 1:
            raise ValueError(f"frozen_after must be at least 1, got {frozen_after}")
        self.frozen_after = frozen_after
        self.frames = 0
        self.dropped = 0
        self.repeated = 0
        self.frozen_episodes = 0
        self._last: Frame | None = None
        self._last_digest = b""
        self._repeats = 0

    def check(self, frame: Frame) -> FrameCheck:
        digest = _digest(frame)
        last = self._last
        dropped, gap_s, out_of_order = 0, 0.0, False
        if last is not None:
            gap_s = frame.timestamp_s - last.timestamp_s
            out_of_order = frame.index <= last.index or gap_s < 0
            if not out_of_order:
                dropped = frame.index - last.index - 1
        if last is not None and digest == self._last_digest:
            self._repeats += 1
            self.repeated += 1
        else:
            self._repeats = 0
        frozen = self._repeats >= self.frozen_after
        if frozen and self._repeats == self.frozen_after:
            self.frozen_episodes += 1
        self.frames += 1
        self.dropped += dropped
        self._last, self._last_digest = frame, digest
        return FrameCheck(
            index=frame.index,
            dropped=dropped,
            repeats=self._repeats,
            frozen=frozen,
            out_of_order=out_of_order,
            gap_s=gap_s,
        )

    def summary(self) -> dict[str, int]:
        """Totals so far: frames seen, dropped, repeated, frozen episodes."""
        return {
            "frames": self.frames,
            "dropped": self.dropped,
            "repeated": self.repeated,
            "frozen_episodes": self.frozen_episodes,
        }


def _digest(frame: Frame) -> bytes:
    """A fingerprint of the image content (not the index or time, which a repeat changes)."""
    h = hashlib.blake2b(digest_size=16)
    h.update(frame.celsius.tobytes())
    h.update(frame.valid.tobytes())
    return h.digest()

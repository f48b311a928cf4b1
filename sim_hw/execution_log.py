"""What the simulated marker really did: motion segments and device events, in machine seconds.

This is the ground truth tests and the simulated camera's world compare against. Each record is
one JSON object per line, appended (and flushed) as the device runs, and handed in process to
every listener registered with ``GrblDevice.add_listener``:

- :class:`MotionSegment` ``{"t0","t1","x0","y0","x1","y1","power_w","line"}``: straight motion
  from (x0, y0) at t0 to (x1, y1) at t1 at constant speed; ``power_w`` is the beam power during
  it (``S / $30 × max power``, 0 when the laser is off: G0, M5, S0, or M4 standing still);
  ``line`` is the G-code ``N`` number (None without one). A long motion comes as consecutive
  slices of at most ``SLICE_S``, so a listener can heat the sheet while the pass is running.
  A dwell under ``M3`` with power is a segment with x0 = x1 and y0 = y1.
- :class:`DeviceEvent` ``{"t","event","line","detail"}``: ``event`` is one of :data:`EVENTS`.
  ``laser_off`` is written whenever the beam goes out because motion stopped for any reason
  (planner drained, hold, reset, alarm), so "ends with the laser off" is a checkable fact.

Listeners run on the device's thread: they must return quickly (queue the record, do the work
elsewhere) and must not raise.
"""

from __future__ import annotations

import json
from collections.abc import Iterable
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import IO

#: the longest motion slice a segment record covers (machine s)
SLICE_S = 0.1

EVENTS = (
    "power_up",  # the device started (t = 0)
    "reset",  # soft reset (0x18) or reboot
    "alarm",  # detail: "ALARM:N"
    "error",  # a line answered with error:N (detail); the line did not run
    "hold",
    "resume",
    "laser_off",
    "dwell",  # detail: the dwell length (s); t is its start
    "line_dropped",  # drop_after fault: the device closed its end of the line
    "stalled",  # stall_after fault: the device stopped reading and answering
    "protocol_violation",  # the host overflowed the receive buffer (bytes lost)
)


@dataclass(frozen=True)
class MotionSegment:
    t0: float
    t1: float
    x0: float
    y0: float
    x1: float
    y1: float
    power_w: float
    line: int | None


@dataclass(frozen=True)
class DeviceEvent:
    t: float
    event: str
    line: int | None = None
    detail: str = ""


ExecutionRecord = MotionSegment | DeviceEvent


def to_json(record: ExecutionRecord) -> str:
    return json.dumps(asdict(record), separators=(",", ":"))


def from_json(text: str) -> ExecutionRecord:
    data = json.loads(text)
    return DeviceEvent(**data) if "event" in data else MotionSegment(**data)


def read_log(path: str | Path) -> list[ExecutionRecord]:
    """Every complete record of a log file (a line cut short by a crash is left out)."""
    records: list[ExecutionRecord] = []
    for line in Path(path).read_text().splitlines():
        try:
            records.append(from_json(line))
        except (ValueError, TypeError):
            continue
    return records


def lit_segments(records: Iterable[ExecutionRecord]) -> list[MotionSegment]:
    return [r for r in records if isinstance(r, MotionSegment) and r.power_w > 0]


def laser_off_time(records: Iterable[ExecutionRecord]) -> float | None:
    """When the beam went out for the last time (end of the last lit segment); None if never lit."""
    lit = lit_segments(records)
    return max(s.t1 for s in lit) if lit else None


def events(records: Iterable[ExecutionRecord], name: str) -> list[DeviceEvent]:
    return [r for r in records if isinstance(r, DeviceEvent) and r.event == name]


class LogWriter:
    """Appends records to a JSON-lines file, flushed per record so a crash loses at most one."""

    def __init__(self, path: str | Path) -> None:
        self._file: IO[str] | None = open(path, "w", encoding="utf-8")  # noqa: SIM115

    def write(self, record: ExecutionRecord) -> None:
        if self._file is not None:
            self._file.write(to_json(record) + "\n")
            self._file.flush()

    def close(self) -> None:
        if self._file is not None:
            self._file.close()
            self._file = None

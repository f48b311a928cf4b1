"""The two small interfaces the controller drives: :class:`Marker` and :class:`ThermalCamera`.

Real implementations live beside this module (GRBL over pyserial, OpenCV cameras); simulated
ones in ``laserfold.sim_hw`` speak the same protocols, so the controller never knows which it
has. Times are host ``time.monotonic()`` seconds unless a field says otherwise.
"""

from __future__ import annotations

import enum
from abc import ABC, abstractmethod
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np


# --- marker --------------------------------------------------------------------------------
@dataclass(frozen=True)
class MarkerBlock:
    """The G-code of one plan command, streamed as a unit and reported by its ``tag``."""

    #: the plan command index this block executes
    tag: int
    #: G-code lines without line ends; the driver appends ``\\n``
    lines: tuple[str, ...]
    #: seconds of laser-on motion in the block, for bounding what is queued in the firmware
    laser_on_s: float = 0.0


class MarkerEventKind(enum.Enum):
    STARTED = "started"  # the block's first motion began executing
    FINISHED = "finished"  # the block's last motion (or dwell) completed
    HOLD = "hold"
    RESUMED = "resumed"
    FAULT = "fault"  # alarm, error, reset, lost or silent line: the job cannot go on


@dataclass(frozen=True)
class MarkerEvent:
    kind: MarkerEventKind
    #: when it happened on the marker's clock (host monotonic by default, machine seconds of the
    #: simulator's SimClock): for STARTED/FINISHED the execution time the driver dates from
    #: status reports and responses, for the others when the driver observed it
    time_s: float
    #: the block it concerns, when there is one
    tag: int | None = None
    detail: str = ""


@dataclass(frozen=True)
class MarkerInfo:
    banner: str
    #: planner blocks and receive-buffer bytes reported by ``$I`` (``[OPT:…,blocks,rx]``)
    planner_blocks: int
    rx_buffer_bytes: int
    #: ``$$`` settings as read at connect time, e.g. {30: 1000.0, 32: 1.0}
    settings: dict[int, float] = field(default_factory=dict)


@dataclass(frozen=True)
class MarkerStatus:
    state: str  # Idle, Run, Hold:0, Alarm, Door, Check, …
    position_mm: tuple[float, float, float]
    feed_mm_s: float
    power_s: float
    time_s: float


class MarkerError(RuntimeError):
    """A marker fault. ``traffic`` holds the last lines sent and received (``>`` / ``<``)."""

    def __init__(self, message: str, traffic: Sequence[str] = ()) -> None:
        super().__init__(message)
        self.traffic = list(traffic)


class Marker(ABC):
    """A laser marker that executes G-code blocks and reports when they run.

    ``submit`` only queues: the implementation streams in the background within the device's
    buffers and its bound on queued laser-on time, and reports execution through ``events``.
    ``shutdown`` is the one idempotent way to a safe state (laser off); every fault path ends
    there, and it is safe to call twice or after the line is gone.
    """

    @abstractmethod
    def connect(self, *, unlock_alarm: bool = False) -> MarkerInfo: ...

    @abstractmethod
    def submit(self, block: MarkerBlock) -> None: ...

    @abstractmethod
    def events(self, timeout_s: float = 0.0) -> list[MarkerEvent]:
        """Events observed since the last call, waiting up to ``timeout_s`` for the first."""

    @abstractmethod
    def status(self) -> MarkerStatus | None:
        """The latest status report, or None before the first."""

    @abstractmethod
    def hold(self) -> None: ...

    @abstractmethod
    def resume(self) -> None: ...

    @abstractmethod
    def emergency_stop(self) -> None:
        """Laser off now: sent ahead of anything queued."""

    @abstractmethod
    def shutdown(self) -> None: ...


# --- thermal camera ------------------------------------------------------------------------
@dataclass(frozen=True)
class Frame:
    #: time of capture (s) on the clock the camera was given: host monotonic by default, the
    #: simulated marker's machine clock in simulation (so frames and marker events share one time)
    timestamp_s: float
    #: (h, w) float32 temperatures (°C)
    celsius: np.ndarray
    #: (h, w) bool: False where the pixel is saturated, dead or out of range
    valid: np.ndarray
    #: the source's sequence number; a gap means dropped frames
    index: int


class CameraError(RuntimeError):
    """The camera failed or stopped delivering frames."""


class ThermalCamera(ABC):
    """A radiometric camera yielding frames in °C with a validity mask."""

    frame_rate_hz: float

    @abstractmethod
    def open(self) -> None: ...

    @abstractmethod
    def read(self, timeout_s: float) -> Frame | None:
        """The next frame, or None when none arrived within ``timeout_s``."""

    @abstractmethod
    def close(self) -> None: ...

"""The two small interfaces the controller drives: :class:`Marker` and :class:`ThermalCamera`.

Real implementations live beside this module (GRBL over pyserial, OpenCV cameras); simulated
ones in ``laserfold.sim_hw`` speak the same protocols, so the controller never knows which it
has. Times are host ``time.monotonic()`` seconds unless a field says otherwise.

The marker interface is motion, not a wire format: the controller hands a backend
:class:`MotionBlock` s (travel, mark, dwell in mm, W, mm/s, s) tagged with the plan command
``index``, and each backend encodes them itself with its :class:`BlockEncoder` (GRBL: G-code
lines, ``hw.gcode.GrblEncoder``; a galvo board: list commands). What depends on the device
stays behind the interface: its facts (:class:`MarkerInfo` ``details``) and how it tells, after
a crash, which blocks ran (:meth:`Marker.executed_prefix`). One name for the command id
everywhere: ``index``, as in the plan file and the journal.
"""

from __future__ import annotations

import enum
from abc import ABC, abstractmethod
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any, Protocol

import numpy as np


# --- marker --------------------------------------------------------------------------------
@dataclass(frozen=True)
class Travel:
    """Move to (x, y) with the beam off, at the machine's travel (jump) rate."""

    x_mm: float
    y_mm: float


@dataclass(frozen=True)
class Mark:
    """Move in a straight line to (x, y) with the beam on at ``power_w`` and ``speed_mm_s``.

    ``power_w`` 0 is a move at marking speed with the beam off (a dry run's pass): every
    encoder must keep the beam off for it, not fire the source's minimum.
    """

    x_mm: float
    y_mm: float
    power_w: float
    speed_mm_s: float


@dataclass(frozen=True)
class Dwell:
    """Wait ``seconds`` with the beam off (a plan delay)."""

    seconds: float


Move = Travel | Mark | Dwell


@dataclass(frozen=True)
class MotionBlock:
    """The motion of one plan command, handed to a marker as a unit and reported by ``index``.

    Backend-neutral: millimetres on the work plane, watts, mm/s, seconds. Each backend encodes
    it in its own wire format (:class:`BlockEncoder`). The blocks a controller sends all come
    from one function (``controller.plan_motion.motion_blocks``), which also splits a long
    mark into pieces so a backend can bound the laser-on time it queues.
    """

    #: the plan command index this block executes (``Command.index``, the journal's index)
    index: int
    moves: tuple[Move, ...]
    #: seconds of laser-on motion in the block, for bounding what is queued in the device
    laser_on_s: float = 0.0

    @property
    def end_mm(self) -> tuple[float, float] | None:
        """Where the block leaves the beam: its last move's target (None without motion)."""
        for move in reversed(self.moves):
            if not isinstance(move, Dwell):
                return (move.x_mm, move.y_mm)
        return None

    @property
    def lit_span_mm(self) -> tuple[tuple[float, float], tuple[float, float]] | None:
        """Where the beam's marking motion starts (the target of the travel before the first
        mark) and ends (the last mark's target); None for a block without a travel and a mark."""
        start: tuple[float, float] | None = None
        end: tuple[float, float] | None = None
        for move in self.moves:
            if isinstance(move, Travel) and end is None:
                start = (move.x_mm, move.y_mm)
            elif isinstance(move, Mark):
                end = (move.x_mm, move.y_mm)
        return None if start is None or end is None else (start, end)


class BlockEncoder(Protocol):
    """Motion blocks → one backend's wire bytes. ``encode`` is byte for byte what a run sends
    for those blocks (the driver streams what the same encoder makes), and ``listing`` is the
    same bytes decoded back to text for a human, so an export can be trusted and checked."""

    #: the marker kind (``grbl``, ``lmc``) whose wire format this is
    kind: str

    def encode(self, blocks: Sequence[MotionBlock]) -> bytes: ...

    def listing(self, blocks: Sequence[MotionBlock]) -> str: ...


@dataclass(frozen=True)
class ExecutedPrefix:
    """What a marker can say, after a crash, about the blocks that were in flight."""

    #: how many of the uncertain blocks (a consecutive run, in order) ran to their end
    count: int
    #: what it was decided from, for the job's log ("firmware at (12.340, 5.000) mm")
    evidence: str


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
    #: the plan command index of the block it concerns, when there is one
    index: int | None = None
    detail: str = ""


@dataclass(frozen=True)
class MarkerInfo:
    """What ``connect`` found, for the job's log and ``status``: one line for a human and the
    backend's own facts (GRBL: banner, ``$I`` buffer sizes, ``$$`` settings) for reports."""

    description: str
    details: Mapping[str, Any] = field(default_factory=dict)


@dataclass(frozen=True)
class MarkerStatus:
    """The device's latest report, in the interface's units; ``held`` is what the executor
    acts on, ``state`` the device's own word for logs (GRBL: Idle, Run, Hold:1, Hold:0, …)."""

    state: str
    position_mm: tuple[float, float, float]
    feed_mm_s: float
    #: beam power now (W)
    power_w: float
    time_s: float
    #: a hold has stopped the motion (the beam is off) and nothing runs until ``resume``;
    #: not while it is still braking
    held: bool


class MarkerError(RuntimeError):
    """A marker fault. ``traffic`` holds the last lines sent and received (``>`` / ``<``)."""

    def __init__(self, message: str, traffic: Sequence[str] = ()) -> None:
        super().__init__(message)
        self.traffic = list(traffic)


class Marker(ABC):
    """A laser marker that executes motion blocks and reports when they run.

    ``submit`` only queues: the implementation encodes the block in its wire format and sends
    it in the background within the device's buffers and its bound on queued laser-on time,
    and reports execution through ``events``. ``shutdown`` is the one idempotent way to a safe
    state (laser off); every fault path ends there, and it is safe to call twice or after the
    line is gone. ``executed_prefix`` is the device's part of crash recovery.
    """

    #: the marker kind (``grbl``, ``lmc``): the key of its encoder and of its checks of a plan
    #: against the connected device in ``controller.encoders``
    kind: str

    @abstractmethod
    def connect(self, *, unlock_alarm: bool = False) -> MarkerInfo: ...

    @abstractmethod
    def submit(self, block: MotionBlock) -> None: ...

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

    def hold_stop_s(self, feed_mm_s: float) -> float | None:
        """Machine seconds a hold takes to bring motion at ``feed_mm_s`` to a stop, when the
        device says (GRBL brakes at its ``$120``/``$121`` acceleration); None when it does not,
        and the controller waits its fixed bound. The controller must not reset a device that
        still moves: GRBL would lose its position (ALARM:3)."""
        return None

    @abstractmethod
    def executed_prefix(
        self, uncertain: Sequence[MotionBlock], before: MotionBlock | None
    ) -> ExecutedPrefix:
        """After a crash, on a freshly connected marker: how many of ``uncertain`` (blocks sent
        by a process that died, consecutive, in order) the device ran, ``before`` being the
        block known executed just before them (None at the start of the job).

        How a device knows is its own: GRBL infers it from where the firmware stands (every
        block ends at its own point, see ``controller.plan_motion``); a list board reports
        its list index. When the device cannot tell, it counts them run: a skipped pass is
        a flaw, a doubled one overheats the sheet.
        """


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

"""A BJJCZ "LMC" galvo board simulated at the USB transfer level, in machine time.

The backend (``laserfold.hw.lmc``) reaches it through :class:`LmcUsbDevice`, an object shaped
like a ``usb.core.Device``: ``write(endpoint, data, timeout)`` and ``read(endpoint,
size_or_buffer, timeout)`` on the board's bulk endpoints, raising pyusb's own exceptions
(``USBTimeoutError``, ``USBError`` with ``errno`` 19 when unplugged). That is the backend's only
seam, so everything it does with bytes is exercised. What the board does (see
:mod:`laserfold.hw.lmc_protocol` for the wire format):

- single commands are executed on arrival and answered with 8 bytes whose last word is the
  status (READY 0x20, BUSY 0x04 while a list executes, 0x08 while paused, 0x0200 always);
  ``WriteCorLine`` is not answered; ``GetPositionXY`` answers x and y in words 1 and 2 (the
  public sources do not say which words; this is the simulator's choice);
- list packets (0xC00 bytes) are queued (up to :data:`PACKET_SLOTS`; READY clears when full) and
  run after ``ExecuteList``, up to the list's first ``listEndOfList``; a list command it does not
  know is logged as a ``protocol_violation`` and skipped, as is a packet sent while not READY;
- timing: a jump takes its distance over the jump speed plus the jump delay; a run of marks
  starts with the laser-on delay (beam off, mirrors still), has the polygon delay between
  marks and ends with the laser-off delay (beam on, mirrors still) before the next non-mark
  command; ``listDelayTime`` waits dark, ``listLaserOnPoint`` lit, both in 10 µs ticks; settings
  take no time. A negative delay counts as zero;
- the beam is lit during a mark only when the laser is enabled (``EnableLaser``), the laser-enable
  port bit is on and the fiber's master oscillator is open (``Fiber_SetMo 1``); its power is
  ``MarkCurrent / 0xFFF`` of the rated power;
- ``StopExecute`` ends the list at once (beam off), ``StopList`` pauses it, ``RestartList``
  resumes. The correction table is accepted as sent; the simulated lens has exactly the
  distortion it corrects, so the log is in true sheet millimetres through :class:`GalvoField`.

What it executes goes to the execution log (:mod:`.execution_log`, the same format as the GRBL
simulator's, with ``line`` = the 1-based number of the list since power-up) and to listeners, which
is how the simulated camera's world is heated. A list that is running when the host goes away
runs to its end, as on the board.

Faults, from the ``sim-lmc://`` query (counts are 1-based list packets received, so they mean
the same whatever the host sent while connecting):

=================== ==========================================================================
usb_timeout_at=N    the N-th list packet and every transfer after it time out (a hung board);
                    the list already running finishes
unplug_at=N         the N-th list packet finds the cable pulled: every transfer fails with
                    ``USBError`` errno 19; the list already running finishes
busy_stuck_at=N     from the N-th list packet on, the status word says BUSY for ever
status_garbage=P    each reply is replaced by 8 random bytes with probability P
status_garbage_after=N  the noise starts with the N-th list packet (default 0: from power-up)
seed                seed of the garbage generator (default 0)
connect=PATH        the board served by ``laserfold simhw --kind lmc`` on this Unix socket, in
                    its own process (it outlives the host, as a board does); stands alone
time_scale          machine seconds per wall second (default 1)
log=PATH            write the execution log to PATH
=================== ==========================================================================
"""

from __future__ import annotations

import array
import errno
import math
import random
import struct
import threading
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, fields
from urllib.parse import urlsplit

import usb.core

from laserfold.hw.lmc_field import GRID, GalvoField
from laserfold.hw.lmc_protocol import (
    CENTRE,
    COMMAND_BYTES,
    CURRENT_MAX,
    DELAY_TICK_S,
    ENDPOINT_IN,
    ENDPOINT_OUT,
    PACKET_BYTES,
    STATUS_ALWAYS,
    STATUS_BUSY,
    STATUS_PAUSED,
    STATUS_READY,
    Cmd,
    ListOp,
    encode_reply,
    from_signed_delay,
    split_packet,
)
from laserfold.hw.url_options import OptionKind, parse_options
from laserfold.planner.errors import InputError

from .clock import SimClock
from .execution_log import SLICE_S, DeviceEvent, ExecutionRecord, LogWriter, MotionSegment

#: list packets the board holds before READY clears
PACKET_SLOTS = 8
SERIAL = b"SIMLMC01"
VERSION = 0x0511
#: how often the board's own thread runs execution forward (wall s) when nobody asks
TICK_S = 0.003


# --- options -----------------------------------------------------------------------------
@dataclass(frozen=True)
class LmcSimOptions:
    time_scale: float = 1.0
    log: str | None = None
    usb_timeout_at: int | None = None
    unplug_at: int | None = None
    busy_stuck_at: int | None = None
    status_garbage: float = 0.0
    status_garbage_after: int = 0
    seed: int = 0
    #: a board served by ``laserfold simhw --kind lmc`` on this Unix socket (no other option)
    connect: str | None = None


def parse_sim_lmc_url(url: str) -> LmcSimOptions:
    """The options of ``sim-lmc://?…``; anything unknown or malformed is an :class:`InputError`."""
    parts = urlsplit(url)
    if parts.scheme != "sim-lmc":
        raise InputError(f"not a sim-lmc:// URL: {url!r}")
    if parts.netloc or parts.path not in ("", "/") or parts.fragment:
        raise InputError(
            f"malformed sim-lmc URL {url!r}: options go in the query, sim-lmc://?name=value&…"
        )
    kinds: dict[str, OptionKind] = {
        f.name: str
        if f.name in ("log", "connect")
        else float
        if f.name in ("time_scale", "status_garbage")
        else int
        for f in fields(LmcSimOptions)
    }
    values = parse_options(parts.query, kinds, family="sim-lmc")
    if "connect" in values and len(values) > 1:
        raise InputError(
            "sim-lmc option connect stands alone: the served board has its own options"
        )
    options = LmcSimOptions(**values)  # type: ignore[arg-type]
    if not options.time_scale > 0:
        raise InputError(f"sim-lmc option time_scale must be > 0, got {options.time_scale:g}")
    if not 0.0 <= options.status_garbage <= 1.0:
        raise InputError(
            f"sim-lmc option status_garbage is a probability within 0..1, got "
            f"{options.status_garbage:g}"
        )
    if options.status_garbage_after < 0:
        raise InputError("sim-lmc option status_garbage_after counts list packets, from 0")
    for name in ("usb_timeout_at", "unplug_at", "busy_stuck_at"):
        n = getattr(options, name)
        if n is not None and n < 1:
            raise InputError(f"sim-lmc option {name} counts list packets from 1, got {n}")
    return options


# --- execution ---------------------------------------------------------------------------
@dataclass
class _Phase:
    """One straight piece of execution: mirrors from ``p0`` to ``p1`` (galvo units)."""

    duration_s: float
    p0: tuple[float, float]
    p1: tuple[float, float]
    lit: bool
    list_no: int
    done_s: float = 0.0

    def at(self, offset_s: float) -> tuple[float, float]:
        f = 1.0 if self.duration_s <= 0 else min(max(offset_s / self.duration_s, 0.0), 1.0)
        return (
            self.p0[0] + (self.p1[0] - self.p0[0]) * f,
            self.p0[1] + (self.p1[1] - self.p0[1]) * f,
        )


class LmcBoard:
    """The simulated board. ``usb`` is its pyusb-shaped device; ``start()`` powers it up.

    ``field`` maps galvo units to sheet mm (the lens), ``rated_power_w`` is the source's power
    at 100 %, ``laser_bit`` the output port bit wired to the source's laser enable.
    """

    def __init__(
        self,
        options: LmcSimOptions | None = None,
        *,
        field: GalvoField,
        rated_power_w: float = 20.0,
        laser_bit: int = 0,
        light_bit: int = 8,
        clock: SimClock | None = None,
    ) -> None:
        self.options = options or LmcSimOptions()
        self.clock = clock or SimClock(self.options.time_scale)
        self.field = field
        self.rated_power_w = rated_power_w
        self.laser_bit = laser_bit
        self.light_bit = light_bit
        self.usb = LmcUsbDevice(self)
        self._lock = threading.RLock()
        self._listeners: list[Callable[[ExecutionRecord], None]] = []
        self._log = LogWriter(self.options.log) if self.options.log else None
        self._rng = random.Random(self.options.seed)
        self._thread: threading.Thread | None = None
        self._closing = False
        # link faults
        self.unplugged = False
        self.hung = False
        self.busy_stuck = False
        self.packets_received = 0
        # board state
        self._replies: deque[bytes] = deque()
        self.port = 0
        self.mo_open = False
        self.laser_enabled = False
        self.cor_lines = 0
        self.cor_expected = 0
        self.position: tuple[float, float] = (float(CENTRE), float(CENTRE))
        self._queue: deque[tuple[int, int, tuple[int, ...]]] = deque()
        self._packets_queued = 0
        self._list_no = 0
        self._list_open = False
        self.executing = False
        self.paused = False
        self._t = 0.0
        self._phases: deque[_Phase] = deque()
        self._emitted_to = 0.0  # offset into the head phase already written as segments
        self._in_marks = False
        self._dwell: tuple[float, float, int] | None = None  # (start, length, list)
        self.jump_speed = 1.0
        self.mark_speed = 1.0
        self.current = 0
        self.on_delay_s = self.off_delay_s = self.polygon_delay_s = self.jump_delay_s = 0.0
        # observations for tests and benchmarks
        self.violations: list[str] = []
        self.lists_executed = 0
        #: (machine time, transfer bytes) of every transfer the host wrote
        self.wire: list[tuple[float, bytes]] = []

    # --- lifecycle --------------------------------------------------------------------------
    def start(self) -> None:
        self._record(DeviceEvent(self.clock.now(), "power_up"))
        self._thread = threading.Thread(target=self._run, name="sim-lmc", daemon=True)
        self._thread.start()

    def add_listener(self, listener: Callable[[ExecutionRecord], None]) -> None:
        self._listeners.append(listener)

    def close(self, drain_timeout_s: float = 0.0) -> None:
        """Let a running list finish (up to ``drain_timeout_s`` wall s), then power off."""
        deadline = time.monotonic() + drain_timeout_s
        while time.monotonic() < deadline:
            with self._lock:
                self._advance(self.clock.now())
                if not self.executing:
                    break
            time.sleep(TICK_S)
        with self._lock:
            self._advance(self.clock.now())
            if self.executing:
                self._stop(self.clock.now(), "power_off")
            self._closing = True
        if self._thread is not None:
            self._thread.join(timeout=2.0)
        if self._log is not None:
            self._log.close()

    def _run(self) -> None:
        while not self._closing:
            with self._lock:
                self._advance(self.clock.now())
            time.sleep(TICK_S)

    def _record(self, record: ExecutionRecord) -> None:
        if self._log is not None:
            self._log.write(record)
        for listener in self._listeners:
            listener(record)

    def _violation(self, t: float, detail: str) -> None:
        self.violations.append(detail)
        self._record(DeviceEvent(t, "protocol_violation", self._list_no or None, detail))

    # --- USB transfers (called by LmcUsbDevice) --------------------------------------------
    def host_write(self, data: bytes) -> None:
        with self._lock:
            now = self.clock.now()
            self._advance(now)
            if len(data) == PACKET_BYTES:
                self.packets_received += 1
                n = self.packets_received
                if self.options.unplug_at is not None and n >= self.options.unplug_at:
                    self._unplug(now)
                if self.options.usb_timeout_at is not None and n >= self.options.usb_timeout_at:
                    self._hang(now)
                if self.options.busy_stuck_at is not None and n >= self.options.busy_stuck_at:
                    if not self.busy_stuck:
                        self.busy_stuck = True
                        self._record(DeviceEvent(now, "busy_stuck"))
            self._check_link()
            self.wire.append((now, bytes(data)))
            if len(data) == PACKET_BYTES:
                self._on_packet(now, data)
            elif len(data) == COMMAND_BYTES:
                op, *params = struct.unpack("<6H", data)
                self._on_single(now, op, tuple(params))
            else:
                self._violation(now, f"transfer of {len(data)} bytes (12 or 3072 expected)")

    def host_read(self) -> bytes | None:
        with self._lock:
            self._advance(self.clock.now())
            self._check_link()
            if not self._replies:
                return None
            reply = self._replies.popleft()
            noisy = self.packets_received >= self.options.status_garbage_after
            if (
                noisy
                and self.options.status_garbage
                and self._rng.random() < self.options.status_garbage
            ):
                reply = bytes(self._rng.randrange(256) for _ in range(8))
                self._record(DeviceEvent(self.clock.now(), "status_garbage"))
            return reply

    def _check_link(self) -> None:
        if self.unplugged:
            raise usb.core.USBError(
                "No such device (it may have been disconnected)", -4, errno.ENODEV
            )
        if self.hung:
            raise usb.core.USBTimeoutError("Operation timed out", -7, errno.ETIMEDOUT)

    def _unplug(self, now: float) -> None:
        if not self.unplugged:
            self.unplugged = True
            self._record(DeviceEvent(now, "unplugged"))

    def _hang(self, now: float) -> None:
        if not self.hung:
            self.hung = True
            self._record(DeviceEvent(now, "usb_timeout"))

    # --- the firmware -----------------------------------------------------------------------
    def _status(self) -> int:
        status = STATUS_ALWAYS
        if self.executing or self.busy_stuck:
            status |= STATUS_BUSY
        if self.paused:
            status |= STATUS_PAUSED
        if self._packets_queued < PACKET_SLOTS:
            status |= STATUS_READY
        return status

    def _reply(self, w0: int = 0, w1: int = 0, w2: int = 0) -> None:
        self._replies.append(encode_reply(self._status(), w0, w1, w2))

    def _on_single(self, now: float, op: int, params: tuple[int, ...]) -> None:
        if op == Cmd.WRITE_COR_LINE:
            # no reply (both references read nothing after it)
            if self.cor_expected == 0:
                self._violation(now, "WriteCorLine without WriteCorTable(1)")
            elif params[2] != (0 if self.cor_lines == 0 else 1):
                self._violation(now, f"WriteCorLine {self.cor_lines} has first-flag {params[2]}")
            self.cor_lines += 1
            return
        if op == Cmd.GET_SERIAL_NO:
            w = struct.unpack("<4H", SERIAL)
            self._replies.append(encode_reply(w[3], w[0], w[1], w[2]))
            # the serial number reply carries no status word; the host knows
            return
        if op == Cmd.GET_POSITION_XY:
            x, y = (round(c) for c in self.position)
            self._reply(0, x, y)
            return
        if op == Cmd.GET_VERSION:
            self._reply(VERSION)
            return
        if op == Cmd.WRITE_COR_TABLE:
            self.cor_expected = GRID * GRID if params[0] else 0
            self.cor_lines = 0
        elif op == Cmd.RESET_LIST:
            if self.executing:
                self._violation(now, "ResetList while a list executes")
            else:
                self._queue.clear()
                self._packets_queued = 0
                self._list_open = True
        elif op == Cmd.SET_END_OF_LIST:
            self._list_open = False
        elif op == Cmd.EXECUTE_LIST:
            self._execute(now)
        elif op == Cmd.STOP_EXECUTE:
            self._stop(now, "stop_execute")
        elif op == Cmd.STOP_LIST:
            if self.executing and not self.paused:
                self._cut(now, keep_rest=True)
                self.paused = True
                self._record(DeviceEvent(now, "hold", self._list_no))
        elif op == Cmd.RESTART_LIST:
            if self.paused:
                self.paused = False
                self._t = now
                self._record(DeviceEvent(now, "resume", self._list_no))
        elif op == Cmd.WRITE_PORT:
            self._set_port(now, params[0])
        elif op == Cmd.FIBER_SET_MO:
            self.mo_open = bool(params[0])
        elif op == Cmd.ENABLE_LASER:
            self.laser_enabled = True
        elif op == Cmd.DISABLE_LASER:
            self.laser_enabled = False
        elif op not in {int(c) for c in Cmd}:
            self._violation(now, f"unknown single command 0x{op:04X}")
        self._reply()

    def _set_port(self, now: float, bits: int) -> None:
        was, light = (bool(self.port & (1 << b)) for b in (self.laser_bit, self.light_bit))
        self.port = bits
        if was and not bits & (1 << self.laser_bit):
            self._record(DeviceEvent(now, "laser_off", self._list_no or None, "laser-enable bit"))
        if light != bool(bits & (1 << self.light_bit)):
            state = "off" if light else "on"
            self._record(DeviceEvent(now, "aiming_light", self._list_no or None, state))

    def _on_packet(self, now: float, data: bytes) -> None:
        if self._packets_queued >= PACKET_SLOTS:
            self._violation(now, "list packet written while the board was not READY (lost)")
            return
        if not self._list_open and not self.executing:
            self._violation(now, "list packet without ResetList first")
        self._packets_queued += 1
        if not self._queue and not self.executing:
            self._list_no += 1
        for op, params in split_packet(data):
            self._queue.append((self._list_no, op, params))

    def _execute(self, now: float) -> None:
        if self.executing:
            return
        if self.cor_expected and self.cor_lines != self.cor_expected:
            self._violation(
                now, f"ExecuteList with {self.cor_lines} of {self.cor_expected} correction lines"
            )
        self.executing = True
        self.paused = False
        self._t = now
        self._in_marks = False

    def _stop(self, now: float, why: str) -> None:
        """End execution at ``now`` (StopExecute or power off): the beam goes out."""
        if self.executing:
            self._cut(now)
            self._phases.clear()
            self._queue.clear()
            self._packets_queued = 0
            self.executing = False
            self.paused = False
            self._flush_dwell()
        self._record(DeviceEvent(now, "laser_off", self._list_no or None, why))

    def _cut(self, now: float, *, keep_rest: bool = False) -> None:
        """Stop the head phase where it is at ``now`` (what ran of it is written); with
        ``keep_rest`` (a pause) what is left of it stays queued, from where the mirrors stopped."""
        self._advance(now)
        if self._phases:
            head = self._phases[0]
            self._emit(head, head.done_s, final=True)
            self._phases.popleft()
            self._emitted_to = 0.0
            if keep_rest and head.duration_s - head.done_s > 1e-12:
                rest = _Phase(
                    head.duration_s - head.done_s, self.position, head.p1, head.lit, head.list_no
                )
                self._phases.appendleft(rest)
            if head.lit:
                self._record(DeviceEvent(now, "laser_off", head.list_no))

    # the list, run forward in machine time
    def _advance(self, until: float) -> None:
        while self.executing and not self.paused and self._t < until:
            if not self._phases and not self._next_phases():
                return
            head = self._phases[0]
            left = head.duration_s - head.done_s
            step = min(left, until - self._t)
            head.done_s += step
            self._t += step
            self.position = head.at(head.done_s)
            if head.done_s >= head.duration_s - 1e-15:
                self._emit(head, head.duration_s, final=True)
                self._phases.popleft()
                self._emitted_to = 0.0
            else:
                self._emit(head, head.done_s, final=False)

    def _emit(self, phase: _Phase, upto: float, *, final: bool) -> None:
        """Write the phase's motion from where the last record ended to ``upto`` in slices
        of at most ``SLICE_S`` (a lit phase only; a dark one when it moved)."""
        while upto - self._emitted_to >= SLICE_S or (final and upto > self._emitted_to + 1e-12):
            end = min(upto, self._emitted_to + SLICE_S)
            t_phase0 = self._t - phase.done_s
            a, b = phase.at(self._emitted_to), phase.at(end)
            if phase.lit or a != b:
                (x0, y0), (x1, y1) = self.field.to_mm(*a), self.field.to_mm(*b)
                power = self.rated_power_w * self.current / CURRENT_MAX if phase.lit else 0.0
                self._record(
                    MotionSegment(
                        t_phase0 + self._emitted_to,
                        t_phase0 + end,
                        x0,
                        y0,
                        x1,
                        y1,
                        power,
                        phase.list_no,
                    )  # fmt: skip
                )
            self._emitted_to = end

    def _beam(self) -> bool:
        return self.laser_enabled and self.mo_open and bool(self.port & (1 << self.laser_bit))

    def _next_phases(self) -> bool:
        """Turn list commands into phases until one takes time; False at the end of the list."""
        while self._queue:
            list_no, op, params = self._queue.popleft()
            if op != ListOp.MARK_TO and self._in_marks and op not in _SETTINGS:
                self._in_marks = False
                if self.off_delay_s > 0:
                    self._phases.append(
                        _Phase(
                            self.off_delay_s, self.position, self.position, self._beam(), list_no
                        )
                    )
                    # the command runs once the beam's off delay is over
                    self._queue.appendleft((list_no, op, params))
                    return True
            if op != ListOp.DELAY_TIME and op not in _SETTINGS:
                self._flush_dwell()
            if op == ListOp.END_OF_LIST:
                self._queue.clear()
                self._end_of_list()
                return False
            self._command(list_no, op, params)
            if self._phases:
                return True
        self._end_of_list()
        return False

    def _end_of_list(self) -> None:
        self.executing = False
        self._packets_queued = 0
        self.lists_executed += 1
        self._flush_dwell()
        self._record(DeviceEvent(self._t, "laser_off", self._list_no or None, "end of list"))

    def _flush_dwell(self) -> None:
        if self._dwell is not None:
            start, length, list_no = self._dwell
            self._record(DeviceEvent(start, "dwell", list_no, f"{length:g}"))
            self._dwell = None

    def _command(self, list_no: int, op: int, params: tuple[int, ...]) -> None:
        p = self.position
        if op in (ListOp.JUMP_TO, ListOp.MARK_TO):
            target = (float(params[0]), float(params[1]))
            dist = math.dist(p, target)
            if op == ListOp.JUMP_TO:
                self._phases.append(
                    _Phase(dist / self.jump_speed / 1000.0, p, target, False, list_no)
                )
                if self.jump_delay_s > 0:
                    self._phases.append(_Phase(self.jump_delay_s, target, target, False, list_no))
                return
            lit = self._beam()
            delay = self.polygon_delay_s if self._in_marks else self.on_delay_s
            if delay > 0:
                self._phases.append(_Phase(delay, p, p, lit and self._in_marks, list_no))
            self._in_marks = True
            self._phases.append(_Phase(dist / self.mark_speed / 1000.0, p, target, lit, list_no))
        elif op == ListOp.DELAY_TIME:
            seconds = params[0] * DELAY_TICK_S
            if self._dwell is None:
                self._dwell = (self._t, 0.0, list_no)
            start, length, n = self._dwell
            self._dwell = (start, length + seconds, n)
            self._phases.append(_Phase(seconds, p, p, False, list_no))
        elif op == ListOp.LASER_ON_POINT:
            self._phases.append(_Phase(params[0] * DELAY_TICK_S, p, p, self._beam(), list_no))
        elif op == ListOp.JUMP_SPEED:
            self.jump_speed = max(params[0], 1)
        elif op == ListOp.MARK_SPEED:
            self.mark_speed = max(params[0], 1)
        elif op == ListOp.MARK_CURRENT:
            self.current = min(params[0], CURRENT_MAX)
        elif op == ListOp.LASER_ON_DELAY:
            self.on_delay_s = max(from_signed_delay(params[0], params[1]), 0.0) * 1e-6
        elif op == ListOp.LASER_OFF_DELAY:
            self.off_delay_s = max(from_signed_delay(params[0], params[1]), 0.0) * 1e-6
        elif op == ListOp.JUMP_DELAY:
            self.jump_delay_s = max(from_signed_delay(params[0], params[1]), 0.0) * 1e-6
        elif op == ListOp.POLYGON_DELAY:
            self.polygon_delay_s = params[0] * 10e-6
        elif op == ListOp.WRITE_PORT:
            self._set_port(self._t, params[0])
        elif op in (ListOp.READY_MARK, ListOp.QSWITCH_PERIOD, ListOp.FIBER_PULSE_WIDTH):
            pass
        else:
            self._violation(self._t, f"unknown list command 0x{op:04X} in list {list_no}")


#: list commands that only set a value: they do not end a run of marks
_SETTINGS = {
    ListOp.JUMP_SPEED, ListOp.MARK_SPEED, ListOp.MARK_CURRENT, ListOp.LASER_ON_DELAY,
    ListOp.LASER_OFF_DELAY, ListOp.JUMP_DELAY, ListOp.POLYGON_DELAY, ListOp.QSWITCH_PERIOD,
    ListOp.FIBER_PULSE_WIDTH,
}  # fmt: skip


class LmcUsbDevice:
    """The board as pyusb shows a ``usb.core.Device``: bulk transfers on its two endpoints."""

    idVendor = 0x9588
    idProduct = 0x9899

    def __init__(self, board: LmcBoard) -> None:
        self._board = board
        self.serial_number = SERIAL.decode()

    def write(self, endpoint: int, data: bytes, timeout: int | None = None) -> int:
        if endpoint != ENDPOINT_OUT:
            raise usb.core.USBError("Invalid parameter (endpoint)", -2, errno.EINVAL)
        self._board.host_write(bytes(data))
        return len(data)

    def read(
        self, endpoint: int, size_or_buffer: int, timeout: int | None = None
    ) -> array.array[int]:
        if endpoint != ENDPOINT_IN:
            raise usb.core.USBError("Invalid parameter (endpoint)", -2, errno.EINVAL)
        reply = self._board.host_read()
        if reply is None:
            # nothing to answer: a bulk read waits out its timeout
            time.sleep(min(timeout or 1000, 1000) / 1000.0)
            raise usb.core.USBTimeoutError("Operation timed out", -7, errno.ETIMEDOUT)
        return array.array("B", reply[: int(size_or_buffer)])

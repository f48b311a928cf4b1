"""A GRBL 1.1 laser controller simulated behind a real pseudo terminal.

The real driver reaches it through pyserial exactly as it reaches hardware, so everything the
driver does (character counting, realtime bytes, status parsing, fault handling) is exercised.
What it reproduces, per gnea/grbl ``doc/markdown``:

- the banner, ``$$`` / ``$x=val`` / ``$I`` (``[OPT:V,15,128]``) / ``$X`` / ``$C`` / ``$G``,
  ``ok`` and ``error:N`` per line, an ``ok`` for every empty line (so ``\\r\\n`` earns two);
- a 128-byte receive buffer filled at the emulated baud rate; bytes beyond it are lost and
  recorded as a protocol violation, as on the real chip; realtime bytes (``?`` ``!`` ``~``
  0x18) are taken out of the stream the moment they arrive;
- a 15-block planner: a motion line is answered once it is in the planner, so ``ok`` means
  "queued", not "done"; zero-length moves never enter it;
- M3/M4/M5 changes and G4 first wait for the planner to empty; G4 dwells in whole 50 ms steps,
  ``ceil(20 · P)`` in the AVR's 32-bit floats;
  under M3 the beam stays on during a dwell, M4 lights it only while moving, G0 never;
- feed hold and resume; a soft reset during motion gives ``ALARM:3`` and locks G-code with
  ``error:9`` until ``$X``;
- status reports with ``Bf:`` (when ``$10`` asks for it), ``FS:``, and the intermittent
  ``WCO:`` and ``Ov:`` fields;
- motion planned and timed as GRBL 1.1h does it (:mod:`laserfold.planner.machine_motion`):
  trapezoids at ``$120``/``$121``, rates capped per axis by ``$110``/``$111``, junction speeds
  from ``$11``, replanned as each line enters the 15-block planner; a feed hold brakes at the
  lines' accelerations (``Hold:1``) before it stops (``Hold:0``); M4 power follows the speed;
  all in machine seconds of a :class:`SimClock`, and the faults of
  :mod:`laserfold.sim_hw.faults`.

What it executes is written to the execution log (:mod:`laserfold.sim_hw.execution_log`) and
handed to listeners, which is how the simulated camera's world gets its heat.

Three threads: the wire in (reads the pty and stamps each byte with its arrival on the emulated
line), the wire out (baud pacing, garbage), and the firmware (realtime bytes, receive buffer,
parser, planner, motion). The firmware works in machine time: every byte is taken at its
arrival, every line parsed when it arrived or the parser became free, every block started when
the previous one ended, however late the thread gets there; so what it executes, answers and
reports does not depend on how busy the machine running the simulation is. Only when answers
reach the host does.
"""

from __future__ import annotations

import math
import os
import random
import re
import select
import threading
import time
import tty
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, replace

from laserfold.hw.gcode import Action, GcodeError, ModalState, fmt, interpret
from laserfold.planner.machine_motion import (
    MotionLimits,
    Trapezoid,
    dwell_seconds,
    max_entry_sqr,
    nominal_speed,
    plan_entries,
    trapezoid,
)
from laserfold.planner.machine_motion import Move as _Move
from laserfold.planner.profiles import GrblKinematics

from .clock import SimClock
from .execution_log import (
    SLICE_S,
    DeviceEvent,
    ExecutionRecord,
    LogWriter,
    MotionSegment,
)
from .faults import SimOptions

VERSION = "1.1h.20190825"
BANNER = "Grbl 1.1h ['$' for help]"
PLANNER_BLOCKS = 15
RX_BUFFER_BYTES = 128
BITS_PER_BYTE = 10
#: bytes that make the firmware act: line ends and the realtime commands
_SPECIAL = re.compile(rb"[\n\r?!~\x18\x80-\xff]")


@dataclass
class _Block:
    """One planner block: a straight line, planned as GRBL plans it (:mod:`machine_motion`)."""

    start: tuple[float, float, float]
    end: tuple[float, float, float]
    length_mm: float
    #: the rate-capped programmed speed, the acceleration along the line, the junction limit
    nominal_mm_s: float
    accel_mm_s2: float
    max_entry_sqr: float
    feed_mm_min: float
    power_s: float
    power_w: float
    #: M4: the power follows the speed (``S · v / v_nominal``); M3 keeps it constant
    dynamic: bool
    line: int | None
    #: the planner's entry speed (squared), updated as lines arrive
    entry_sqr: float = 0.0

    def at(self, distance_mm: float) -> tuple[float, float, float]:
        if distance_mm >= self.length_mm * (1.0 - 1e-12):
            return self.end
        f = 0.0 if self.length_mm <= 0 else min(max(distance_mm / self.length_mm, 0.0), 1.0)
        (x0, y0, z0), (x1, y1, z1) = self.start, self.end
        return (x0 + (x1 - x0) * f, y0 + (y1 - y0) * f, z0 + (z1 - z0) * f)

    def profile(self, entry_mm_s: float, exit_mm_s: float, from_mm: float = 0.0) -> Trapezoid:
        """The fastest run over the rest of the line from ``from_mm`` at ``entry_mm_s``."""
        rest = max(self.length_mm - from_mm, 0.0)
        a = self.accel_mm_s2
        # never an exit the line cannot reach or brake to from this entry
        top = math.sqrt(entry_mm_s**2 + 2 * a * rest)
        low = math.sqrt(max(entry_mm_s**2 - 2 * a * rest, 0.0))
        return trapezoid(rest, entry_mm_s, self.nominal_mm_s, min(max(exit_mm_s, low), top), a)


@dataclass
class _Wait:
    """A parsed line that cannot be answered yet (planner full, sync or dwell pending)."""

    action: Action
    line: int | None
    parsed_at: float = 0.0
    #: the planner was full when the line was parsed: it enters when the next block ends
    blocked: bool = False
    dwell_end: float | None = None
    dwell_left: float | None = None


#: what a galvo speaking GRBL accelerates at (mm/s²): its mirrors reach marking speed in well
#: under a millisecond, so its moves are length over speed, as a galvo plan's timeline says
GALVO_ACCELERATION_MM_S2 = 1e7


def _default_settings(
    spindle_max_s: float, laser_mode: int, rapid_mm_s: float, kinematics: GrblKinematics | None
) -> dict[int, float]:
    if kinematics is None:
        rates = (rapid_mm_s * 60.0,) * 2
        accels = (GALVO_ACCELERATION_MM_S2,) * 2
        deviation = 0.010
    else:
        rates = (kinematics.max_rate_mm_s[0] * 60.0, kinematics.max_rate_mm_s[1] * 60.0)
        accels = kinematics.acceleration_mm_s2
        deviation = kinematics.junction_deviation_mm
    return {
        0: 10, 1: 25, 2: 0, 3: 0, 4: 0, 5: 0, 6: 0, 10: 1, 11: deviation, 12: 0.002, 13: 0,
        20: 0, 21: 0, 22: 0, 23: 0, 24: 25.0, 25: 500.0, 26: 250, 27: 1.0,
        30: spindle_max_s, 31: 0, 32: laser_mode,
        100: 1000.0, 101: 1000.0, 102: 1000.0, 110: rates[0], 111: rates[1], 112: rates[0],
        120: accels[0], 121: accels[1], 122: accels[0], 130: 200.0, 131: 200.0, 132: 200.0,
    }  # fmt: skip


class GrblDevice:
    """The simulated controller. ``start()`` opens the pty and returns the port path.

    ``max_power_w`` is the beam power at ``S = $30``, ``kinematics`` the stepper machine's
    ``$110``-``$121`` and ``$11`` (None: a galvo, rapids at ``rapid_mm_s`` and
    :data:`GALVO_ACCELERATION_MM_S2`), all taken from the machine profile by whoever starts the
    device.
    """

    def __init__(
        self,
        options: SimOptions | None = None,
        *,
        clock: SimClock | None = None,
        max_power_w: float = 20.0,
        spindle_max_s: float = 1000.0,
        rapid_mm_s: float = 1000.0,
        kinematics: GrblKinematics | None = None,
    ) -> None:
        self.options = options or SimOptions()
        self.clock = clock or SimClock(self.options.time_scale)
        self.max_power_w = max_power_w
        self.settings = _default_settings(
            spindle_max_s, self.options.laser_mode, rapid_mm_s, kinematics
        )
        if self.options.factory:
            # gnea/grbl defaults.h DEFAULTS_GENERIC: 500 mm/min, 10 mm/s²
            self.settings.update({110: 500.0, 111: 500.0, 112: 500.0})
            self.settings.update({120: 10.0, 121: 10.0, 122: 10.0, 11: 0.010})
        self._byte_real_s = BITS_PER_BYTE / (self.options.baud * self.clock.time_scale)
        self._lock = threading.RLock()
        self._fd_lock = threading.Lock()
        self._wake = threading.Condition(self._lock)
        self._out: deque[bytes] = deque()
        self._out_ready = threading.Condition(threading.Lock())
        self._listeners: list[Callable[[ExecutionRecord], None]] = []
        self._log = LogWriter(self.options.log) if self.options.log else None
        self._rng = random.Random(self.options.seed)
        self._threads: list[threading.Thread] = []
        self._master = self._slave = -1
        self.port = ""
        self._closing = False
        self._dropped = False
        self._stalled = False
        # firmware state
        self._state = "Alarm" if self.options.start_alarm else "Idle"
        self._critical = False
        self._check_mode = False
        self._modal = ModalState()
        self._rx = bytearray()
        self._planner: deque[_Block] = deque()
        # the head block runs ``_head_profile`` from ``_head_d0`` mm along it at ``_head_t0``
        self._head_t0 = 0.0
        self._head_d0 = 0.0
        self._head_profile: Trapezoid | None = None
        self._emitted_t = 0.0  # machine time up to which the head's motion is recorded
        self._running = False
        #: a feed hold is braking the machine (``Hold:1``); it is stopped once this is False
        self._holding = False
        #: the last line that entered the planner: its direction and nominal speed (junctions)
        self._last_line: tuple[tuple[float, float], float] | None = None
        self._position = (0.0, 0.0, 0.0)
        self._wait: _Wait | None = None
        self._idle_since = 0.0
        self._done_until = 0.0  # the latest machine time the firmware has executed up to
        self._last_pop = 0.0  # machine time the last planner block completed
        self._parser_free_at = 0.0  # machine time the parser finished its last line
        self._rx_ends: deque[float] = deque()  # arrival time of each line end in the buffer
        #: bytes on the emulated line: [arrival of the first (machine s), bytes, next index]
        self._line_in: deque[list] = deque()
        self._reports = 0
        self._gcode_lines = 0
        # observations for tests and benchmarks
        self.violations: list[str] = []
        self.max_rx_fill = 0
        #: (machine time, "line" | "realtime", text) in wire order, before any buffering
        self.wire: list[tuple[float, str, str]] = []
        self._wire_line = bytearray()

    # --- lifecycle --------------------------------------------------------------------------
    def start(self) -> str:
        self._master, self._slave = os.openpty()
        tty.setraw(self._master)
        tty.setraw(self._slave)
        self.port = os.ttyname(self._slave)
        self._record(DeviceEvent(self.clock.now(), "power_up"))
        self._send_line(BANNER)
        if self._state == "Alarm":
            self._send_line("[MSG:'$H'|'$X' to unlock]")
        for target, name in (
            (self._wire_in, "in"),
            (self._wire_out, "out"),
            (self._firmware, "fw"),
        ):
            thread = threading.Thread(target=target, name=f"sim-grbl-{name}", daemon=True)
            thread.start()
            self._threads.append(thread)
        # the power-up output is on the line before anyone can open the port (as on hardware)
        deadline = time.monotonic() + 2.0
        while self._out and time.monotonic() < deadline:
            time.sleep(0.001)
        with self._fd_lock:
            pass
        return self.port

    def add_listener(self, fn: Callable[[ExecutionRecord], None]) -> None:
        """Call ``fn(record)`` on the device thread for every execution record from now on."""
        with self._lock:
            self._listeners.append(fn)

    def wait_idle(self, timeout_s: float) -> bool:
        """Wait (wall seconds) until nothing is queued, moving or dwelling; True if it happened."""
        deadline = time.monotonic() + timeout_s
        with self._wake:
            while self._busy():
                left = deadline - time.monotonic()
                if left <= 0:
                    return False
                self._wake.wait(min(left, 0.01))
                self._step(self.clock.now())
        return True

    def _busy(self) -> bool:
        pending_line = any(b in (0x0A, 0x0D) for b in self._rx) and not self._critical
        return bool(self._planner) or self._wait is not None or pending_line

    def close(self, drain_timeout_s: float = 5.0) -> None:
        """Let queued motion finish (as firmware would), then stop the threads and the pty."""
        self.wait_idle(drain_timeout_s)
        with self._wake:
            self._step(self.clock.now())
            self._stop_motion(self.clock.now())
            self._closing = True
            self._wake.notify_all()
        with self._out_ready:
            self._out_ready.notify_all()
        for thread in self._threads:
            thread.join(timeout=2.0)
        self._close_fds()
        if self._log is not None:
            self._log.close()

    def _close_fds(self) -> None:
        with self._fd_lock:
            for fd in (self._master, self._slave):
                if fd >= 0:
                    try:
                        os.close(fd)
                    except OSError:
                        pass
            self._master = self._slave = -1

    # --- records ----------------------------------------------------------------------------
    def _record(self, record: ExecutionRecord) -> None:
        if self._log is not None:
            self._log.write(record)
        for fn in self._listeners:
            fn(record)

    def _event(self, t: float, name: str, detail: str = "", line: int | None = None) -> None:
        self._record(DeviceEvent(t, name, line, detail))

    # --- output -----------------------------------------------------------------------------
    def _send_line(self, text: str) -> None:
        if self._stalled or self._dropped:
            return
        with self._out_ready:
            self._out.append(text.encode("ascii") + b"\r\n")
            self._out_ready.notify()

    def _wire_out(self) -> None:
        free_at = time.monotonic()
        while True:
            with self._out_ready:
                while not self._out and not self._closing:
                    self._out_ready.wait(0.05)
                if self._closing:
                    return
                chunk = bytearray(b"".join(self._out))
                self._out.clear()
            if self._dropped:
                continue
            if self.options.garbage > 0 and self._gcode_lines >= self.options.garbage_after:
                for i in range(len(chunk)):
                    if self._rng.random() < self.options.garbage:
                        chunk[i] = self._rng.randrange(256)
            free_at = max(free_at, time.monotonic()) + len(chunk) * self._byte_real_s
            delay = free_at - time.monotonic()
            if delay > 0:
                time.sleep(delay)
            with self._fd_lock:
                if self._master < 0 or self._dropped:
                    continue
                try:
                    os.write(self._master, bytes(chunk))
                except OSError:
                    return

    # --- input ------------------------------------------------------------------------------
    def _wire_in(self) -> None:
        """Put received bytes on the emulated line: each arrives BITS_PER_BYTE / baud after the
        one before it (in machine time), and the firmware takes it when it has arrived."""
        free_at = time.monotonic()  # when the emulated line finishes the bytes it carries
        while not self._closing:
            if self._dropped:
                self._close_fds()
                return
            if self._stalled:
                time.sleep(0.01)
                continue
            try:
                ready, _, _ = select.select([self._master], [], [], 0.05)
                data = os.read(self._master, 1024) if ready else b""
            except OSError:
                return
            if not data:
                continue
            first = max(free_at, time.monotonic())
            free_at = first + len(data) * self._byte_real_s
            with self._wake:
                self._line_in.append([self.clock.at(first), data, 0])
                self._wake.notify_all()

    def _deliver(self, now: float) -> None:
        """Hand the firmware every byte that has arrived by ``now``, each at its arrival time."""
        byte_s = BITS_PER_BYTE / self.options.baud
        while self._line_in:
            entry = self._line_in[0]
            first, data, i = entry
            while i < len(data):
                arrival = first + (i + 1) * byte_s
                if arrival > now:
                    entry[2] = i
                    return
                # never before what the firmware has already done (the reader may lag a step)
                self._receive(data[i], max(arrival, self._done_until))
                i += 1
            self._line_in.popleft()

    def _next_arrival(self) -> float | None:
        """When the next byte the firmware acts on (a line end, a realtime byte) arrives."""
        byte_s = BITS_PER_BYTE / self.options.baud
        for first, data, i in self._line_in:
            m = _SPECIAL.search(data, i)
            if m:
                return first + (m.start() + 1) * byte_s
        return None

    def _receive(self, byte: int, arrival: float) -> None:
        """One byte off the wire at ``arrival``: realtime ones act at once, the rest fill the
        receive buffer, and a line end gets parsed (the parser may have been waiting for it)."""
        if self._stalled or self._dropped:
            return
        if byte in (0x18, 0x3F, 0x21, 0x7E) or byte >= 0x80:
            self.wire.append((arrival, "realtime", chr(byte)))
            # whatever arrived before this byte is dealt with first, as the real parser would
            self._parse(arrival)
            self._realtime(byte, arrival)
            return
        if byte in (0x0A, 0x0D):
            self.wire.append((arrival, "line", self._wire_line.decode("ascii", "replace")))
            self._wire_line.clear()
        else:
            self._wire_line.append(byte)
        # GRBL's ring buffer keeps one slot free: 127 of the 128 bytes hold data
        if len(self._rx) >= RX_BUFFER_BYTES - 1:
            message = f"receive buffer overflow: byte {byte:#04x} lost at t={arrival:.4f}"
            self.violations.append(message)
            self._event(arrival, "protocol_violation", message)
            return
        self._rx.append(byte)
        self.max_rx_fill = max(self.max_rx_fill, len(self._rx))
        if byte in (0x0A, 0x0D):
            self._rx_ends.append(arrival)
            self._parse(arrival)

    # --- realtime commands ------------------------------------------------------------------
    def _realtime(self, byte: int, now: float) -> None:
        if byte == 0x18:
            self._soft_reset(now)
        elif byte == 0x3F:
            if not self._critical:
                self._send_line(self._status_report(now))
        elif byte == 0x21:
            if self._state in ("Idle", "Run") and not self._check_mode:
                self._hold(now)
        elif byte == 0x7E:
            if self._state == "Hold":
                self._resume(now)

    def _hold(self, now: float) -> None:
        """Feed hold: brake at the lines' accelerations (``Hold:1``) until stopped (``Hold:0``),
        through as many queued lines as braking takes; under M4 the beam fades with the speed."""
        if self._running:
            self._emit_head(now, force=True)  # what ran on the old profile, before it changes
            speed = self._head_speed(now)
            self._holding = True
            self._restart_head(
                now, self._braking(self._planner[0], speed, self._head_distance(now))
            )
        if self._wait is not None and self._wait.dwell_end is not None:
            self._wait.dwell_left = max(0.0, self._wait.dwell_end - now)
            self._wait.dwell_end = None
        self._state = "Hold"
        self._event(now, "hold")

    @staticmethod
    def _braking(block: _Block, speed: float, from_mm: float) -> Trapezoid:
        """Braking from ``speed`` over the rest of ``block``: to a stop, or to the speed it has
        left at the block's end."""
        a = block.accel_mm_s2
        rest = max(block.length_mm - from_mm, 0.0)
        stop = speed * speed / (2 * a)
        if stop <= rest:
            return Trapezoid(stop, speed, speed, 0.0, a, block.nominal_mm_s)
        left = math.sqrt(speed * speed - 2 * a * rest)
        return Trapezoid(rest, speed, speed, left, a, block.nominal_mm_s)

    def _restart_head(self, now: float, profile: Trapezoid) -> None:
        """The head runs ``profile`` from where it is at ``now``."""
        self._head_d0 = self._head_distance(now)
        self._head_t0 = now
        self._head_profile = profile
        self._running = True

    def _head_distance(self, now: float) -> float:
        if not self._running or self._head_profile is None:
            return self._head_d0
        return self._head_d0 + self._head_profile.distance_at(now - self._head_t0)

    def _head_speed(self, now: float) -> float:
        if not self._running or self._head_profile is None:
            return 0.0
        return self._head_profile.speed_at(now - self._head_t0)

    def _head_end(self) -> float:
        assert self._head_profile is not None
        return self._head_t0 + self._head_profile.duration_s

    def _resume(self, now: float) -> None:
        if self._holding:
            return  # GRBL takes a cycle start only once the hold is complete
        if self._planner:
            self._replan(now, restart=True)
        if self._wait is not None and self._wait.dwell_left is not None:
            self._wait.dwell_end = now + self._wait.dwell_left
            self._wait.dwell_left = None
        self._state = "Run" if self._planner else "Idle"
        self._event(now, "resume")

    def _stop_motion(self, now: float) -> bool:
        """Halt everything now; True if the machine was moving (position may be lost).

        A hold that has stopped (``Hold:0``) is not moving: GRBL's ``mc_reset`` raises ALARM:3
        only in a cycle or while a hold still brakes (``STEP_CONTROL_EXECUTE_HOLD``).
        """
        moving = self._running
        if self._running:
            self._emit_head(now, force=True)
        if self._planner:
            head = self._planner[0]
            self._position = head.at(self._head_distance(now))
            if self._running and head.power_w > 0:
                self._event(now, "laser_off", "stopped", head.line)
        self._planner.clear()
        self._running = self._holding = False
        self._head_profile = None
        self._last_line = None
        self._wait = None
        self._rx.clear()
        self._rx_ends.clear()
        self._idle_since = self._parser_free_at = self._last_pop = now
        return moving

    def _soft_reset(self, now: float, *, reboot: bool = False) -> None:
        moving = self._stop_motion(now)
        self._event(now, "reset", "reboot" if reboot else "soft reset")
        if moving and not reboot:
            self._state = "Alarm"
            self._event(now, "alarm", "ALARM:3")
            self._send_line("ALARM:3")
        elif reboot:
            self._state = "Alarm" if self.options.start_alarm else "Idle"
        elif self._state != "Alarm":
            self._state = "Idle"
        self._critical = False
        self._check_mode = False
        self._modal = ModalState(position=self._position)
        self._reports = 0
        self._send_line(BANNER)
        if self._state == "Alarm":
            self._send_line("[MSG:'$H'|'$X' to unlock]")

    # --- status -----------------------------------------------------------------------------
    def _status_report(self, now: float) -> str:
        if self._check_mode:
            state = "Check"
        elif self._state == "Hold":
            state = "Hold:1" if self._holding else "Hold:0"
        else:
            state = self._state
        position = self._current_position(now)
        mask = int(self.settings[10])
        pos = ",".join(f"{v:.3f}" for v in position)
        fields = [state, f"MPos:{pos}" if mask & 1 else f"WPos:{pos}"]
        if mask & 2:
            fields.append(
                f"Bf:{PLANNER_BLOCKS - len(self._planner)},{RX_BUFFER_BYTES - len(self._rx)}"
            )
        moving = self._running and self._planner
        # GRBL reports the realtime rate, which ramps with the acceleration
        feed = self._head_speed(now) * 60.0 if moving else 0.0
        speed = self._planner[0].power_s if moving else 0.0
        fields.append(f"FS:{fmt(feed)},{fmt(speed)}")
        self._reports += 1
        every = 10 if moving else 30
        if self._reports % every == 1:
            fields.append("WCO:0.000,0.000,0.000")
        elif self._reports % every == 2:
            fields.append("Ov:100,100,100")
        return "<" + "|".join(fields) + ">"

    def _current_position(self, now: float) -> tuple[float, float, float]:
        if not self._planner:
            return self._position
        return self._planner[0].at(self._head_distance(now))

    # --- motion -----------------------------------------------------------------------------
    def _emit_head(self, now: float, *, force: bool = False) -> None:
        """Write the running head block's motion up to ``now`` as segments of at most SLICE_S.

        A last, shorter slice is written when the head's run ends or when ``force`` (reset,
        alarm) cuts it short, so that segments always tile what really ran. Under M4 a slice's
        power is the beam's mean over it, ``P · v̄ / v_nominal``: the energy per millimetre is
        the programmed one while the speed ramps.
        """
        head = self._planner[0]
        end = min(now, self._head_end())
        if end <= self._emitted_t:
            return
        final = force or end >= self._head_end()
        while end - self._emitted_t >= SLICE_S or (final and end - self._emitted_t > 1e-12):
            t0 = self._emitted_t
            t1 = min(t0 + SLICE_S, end)
            d0, d1 = self._head_distance(t0), self._head_distance(t1)
            (x0, y0, _), (x1, y1, _) = head.at(d0), head.at(d1)
            power = head.power_w
            if head.dynamic and power > 0:
                power *= min((d1 - d0) / ((t1 - t0) * head.nominal_mm_s), 1.0)
            self._record(MotionSegment(t0, t1, x0, y0, x1, y1, power, head.line))
            self._emitted_t = t1

    def _advance(self, now: float) -> None:
        """Execute planner blocks up to machine time ``now``, exactly in machine time."""
        self._done_until = max(self._done_until, now)
        while self._running and self._planner:
            head = self._planner[0]
            end = self._head_end()
            if end > now:
                self._emit_head(now)
                return
            self._emit_head(end, force=True)
            assert self._head_profile is not None
            exit_speed = self._head_profile.exit_mm_s
            reached = self._head_d0 + self._head_profile.length_mm
            if reached < head.length_mm * (1.0 - 1e-9) - 1e-9:
                # a hold braked to a stop inside the line: Hold:0, the rest waits for a resume
                self._head_d0, self._running, self._holding = reached, False, False
                if head.power_w > 0:
                    self._event(end, "laser_off", "hold", head.line)
                self._wake.notify_all()
                return
            self._position = head.end
            self._planner.popleft()
            self._last_pop = end
            self._head_d0, self._emitted_t = 0.0, end
            if not self._planner:
                self._running = self._holding = False
                self._head_profile = None
                self._idle_since = end
                if self._state == "Run":
                    self._state = "Idle"
                if head.power_w > 0:
                    self._event(end, "laser_off", "planner empty", head.line)
            else:
                if head.power_w > 0 and self._planner[0].power_w <= 0:
                    self._event(end, "laser_off", "", head.line)
                self._start_head(end, exit_speed)
            self._wake.notify_all()

    def _start_head(self, t: float, entry_mm_s: float) -> None:
        """The next block begins at ``t`` at the speed the last one ended with."""
        head = self._planner[0]
        self._head_t0, self._head_d0, self._emitted_t = t, 0.0, t
        if self._holding:
            if entry_mm_s <= 0:
                self._running, self._holding = False, False
                self._head_profile = None
                return
            self._head_profile = self._braking(head, entry_mm_s, 0.0)
        else:
            after = math.sqrt(self._planner[1].entry_sqr) if len(self._planner) > 1 else 0.0
            self._head_profile = head.profile(entry_mm_s, after)
        self._running = True

    def _limits(self) -> MotionLimits:
        return MotionLimits.from_settings(self.settings)

    def _rapid_mm_s(self) -> float:
        return min(self.settings[110], self.settings[111]) / 60.0

    def _enqueue(self, action: Action, now: float) -> None:
        spm = (self.settings[100], self.settings[101], self.settings[102])
        if action.is_empty(spm):
            return
        limits = self._limits()
        (x0, y0, _), (x1, y1, _) = action.start, action.end
        move = _Move((x0, y0), (x1, y1), action.feed_mm_s)
        if move.length_mm <= 0:
            return  # a Z-only move: this device has no Z axis to time
        nominal = nominal_speed(move, limits)
        unit = move.unit
        # a line entering an empty planner starts from rest (planner.c)
        if self._planner and self._last_line is not None:
            previous_unit, previous_nominal = self._last_line
            limit = max_entry_sqr(previous_unit, previous_nominal, unit, nominal, limits)
        else:
            limit = 0.0
        self._last_line = (unit, nominal)
        s = min(action.power_s, self.settings[30])
        power = s / self.settings[30] * self.max_power_w if action.lit else 0.0
        block = _Block(
            action.start,
            action.end,
            move.length_mm,
            nominal,
            limits.accel_along(unit),
            limit,
            (action.feed_mm_s or nominal) * 60.0,
            s if action.lit else 0.0,
            power,
            action.spindle == 4,
            action.line_number,
        )
        self._planner.append(block)
        if not self._running and len(self._planner) == 1 and self._state != "Hold":
            # an idle planner starts the block when it entered, never before it drained
            start = max(now, self._idle_since)
            self._head_t0, self._head_d0, self._emitted_t = start, 0.0, start
            self._head_profile = block.profile(0.0, 0.0)
            self._running = True
            self._state = "Run"
        else:
            self._replan(now)

    def _replan(self, now: float, *, restart: bool = False) -> None:
        """planner.c's recalculation after a line entered (or, ``restart``, a resume from a
        hold): every queued line's entry speed, the executing one's from where it is now."""
        if self._holding:
            return  # braking ignores the plan; the resume replans from rest
        blocks = self._planner
        head = blocks[0]
        moving = self._running and not restart
        d = self._head_distance(now) if moving else self._head_d0
        speed = self._head_speed(now) if moving else 0.0
        entries = plan_entries(
            [0.0] + [b.max_entry_sqr for b in list(blocks)[1:]],
            [b.accel_mm_s2 for b in blocks],
            [head.length_mm - d] + [b.length_mm for b in list(blocks)[1:]],
            first_entry_sqr=speed * speed,
        )
        for block, entry in zip(list(blocks)[1:], entries[1:], strict=True):
            block.entry_sqr = entry
        after = math.sqrt(entries[1]) if len(entries) > 1 else 0.0
        if moving and now < self._head_t0:
            # the head waits for the planner to have drained (it starts in the future): keep
            # its start, or the motion before it would be run without being recorded
            assert self._head_profile is not None
            self._head_profile = head.profile(self._head_profile.entry_mm_s, after, d)
        elif moving:
            self._emit_head(now, force=True)  # what ran on the old profile, before it changes
            self._restart_head(now, head.profile(speed, after, d))
        elif restart or self._state != "Hold":
            self._emitted_t = now
            self._head_d0 = d
            self._restart_head(now, head.profile(0.0, after, d))

    # --- the firmware loop ------------------------------------------------------------------
    def _firmware(self) -> None:
        with self._wake:
            while not self._closing:
                now = self.clock.now()
                self._step(now)
                self._wake.wait(self._idle_timeout(now))

    def _step(self, now: float) -> None:
        """Run the firmware up to machine time ``now``, in machine time.

        Every byte is taken at the time it arrived and each line parsed when it arrived or when
        the parser became free, however late this thread gets to it; so the execution, the
        answers and every status report are what real firmware would have done, independent of
        how busy the host running the simulation is. A dead or hung link does not stop this:
        what the firmware has received still runs.
        """
        self._deliver(now)
        self._parse(now)

    def _parse(self, now: float) -> None:
        """Execute up to ``now`` and parse every complete line the parser can take by then."""
        self._advance(now)
        while not self._critical:
            if self._wait is not None:
                self._continue_wait(now)
                if self._wait is not None:
                    break
            if not self._take_line(now):
                break
            self._advance(now)
        self._advance(now)

    def _idle_timeout(self, now: float) -> float:
        ends = []
        arrival = self._next_arrival()
        if arrival is not None:
            ends.append(arrival)
        if self._running and self._planner:
            ends.append(self._head_end())
        if self._wait is not None and self._wait.dwell_end is not None:
            ends.append(self._wait.dwell_end)
        timeout = 0.005
        for end in ends:
            timeout = min(timeout, max(self.clock.to_real(end - now), 0.0002))
        return timeout

    def _take_line(self, now: float) -> bool:
        cut = next((i for i, b in enumerate(self._rx) if b in (0x0A, 0x0D)), -1)
        if cut < 0:
            return False
        text = self._rx[:cut].decode("ascii", "replace")
        del self._rx[: cut + 1]
        arrived = self._rx_ends.popleft() if self._rx_ends else now
        at = min(max(arrived, self._parser_free_at), now)
        self._parser_free_at = at
        self._line(text, at)
        return True

    def _line(self, text: str, now: float) -> None:
        stripped = text.strip()
        if not stripped:
            self._send_line("ok")
            return
        if stripped.startswith("$"):
            self._system(stripped, now)
            return
        self._gcode_lines += 1
        n, opts = self._gcode_lines, self.options
        if n == opts.alarm_at:
            self._stop_motion(now)
            self._state, self._critical = "Alarm", True
            self._event(now, "alarm", "ALARM:1")
            self._send_line("ALARM:1")
            self._send_line("[MSG:Reset to continue]")
            return
        if n == opts.reset_at:
            self._soft_reset(now, reboot=True)
            return
        if n == opts.error_at:
            self._event(now, "error", "error:20", n)
            self._send_line("error:20")
        else:
            self._gcode(stripped, now)
        if n == opts.stall_after:
            self._event(now, "stalled", f"after line {n}")
            self._stalled = True
        if n == opts.drop_after:
            self._event(now, "line_dropped", f"after line {n}")
            self._dropped = True

    def _gcode(self, text: str, now: float) -> None:
        if self._state == "Alarm":
            self._send_line("error:9")
            return
        try:
            action, after = interpret(text, self._modal)
        except GcodeError as e:
            self._event(now, "error", f"error:{e.code}", None)
            self._send_line(f"error:{e.code}")
            return
        self._modal = after
        if self._check_mode:
            self._send_line("ok")
            return
        self._wait = _Wait(action, action.line_number, parsed_at=now)
        self._continue_wait(now)

    def _continue_wait(self, now: float) -> None:
        """Answer the waiting line once GRBL would: planner room, an empty planner, a dwell."""
        wait = self._wait
        assert wait is not None
        action = wait.action
        needs_sync = action.kind == "dwell" or action.spindle_changed or action.program_end
        if action.kind == "motion" and not needs_sync:
            if len(self._planner) >= PLANNER_BLOCKS:
                wait.blocked = True
                return
            entered = max(wait.parsed_at, self._last_pop) if wait.blocked else wait.parsed_at
            self._enqueue(action, entered)
            self._parser_free_at = max(self._parser_free_at, entered)
        elif needs_sync:
            if self._planner or self._state == "Hold" and wait.dwell_left is None:
                return
            synced = max(wait.parsed_at, self._idle_since)
            self._parser_free_at = max(self._parser_free_at, synced)
            if action.kind == "dwell":
                if wait.dwell_end is None and wait.dwell_left is None:
                    # the dwell begins when the planner drained, which may be before we looked
                    begin = synced
                    # the firmware's own rounding of the P it read (32-bit floats, whole 50 ms)
                    duration = dwell_seconds(f"{action.dwell_s:.10g}")
                    wait.dwell_end = begin + duration
                    self._event(begin, "dwell", fmt(duration), wait.line)
                    if action.lit:
                        s_max = self.settings[30]
                        power = min(action.power_s, s_max) / s_max * self.max_power_w
                        x, y, _ = self._position
                        self._record(
                            MotionSegment(begin, begin + duration, x, y, x, y, power, wait.line)
                        )
                if wait.dwell_end is None or wait.dwell_end > now:
                    return
                self._parser_free_at = max(self._parser_free_at, wait.dwell_end)
            if action.program_end:
                self._send_line("[MSG:Pgm End]")
        self._wait = None
        self._send_line("ok")

    def _system(self, text: str, now: float) -> None:
        command = text.replace(" ", "").upper()
        idle = self._state in ("Idle", "Alarm") and not self._planner
        if command == "$":
            self._send_line(
                "[HLP:$$ $# $G $I $N $x=val $Nx=line $J=line $SLP $C $X $H ~ ! ? ctrl-x]"
            )
        elif command == "$$":
            if not idle:
                self._send_line("error:8")
                return
            for key, value in self.settings.items():
                self._send_line(f"${key}={fmt(value) if value != int(value) else int(value)}")
        elif command == "$I":
            self._send_line(f"[VER:{VERSION}:]")
            self._send_line(f"[OPT:V,{PLANNER_BLOCKS},{RX_BUFFER_BYTES}]")
        elif command == "$G":
            m = self._modal
            modes = f"G{m.motion} G54 G17 G21 G{90 if m.absolute else 91} G94 M{m.spindle} M9 T0"
            self._send_line(f"[GC:{modes} F{fmt(m.feed_mm_min)} S{fmt(m.s)}]")
        elif command == "$N":
            self._send_line("$N0=")
            self._send_line("$N1=")
        elif command == "$X":
            if self._state == "Alarm":
                self._state = "Idle"
                self._send_line("[MSG:Caution: Unlocked]")
        elif command == "$C":
            if self._check_mode:
                self._send_line("[MSG:Disabled]")
                self._send_line("ok")
                self._soft_reset(now)
                return
            if self._state != "Idle" or self._planner:
                self._send_line("error:8")
                return
            self._check_mode = True
            self._send_line("[MSG:Enabled]")
        elif command == "$H":
            self._send_line("error:5")
            return
        elif "=" in command and command[1:].split("=", 1)[0].isdigit():
            key_text, value_text = command[1:].split("=", 1)
            key = int(key_text)
            if key not in self.settings:
                self._send_line("error:3")
                return
            if not idle:
                self._send_line("error:8")
                return
            try:
                value = float(value_text)
            except ValueError:
                self._send_line("error:2")
                return
            if value < 0:
                self._send_line("error:4")
                return
            self.settings[key] = value
        else:
            self._send_line("error:3")
            return
        self._send_line("ok")

    # --- observations ------------------------------------------------------------------
    def queued_laser_s(self) -> float:
        """Laser-on seconds the firmware holds and has not executed: the planner's remaining lit
        motion, the line waiting to enter it, and the lit lines still in the receive buffer.
        This is how long the beam would keep going if the host vanished now."""
        with self._wake:
            now = self.clock.now()
            self._step(now)
            total = 0.0
            for i, block in enumerate(self._planner):
                if block.power_w > 0:
                    if i == 0 and self._running:
                        total += max(self._head_end() - now, 0.0)
                    else:
                        rest = block.length_mm - (self._head_d0 if i == 0 else 0.0)
                        total += rest / block.nominal_mm_s
            rapid = self._rapid_mm_s()
            modal = self._modal
            if self._wait is not None:
                total += self._wait.action.laser_on_s(rapid)
            text = self._rx.decode("ascii", "replace").replace("\r", "\n")
            for line in text.split("\n")[:-1]:
                try:
                    action, modal = interpret(line, modal)
                except GcodeError:
                    continue
                total += action.laser_on_s(rapid)
            return total

    def snapshot(self) -> dict[str, object]:
        """State for tests: firmware state, planner fill and receive-buffer fill."""
        with self._wake:
            self._step(self.clock.now())
            return {
                "state": self._state,
                "planner": len(self._planner),
                "rx": len(self._rx),
                "position": self._current_position(self.clock.now()),
                "modal": replace(self._modal),
            }

"""GRBL 1.1 laser marker over pyserial: character-counting streaming with the laser kept on a leash.

How it streams (gnea/grbl ``doc/markdown/interface.md``): every byte of every line in flight,
the ``\\n`` included, is counted until its ``ok`` / ``error:N`` comes back, and the count never
exceeds the receive buffer ``$I`` reported (less the one slot GRBL's ring buffer keeps empty).
Lines end in ``\\n`` only: ``\\r\\n`` would earn two ``ok`` and break the count.

What ``ok`` does not tell: it means "in the planner", not "done". Execution is read from status
reports polled at ``status_hz`` of the clock: the number of used planner blocks (``Bf:``, which
connect switches on through ``$10`` when it is off) says how many accepted motions are still
queued, and the reported position dates the motion that is running. From those
:mod:`.grbl_timeline` dates when each block started and finished, in ``clock()`` seconds.
Blocks arrive as motion (:class:`.interfaces.MotionBlock`) and become lines through the one
GRBL encoder (:class:`.gcode.GrblEncoder`) the driver is given, the same that ``export-gcode``
writes, so the export is what is streamed. Every line carries an ``N`` number that encodes its
block (:func:`.gcode.line_number`), so a controller's log (or the simulator's) ties what ran
back to the plan command. After a crash, :meth:`GrblMarker.executed_prefix` tells from the
firmware's position which blocks in flight ran (:mod:`.grbl_resume`).

Safety, because GRBL keeps a laser on when the host disappears:

- at most ``max_queued_laser_s`` of laser-on motion is ever sent and not yet known to be done;
  a line that alone exceeds the bound is refused at :meth:`submit`;
- hold, resume and the emergency stop (soft reset 0x18, which turns the beam off) go on the wire
  at once from the calling thread, and nothing queued is written after an emergency stop;
- every fault (alarm, error, unexpected reset, garbage, silence, lost line) is one path: soft
  reset, drop the queue, a FAULT event, and :class:`MarkerError` carrying the last 200 lines
  sent and received on every later call.
"""

from __future__ import annotations

import math
import threading
import time
from collections import deque
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import serial

from .gcode import (
    MAX_LINE_CHARS,
    Action,
    GcodeError,
    GrblEncoder,
    ModalState,
    dwell_duration,
    interpret,
)
from .grbl_protocol import (
    CYCLE_START,
    FEED_HOLD,
    REALTIME_BYTES,
    SOFT_RESET,
    STATUS_QUERY,
    BuildInfo,
    Kind,
    ProtocolError,
    StatusReport,
    banner_version,
    classify,
    describe_alarm,
    describe_error,
    parse_build_info,
    parse_setting,
    parse_status,
)
from .grbl_resume import executed_prefix
from .grbl_timeline import LineKind, LineRef, Timeline
from .interfaces import (
    ExecutedPrefix,
    Marker,
    MarkerError,
    MarkerEvent,
    MarkerEventKind,
    MarkerInfo,
    MarkerStatus,
    MotionBlock,
)
from .mailbox import EventMailbox

#: how long the streaming thread waits for input before it looks at its queue and the clock
READ_WAIT_S = 0.002

_REALTIME_NAMES = {
    SOFT_RESET: "<0x18 soft reset>",
    FEED_HOLD: "! (hold)",
    CYCLE_START: "~ (resume)",
}


@dataclass
class _Line:
    data: bytes
    ref: LineRef
    index: int
    laser_s: float
    #: position in the motion sequence of a lit motion (its laser time is released when done)
    ordinal: int | None
    #: the last line of its block (blocks go to the firmware whole, see ``_fill``)
    block_end: bool


class GrblMarker(Marker):
    """A GRBL 1.1 controller in laser mode at ``url`` (device path or any pyserial URL),
    streaming what ``encoder`` makes of each block; connect refuses a firmware whose ``$30``
    is not the encoder's S scale (power would be wrong)."""

    kind = "grbl"

    def __init__(
        self,
        url: str,
        *,
        encoder: GrblEncoder,
        clock: Callable[[], float] = time.monotonic,
        baud: int = 115200,
        status_hz: float = 5.0,
        max_queued_laser_s: float = 2.0,
        send_response: bool = False,
        expect_settings: Mapping[int, float] | None = None,
        connect_timeout_s: float = 5.0,
        stall_timeout_s: float = 2.0,
        traffic_lines: int = 200,
        wire_tap: Callable[[bytes, float], None] | None = None,
    ) -> None:
        if not (status_hz > 0 and max_queued_laser_s > 0 and stall_timeout_s > 0):
            raise ValueError("status_hz, max_queued_laser_s and stall_timeout_s must be positive")
        self.url = url
        self._clock = clock
        self._baud = baud
        self._poll_s = 1.0 / status_hz
        self.max_queued_laser_s = max_queued_laser_s
        self._send_response = send_response
        self.encoder = encoder
        self._expect = {30: encoder.spindle_max_s, **(expect_settings or {})}
        self._connect_timeout_s = connect_timeout_s
        self._stall_timeout_s = stall_timeout_s
        self._traffic: deque[str] = deque(maxlen=traffic_lines)
        #: called with every chunk written and the ``time.monotonic()`` it was handed to the port
        self._wire_tap = wire_tap
        self._lock = threading.RLock()
        self._write_lock = threading.Lock()
        self._mailbox = EventMailbox(self._lock)
        self._port: Any = None
        self._thread: threading.Thread | None = None
        self._rxbuf = bytearray()
        self._closed = False
        self._reset_all()

    def _reset_all(self) -> None:
        self._info: MarkerInfo | None = None
        self._fault: MarkerError | None = None
        self._stopping = False
        self._line_dead = False
        self._pending: deque[_Line] = deque()
        self._in_flight: deque[_Line] = deque()
        self._in_flight_bytes = 0
        self._queued_laser_s = 0.0
        self._lit: deque[_Line] = deque()
        self._timeline = Timeline(15)
        self._mailbox.clear()
        self._held = False
        #: hold() was called and resume() not yet: nothing is streamed
        self._paused = False
        self._wco = (0.0, 0.0, 0.0)
        self._modal = ModalState()
        self._next_poll = 0.0
        self._asked_at: float | None = None
        self._asked_real = 0.0
        self._early_poll_for = -math.inf
        self._expected_end: float | None = None
        self._last_rx_real = time.monotonic()
        #: when the first request (a line or a ``?``) went out after the last byte came in:
        #: silence counts from there, so a host too busy to ask is never taken for a dead line
        self._asked_since: float | None = None
        self._rx_limit = 127
        self._planner_blocks = 15
        self._rapid_mm_s = 1000.0
        self._steps = (1000.0, 1000.0, 1000.0)
        #: the slower axis's acceleration ($120/$121, mm/s²): how fast a feed hold brakes
        self._accel_mm_s2: float | None = None

    # --- the Marker interface ---------------------------------------------------------------
    def connect(self, *, unlock_alarm: bool = False) -> MarkerInfo:
        """Reset the controller, check it (banner, ``$I``, ``$$``, laser mode) and start streaming."""
        self._stop_thread()
        if self._line_dead and self._port is not None:
            # a line that died (USB unplugged) is reopened, as a new device node may be there
            try:
                self._port.close()
            except (serial.SerialException, OSError):
                pass
            self._port = None
        with self._lock:
            self._reset_all()
            self._closed = False
        if self._port is None:
            try:
                # exclusive: a second process (another daemon) cannot open the same port
                self._port = serial.serial_for_url(
                    self.url,
                    baudrate=self._baud,
                    timeout=READ_WAIT_S,
                    write_timeout=2.0,
                    exclusive=True,
                )
            except (serial.SerialException, ValueError, OSError) as e:
                raise MarkerError(f"cannot open marker {self.url}: {e}") from None
        try:
            info = self._handshake(unlock_alarm)
        except (serial.SerialException, OSError) as e:
            self._line_dead = True
            raise MarkerError(
                f"serial line to {self.url} failed while connecting: {e}", self._traffic
            ) from None
        except ProtocolError as e:
            raise MarkerError(
                f"marker {self.url} answered like no GRBL 1.1: {e}", self._traffic
            ) from None
        self._info = info
        self._thread = threading.Thread(target=self._run, name="grbl-io", daemon=True)
        self._thread.start()
        return info

    def submit(self, block: MotionBlock) -> None:
        """Queue a block; it is streamed in the background. A block the encoder cannot write
        or GRBL would refuse is a ValueError, and nothing of it is queued."""
        with self._lock:
            self._check_usable()
            lines = self.encoder.block_lines(block)
            if not lines:
                raise ValueError(f"block {block.index} has no motion")
            modal = self._modal
            kinds: list[LineKind] = []
            encoded: list[tuple[bytes, float]] = []
            for k, text in enumerate(lines):
                self._check_text(block.index, k, text)
                try:
                    action, modal = interpret(text, modal)
                except GcodeError as e:
                    raise ValueError(f"block {block.index} line {k} {text!r}: {e}") from None
                laser_s = action.laser_on_s(self._rapid_mm_s)
                if laser_s > self.max_queued_laser_s:
                    raise ValueError(
                        f"block {block.index} line {k} keeps the laser on for {laser_s:.2f} s, "
                        f"over the {self.max_queued_laser_s:g} s bound on queued laser time: "
                        "split the pass"
                    )
                data = (text + "\n").encode("ascii")
                if len(data) - 1 > MAX_LINE_CHARS:
                    raise ValueError(
                        f"block {block.index} line {k} is longer than GRBL's {MAX_LINE_CHARS} "
                        "characters"
                    )
                kinds.append(self._line_kind(action))
                encoded.append((data, laser_s))
            self._modal = modal
            refs = self._timeline.add_block(block.index, kinds)
            last = len(encoded) - 1
            for k, (ref, (data, laser_s)) in enumerate(zip(refs, encoded, strict=True)):
                ordinal = self._timeline.motion_ordinal(ref) if laser_s > 0 else None
                self._pending.append(_Line(data, ref, block.index, laser_s, ordinal, k == last))
        self._wake_io()

    def _wake_io(self) -> None:
        """Cut the streaming thread's wait for input short, so new lines go out now."""
        cancel = getattr(self._port, "cancel_read", None)
        if cancel is not None:
            try:
                cancel()
            except (serial.SerialException, OSError):
                pass

    def _line_kind(self, action: Action) -> LineKind:
        if action.kind == "motion" and not action.is_empty(self._steps):
            duration = action.duration_s(self._rapid_mm_s)
            return LineKind("motion", duration, action.start, action.end)
        if action.kind == "dwell":
            return LineKind("dwell", dwell_duration(action.dwell_s))
        return LineKind("other")

    def events(self, timeout_s: float = 0.0) -> list[MarkerEvent]:
        return self._mailbox.take(timeout_s)

    def hold_stop_s(self, feed_mm_s: float) -> float | None:
        return None if self._accel_mm_s2 is None else feed_mm_s / self._accel_mm_s2

    def status(self) -> MarkerStatus | None:
        return self._mailbox.status

    def hold(self) -> None:
        """Feed hold: motion decelerates and stops; under M4 the beam goes out with it.

        Streaming stops with it: no line is written after the ``!`` until :meth:`resume`
        (GRBL would take them into its planner, to run when the hold is released).
        """
        with self._lock:
            self._check_usable()
            self._paused = True
        self._realtime(FEED_HOLD)
        self._next_poll = 0.0

    def resume(self) -> None:
        with self._lock:
            self._check_usable()
        self._realtime(CYCLE_START)
        with self._lock:
            self._paused = False
        self._next_poll = 0.0
        self._wake_io()

    def emergency_stop(self) -> None:
        """Soft reset now, ahead of every queued line; never raises (the line may be gone)."""
        self._stopping = True
        try:
            self._realtime(SOFT_RESET)
        except (serial.SerialException, OSError, MarkerError):
            pass
        self._fail("emergency stop: soft reset sent, laser off", reset=False)

    def shutdown(self) -> None:
        """Laser off (soft reset), stop streaming, close the port. Idempotent, never raises."""
        with self._lock:
            if self._closed:
                return
            self._closed = True
            self._stopping = True
        if self._port is not None and not self._line_dead:
            try:
                self._realtime(SOFT_RESET)
            except (serial.SerialException, OSError, MarkerError):
                pass
        self._stop_thread()
        if self._port is not None:
            try:
                self._port.close()
            except (serial.SerialException, OSError):
                pass
            self._port = None

    def executed_prefix(
        self, uncertain: Sequence[MotionBlock], before: MotionBlock | None
    ) -> ExecutedPrefix:
        """Read from where the firmware stands after connecting (GRBL keeps its position
        across the soft reset of a connect; an alarm loses it, and then all count run)."""
        status = self.status()
        here = None if status is None else status.position_mm[:2]
        where = "unknown" if here is None else f"({here[0]:.3f}, {here[1]:.3f}) mm"
        return ExecutedPrefix(executed_prefix(uncertain, before, here), f"firmware at {where}")

    # --- extras -----------------------------------------------------------------------------
    @property
    def queued_laser_s(self) -> float:
        """Laser-on seconds sent to the firmware and not yet known to be executed."""
        with self._lock:
            return self._queued_laser_s

    def idle(self) -> bool:
        """Everything submitted has been reported finished."""
        with self._lock:
            return not self._pending and not self._in_flight and not self._timeline.pending_blocks

    # --- checks -----------------------------------------------------------------------------
    def _check_usable(self) -> None:
        if self._fault is not None:
            raise MarkerError(str(self._fault), self._fault.traffic)
        if self._info is None or self._closed:
            raise MarkerError(f"marker {self.url} is not connected")

    @staticmethod
    def _check_text(index: int, k: int, text: str) -> None:
        bad = [c for c in text if not (" " <= c <= "~") or ord(c) in REALTIME_BYTES]
        if bad:
            raise ValueError(
                f"block {index} line {k} {text!r} contains {bad[0]!r}: line ends and realtime "
                "characters (? ! ~) would break the stream"
            )

    # --- low level I/O ----------------------------------------------------------------------
    def _note(self, direction: str, text: str) -> None:
        with self._lock:
            self._traffic.append(f"{direction} {text}")

    def _write(self, data: bytes, *, unless_held: bool = False) -> bool:
        """Write ``data``; False if it was not written: after a stop, or (``unless_held``)
        after a hold, which :meth:`hold` flags before its ``!`` goes out under the same lock,
        so that no line follows a hold on the wire."""
        with self._write_lock:
            if (self._stopping and data != SOFT_RESET) or (unless_held and self._paused):
                return False
            self._port.write(data)
            self._asked()
            if self._wire_tap is not None:
                self._wire_tap(data, time.monotonic())
        for text in data.decode("ascii").splitlines():
            self._note(">", text)
        return True

    def _realtime(self, byte: bytes) -> None:
        if self._port is None:
            raise MarkerError(f"marker {self.url} is not connected")
        with self._write_lock:
            self._port.write(byte)
            self._asked()
            if self._wire_tap is not None:
                self._wire_tap(byte, time.monotonic())
        if byte != STATUS_QUERY:
            self._note(">", _REALTIME_NAMES.get(byte, repr(byte)))
        else:
            self._note(">", "?")

    def _read_lines(self) -> list[str]:
        """Complete lines received so far (waits at most the port timeout for bytes)."""
        data = self._port.read(max(1, self._port.in_waiting))
        if data:
            self._last_rx_real = time.monotonic()
            self._asked_since = None
            self._rxbuf.extend(data)
        lines = []
        while (cut := self._rxbuf.find(b"\n")) >= 0:
            raw = bytes(self._rxbuf[:cut]).rstrip(b"\r")
            del self._rxbuf[: cut + 1]
            text = raw.decode("ascii", "backslashreplace")
            self._note("<", text)
            lines.append(text)
        return lines

    # --- connecting (send-response, before the streaming thread runs) -----------------------
    def _await(self, want: Callable[[str], bool], what: str, *, strict: bool = True) -> list[str]:
        """Lines up to the one ``want`` accepts; after the banner (``strict``) garbage is fatal."""
        deadline = time.monotonic() + self._connect_timeout_s
        seen: list[str] = []
        while time.monotonic() < deadline:
            for line in self._read_lines():
                seen.append(line)
                if strict:
                    try:
                        classify(line)
                    except ProtocolError:
                        raise MarkerError(
                            f"unintelligible reply from marker {self.url} while waiting for "
                            f"{what}: {line!r} (line noise, wrong baud rate or not GRBL?)",
                            self._traffic,
                        ) from None
                if want(line):
                    return seen
        raise MarkerError(
            f"marker {self.url}: no {what} within {self._connect_timeout_s:g} s", self._traffic
        )

    def _exchange(self, line: str) -> list[str]:
        """Send one line and wait for its answer (send-response); the lines before ``ok``."""
        self._write(line.encode("ascii") + b"\n")
        seen = self._await(
            lambda s: s == "ok" or s.startswith(("error:", "ALARM:")), f"answer to {line}"
        )
        last = seen[-1]
        if last != "ok":
            code = int(last.split(":")[1]) if last.split(":")[1].isdigit() else -1
            text = describe_error(code) if last.startswith("error") else describe_alarm(code)
            raise MarkerError(f"marker refused {line!r}: {text}", self._traffic)
        return seen[:-1]

    def _handshake(self, unlock_alarm: bool) -> MarkerInfo:
        self._port.reset_input_buffer()
        self._rxbuf.clear()
        self._realtime(SOFT_RESET)
        seen = self._await(
            lambda s: banner_version(s) is not None, "GRBL banner after reset", strict=False
        )
        banner = seen[-1]
        version = banner_version(banner)
        if version is None or version[:2] != (1, 1):
            raise MarkerError(
                f"marker {self.url} runs {banner!r}; laserfold needs GRBL 1.1", self._traffic
            )
        build: BuildInfo = parse_build_info([s for s in self._exchange("$I") if s.startswith("[")])
        settings = dict(
            parse_setting(s) for s in self._exchange("$$") if s.startswith("$") and "=" in s
        )
        if settings.get(32) != 1:
            raise MarkerError(
                f"marker {self.url} is not in laser mode ($32={settings.get(32, 'missing')}); "
                "set $32=1 so that the beam follows motion and is off on G0",
                self._traffic,
            )
        for key, value in self._expect.items():
            if not math.isclose(settings.get(key, math.nan), value, rel_tol=1e-9):
                raise MarkerError(
                    f"marker {self.url} has ${key}={settings.get(key, 'missing')} but the machine "
                    f"profile expects {value:g}",
                    self._traffic,
                )
        mask = int(settings.get(10, 1))
        if not mask & 2:
            # buffer state in status reports is how execution is dated; a one-time EEPROM write
            self._exchange(f"$10={mask | 2}")
            settings[10] = float(mask | 2)
        self._planner_blocks = build.planner_blocks
        self._timeline = Timeline(build.planner_blocks)
        self._rx_limit = build.rx_buffer_bytes - 1
        self._rapid_mm_s = min(settings.get(110, 60000.0), settings.get(111, 60000.0)) / 60.0
        self._steps = (settings.get(100, 250.0), settings.get(101, 250.0), settings.get(102, 250.0))
        if 120 in settings and 121 in settings:
            self._accel_mm_s2 = max(min(settings[120], settings[121]), 1e-9)
        report = self._query_status()
        if report.planner_free is None:
            raise MarkerError(
                f"marker {self.url} sends no buffer state (Bf:) in status reports even with "
                f"$10={settings[10]:g}; execution cannot be tracked",
                self._traffic,
            )
        if report.state == "Alarm":
            if not unlock_alarm:
                raise MarkerError(
                    f"marker {self.url} is in the alarm state (position may be lost); "
                    "check the machine, then connect with unlock to clear it ($X)",
                    self._traffic,
                )
            self._exchange("$X")
            report = self._query_status()
        if report.state != "Idle":
            raise MarkerError(
                f"marker {self.url} is {report.state}, not Idle, after reset", self._traffic
            )
        position = self._work_position(report)
        self._modal = ModalState(position=position)
        self._on_status(report, self._clock())
        return MarkerInfo(
            f"{banner}: {build.planner_blocks} planner blocks, "
            f"{build.rx_buffer_bytes}-byte receive buffer",
            {
                "banner": banner,
                "planner_blocks": build.planner_blocks,
                "rx_buffer_bytes": build.rx_buffer_bytes,
                "settings": settings,
            },
        )

    def _query_status(self) -> StatusReport:
        self._realtime(STATUS_QUERY)
        seen = self._await(lambda s: s.startswith("<"), "status report")
        try:
            return parse_status(seen[-1])
        except ProtocolError as e:
            raise MarkerError(f"marker {self.url}: {e}", self._traffic) from None

    def _work_position(self, report: StatusReport) -> tuple[float, float, float]:
        """Work coordinates (what the G-code says): WPos, or MPos less the last WCO seen."""
        if report.wco is not None:
            self._wco = (report.wco[0], report.wco[1], report.wco[2])
        if report.wpos is not None:
            return (report.wpos[0], report.wpos[1], report.wpos[2])
        assert report.mpos is not None
        m, w = report.mpos, self._wco
        return (m[0] - w[0], m[1] - w[1], m[2] - w[2])

    # --- the streaming thread ---------------------------------------------------------------
    def _run(self) -> None:
        while not self._closed:
            try:
                lines = self._read_lines()
            except (serial.SerialException, OSError) as e:
                self._line_dead = True
                self._fail(f"serial line to {self.url} lost: {e}", reset=False)
                return
            with self._lock:
                for line in lines:
                    self._on_line(line)
                if self._fault is None:
                    self._check_stall()
            try:
                self._poll()
                self._fill()
            except (serial.SerialException, OSError) as e:
                self._line_dead = True
                self._fail(f"serial line to {self.url} lost: {e}", reset=False)
                return

    def _poll(self) -> None:
        """Ask for a status report at the poll rate, one question at a time.

        GRBL ignores a ``?`` that arrives before it answered the previous one, so a report
        answers the oldest question outstanding; a question unanswered for a second is
        given up (the stall check deals with a silent line).
        """
        now = self._clock()
        due = self._next_poll
        if self._expected_end is not None:
            margin = min(0.05, self._poll_s / 10)
            if self._expected_end > self._early_poll_for + margin:
                due = min(due, self._expected_end + margin)
        if now < due:
            return
        if self._asked_at is not None and time.monotonic() - self._asked_real < 1.0:
            return
        if due < self._next_poll:
            self._early_poll_for = due
        self._next_poll = now + self._poll_s
        self._asked_at, self._asked_real = now, time.monotonic()
        self._realtime(STATUS_QUERY)

    def _asked(self) -> None:
        """A request went out: start the silence clock, unless one already runs."""
        if self._asked_since is None:
            self._asked_since = time.monotonic()

    def _check_stall(self) -> None:
        """Fault when nothing came back for ``stall_timeout_s`` after a request was sent.

        Silence is counted from the first request since the last byte received, not from
        that byte: a host too loaded to poll for a while has asked nothing. Bytes waiting
        unread (the thread was late to read them) are an answer.
        """
        since = self._asked_since
        if since is None:
            return
        silent = time.monotonic() - since
        if silent > self._stall_timeout_s and not self._port.in_waiting:
            self._fail(
                f"marker {self.url} stopped answering (no reply for {silent:.1f} s to what "
                "was sent)"
            )

    def _fill(self) -> None:
        """Send queued lines while the receive buffer and the laser-on bound allow.

        A block goes out whole, in one write, once all of its lines fit: a host that dies
        mid-stream then leaves the firmware holding whole blocks only, never a pass's travel
        without its lit motion or a pass without the move that ends its block, and that is
        what lets a resumed job tell from the position how many blocks ran (see
        ``controller.executor``). A block that can never fit at once (more bytes than the
        receive buffer, more laser time than the bound) and send-response mode go line by line.
        """
        while True:
            with self._lock:
                batch = self._next_batch()
                if not batch:
                    return
            if not self._write(b"".join(line.data for line in batch), unless_held=True):
                return  # a hold (or a stop) went out first: the batch waits for the resume
            with self._lock:
                if self._fault is not None:
                    return
                now = self._clock()
                for line in batch:
                    # only this thread takes lines off the queue: the head is still the batch
                    self._pending.popleft()
                    self._in_flight.append(line)
                    self._in_flight_bytes += len(line.data)
                    if line.laser_s > 0:
                        self._queued_laser_s += line.laser_s
                        if line.ordinal is not None:
                            self._lit.append(line)
                    self._timeline.sent(line.ref, now)
                self._drain_timeline()

    def _next_batch(self) -> list[_Line]:
        """The lines to write next: the rest of the head block when it all fits now, its next
        line alone when the block can never fit at once, nothing while it must wait."""
        if self._fault is not None or self._paused or not self._pending:
            return []
        if self._send_response:
            return (
                [] if self._in_flight or not self._fits([self._pending[0]]) else [self._pending[0]]
            )
        rest: list[_Line] = []
        for line in self._pending:
            rest.append(line)
            if line.block_end:
                break
        size = sum(len(line.data) for line in rest)
        laser = sum(line.laser_s for line in rest)
        if size > self._rx_limit or laser > self.max_queued_laser_s + 1e-9:
            rest = rest[:1]
        return rest if self._fits(rest) else []

    def _fits(self, lines: list[_Line]) -> bool:
        """``lines`` may go out now: within the receive buffer and the bound on laser time."""
        size = sum(len(line.data) for line in lines)
        laser = sum(line.laser_s for line in lines)
        if self._in_flight_bytes + size > self._rx_limit:
            return False
        return laser <= 0 or self._queued_laser_s + laser <= self.max_queued_laser_s + 1e-9

    def _on_line(self, text: str) -> None:
        if self._fault is not None:
            return
        try:
            message = classify(text)
        except ProtocolError:
            self._fail(f"unintelligible response from marker {self.url}: {text!r} (line noise?)")
            return
        now = self._clock()
        if message.kind is Kind.OK:
            self._on_ack(now)
        elif message.kind is Kind.ERROR:
            sent = self._in_flight[0] if self._in_flight else None
            what = sent.data.decode().strip() if sent else "an unknown line"
            block = f" (block {sent.index})" if sent else ""
            self._fail(f"marker refused {what!r}{block}: {describe_error(message.code or 0)}")
        elif message.kind is Kind.ALARM:
            self._fail(f"marker alarm: {describe_alarm(message.code or 0)}")
        elif message.kind is Kind.BANNER:
            self._fail(f"marker {self.url} reset unexpectedly (banner {text!r} mid-job)")
        elif message.kind is Kind.STATUS:
            try:
                report = parse_status(text)
            except ProtocolError as e:
                self._fail(f"unintelligible status from marker {self.url}: {e}")
                return
            self._on_status(report, now)

    def _on_ack(self, now: float) -> None:
        if not self._in_flight:
            self._fail(
                f"marker {self.url} answered a line that was never sent (stream out of step)"
            )
            return
        line = self._in_flight.popleft()
        self._in_flight_bytes -= len(line.data)
        if line.ordinal is None and line.laser_s > 0:
            # a lit dwell (M3) is over when it is answered
            self._queued_laser_s = max(0.0, self._queued_laser_s - line.laser_s)
        self._timeline.acked(line.ref, now)
        self._drain_timeline()

    def _on_status(self, report: StatusReport, now: float) -> None:
        position = self._work_position(report)
        state = report.state + (f":{report.substate}" if report.substate is not None else "")
        feed = (report.feed or 0.0) / 60.0
        watts = (report.speed or 0.0) / self.encoder.spindle_max_s * self.encoder.max_power_w
        held = report.state == "Hold" and report.substate == 0
        self._mailbox.status = MarkerStatus(state, position, feed, watts, now, held)
        if report.state in ("Hold", "Door") and not self._held:
            self._held = True
            self._emit(MarkerEventKind.HOLD, now, None, state)
        elif report.state in ("Run", "Idle") and self._held:
            self._held = False
            self._emit(MarkerEventKind.RESUMED, now, None, state)
        elif report.state == "Alarm" and self._info is not None:
            self._fail(f"marker {self.url} is in the alarm state")
            return
        used = None if report.planner_free is None else self._planner_blocks - report.planner_free
        self._timeline.status(now, report.state, used, position, asked_at=self._asked_at)
        self._asked_at = None
        done = self._timeline.motions_done
        while self._lit and self._lit[0].ordinal is not None and self._lit[0].ordinal < done:
            self._queued_laser_s = max(0.0, self._queued_laser_s - self._lit.popleft().laser_s)
        self._drain_timeline()

    def _drain_timeline(self) -> None:
        """Pass on the timeline's events; note when the firmware should fall idle.

        With nothing left to send, the poll asks right after that moment, so that a caller
        feeding one block at a time learns of the end without waiting a poll period.
        """
        for kind, t, index in self._timeline.events():
            self._emit(kind, t, index)
        self._expected_end = None if self._pending else self._timeline.expected_end()

    def _emit(self, kind: MarkerEventKind, t: float, index: int | None, detail: str = "") -> None:
        self._mailbox.post(kind, t, index, detail)

    # --- faults -----------------------------------------------------------------------------
    def _fail(self, message: str, *, reset: bool = True) -> None:
        """The one fault path: laser off, queue dropped, FAULT event, MarkerError from now on."""
        with self._lock:
            if self._fault is not None:
                return
            self._stopping = True
            self._pending.clear()
            if reset and not self._line_dead:
                try:
                    self._realtime(SOFT_RESET)
                except (serial.SerialException, OSError, MarkerError):
                    self._line_dead = True
            self._fault = MarkerError(message, list(self._traffic))
            self._emit(
                MarkerEventKind.FAULT,
                self._clock(),
                self._timeline.current_tag,
                message,
            )

    def _stop_thread(self) -> None:
        thread, self._thread = self._thread, None
        if thread is not None and thread is not threading.current_thread():
            self._closed = True
            thread.join(timeout=2.0)

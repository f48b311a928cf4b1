"""A BJJCZ "LMC" galvo board (EZCAD2) as a :class:`Marker`, over USB bulk transfers.

We wrote our own backend rather than depend on galvoplotter (MIT, on PyPI, the same protocol):
its ``USBConnection.write`` closes, reopens and writes again after a USB error (up to three
times), which can hand the board a list packet twice, and its commands answer ``(-1, -1, -1,
-1)`` instead of raising, so neither "a fault is one path to laser off" nor "nothing runs twice"
could be built on it; its spooler thread is also the only place lists go out from. Its wire
format is short and public (:mod:`.lmc_protocol`), and our bytes are checked by an independent
decoder in the tests.

How a job runs. Each block becomes one or more lists (:mod:`.lmc_encoder`), each one packet,
self-contained, with at most ``max_queued_laser_s`` of laser-on time; the board is given one list
at a time (``ResetList``, the packet, ``SetEndOfList(0)``, ``ExecuteList``), and the next only
once ``GetListStatus`` no longer says BUSY. So the board never holds more laser time than the
bound, and when the host dies it finishes the list it has (its last command turns the laser-enable
bit off) and does nothing more.

Execution times. A block STARTS when its first list's ``ExecuteList`` is answered. A list ends
between the last poll that saw it BUSY and the first that did not; within that bracket its end
is dated by the board's documented timing (the list's ``duration_s`` from its start, shifted by
any hold), and the status poll is made right after that predicted end, so the board idles for a
poll, not a poll period. A list still BUSY well after its predicted end (a stuck board) is a fault.

Faults. USB errors (timeout, unplugged, permission), a reply that is not a status reply, a stuck
board: one path, :meth:`_fail` — ``StopExecute``, master oscillator closed, every port bit
off (best effort: the line may be gone), a FAULT event, and :class:`MarkerError` with the last
200 transfers on every later call.

After a crash (:meth:`executed_prefix`): the position read on connect (before the board is
reset) against the blocks' end points, as for GRBL (``hw.grbl_resume``), since a list board
finishes the one list it was given: the block whose list ran ends at its own signature point.
"""

from __future__ import annotations

import threading
import time
from collections import deque
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any

from .grbl_resume import executed_prefix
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
from .lmc_encoder import LmcEncoder, LmcList
from .lmc_field import CorrectionTable
from .lmc_protocol import (
    COMMAND_BYTES,
    ENDPOINT_IN,
    ENDPOINT_OUT,
    REPLY_BYTES,
    Cmd,
    LmcProtocolError,
    Reply,
    describe_transfer,
    parse_reply,
    single,
)
from .mailbox import EventMailbox

#: board set-up sent on connect after ``Reset``, as both references send it (control, laser,
#: delay and timing modes, standby, first pulse killer, PWM): what these values mean is not
#: public; these are the references' defaults for a fiber source
_SETUP = (
    (Cmd.SET_CONTROL_MODE, 0),
    (Cmd.SET_LASER_MODE, 1),
    (Cmd.SET_DELAY_MODE, 1),
    (Cmd.SET_TIMING, 1),
    (Cmd.SET_STANDBY, 2000, 20),
    (Cmd.SET_FIRST_PULSE_KILLER, 200),
    (Cmd.SET_PWM_HALF_PERIOD, 125),
    (Cmd.SET_PWM_PULSE_WIDTH, 125),
)
#: a list BUSY this long past its predicted end (machine s, plus 10 %) means the board is stuck;
#: never less than this on the host's own clock either (``time_scale``: the lateness is seen by
#: polls whose scheduling jitter is host time, and a simulated board at 50x once looked 0.93
#: machine s late, 19 ms of host time, and was called stuck; a real board runs at 1x: 0.5 s)
OVERDUE_S = 0.5
#: how long connect waits for a list left running by a host that died (machine s)
LEFTOVER_WAIT_S = 30.0
#: stale replies read away on connect, at most, and how long each read waits (ms)
REPLY_SLOTS = 8
DRAIN_READ_MS = 20


@dataclass
class _Running:
    """The list on the board: when it started and how long it was held, so that an offset
    into its run (``Part.start_s`` / ``end_s``) has a time on the marker's clock."""

    lst: LmcList
    #: when the transfer that starts it was answered: the latest the board can have begun
    started: float
    busy_seen: float
    #: how much earlier the board may have begun: from that transfer's sending to its answer
    #: (a host descheduled in between reads its clock late)
    slack: float = 0.0
    #: (offset into the run where a hold began, its length) of each hold so far
    holds: list[tuple[float, float]] = field(default_factory=list)
    held_since: float | None = None
    #: its parts whose start, and whose end, were reported so far (ends <= starts)
    starts: int = 0
    ends: int = 0

    def time_at(self, offset_s: float) -> float:
        return self.started + offset_s + sum(d for at, d in self.holds if at < offset_s)

    def elapsed(self, now: float) -> float:
        """Seconds of the list run by ``now`` (holds left out; a hold under way stops it)."""
        return self.run_at(now if self.held_since is None else self.held_since)

    def run_at(self, t: float) -> float:
        """Seconds of the list run by ``t``, the holds ended so far left out."""
        return t - self.started - sum(d for _, d in self.holds)

    def predicted_end(self) -> float:
        return self.time_at(self.lst.duration_s)

    def next_edge_time(self) -> float:
        """When the next unreported end of a part (or the list's end) is due."""
        parts = self.lst.parts
        k = self.ends
        while k < len(parts) - 1 and not parts[k].last:
            k += 1
        return self.time_at(parts[k].end_s) if k < len(parts) else self.predicted_end()


class LmcMarker(Marker):
    """An LMC board reached through ``open_device()`` (a ``usb.core.Device`` or anything with
    its ``write`` / ``read``): the real board for ``lmc://``, the simulated one for ``sim-lmc://``.
    """

    kind = "lmc"

    def __init__(
        self,
        name: str,
        open_device: Callable[[], Any],
        encoder: LmcEncoder,
        *,
        correction: CorrectionTable | None = None,
        clock: Callable[[], float] = time.monotonic,
        time_scale: float = 1.0,
        status_hz: float = 100.0,
        timeout_ms: int = 1000,
        traffic_lines: int = 200,
        release_device: Callable[[Any], None] | None = None,
    ) -> None:
        self.name = name
        self._open_device = open_device
        self._release = release_device
        self.encoder = encoder
        self._correction = correction
        self._clock = clock
        self._time_scale = time_scale
        #: how late a list may look before the board is called stuck (machine s, OVERDUE_S)
        self._overdue_s = OVERDUE_S * max(1.0, time_scale)
        self._poll_s = 1.0 / status_hz
        self._timeout_ms = timeout_ms
        self._traffic: deque[str] = deque(maxlen=traffic_lines)
        self._lock = threading.RLock()
        self._usb_lock = threading.Lock()
        self._mailbox = EventMailbox(self._lock)
        #: wakes the poll thread when there is new work
        self._wake = threading.Condition(threading.Lock())
        self._device: Any = None
        self._thread: threading.Thread | None = None
        self._closed = False
        self._line_dead = False
        self._reset_all()

    def _reset_all(self) -> None:
        self._info: MarkerInfo | None = None
        self._fault: MarkerError | None = None
        self._stopping = False
        self._pending: deque[LmcList] = deque()
        self._running: _Running | None = None
        self._mailbox.clear()
        self._position_mm: tuple[float, float] | None = None
        self._mo_open = False
        self._held = False
        self._last_poll = 0.0
        self._hold_asked: float | None = None
        self._hold_replied: float | None = None
        #: observations for benchmarks: (machine time of ExecuteList, list) per list sent
        self.lists_sent = 0

    # --- the Marker interface ---------------------------------------------------------------
    def connect(self, *, unlock_alarm: bool = False) -> MarkerInfo:
        """Open the board, note where the mirrors stand, reset it, upload the correction
        table, set it up with the laser disabled, and start the poll thread."""
        self._stop_thread()
        with self._lock:
            self._reset_all()
            self._closed = False
        if self._device is None or self._line_dead:
            self._device = self._open_device()
            self._line_dead = False
        try:
            info = self._handshake()
        except LmcProtocolError as e:
            raise MarkerError(
                f"{self.name} answered like no LMC board: {e}", self._traffic
            ) from None
        self._info = info
        self._thread = threading.Thread(target=self._run, name="lmc-io", daemon=True)
        self._thread.start()
        return info

    def submit(self, block: MotionBlock) -> None:
        """Encode a block into lists (ValueError for what the board cannot run) and queue them."""
        with self._lock:
            self._check_usable()
            lists = self.encoder.lists(block)
            self._pending.extend(lists)
        with self._wake:
            self._wake.notify_all()

    def events(self, timeout_s: float = 0.0) -> list[MarkerEvent]:
        return self._mailbox.take(timeout_s)

    def status(self) -> MarkerStatus | None:
        return self._mailbox.status

    def hold(self) -> None:
        """Pause the list (``StopList``): the mirrors stop and the beam with them.

        The hold is dated when ``StopList`` is *sent*: the board cannot have stopped earlier,
        so the parts reported finished by their timing up to then did finish. Dated when the
        reply came back, a pass the hold cut short near its end could be reported finished
        (journalled done, never completed)."""
        with self._lock:
            self._check_usable()
            if self._hold_asked is None:
                self._hold_asked = self._clock()
        self._guarded(lambda: self._command(Cmd.STOP_LIST))
        with self._lock:
            now = self._clock()
            if self._hold_replied is None:
                self._hold_replied = now  # the board has paused by now
            if self._running is None and not self._held:
                # nothing on the board: held at once (no list is sent until resume)
                self._held = True
                self._set_status("Hold:0", now)
                self._emit(MarkerEventKind.HOLD, now, None, "Hold:0")
        with self._wake:
            self._wake.notify_all()

    def resume(self) -> None:
        with self._lock:
            self._check_usable()
        self._guarded(lambda: self._command(Cmd.RESTART_LIST))
        with self._lock:
            self._hold_asked = self._hold_replied = None
            if self._running is None and self._held:
                now = self._clock()
                self._held = False
                self._set_status("Idle", now)
                self._emit(MarkerEventKind.RESUMED, now, None, "Idle")
        with self._wake:
            self._wake.notify_all()

    def emergency_stop(self) -> None:
        """Laser off now; never raises (the line may be gone)."""
        self._stopping = True
        self._fail("emergency stop: StopExecute sent, laser disabled")

    def shutdown(self) -> None:
        """Laser off, stop polling, let go of the board. Idempotent, never raises."""
        with self._lock:
            if self._closed:
                return
            self._closed = True
            self._stopping = True
        self._stop_thread()
        self._laser_off()
        if self._device is not None and self._release is not None:
            try:
                self._release(self._device)
            except Exception:  # noqa: BLE001 - releasing a gone device must not raise
                pass
        self._device = None

    def executed_prefix(
        self, uncertain: Sequence[MotionBlock], before: MotionBlock | None
    ) -> ExecutedPrefix:
        here = self._position_mm
        count = executed_prefix(uncertain, before, here)
        where = "unknown" if here is None else f"({here[0]:.3f}, {here[1]:.3f}) mm"
        return ExecutedPrefix(count, f"galvo at {where} before reset")

    # --- extras -----------------------------------------------------------------------------
    def aim(self, points_mm: Sequence[tuple[float, float]], speed_mm_s: float, loops: int) -> float:
        """Trace ``points_mm`` ``loops`` times with the red aiming light (laser enable off, no
        block events); returns the machine seconds it takes. :meth:`idle` says when it is done."""
        with self._lock:
            self._check_usable()
            lists = [self.encoder.aiming_list(points_mm, speed_mm_s) for _ in range(loops)]
            self._pending.extend(lists)
        with self._wake:
            self._wake.notify_all()
        return sum(lst.duration_s for lst in lists)

    @property
    def queued_laser_s(self) -> float:
        """Laser-on seconds on the board and not yet known executed (one list at most)."""
        with self._lock:
            return self._running.lst.laser_on_s if self._running is not None else 0.0

    def idle(self) -> bool:
        with self._lock:
            return not self._pending and self._running is None

    # --- transport: every USB transfer goes through here ------------------------------------
    def _note(self, text: str) -> None:
        self._traffic.append(text)

    def _transfer(self, data: bytes, *, answer: bool) -> bytes | None:
        """Write one transfer (and read its reply); USB trouble becomes :class:`MarkerError`."""
        import usb.core

        with self._usb_lock:
            if self._device is None:
                raise MarkerError(f"{self.name} is not connected", self._traffic)
            shown = describe_transfer(data)
            if len(shown) > 1:
                shown = [f"list packet: {shown[0]} … {shown[-2]} ({len(shown)} commands)"]
            self._note("> " + shown[0])
            try:
                self._device.write(ENDPOINT_OUT, data, self._timeout_ms)
                if not answer:
                    return None
                reply = bytes(self._device.read(ENDPOINT_IN, REPLY_BYTES, self._timeout_ms))
            except usb.core.USBTimeoutError:
                raise MarkerError(
                    f"{self.name} did not answer within {self._timeout_ms} ms (USB timeout)",
                    self._traffic,
                ) from None
            except usb.core.USBError as e:
                self._line_dead = True
                gone = getattr(e, "errno", None) == 19 or getattr(e, "backend_error_code", 0) == -4
                what = "was unplugged (no such device)" if gone else f"USB error: {e}"
                raise MarkerError(f"{self.name} {what}", self._traffic) from None
            self._note("< " + reply.hex(" "))
            return reply

    def _command(self, cmd: Cmd, *params: int) -> Reply:
        reply = self._transfer(single(cmd, *params), answer=cmd != Cmd.WRITE_COR_LINE)
        assert reply is not None
        return parse_reply(reply)

    def _guarded(self, action: Callable[[], object]) -> None:
        """Run a transfer from a caller's thread; a failure there is a fault like any other."""
        try:
            action()
        except (MarkerError, LmcProtocolError) as e:
            self._fail(str(e))
            raise MarkerError(str(e), self._traffic) from None

    # --- connect ----------------------------------------------------------------------------
    def _drain_stale_replies(self) -> None:
        """Answers a host that died never read are still in the board's IN endpoint: read them
        away (each read waits at most ``DRAIN_READ_MS``) so every reply from now on is ours."""
        import usb.core

        for _ in range(REPLY_SLOTS):
            try:
                with self._usb_lock:
                    stale = bytes(self._device.read(ENDPOINT_IN, REPLY_BYTES, DRAIN_READ_MS))
            except usb.core.USBTimeoutError:
                return
            except usb.core.USBError as e:
                self._line_dead = True
                raise MarkerError(f"{self.name} USB error: {e}", self._traffic) from None
            self._note("< (stale) " + stale.hex(" "))

    def _handshake(self) -> MarkerInfo:
        self._drain_stale_replies()
        serial = self._transfer(single(Cmd.GET_SERIAL_NO), answer=True) or b""
        version = self._command(Cmd.GET_VERSION)
        deadline = self._clock() + LEFTOVER_WAIT_S
        status = self._command(Cmd.GET_LIST_STATUS)
        while status.busy and self._clock() < deadline:
            # a list left by a host that died runs to its end (at most the bound's laser time)
            time.sleep(self._poll_s / self._time_scale)
            status = self._command(Cmd.GET_LIST_STATUS)
        if status.busy:
            raise MarkerError(f"{self.name} stays BUSY after {LEFTOVER_WAIT_S:g} s", self._traffic)
        where = self._command(Cmd.GET_POSITION_XY)
        self._position_mm = self.encoder.settings.field.to_mm(where.words[1], where.words[2])
        self.encoder.reset((where.words[1], where.words[2]))
        self._command(Cmd.RESET)
        self._upload_correction()
        self._command(Cmd.FIBER_SET_MO, 0)
        self._command(Cmd.WRITE_PORT, 0)
        self._command(Cmd.ENABLE_LASER)
        for cmd, *params in _SETUP:
            self._command(cmd, *params)
        now = self._clock()
        self._set_status("Idle", now)
        text = serial.rstrip(b"\0").decode("ascii", "replace")
        return MarkerInfo(
            f"LMC board {text} (firmware 0x{version.words[0]:04X}) at {self.name}",
            {
                "serial": text,
                "version": version.words[0],
                "correction": self._correction.layout if self._correction else "none",
                "lens_field_mm": self.encoder.settings.field.lens_field_mm,
            },
        )

    def _upload_correction(self) -> None:
        if self._correction is None:
            self._command(Cmd.WRITE_COR_TABLE, 0)
            return
        self._command(Cmd.WRITE_COR_TABLE, 1)
        for k, (dx, dy) in enumerate(self._correction.words()):
            self._transfer(single(Cmd.WRITE_COR_LINE, dx, dy, 0 if k == 0 else 1), answer=False)

    # --- the poll thread --------------------------------------------------------------------
    def _run(self) -> None:
        while not self._closed:
            try:
                self._step()
            except (MarkerError, LmcProtocolError) as e:
                self._fail(str(e))
                return
            if self._fault is not None:
                return

    def _step(self) -> None:
        with self._lock:
            free = self._running is None and not self._held and self._hold_asked is None
            nxt = self._next_list() if free else None
        if nxt is not None and not self._stopping:
            self._send_list(nxt)
            return
        now = self._clock()
        period = self._poll_s * self._time_scale
        running = self._running
        if running is not None and (self._hold_asked is not None) != self._held:
            due = now  # a hold or resume was asked: see it take effect
        elif running is not None and running.held_since is None:
            # at the next part's predicted end (so the controller hears of each block and tops
            # the queue up while the list runs), at the list's end, then as fast as the line
            # allows until the board is seen idle
            end = running.next_edge_time()
            due = end if self._last_poll < end else self._last_poll
        else:
            due = self._last_poll + period
        if now < due:
            with self._wake:
                self._wake.wait(min((due - now) / self._time_scale, self._poll_s))
            return
        self._poll()

    def _next_list(self) -> LmcList | None:
        """The pending lists that fit together in one, taken off the queue (None: no work)."""
        if not self._pending:
            return None
        lst = self._pending.popleft()
        while self._pending:
            merged = self.encoder.merge(lst, self._pending[0])
            if merged is None:
                break
            lst = merged
            self._pending.popleft()
        return lst

    def _send_list(self, lst: LmcList) -> None:
        if lst.laser_on_s > 0 and not self._mo_open:
            self._command(Cmd.FIBER_SET_MO, 1)
            self._mo_open = True
        transfers = lst.transfers()
        for t in transfers[:-1]:
            if len(t) == COMMAND_BYTES:
                self._check_status(parse_reply(self._transfer(t, answer=True) or b""))
            else:
                self._transfer(t, answer=False)
        with self._lock:
            if self._stopping or self._fault is not None:
                return
            sent = self._clock()
            reply = parse_reply(self._transfer(transfers[-1], answer=True) or b"")
            started = self._clock()
            self._running = _Running(lst, started, started, slack=started - sent)
            self.lists_sent += 1
            self._last_poll = started
            self._check_status(reply)
            self._report(self._running, started, done=False)
            self._set_status("Run", started)

    def _report(self, running: _Running, now: float, *, done: bool) -> None:
        """STARTED / FINISHED for the parts the list has reached by ``now`` by its timing; with
        ``done`` (the board no longer BUSY) for all of them, the last dated within the poll
        bracket."""
        parts = running.lst.parts
        run = running.lst.duration_s if done else running.elapsed(now)
        end = min(max(running.predicted_end(), running.busy_seen), now) if done else now
        while running.ends < len(parts):
            if running.starts == running.ends:
                part = parts[running.starts]
                if part.start_s > run:
                    break
                if part.first:
                    t = min(running.time_at(part.start_s), end)
                    self._emit(MarkerEventKind.STARTED, t, part.index)
                running.starts += 1
            else:
                part = parts[running.ends]
                last_of_list = running.ends == len(parts) - 1
                if not done and (last_of_list or part.end_s > run):
                    break
                if part.last:
                    t = end if last_of_list else min(running.time_at(part.end_s), end)
                    self._emit(MarkerEventKind.FINISHED, t, part.index)
                running.ends += 1

    def _report_possible_starts(self, running: _Running, stopped_by: float) -> None:
        """Once a hold stopped the list (by ``stopped_by`` at the latest): STARTED for every
        part the board may have reached, with the list begun as early as it can have
        (``slack``). Finishes stay dated by the latest start (:meth:`_report`), starts by the
        earliest: a pass is never reported finished short, nor taken for unstarted (the
        executor sends those again on resume) when the board began it."""
        parts = running.lst.parts
        # up to stopped_by, not to the hold's asking (where ``elapsed`` stops)
        run = running.run_at(stopped_by) + running.slack
        while running.starts < len(parts) and parts[running.starts].start_s <= run:
            part = parts[running.starts]
            if part.first:
                t = min(running.time_at(part.start_s) - running.slack, stopped_by)
                self._emit(MarkerEventKind.STARTED, t, part.index)
            running.starts += 1

    def _set_status(self, state: str, now: float) -> None:
        """The latest status: ``held`` (``Hold:0``) once a hold stopped the list and the beam;
        the position is the one read on connect (the board is not asked during a job)."""
        x, y = self._position_mm if self._position_mm is not None else (0.0, 0.0)
        self._mailbox.status = MarkerStatus(
            state, (x, y, 0.0), 0.0, 0.0, now, held=state == "Hold:0"
        )

    def _check_status(self, reply: Reply) -> None:
        """A reply is well formed (``parse_reply``); here it must also make sense now."""
        if reply.paused and not self._held:
            raise MarkerError(f"{self.name} reports a pause nobody asked for", self._traffic)

    def _poll(self) -> None:
        reply = self._command(Cmd.GET_LIST_STATUS)
        now = self._clock()
        with self._lock:
            self._last_poll = now
            running = self._running
            state = "Hold:0" if reply.paused else ("Run" if reply.busy else "Idle")
            if reply.paused and not self._held:
                self._held = True
                self._emit(MarkerEventKind.HOLD, now, None, state)
            elif not reply.paused and self._held:
                self._held = False
                self._emit(MarkerEventKind.RESUMED, now, None, state)
            if running is not None:
                if reply.paused and running.held_since is None:
                    running.held_since = self._hold_asked or now
                    self._report_possible_starts(running, self._hold_replied or now)
                elif not reply.paused and running.held_since is not None:
                    at = running.elapsed(running.held_since)
                    running.holds.append((at, now - running.held_since))
                    running.held_since = None
            self._set_status(state, now)
            if running is None:
                return
            if reply.busy:
                running.busy_seen = now
                # a hold on its way may have stopped the list since the reply: report only
                # what ran before it was asked
                asked = self._hold_asked
                self._report(running, now if asked is None else min(now, asked), done=False)
                late = now - running.predicted_end()
                if (
                    running.held_since is None
                    and late > self._overdue_s + 0.1 * running.lst.duration_s
                ):
                    raise MarkerError(
                        f"{self.name} still BUSY {late:.2f} s after its list (blocks "
                        f"{running.lst.parts[0].index}..{running.lst.parts[-1].index}) should "
                        "have ended (board stuck?)",
                        self._traffic,
                    )
                return
            self._report(running, now, done=True)
            self._running = None
            if self._hold_asked is not None and not self._held:
                # the list ended before the StopList reached it: nothing is on the board, so
                # the hold holds at once (as hold() does on an idle board): no list is sent
                # until resume, and the controller hears Hold:0
                self._held = True
                self._set_status("Hold:0", now)
                self._emit(MarkerEventKind.HOLD, now, None, "Hold:0")

    def _emit(self, kind: MarkerEventKind, t: float, index: int | None, detail: str = "") -> None:
        self._mailbox.post(kind, t, index, detail)

    # --- faults -----------------------------------------------------------------------------
    def _laser_off(self) -> None:
        """StopExecute, oscillator closed, port bits off: each tried even if another failed."""
        for cmd, *params in ((Cmd.STOP_EXECUTE,), (Cmd.FIBER_SET_MO, 0), (Cmd.WRITE_PORT, 0)):
            if self._device is None or self._line_dead:
                return
            try:
                self._command(cmd, *params)
            except (MarkerError, LmcProtocolError):
                continue
        self._mo_open = False

    def _fail(self, message: str) -> None:
        """The one fault path: laser off, queue dropped, FAULT event, MarkerError from now on."""
        with self._lock:
            if self._fault is not None:
                return
            self._stopping = True
            self._pending.clear()
            index = self._running.lst.index if self._running is not None else None
            self._fault = MarkerError(message, list(self._traffic))
        self._laser_off()
        with self._lock:
            self._fault = MarkerError(message, list(self._traffic))
            self._running = None
            self._emit(MarkerEventKind.FAULT, self._clock(), index, message)

    def _check_usable(self) -> None:
        if self._fault is not None:
            raise MarkerError(str(self._fault), self._fault.traffic)
        if self._info is None or self._closed:
            raise MarkerError(f"{self.name} is not connected")

    def _stop_thread(self) -> None:
        thread, self._thread = self._thread, None
        if thread is not None and thread is not threading.current_thread():
            self._closed = True
            thread.join(timeout=2.0)


def usb_marker_device(query: dict[str, str]) -> Callable[[], Any]:
    """An opener for the first LMC board matching ``serial`` or ``bus``/``address``, through
    libusb (the ``libusb-package`` wheel's copy when the system has none). Every way it can
    fail is a one-line :class:`MarkerError` that says what to do."""

    def open_board() -> Any:
        try:
            import usb.backend.libusb1
            import usb.core
            import usb.util
        except ImportError:
            raise MarkerError("pyusb is not installed: pip install pyusb libusb-package") from None
        backend = None
        try:
            import libusb_package

            backend = libusb_package.get_libusb1_backend()
        except ImportError:
            pass
        backend = backend or usb.backend.libusb1.get_backend()
        if backend is None:
            raise MarkerError(
                "no libusb backend for pyusb: pip install libusb-package "
                "(or install the system's libusb-1.0)"
            )
        from .lmc_protocol import PRODUCT_ID, VENDOR_ID

        found = list(
            usb.core.find(idVendor=VENDOR_ID, idProduct=PRODUCT_ID, find_all=True, backend=backend)
        )
        if "bus" in query:
            found = [
                d
                for d in found
                if str(d.bus) == query["bus"] and str(d.address) == query["address"]
            ]
        if not found:
            raise MarkerError(
                f"no LMC board (USB {VENDOR_ID:04x}:{PRODUCT_ID:04x}) found"
                + (f" at bus {query['bus']} address {query['address']}" if "bus" in query else "")
                + ": is it plugged in and powered? (lsusb lists it)"
            )
        for device in found:
            try:
                if "serial" in query and device.serial_number != query["serial"]:
                    continue
                if device.is_kernel_driver_active(0):
                    device.detach_kernel_driver(0)
                device.set_configuration()
                usb.util.claim_interface(device, 0)
                return device
            except NotImplementedError:
                return device
            except usb.core.USBError as e:
                if getattr(e, "errno", None) == 13 or getattr(e, "backend_error_code", 0) == -3:
                    raise MarkerError(
                        f"permission denied on USB bus {device.bus} address {device.address}: "
                        'install the udev rule from the README (SUBSYSTEM=="usb", '
                        'ATTR{idVendor}=="9588", ATTR{idProduct}=="9899", MODE="0660", '
                        'GROUP="plugdev") and replug the board'
                    ) from None
                raise MarkerError(f"cannot open the LMC board: {e}") from None
        raise MarkerError(f"no LMC board with serial {query['serial']!r} found")

    return open_board


def release_usb_device(device: Any) -> None:
    import usb.util

    usb.util.dispose_resources(device)

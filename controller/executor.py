"""The job runner: stream a validated plan to the marker with the twin, camera, guard and journal.

One loop on one thread, ticking at the twin's rate, does everything in a fixed order so there
are no races to reason about: apply operator requests; top up the marker with blocks; take the
marker's execution events (journal checkpoint, twin, log); take camera frames (registered onto
the plan's grid, judged by the guard); advance the twin to now (judged by the guard); react to
a trip. Every way out of the loop, normal or not, ends with the laser off.

Exactly once. The journal records a command as *sent* before its block is handed to the
marker, and as *done* when the marker reports it finished, so a command is never sent twice
by construction (the journal refuses it). At most ``lookahead + 1`` blocks are in flight, so
what a crash leaves uncertain is those blocks, which the device (left alone when the host
dies) runs to their end or never got. A resumed job waits out their planned time, connects,
and asks the marker how many of them ran (:meth:`Marker.executed_prefix`, the device's own
evidence: GRBL's position against the blocks' signature points, a list board's list index):
those are counted executed, the rest sent again. When the device cannot tell, they are
counted executed: skipped rather than doubled.
On a stop that the executor handles itself (SIGTERM, Ctrl-C, abort), it holds, then resets the
firmware, so the commands that had not started are known *not* executed and are sent again on
resume, and the one cut short is recorded as partial (never repeated). A shutdown ("stop":
SIGTERM, Ctrl-C) first lets the blocks already in the firmware finish, sending nothing more,
so that no pass is cut short (a crease folded short cannot be completed): at most
``lookahead + 1`` blocks, whose beam time the driver bounds by ``max_queued_laser_s``, waited
for at most their planned time plus ``HOLD_SETTLE_S`` (and never over ``MAX_STOP_DRAIN_S``);
a second stop or an abort holds at once.

Time. Execution times are machine seconds of the marker's clock (a :class:`SimClock` runs
faster than real for simulated hardware); ``fab_time`` is the job's machine time, continued
across resumes: a resumed run starts at the journal's last time plus the time spent stopped.
"""

from __future__ import annotations

import logging
import math
import threading
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from laserfold.hw.frame_checks import FrameMonitor
from laserfold.hw.interfaces import (
    CameraError,
    Frame,
    Marker,
    MarkerError,
    MarkerEventKind,
    ThermalCamera,
)
from laserfold.hw.registration import Registration
from laserfold.planner.errors import InputError
from laserfold.planner.planfile import DelayCommand, Plan, parse_plan
from laserfold.planner.profiles import Machine

from .encoders import check_connected
from .guard import Guard, Trip, watched_maximum
from .jobs import Job, JobState
from .journal import Journal, JournalFull
from .lookahead import DEFAULT_LOOKAHEAD
from .plan_motion import motion_blocks
from .twin import Twin

log = logging.getLogger("laserfold.executor")

#: extra wait for the firmware to finish what it held, beyond the planned time (s)
DRAIN_MARGIN_S = 1.0
#: the longest a shutdown waits for the blocks in the firmware to finish (wall s): under the
#: service's TimeoutStopSec=60 with the hold and the journal after it
MAX_STOP_DRAIN_S = 45.0
#: how long a hold may take to stop the motion and be reported (wall s)
HOLD_SETTLE_S = 2.0
#: beyond the braking time and two status polls: a loaded host's latency in reading them
HOLD_MARGIN_S = 0.5
#: camera frames that may wait for the twin to catch up before the oldest is compared anyway
#: (about 7 s at 8.7 frames per second: longer than any pass; a bound, not a normal case)
MAX_UNJUDGED = 64


class Control:
    """Requests to a running job from other threads (RPC, signals), taken by its loop.

    ``request`` never blocks and never touches the marker: the executor's own thread acts,
    in order, so the laser is driven from one place only.
    """

    def __init__(self, on_beat: Callable[[], None] | None = None) -> None:
        self._lock = threading.Lock()
        self._requests: list[tuple[str, str]] = []
        self._on_beat = on_beat
        self._snapshot: dict[str, Any] = {}

    def request(self, kind: str, reason: str) -> None:
        if kind not in ("pause", "resume", "abort", "stop"):
            raise ValueError(f"unknown request {kind!r}")
        with self._lock:
            self._requests.append((kind, reason))

    def take(self) -> list[tuple[str, str]]:
        with self._lock:
            taken, self._requests = self._requests, []
        return taken

    def put_back(self, requests: list[tuple[str, str]]) -> None:
        """Return taken requests to the front of the queue, to be acted on later."""
        with self._lock:
            self._requests[:0] = requests

    def beat(self, snapshot: dict[str, Any]) -> None:
        """The loop is alive; ``snapshot`` is what ``status`` shows about the job."""
        with self._lock:
            self._snapshot = snapshot
        if self._on_beat is not None:
            self._on_beat()

    def snapshot(self) -> dict[str, Any]:
        with self._lock:
            return dict(self._snapshot)


@dataclass
class RunOptions:
    #: recording path; a resumed run writes ``<stem>-run<N>.rrd`` beside it
    rrd: Path | None = None
    #: also stream the recording to this rerun gRPC proxy (controller.live_view), best effort
    live_url: str | None = None
    twin_hz: float = 10.0
    #: blocks handed to the marker beyond the one executing. 0 (stop-and-wait) keeps what a
    #: crash leaves uncertain to one block, which the firmware's position then settles; each
    #: block boundary costs up to one status poll of idle time (cooling, never heating)
    lookahead: int = DEFAULT_LOOKAHEAD
    #: after the last command, keep recording camera and twin this long (machine s) while the
    #: sheet cools with the laser off: the cooling is what pins the convection coefficient in a
    #: calibration, and the review sees how hot the part was left (0 = stop at the last command)
    watch_cooling_s: float = 20.0
    #: a guard pause ends the run (recorded interrupted, resumable) instead of waiting for an
    #: operator's resume: a foreground run has no one to ask
    pause_ends_run: bool = False
    #: called with the snapshot after every tick (progress bars)
    on_tick: Callable[[dict[str, Any]], None] | None = None
    #: device factories; default: the machine profile's URLs
    open_marker: Callable[[Machine], tuple[Marker, Callable[[], float]]] | None = None
    open_camera: (
        Callable[[Machine, Plan, Marker, Callable[[], float]], ThermalCamera | None] | None
    ) = None
    #: extra fields for the snapshot (the CLI shows the plan file)
    label: str = ""
    extra: dict[str, Any] = field(default_factory=dict)


class _Stopped(Exception):
    """The loop ends: the job reached ``state`` for ``reason``."""

    def __init__(self, state: JobState, reason: str) -> None:
        super().__init__(reason)
        self.state = state
        self.reason = reason


#: the start of a failed job's reason when the machine refused the plan before any motion
REFUSED = "refused before any motion: "


def execute_job(
    journal: Journal, job_id: int, machine: Machine, control: Control, options: RunOptions
) -> Job:
    """Run (or resume) job ``job_id`` to an end state; returns the job as the journal has it."""
    job = journal.job(job_id)
    plan = parse_plan(journal.plan_text(job_id), job.name)
    run = _Run(journal, job, plan, machine, control, options)
    return run.execute()


class _Run:
    def __init__(
        self,
        journal: Journal,
        job: Job,
        plan: Plan,
        machine: Machine,
        control: Control,
        options: RunOptions,
    ) -> None:
        self.journal, self.job, self.plan, self.machine = journal, job, plan, machine
        self.control, self.options = control, options
        self.commands = plan.commands
        self.twin = Twin(plan, dry_run=job.dry_run)
        self.guard = Guard(machine.t_limit_c, machine.guard)
        self.registration = Registration(machine.camera.reference_mm, machine.camera.reference_px)
        self.frame_monitor = FrameMonitor()
        self.marker: Marker | None = None
        #: how the last hold before a stop went (for the job's reason)
        self.stop_note = ""
        self.camera: ThermalCamera | None = None
        #: the machine clock (machine seconds); a SimClock runs time_scale times faster than real
        self.clock: Callable[[], float] | None = None
        self.time_scale = 1.0
        self.t0 = 0.0
        self.runlog: Any = None
        self.run_number = journal.next_run(job.id)
        self.fab_offset_s = 0.0
        self.started: dict[int, float] = {}
        self.in_flight: list[int] = []
        self.next_index = 0
        self.paused = False
        #: a shutdown letting the passes in the firmware finish: its reason, and the wall
        #: deadline after which it holds anyway
        self.finishing: tuple[str, float] | None = None
        self.measured_max: float | None = None
        self.measured_peak = -math.inf
        self.predicted_peak = -math.inf
        self.current: int | None = None
        self.frames = 0
        #: frames (job time, measured maximum) not yet compared with the twin: it does not yet
        #: know every pass that ran before them (see :meth:`_twin_horizon`)
        self.unjudged: deque[tuple[float, float | None]] = deque()
        #: job time of the marker's status read just before the latest events were taken: every
        #: event up to it has been booked
        self.events_known_to = -math.inf
        self.note = ""
        # one block per command for *this* machine's limits
        self.blocks = motion_blocks(plan.commands, machine, dry_run=job.dry_run)
        #: commands known executed (the journal's count, kept here to spare a query per tick)
        self.done = 0
        #: finished commands whose ``done`` the journal could not commit (a full disk): written
        #: by the fault path, or else a resume would take them for never run and repeat them
        self.unrecorded_done: list[tuple[int, float, float]] = []
        #: the disk filled up under a journal write: nothing more is sent, the events already
        #: taken from the marker are still booked (what started, what finished), then the job
        #: stops on it
        self.journal_full: JournalFull | None = None

    # --- time ----------------------------------------------------------------------------
    def fab_of(self, t: float) -> float:
        """The job time of a machine-clock timestamp (marker events, camera frames)."""
        return self.fab_offset_s + (t - self.t0)

    def fab_now(self) -> float:
        return self.fab_of(self.clock()) if self.clock is not None else self.fab_offset_s

    def sleep(self, machine_s: float) -> None:
        if machine_s > 0:
            time.sleep(machine_s / self.time_scale)

    # --- the run -------------------------------------------------------------------------
    def execute(self) -> Job:
        try:
            uncertain = self._drain_wait()
            self._open_devices()
            self._reconcile(uncertain)
            self._replay_history()
            self._transition(JobState.RUNNING, self._start_reason() + self.note)
            self._log_event(f"job {self.job.id}: {self._start_reason()}{self.note}")
            self.guard.reset(self.fab_now())
            self._cool_down("before the first command of this run")
            self._loop()
        except _Stopped as stop:
            self._end(stop.state, stop.reason)
        except (MarkerError, CameraError) as e:
            self._fail_uncertain()
            self._end(JobState.FAILED, str(e))
        except JournalFull as e:
            # the host's disk, not the job: hold and record it (the journal freed its reserve
            # for this), resumable once there is room again
            self._end(JobState.INTERRUPTED, str(e))
        except InputError as e:
            # the machine cannot run this plan (found at connect): nothing was sent
            self._laser_off()
            self._end(JobState.FAILED, REFUSED + str(e))
        except BaseException as e:
            self._laser_off()
            self._fail_uncertain()
            self._end(JobState.FAILED, f"internal error: {type(e).__name__}: {e}")
            if not isinstance(e, Exception):
                raise
        return self.journal.job(self.job.id)

    def _start_reason(self) -> str:
        done = self.next_index
        dry = " (dry run)" if self.job.dry_run else ""
        if done == 0:
            return f"started{dry}"
        return f"resumed at command {done} of {len(self.commands)}{dry}"

    def _drain_wait(self) -> list[int]:
        """Commands sent but not done were in the firmware when the previous process died;
        GRBL finishes what it received on its own. Wait out at least their planned time since
        the last record before connecting (connecting resets the firmware). Returns them."""
        records = self.journal.executed(self.job.id)
        uncertain = [r.index for r in records if r.status == "sent"]
        if uncertain:
            last_wall = max(r.sent_s for r in records)
            planned = sum(self.commands[i].duration_s for i in uncertain)
            wait = planned + DRAIN_MARGIN_S - (time.time() - last_wall)
            if wait > 0:
                time.sleep(wait)
        return uncertain

    def _reconcile(self, uncertain: list[int]) -> None:
        """Decide which uncertain commands the device executed: the marker's own answer."""
        if not uncertain:
            return
        assert self.marker is not None
        done = [r.index for r in self.journal.executed(self.job.id) if r.status != "sent"]
        last_done = max((i for i in done if i < uncertain[0]), default=None)
        before = self.blocks[last_done] if last_done is not None else None
        ran = self.marker.executed_prefix([self.blocks[i] for i in uncertain], before)
        self.journal.assume_executed(self.job.id, uncertain[: ran.count])
        self.journal.unsend(self.job.id, uncertain[ran.count :])
        self.note = (
            f"; of {len(uncertain)} command(s) in flight at the stop, {ran.count} had run "
            f"({ran.evidence})"
        )
        log.warning("job %d%s", self.job.id, self.note)

    def _replay_history(self) -> None:
        """Rebuild the twin from what the journal says was executed, at its machine times,
        then let it cool for the time the job was stopped; the job's time continues there."""
        records = self.journal.executed(self.job.id)
        if not records:
            return
        t_end = 0.0
        for r in records:
            cmd = self.commands[r.index]
            start = r.started_fab_s if r.started_fab_s is not None else t_end
            finish = r.finished_fab_s if r.finished_fab_s is not None else start + cmd.duration_s
            self.twin.execute(cmd, start, finish)
            t_end = max(t_end, finish, self.twin.t_s)
        self.next_index = 1 + max(r.index for r in records)
        self.done = len(records)
        stopped_wall = max(time.time() - max(r.sent_s for r in records), 0.0)
        self.fab_offset_s = t_end + stopped_wall * self.time_scale
        self.twin.cool_to(self.fab_offset_s)

    def _open_devices(self) -> None:
        opener = self.options.open_marker or _default_marker
        self.marker, self.clock = opener(self.machine)
        self.time_scale = float(getattr(self.clock, "time_scale", 1.0))
        self.t0 = self.clock()
        # a resumed job may find the alarm lock our own reset left (ALARM:3); every pass
        # starts with an absolute move, so the lost position does not matter to a galvo
        info = self.marker.connect(unlock_alarm=bool(self.journal.executed(self.job.id)))
        check_connected(self.marker.kind, self.plan, info)
        camera_opener = self.options.open_camera or _default_camera
        self.camera = camera_opener(self.machine, self.plan, self.marker, self.clock)
        if self.camera is not None:
            self.camera.open()
        if self.options.rrd is not None:
            self._open_runlog(self.options.rrd)

    def _open_runlog(self, path: Path) -> None:
        from .runlog import RunLog

        if self.run_number > 0:
            path = path.with_name(f"{path.stem}-run{self.run_number}{path.suffix}")
        self.runlog = RunLog(
            path,
            job_id=f"{self.job.id}-{self.run_number}",
            plan=self.plan,
            dry_run=self.job.dry_run,
            live_url=self.options.live_url,
        )
        self.journal.set_rrd(self.job.id, str(path))

    # --- the loop ------------------------------------------------------------------------
    def _loop(self) -> None:
        """Marker events are handled the moment they arrive (a finished block is replaced at
        once, so the firmware idles as little as possible); camera, twin, guard and progress
        run at the twin's rate in wall time."""
        assert self.marker is not None
        period = 1.0 / self.options.twin_hz
        next_tick = time.monotonic()
        while self.next_index < len(self.commands) or self.in_flight:
            self._requests()
            if self.finishing is not None:
                self._finished_yet()
            self._top_up()
            wait = max(next_tick - time.monotonic(), 0.0)
            status = self.marker.status()
            self._marker_events(self.marker.events(timeout_s=wait))
            if status is not None:
                self.events_known_to = self.fab_of(status.time_s)
            if self.journal_full is not None:
                raise self.journal_full
            if time.monotonic() >= next_tick:
                next_tick = max(next_tick + period, time.monotonic())
                self._camera_frames()
                self._twin_tick()
                trip = self.guard.trip
                if trip is not None and not self.paused:
                    self._react(trip)
                self._beat()
        self._watch_cooling()
        self._end(
            JobState.COMPLETED,
            "all commands executed" + (" (dry run)" if self.job.dry_run else ""),
        )

    def _watch_cooling(self) -> None:
        """Every command ran: record the sheet cooling for ``watch_cooling_s`` (camera and twin
        only; the laser stays off). A stop or abort asked now ends the watch, not the job."""
        if self.camera is None or self.runlog is None or self.options.watch_cooling_s <= 0:
            return
        self._log_event(
            f"all commands executed; watching the sheet cool for {self.options.watch_cooling_s:g} s"
        )
        period = 1.0 / self.options.twin_hz
        end = self.fab_now() + self.options.watch_cooling_s
        while self.fab_now() < end:
            if any(kind in ("stop", "abort") for kind, _ in self.control.take()):
                self._log_event("cooling watch ended early on request", "WARN")
                return
            time.sleep(period)
            self._camera_frames()
            self._twin_tick()
            self._beat()

    def _top_up(self, done: tuple[int, float, float] | None = None) -> None:
        """Hand the marker the next block(s), journalled as sent first, in the same commit as
        the block that just finished (``done``) when there is one."""
        assert self.marker is not None
        sending = not self.paused and self.finishing is None and self.journal_full is None
        room = self.options.lookahead + 1 - len(self.in_flight) if sending else 0
        indices = list(
            range(self.next_index, min(self.next_index + max(room, 0), len(self.blocks)))
        )
        if done is None and not indices:
            return
        try:
            self.journal.record(self.job.id, done=done, sent=indices, run=self.run_number)
        except JournalFull as e:
            # nothing of ``indices`` was recorded, so none of it is sent; the finish is kept
            # for _record_unrecorded; the loop stops on the fault once this batch of events
            # is booked (raising here would lose the rest of it: passes that ran would look
            # unstarted, be unsent, and run again on resume)
            if done is not None:
                self.unrecorded_done.append(done)
            if self.journal_full is None:
                self.journal_full = e
            return
        for index in indices:
            self.marker.submit(self.blocks[index])
            self.in_flight.append(index)
            self.next_index += 1

    def _marker_events(self, events: list) -> None:
        for ev in events:
            t = self.fab_of(ev.time_s)
            if ev.kind is MarkerEventKind.FAULT:
                raise MarkerError(f"marker fault: {ev.detail}")
            if ev.index is None or ev.index not in self.in_flight:
                if ev.kind in (MarkerEventKind.HOLD, MarkerEventKind.RESUMED):
                    self._log_event(f"{ev.kind.value} {ev.detail}".strip(), "WARN")
                continue
            cmd = self.commands[ev.index]
            if ev.kind is MarkerEventKind.STARTED:
                self.started[ev.index] = t
                self.current = ev.index
                self._set_time(t, ev.index)
                self._log_event(f"start {_describe(cmd)}")
            elif ev.kind is MarkerEventKind.FINISHED:
                start = self.started.pop(ev.index, t)
                self.twin.execute(cmd, start, t)
                self.in_flight.remove(ev.index)
                self.done += 1
                self._top_up(done=(ev.index, start, t))
                self._set_time(t, ev.index)
                if self.runlog is not None:
                    self.runlog.pass_done(cmd)
                self._log_event(f"end {_describe(cmd)}")

    def _camera_frames(self) -> None:
        if self.camera is None:
            return
        while True:
            frame = self.camera.read(timeout_s=0.0)
            if frame is None:
                break
            self._frame(frame)
        if not self.paused:  # before the comparisons: their time is not the camera's silence
            self.guard.camera_alive(self.fab_now())
        self._judge_frames()

    def _twin_horizon(self) -> float:
        """The job time up to which the twin knows everything that ran: the marker's events
        are booked up to its last status read before them, and a pass under way is in the
        twin only once it finished. Nothing in flight: everything is known."""
        if not self.in_flight:
            return math.inf
        underway = [
            t for i, t in self.started.items() if not isinstance(self.commands[i], DelayCommand)
        ]
        return min([self.events_known_to, *underway])

    def _judge_frames(self) -> None:
        """Compare the frames the twin has caught up with (a host that lags the machine books
        passes late, and a frame compared before would read the lag as a model that no longer
        fits). Past ``MAX_UNJUDGED`` waiting frames the oldest is compared anyway."""
        horizon = self._twin_horizon()
        while self.unjudged and (
            self.unjudged[0][0] <= horizon or len(self.unjudged) > MAX_UNJUDGED
        ):
            t, measured = self.unjudged.popleft()
            self.guard.compare(measured, self.twin.guarded_max_c_at(t), t)

    def _frame(self, frame: Frame) -> None:
        check = self.frame_monitor.check(frame)
        if check.frozen or check.out_of_order:
            # a stale image says nothing about the sheet now: it does not keep the guard's
            # camera timeout from running out
            if check.repeats == self.frame_monitor.frozen_after or check.out_of_order:
                why = "frozen" if check.frozen else "out of order"
                self._log_event(f"camera frame {frame.index} {why}: ignored", "WARN")
            return
        spec = self.plan.thermal
        grid, mask = self.registration.sample_to_grid(
            frame, spec.origin_mm, spec.cell_mm, spec.shape
        )
        on_sheet = mask & self.twin.sheet_mask
        # saturated pixels are invalid but certainly hot: the guard counts them at the
        # saturation level unless they fall only on scrap it ignores
        saturation_c = self.machine.camera.saturation_c
        hot = (frame.celsius >= saturation_c).ravel()
        saturated, elsewhere = None, False
        if hot.any():
            matrix = self.registration.sampler(
                frame.celsius.shape, spec.origin_mm, spec.cell_mm, spec.shape
            ).matrix
            saturated = (matrix @ hot.astype(np.float32) > 0).reshape(spec.shape)
            elsewhere = bool((hot & (np.asarray(matrix.sum(axis=0)).ravel() == 0)).any())
        measured = watched_maximum(
            grid, on_sheet, self.twin.guarded_mask, saturated, elsewhere, saturation_c
        )
        t = self.fab_of(frame.timestamp_s)
        self.frames += 1
        self.measured_max = measured
        if measured is not None:
            self.measured_peak = max(self.measured_peak, measured)
        self.guard.measured(measured, t)
        self.unjudged.append((t, measured))
        if self.runlog is not None:
            self._set_time(t)
            self.runlog.measured(
                np.where(on_sheet, grid, np.nan), measured if measured is not None else math.nan
            )
            self.runlog.camera_frame(np.where(frame.valid, frame.celsius, np.nan))

    def _twin_tick(self) -> None:
        t = self.fab_now()
        field_now = self.twin.field_at(t)
        predicted = self.twin.guarded_max_c_at(t)
        self.predicted_peak = max(self.predicted_peak, predicted)
        self.guard.predicted(predicted, t)
        if self.runlog is not None:
            self._set_time(t)
            self.runlog.predicted(np.where(self.twin.sheet_mask, field_now, np.nan), predicted)

    # --- reactions -----------------------------------------------------------------------
    def _react(self, trip: Trip) -> None:
        """The guard tripped: hold (laser off) at once, then pause or abort."""
        self._hold()
        self._log_event(f"hold: guard: {trip.reason}", "ERROR")
        if trip.action == "abort":
            raise _Stopped(JobState.ABORTED, f"guard: {trip.reason}")
        self._pause(f"guard: {trip.reason}")
        if self.options.pause_ends_run:
            raise _Stopped(JobState.INTERRUPTED, f"guard: {trip.reason}")

    def _requests(self) -> None:
        for kind, reason in self.control.take():
            if kind == "pause" and not self.paused:
                self._hold()
                self._log_event(f"hold: {reason}", "WARN")
                self._pause(reason)
            elif kind == "resume" and self.paused:
                self._resume(reason)
            elif kind == "abort":
                raise _Stopped(JobState.ABORTED, reason)
            elif kind == "stop":
                self._finish_then_stop(reason)

    def _finish_then_stop(self, reason: str) -> None:
        """A shutdown: send nothing more and let every block in the firmware end (holding
        between two of them would race the firmware into the next one); a second stop, a pause,
        or no pass in flight stops at once."""
        lit = [i for i in self.in_flight if not isinstance(self.commands[i], DelayCommand)]
        if self.finishing is not None or self.paused or not lit:
            raise _Stopped(JobState.INTERRUPTED, reason)
        planned = sum(self.commands[i].duration_s for i in self.in_flight)
        wait_s = min(planned / self.time_scale + HOLD_SETTLE_S, MAX_STOP_DRAIN_S)
        self.finishing = (reason, time.monotonic() + wait_s)
        note = f"stop: letting the {len(self.in_flight)} block(s) in the marker finish ({reason})"
        log.info("job %d: %s", self.job.id, note)
        self._log_event(note)

    def _finished_yet(self) -> None:
        """Stop once the blocks in flight have ended (or time is up: the one running is then
        cut short, as any hold cuts it)."""
        assert self.finishing is not None
        reason, deadline = self.finishing
        if not self.in_flight or time.monotonic() > deadline:
            raise _Stopped(JobState.INTERRUPTED, reason)

    def _pause(self, reason: str) -> None:
        self.paused = True
        self._transition(JobState.PAUSED, reason)

    def _resume(self, reason: str) -> None:
        """Cool down as the twin says, then release the hold."""
        assert self.marker is not None
        self._cool_down("after the pause")
        self.guard.reset(self.fab_now())
        self.unjudged.clear()  # frames of the pause are not the resumed job's
        self.marker.resume()
        self.paused = False
        self._transition(JobState.RUNNING, reason)
        self._log_event(f"resume: {reason}")

    def _cool_down(self, why: str) -> None:
        """Wait (laser off, requests honoured) until the twin allows the next command."""
        if self.next_index >= len(self.commands):
            return
        nxt = self.commands[self.next_index]
        wait = self.twin.wait_before(nxt, self.fab_now())
        if wait <= 0:
            return
        if not math.isfinite(wait):
            raise _Stopped(
                JobState.FAILED,
                f"command {nxt.index} would take the sheet over T_u = "
                f"{self.plan.machine.t_upper_c:g} °C even from a cold sheet",
            )
        self._log_event(
            f"cool-down {wait:.1f} s {why} (twin: {self.twin.max_c_at(self.fab_now()):.1f} °C)"
        )
        end = self.fab_now() + wait
        while self.fab_now() < end:
            requests = self.control.take()
            # pause and resume wait for the loop: the laser is off during a cool-down anyway
            self.control.put_back([r for r in requests if r[0] in ("pause", "resume")])
            for kind, reason in requests:
                if kind in ("abort", "stop"):
                    raise _Stopped(
                        JobState.ABORTED if kind == "abort" else JobState.INTERRUPTED, reason
                    )
            self._twin_tick()
            self._beat()
            self.sleep(min(self.time_scale / self.options.twin_hz, end - self.fab_now()))

    def _hold(self) -> None:
        """Feed hold: under M4 the beam goes out as motion stops. A marker that already
        faulted has reset itself (laser off), so there is nothing left to hold."""
        if self.marker is not None:
            try:
                self.marker.hold()
            except MarkerError:
                pass

    def _hold_settled(self) -> bool:
        """Hold, then wait until the marker reports the motion stopped (``Hold:0``) and has
        dated what ran before it, so that what is in flight afterwards is known started or
        not. False when it did not settle in time (a loaded host, a fault): then nothing is
        known. How the stop went is left in ``stop_note`` for the job's reason.

        The wait is bounded by the braking the device reports (``Marker.hold_stop_s``: GRBL
        from the reported speed at the slower of ``$120``/``$121``), plus two status polls. A
        reset while it still brakes (``Hold:1``) would leave the firmware in ALARM:3 with its
        position lost; once stopped a reset costs nothing, and it is still needed to drop what
        the firmware holds queued.
        """
        self._hold()
        self.stop_note = ""
        if self.marker is None or not self.in_flight:
            return True
        asked = self.clock() if self.clock is not None else 0.0
        bound = self._braking_bound_s()
        deadline = time.monotonic() + bound
        while time.monotonic() < deadline:
            try:
                self._marker_events(self.marker.events(timeout_s=0.02))
            except MarkerError:
                return False
            status = self.marker.status()
            if status is not None and status.time_s > asked and status.held:
                self._marker_events(self.marker.events(timeout_s=0.0))
                self.stop_note = (
                    "; held to a stop (Hold:0), then reset to drop the queue (position kept)"
                )
                return True
        log.warning(
            "job %d: no Hold:0 within %.1f s; resetting while it brakes", self.job.id, bound
        )
        self.stop_note = (
            f"; the hold did not stop the machine within {bound:.1f} s: reset while braking "
            "(ALARM:3, position lost)"
        )
        return False

    def _braking_bound_s(self) -> float:
        """Wall seconds a hold may take to stop the machine (see :meth:`_hold_settled`): the
        device's own braking time from the reported speed plus two status polls, or the fixed
        bound when the device does not say."""
        if self.marker is None or (status := self.marker.status()) is None:
            return HOLD_SETTLE_S
        braking = self.marker.hold_stop_s(status.feed_mm_s)
        if braking is None:
            return HOLD_SETTLE_S
        polls = 2.0 / self.machine.marker.status_hz
        return braking / self.time_scale + polls + HOLD_MARGIN_S

    def _laser_off(self) -> None:
        """The one path to a safe state: reset the firmware (laser off), then let go of it."""
        if self.marker is not None:
            try:
                self.marker.emergency_stop()
            except MarkerError:
                log.exception("job %d: emergency stop failed", self.job.id)
            finally:
                self.marker.shutdown()

    def _settle_stopped(self) -> str:
        """After a reset we caused: unstarted commands were not executed, the started one
        is partial (counted, never repeated). Returns a note for the reason."""
        not_started = [i for i in self.in_flight if i not in self.started]
        partial = [i for i in self.in_flight if i in self.started]
        self.journal.unsend(self.job.id, not_started)
        self.journal.mark_partial(self.job.id, partial)
        self.in_flight = []
        return f"; command {partial[0]} cut short" if partial else ""

    def _record_unrecorded(self) -> str:
        """Commit the finishes a full disk refused, now that the journal freed its reserve for
        the fault path. What still does not fit stays ``sent`` (uncertain: the resume asks the
        marker, and a marker that cannot tell counts it executed). Returns a note for the
        reason when some could not be written."""
        while self.unrecorded_done:
            try:
                self.journal.record(self.job.id, done=self.unrecorded_done[0])
            except JournalFull:
                left = len(self.unrecorded_done)
                self.unrecorded_done = []
                return f"; {left} finished command(s) could not be journalled: left uncertain"
            self.unrecorded_done.pop(0)
        return ""

    def _fail_uncertain(self) -> None:
        """A fault: what the firmware did with the commands in flight is unknown; they stay
        recorded as sent (uncertain) and a failed job is never resumed."""
        self.in_flight = []

    def _end(self, state: JobState, reason: str) -> None:
        if state in (JobState.INTERRUPTED, JobState.ABORTED):
            self.paused = True
            settled = self._hold_settled()
            self._laser_off()
            reason += self.stop_note
            reason += self._record_unrecorded()
            if settled:
                reason += self._settle_stopped()
            else:
                # a block not yet seen starting may have run: unsending it could run it twice,
                # so the blocks in flight stay uncertain, for the resume to ask the marker
                reason += f"; {len(self.in_flight)} command(s) in flight left uncertain"
                self.in_flight = []
        elif state is JobState.FAILED:
            self._laser_off()
        elif self.marker is not None:
            self.marker.shutdown()
        if self.camera is not None:
            self.camera.close()
        job = self.journal.job(self.job.id)
        if not job.state.finished and job.state is not state:
            self._transition(state, reason)
        self._log_event(
            f"job {state.value}: {reason}", "INFO" if state is JobState.COMPLETED else "ERROR"
        )
        if self.runlog is not None:
            self.runlog.close(state, reason)
        self._beat()

    # --- bookkeeping ---------------------------------------------------------------------
    def _transition(self, state: JobState, reason: str) -> None:
        self.job = self.journal.set_state(self.job.id, state, reason)

    def _set_time(self, t: float, command: int | None = None) -> None:
        if self.runlog is not None:
            self.runlog.set_time(max(t, 0.0), command)

    def _log_event(self, text: str, level: str = "INFO") -> None:
        if self.runlog is not None:
            self.runlog.event(text, level)

    def _beat(self) -> None:
        snap = {
            "job": self.job.id,
            "state": self.job.state.value,
            "command": self.current,
            "done": self.done,
            "commands": len(self.commands),
            "fab_time_s": self.fab_now(),
            "planned_s": self.plan.summary.fabrication_time_s,
            "predicted_max_c": self.twin.max_c_at(self.fab_now()),
            "measured_max_c": self.measured_max,
            "predicted_peak_c": self.predicted_peak if math.isfinite(self.predicted_peak) else None,
            "measured_peak_c": self.measured_peak if math.isfinite(self.measured_peak) else None,
            "camera": self.frame_monitor.summary(),
        }
        self.control.beat(snap)
        if self.options.on_tick is not None:
            self.options.on_tick(snap)


def _describe(cmd: Any) -> str:
    if cmd.op == "delay":
        return f"#{cmd.index} delay {cmd.seconds:.2f} s"
    what = f"crease {cmd.crease}" if cmd.op == "fold" else f"cut {cmd.cut}"
    return f"#{cmd.index} {cmd.op} {what} {cmd.power_w:g} W"


def _default_marker(machine: Machine) -> tuple[Marker, Callable[[], float]]:
    from .marker_urls import open_marker

    return open_marker(machine.marker.url, machine)


def _default_camera(
    machine: Machine, plan: Plan, marker: Marker, clock: Callable[[], float]
) -> ThermalCamera | None:
    """The machine profile's camera; a simulated one watches a world over the plan's sheet,
    heated by what the simulated marker executes, stamped with the marker's clock."""
    from .camera_urls import open_camera

    spec = plan.thermal
    size = (spec.shape[1] * spec.cell_mm, spec.shape[0] * spec.cell_mm)
    camera = open_camera(
        machine.camera.url,
        machine,
        clock=clock,
        material=plan.material,
        sheet_mm=(spec.origin_mm, size),
    )
    world = getattr(camera, "world", None)
    device = getattr(marker, "device", None)
    if world is not None and device is not None:
        device.add_listener(world.on_record)
    return camera

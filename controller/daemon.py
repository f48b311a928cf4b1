"""``laserfold serve``: one process per laser, running one job at a time from a queue.

Threads: the main thread owns signals and the systemd watchdog; one worker thread runs jobs
through the executor; the RPC server answers clients on its own threads. Everything the
threads share goes through the journal (which serialises writes) or through the running job's
:class:`~laserfold.controller.executor.Control`.

Start-up: every job the journal finds running or paused is marked ``interrupted`` (its process
died); nothing is sent to the laser until an operator resumes it. SIGTERM or SIGINT: the
running job holds (laser off) and is recorded ``interrupted``, then the process exits 0.

Live view (``live_port`` in the config): the daemon owns one rerun web viewer and proxy
(:mod:`~laserfold.controller.live_view`), started with it (a busy port stops the start-up,
exit 2) and stopped with it, so a browser tab stays valid from job to job; every job streams
its recording there as well as to its file. If the viewer dies it is started again for the
next job, and a job whose viewer cannot start runs without it.

systemd: with ``NOTIFY_SOCKET`` set the daemon reports ``READY=1`` once the socket is up,
``STATUS=`` on every job change and ``STOPPING=1`` at shutdown; with ``WATCHDOG_USEC`` it pings
``WATCHDOG=1`` only while the worker's heartbeat is fresh, so a hung executor gets the process
restarted (and its job then shows up as interrupted). Logs go to stderr with the journald
``<N>`` priority prefix, through a queue so that a slow reader never stalls the laser loop.
"""

from __future__ import annotations

import logging
import logging.handlers
import os
import queue
import signal
import socket
import sys
import threading
import time
from typing import Any

from laserfold.planner.errors import InputError

from .config import DaemonConfig
from .executor import Control, RunOptions, execute_job
from .jobs import JobState, TransitionError
from .journal import Journal, JournalError, StateLock, check_free_space
from .live_view import LiveView
from .rpc import BAD_INPUT, CONFLICT, NOT_FOUND, Peer, RpcFault, RpcServer
from .validate import validate_plan_text

log = logging.getLogger("laserfold.daemon")

#: syslog priorities journald reads from a ``<N>`` line prefix
_PRIORITY = {
    logging.CRITICAL: 2,
    logging.ERROR: 3,
    logging.WARNING: 4,
    logging.INFO: 6,
    logging.DEBUG: 7,
}


class JournaldFormatter(logging.Formatter):
    def format(self, record: logging.LogRecord) -> str:
        level = max((lv for lv in _PRIORITY if lv <= record.levelno), default=logging.DEBUG)
        text = super().format(record)
        # every line of a multi-line message (a traceback) keeps its priority
        return "\n".join(f"<{_PRIORITY[level]}>{line}" for line in text.splitlines())


def under_journald(stream: Any = None) -> bool:
    """Whether ``stream`` (stderr) is connected to journald: systemd then names that very
    stream in ``$JOURNAL_STREAM`` (``device:inode``). A terminal or a file is not."""
    expected = os.environ.get("JOURNAL_STREAM", "")
    try:
        st = os.fstat((stream or sys.stderr).fileno())
    except (OSError, ValueError, AttributeError):
        return False
    return expected == f"{st.st_dev}:{st.st_ino}"


def log_formatter(stream: Any = None) -> logging.Formatter:
    """journald's ``<N>`` priority prefixes under systemd; elsewhere time and level in words."""
    if under_journald(stream):
        return JournaldFormatter("%(name)s: %(message)s")
    return logging.Formatter("%(asctime)s %(levelname)s %(name)s: %(message)s")


def setup_logging() -> logging.handlers.QueueListener:
    """Route ``laserfold.*`` logs to stderr (journald prefixes under systemd), via a queue."""
    handler = logging.StreamHandler(sys.stderr)
    handler.setFormatter(log_formatter(sys.stderr))
    q: queue.Queue[logging.LogRecord] = queue.Queue()
    listener = logging.handlers.QueueListener(q, handler)
    root = logging.getLogger("laserfold")
    root.handlers[:] = [logging.handlers.QueueHandler(q)]
    root.setLevel(logging.INFO)
    root.propagate = False
    listener.start()
    return listener


def sd_notify(message: str) -> bool:
    """Send ``message`` to systemd's notify socket when there is one (else do nothing)."""
    address = os.environ.get("NOTIFY_SOCKET")
    if not address:
        return False
    if address.startswith("@"):
        address = "\0" + address[1:]
    with socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM) as s:
        try:
            s.sendto(message.encode(), address)
        except OSError:
            return False
    return True


class Daemon:
    def __init__(self, config: DaemonConfig) -> None:
        self.config = config
        self.machine = config.machine()
        # before the journal: a second daemon must not mark the first one's job interrupted
        self.lock = StateLock(config.state_dir, "laserfold serve")
        config.runs_dir.mkdir(exist_ok=True)
        self.journal = Journal(config.journal_path)
        for job in self.journal.recover():
            log.warning("job %d interrupted: %s", job.id, job.reason)
        self._wake = threading.Condition()
        self._validating = threading.Lock()
        self._stopping = threading.Event()
        self._current: tuple[int, Control] | None = None
        self._heartbeat = time.monotonic()
        self._worker = threading.Thread(target=self._work, name="job-worker", daemon=True)
        self.server = RpcServer(config.socket, self._methods(), group_gid=config.socket_gid())
        self.live = None if config.live_port is None else LiveView(config.live_port)

    # --- the API (JSON-RPC methods) ------------------------------------------------------
    def _methods(self) -> dict[str, Any]:
        return {
            "submit": self.rpc_submit,
            "status": self.rpc_status,
            "pause": self.rpc_pause,
            "resume": self.rpc_resume,
            "abort": self.rpc_abort,
            "jobs": self.rpc_jobs,
        }

    def rpc_submit(self, params: dict[str, Any], peer: Peer) -> dict[str, Any]:
        plan_text, name = params.get("plan"), params.get("name", "plan")
        dry_run = params.get("dry_run", False)
        if not isinstance(plan_text, str) or not isinstance(name, str):
            raise RpcFault(BAD_INPUT, "submit needs 'plan' (the plan file's text) and a 'name'")
        if not isinstance(dry_run, bool):
            raise RpcFault(BAD_INPUT, "dry_run must be true or false")
        try:
            # one plan at a time: a parsed plan and its replay take memory a parallel flood of
            # submissions would multiply
            with self._validating:
                plan = validate_plan_text(plan_text, name, self.machine)
            check_free_space(self.config.state_dir, len(plan_text.encode()), len(plan.commands))
        except InputError as e:
            raise RpcFault(BAD_INPUT, str(e)) from None
        job = self.journal.create_job(
            name, plan_text, len(plan.commands), dry_run=dry_run, submitted_by=peer.uid
        )
        log.info("job %d submitted by uid %d (pid %d): %s", job.id, peer.uid, peer.pid, name)
        self._kick()
        return job.to_json()

    def rpc_status(self, params: dict[str, Any], peer: Peer) -> dict[str, Any]:
        current = self._current
        out: dict[str, Any] = {
            "running": None if current is None else current[0],
            "queued": [j.id for j in self.journal.jobs((JobState.QUEUED,))],
            "machine": self.machine.name,
        }
        if self.live is not None:
            out["live_url"] = self.live.web_url
        if "job" in params:
            out["job"] = self._job(params).to_json()
        elif current is not None:
            out["job"] = self.journal.job(current[0]).to_json()
        if current is not None:
            out["progress"] = current[1].snapshot()
        return out

    def rpc_jobs(self, params: dict[str, Any], peer: Peer) -> dict[str, Any]:
        return {"jobs": [j.to_json() for j in self.journal.jobs()]}

    def rpc_pause(self, params: dict[str, Any], peer: Peer) -> dict[str, Any]:
        job = self._job(params)
        control = self._control_of(job.id)
        if control is None or job.state is not JobState.RUNNING:
            raise RpcFault(CONFLICT, f"job {job.id} is {job.state.value}, not running")
        control.request("pause", f"paused by uid {peer.uid}")
        log.info("job %d: pause requested by uid %d (pid %d)", job.id, peer.uid, peer.pid)
        return self.journal.job(job.id).to_json()

    def rpc_resume(self, params: dict[str, Any], peer: Peer) -> dict[str, Any]:
        job = self._job(params)
        reason = f"resumed by uid {peer.uid}"
        log.info("job %d: resume requested by uid %d (pid %d)", job.id, peer.uid, peer.pid)
        control = self._control_of(job.id)
        if job.state is JobState.PAUSED and control is not None:
            control.request("resume", reason)
        elif job.state is JobState.INTERRUPTED:
            self._transition(job.id, JobState.QUEUED, reason)
            self._kick()
        else:
            raise RpcFault(CONFLICT, f"job {job.id} is {job.state.value}: nothing to resume")
        return self.journal.job(job.id).to_json()

    def rpc_abort(self, params: dict[str, Any], peer: Peer) -> dict[str, Any]:
        job = self._job(params)
        reason = f"aborted by uid {peer.uid}"
        log.info("job %d: abort requested by uid %d (pid %d)", job.id, peer.uid, peer.pid)
        control = self._control_of(job.id)
        if control is not None:
            control.request("abort", reason)
        elif job.state.abortable:
            self._transition(job.id, JobState.ABORTED, reason)
        else:
            raise RpcFault(CONFLICT, f"job {job.id} is already {job.state.value}")
        return self.journal.job(job.id).to_json()

    def _job(self, params: dict[str, Any]):  # noqa: ANN202 - a Job
        job_id = params.get("job")
        if isinstance(job_id, bool) or not isinstance(job_id, int):
            raise RpcFault(BAD_INPUT, "'job' must be a job number")
        try:
            return self.journal.job(job_id)
        except JournalError as e:
            raise RpcFault(NOT_FOUND, str(e)) from None

    def _transition(self, job_id: int, state: JobState, reason: str) -> None:
        try:
            self.journal.set_state(job_id, state, reason)
        except TransitionError as e:
            raise RpcFault(CONFLICT, f"job {job_id}: {e}") from None

    def _control_of(self, job_id: int) -> Control | None:
        current = self._current
        return current[1] if current is not None and current[0] == job_id else None

    # --- the worker ----------------------------------------------------------------------
    def _kick(self) -> None:
        with self._wake:
            self._wake.notify_all()

    def _next_job(self) -> int | None:
        queued = self.journal.jobs((JobState.QUEUED,))
        return queued[0].id if queued else None

    def _work(self) -> None:
        while not self._stopping.is_set():
            self._heartbeat = time.monotonic()
            job_id = self._next_job()
            if job_id is None:
                with self._wake:
                    self._wake.wait(0.5)
                continue
            control = Control(on_beat=self._beat)
            self._current = (job_id, control)
            sd_notify(f"STATUS=running job {job_id}")
            try:
                rrd = self.config.runs_dir / f"job-{job_id}.rrd" if self.config.record else None
                live_url = None
                if rrd is not None and self.live is not None and self.live.ensure_running():
                    live_url = self.live.grpc_url
                options = RunOptions(
                    rrd=rrd,
                    live_url=live_url,
                    twin_hz=self.config.twin_hz,
                    lookahead=self.config.lookahead,
                )
                final = execute_job(self.journal, job_id, self.machine, control, options)
                log.info("job %d ended %s: %s", job_id, final.state.value, final.reason)
            except Exception:
                log.exception("job %d: executor failed", job_id)
                job = self.journal.job(job_id)
                if not job.state.finished:
                    self.journal.set_state(job_id, JobState.FAILED, "internal error (see log)")
            finally:
                self._current = None
                sd_notify("STATUS=idle")

    def _beat(self) -> None:
        self._heartbeat = time.monotonic()

    # --- the process ---------------------------------------------------------------------
    def stop(self, reason: str) -> None:
        """Hold the running job (laser off), record it interrupted, and end the loop."""
        self._stopping.set()
        current = self._current
        if current is not None:
            current[1].request("stop", reason)
        self._kick()

    def serve(self) -> None:
        """Run until SIGTERM/SIGINT; returns after the running job is safely held."""
        for sig in (signal.SIGTERM, signal.SIGINT):
            signal.signal(sig, lambda s, f: self.stop(f"daemon stopped ({signal.Signals(s).name})"))
        if self.live is not None:
            try:
                self.live.start()
            except InputError:
                self.server.close()
                self.journal.close()
                self.lock.release()
                raise
            for line in self.live.announcement().splitlines():
                log.info("%s", line.strip())
        try:
            self._serve()
        finally:
            if self.live is not None:
                self.live.stop()

    def _serve(self) -> None:
        self.server.start()
        self._worker.start()
        sd_notify("READY=1\nSTATUS=idle")
        log.info("serving on %s (machine %s)", self.config.socket, self.machine.name)
        watchdog_s = int(os.environ.get("WATCHDOG_USEC", "0")) / 1e6
        while not self._stopping.is_set():
            self._stopping.wait(watchdog_s / 2 if watchdog_s else 1.0)
            # a job loop that stopped beating is hung: let systemd's watchdog restart us
            if watchdog_s and time.monotonic() - self._heartbeat < watchdog_s / 2:
                sd_notify("WATCHDOG=1")
        sd_notify("STOPPING=1")
        self._worker.join()
        self.server.close()
        self.journal.close()
        self.lock.release()
        log.info("stopped")

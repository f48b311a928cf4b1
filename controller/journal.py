"""The crash-safe journal: jobs, their state changes and what was executed, in SQLite (WAL).

Every change is committed as it happens (``synchronous=FULL``: a commit survives a power loss),
so that after a crash the daemon knows which job was running and the last command known to be
executed. Per command the journal keeps two facts, written in this order:

- ``sent``: recorded *before* the block goes to the marker. A command without this row was never
  sent, so resuming may execute it.
- ``done``: the marker reported the block finished (with the machine times of the twin).

A command that is sent but not done when the host dies is *uncertain*: the firmware keeps
executing what it received. The ``(job, index)`` primary key makes a second ``sent`` row for the
same command impossible, which is the database half of "never execute a command twice".

A full disk. Before a job starts, :func:`check_free_space` asks for room for its journal
(refused in one line otherwise). The journal keeps a ballast file (``journal.reserve``,
:data:`RESERVE_BYTES`) beside it: when a write finds the disk full, the transaction rolls back
(the command it recorded counts as never sent, or stays uncertain), the ballast is deleted and
:class:`JournalFull` raised, so that the writes of the fault path that follows (laser off,
job failed) have room and leave the journal consistent and resumable.

The journal holds a copy of every submitted plan, so it is private: its directory is made (or
tightened to) mode 0700 and the file 0600 before SQLite opens it (SQLite gives its ``-wal``
and ``-shm`` files the database file's mode). One process writes a state directory: a daemon
or a foreground run holds :class:`StateLock` on it for its whole life.
"""

from __future__ import annotations

import fcntl
import logging
import os
import sqlite3
import stat
import threading
import time
from collections.abc import Iterator, Sequence
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path

from laserfold.planner.errors import InputError

from .jobs import Job, JobState, check_transition

log = logging.getLogger("laserfold.journal")

#: the state directory and the journal are the owner's alone (they hold every plan)
STATE_DIR_MODE = 0o700
JOURNAL_MODE = 0o600

SCHEMA = """
CREATE TABLE IF NOT EXISTS jobs (
    id INTEGER PRIMARY KEY AUTOINCREMENT,
    name TEXT NOT NULL,
    state TEXT NOT NULL,
    reason TEXT NOT NULL DEFAULT '',
    dry_run INTEGER NOT NULL,
    commands INTEGER NOT NULL,
    checkpoint INTEGER NOT NULL DEFAULT -1,
    created_s REAL NOT NULL,
    updated_s REAL NOT NULL,
    submitted_by INTEGER,
    rrd TEXT,
    plan TEXT NOT NULL
);
CREATE TABLE IF NOT EXISTS transitions (
    id INTEGER PRIMARY KEY AUTOINCREMENT,
    job_id INTEGER NOT NULL REFERENCES jobs(id),
    at_s REAL NOT NULL,
    old TEXT,
    new TEXT NOT NULL,
    reason TEXT NOT NULL
);
CREATE TABLE IF NOT EXISTS executed (
    job_id INTEGER NOT NULL REFERENCES jobs(id),
    idx INTEGER NOT NULL,
    status TEXT NOT NULL CHECK (status IN ('sent', 'done', 'assumed', 'partial')),
    run INTEGER NOT NULL,
    sent_s REAL NOT NULL,
    started_fab_s REAL,
    finished_fab_s REAL,
    PRIMARY KEY (job_id, idx)
);
"""


class JournalError(RuntimeError):
    """The journal refused a change (unknown job, a command recorded twice)."""


class JournalFull(JournalError):
    """A write found the disk full (rolled back; the ballast is freed for the fault path)."""


def check_free_space(state_dir: Path, plan_bytes: int, commands: int) -> None:
    """Refuse (:class:`InputError`) a job whose journal the state directory's disk cannot hold:
    the plan's copy, a row per command, and a margin."""
    import shutil

    probe = state_dir
    while not probe.exists():
        probe = probe.parent
    free = shutil.disk_usage(probe).free
    needed = MIN_FREE_BYTES + 2 * plan_bytes + BYTES_PER_COMMAND * commands
    if free < needed:
        raise InputError(
            f"{state_dir}: {free // 1024} KB free, the job's journal needs at least "
            f"{needed // 1024} KB: free some space first"
        )


def _disk_full(e: sqlite3.Error) -> bool:
    code = getattr(e, "sqlite_errorcode", None)
    return code == sqlite3.SQLITE_FULL or "full" in str(e).lower()


#: what a state directory holds; one holding anything else is not tightened (a user's folder)
_STATE_ENTRIES = {
    "journal.sqlite3",
    "journal.sqlite3-wal",
    "journal.sqlite3-shm",
    "journal.reserve",
    "lock",
    "runs",
}
#: room kept for the writes that record a fault after the disk filled up
RESERVE_BYTES = 1024 * 1024
#: journal space a job needs beyond its plan text: a row per command and the WAL (bytes)
BYTES_PER_COMMAND = 512
MIN_FREE_BYTES = 4 * 1024 * 1024


def private_dir(path: Path) -> None:
    """Make ``path`` (mode 0700, missing parents too), or take group and other access away
    from an existing state directory of ours; a folder holding other things is left as it is
    (with a warning: the journal file itself stays 0600)."""
    path.mkdir(mode=STATE_DIR_MODE, parents=True, exist_ok=True)
    mode = stat.S_IMODE(path.stat().st_mode)
    if not mode & ~STATE_DIR_MODE:
        return
    if path.stat().st_uid == os.getuid() and {e.name for e in path.iterdir()} <= _STATE_ENTRIES:
        log.warning("%s was mode %04o: tightened to %04o", path, mode, STATE_DIR_MODE)
        os.chmod(path, STATE_DIR_MODE)
    else:
        log.warning("%s is mode %04o and holds other files: left as it is", path, mode)


class StateLock:
    """An exclusive lock on a state directory (``<dir>/lock``, ``flock``), held while a daemon
    or a foreground run uses it: a second one would pick up the same jobs and open the same
    marker. Released when the process ends, however it ends."""

    def __init__(self, state_dir: Path, who: str) -> None:
        private_dir(state_dir)
        self.path = state_dir / "lock"
        self._fd = os.open(self.path, os.O_RDWR | os.O_CREAT | os.O_CLOEXEC, JOURNAL_MODE)
        try:
            fcntl.flock(self._fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            holder = os.pread(self._fd, 200, 0).decode(errors="replace").strip()
            os.close(self._fd)
            raise InputError(
                f"{state_dir}: already in use by {holder or 'another laserfold process'}; "
                "one daemon or run per state directory"
            ) from None
        os.ftruncate(self._fd, 0)
        os.pwrite(self._fd, f"{who} (pid {os.getpid()})\n".encode(), 0)

    def release(self) -> None:
        if self._fd >= 0:
            os.close(self._fd)  # closing the descriptor drops the flock
            self._fd = -1


@dataclass(frozen=True)
class Executed:
    """One command's record. ``assumed``: in flight at a crash and found (or taken) to have
    run; ``partial``: cut short by a stop we made (counted, never repeated, not complete)."""

    index: int
    status: str
    run: int
    sent_s: float
    started_fab_s: float | None
    finished_fab_s: float | None


_JOB_COLUMNS = (
    "id, name, state, reason, dry_run, commands, checkpoint, created_s, updated_s, "
    "submitted_by, rrd"
)


class Journal:
    """The journal file ``<state_dir>/journal.sqlite3``; safe to share between threads."""

    def __init__(self, path: str | Path) -> None:
        self.path = Path(path)
        private_dir(self.path.parent)
        fd = os.open(self.path, os.O_RDWR | os.O_CREAT | os.O_CLOEXEC, JOURNAL_MODE)
        try:
            if stat.S_IMODE(os.fstat(fd).st_mode) & ~JOURNAL_MODE:
                os.fchmod(fd, JOURNAL_MODE)  # a journal from before this rule
        finally:
            os.close(fd)
        for side in ("-wal", "-shm"):
            extra = self.path.with_name(self.path.name + side)
            if extra.exists() and stat.S_IMODE(extra.stat().st_mode) & ~JOURNAL_MODE:
                os.chmod(extra, JOURNAL_MODE)
        self.reserve = self.path.with_name("journal.reserve")
        self._keep_reserve()
        self._lock = threading.RLock()
        self._db = sqlite3.connect(
            self.path, isolation_level=None, check_same_thread=False, timeout=10.0
        )
        self._db.execute("PRAGMA journal_mode=WAL")
        self._db.execute("PRAGMA synchronous=FULL")
        self._db.execute("PRAGMA foreign_keys=ON")
        # executescript commits on its own; the statements are idempotent
        self._db.executescript(SCHEMA)
        # reads on a connection of their own: WAL lets them run while a write waits for its
        # fsync, so `status` never queues behind the executor's commits
        self._read_lock = threading.Lock()
        self._reader = sqlite3.connect(
            self.path, isolation_level=None, check_same_thread=False, timeout=10.0
        )

    def close(self) -> None:
        with self._lock, self._read_lock:
            self._reader.close()
            self._db.close()

    def _keep_reserve(self) -> None:
        """(Re)make the ballast file when there is room for it; without room, go on without."""
        if self.reserve.exists():
            return
        try:
            fd = os.open(self.reserve, os.O_WRONLY | os.O_CREAT | os.O_CLOEXEC, JOURNAL_MODE)
            try:
                os.posix_fallocate(fd, 0, RESERVE_BYTES)
            finally:
                os.close(fd)
        except OSError as e:
            log.warning("%s: no room for the journal's reserve (%s)", self.reserve, e.strerror)
            self.reserve.unlink(missing_ok=True)

    @contextmanager
    def _tx(self) -> Iterator[sqlite3.Connection]:
        """One committed transaction; ``BEGIN IMMEDIATE`` so writers never deadlock. A full
        disk rolls it back, frees the reserve and raises :class:`JournalFull`."""
        with self._lock:
            try:
                self._db.execute("BEGIN IMMEDIATE")
                try:
                    yield self._db
                except BaseException:
                    self._db.execute("ROLLBACK")
                    raise
                self._db.execute("COMMIT")
            except sqlite3.OperationalError as e:
                if not _disk_full(e):
                    raise
                if self._db.in_transaction:
                    try:
                        self._db.execute("ROLLBACK")
                    except sqlite3.Error:
                        pass
                freed = self.reserve.exists()
                self.reserve.unlink(missing_ok=True)
                raise JournalFull(
                    f"journal {self.path}: the disk is full ({e})"
                    + ("; its reserve was freed to record the fault" if freed else "")
                ) from e

    # --- jobs ----------------------------------------------------------------------------
    def create_job(
        self,
        name: str,
        plan_text: str,
        commands: int,
        *,
        dry_run: bool,
        submitted_by: int | None,
        state: JobState = JobState.QUEUED,
    ) -> Job:
        """Record a new job with a copy of its plan (a resume must not depend on the file)."""
        now = time.time()
        with self._tx() as db:
            cur = db.execute(
                "INSERT INTO jobs (name, state, dry_run, commands, created_s, updated_s,"
                " submitted_by, plan) VALUES (?, ?, ?, ?, ?, ?, ?, ?)",
                (name, state.value, int(dry_run), commands, now, now, submitted_by, plan_text),
            )
            job_id = int(cur.lastrowid or 0)
            db.execute(
                "INSERT INTO transitions (job_id, at_s, old, new, reason) VALUES (?, ?, ?, ?, ?)",
                (job_id, now, None, state.value, "submitted"),
            )
        return self.job(job_id)

    def job(self, job_id: int) -> Job:
        with self._read_lock:
            row = self._reader.execute(
                f"SELECT {_JOB_COLUMNS} FROM jobs WHERE id = ?", (job_id,)
            ).fetchone()
        if row is None:
            raise JournalError(f"no job {job_id}")
        return _job(row)

    def jobs(self, states: tuple[JobState, ...] = ()) -> list[Job]:
        """Jobs in submission order, optionally only those in ``states``."""
        with self._read_lock:
            rows = self._reader.execute(f"SELECT {_JOB_COLUMNS} FROM jobs ORDER BY id").fetchall()
        found = [_job(r) for r in rows]
        return [j for j in found if not states or j.state in states]

    def plan_text(self, job_id: int) -> str:
        with self._read_lock:
            row = self._reader.execute("SELECT plan FROM jobs WHERE id = ?", (job_id,)).fetchone()
        if row is None:
            raise JournalError(f"no job {job_id}")
        return str(row[0])

    def set_state(self, job_id: int, new: JobState, reason: str = "") -> Job:
        """Move a job to ``new`` if the transition table allows it, with the reason."""
        now = time.time()
        with self._tx() as db:
            row = db.execute("SELECT state FROM jobs WHERE id = ?", (job_id,)).fetchone()
            if row is None:
                raise JournalError(f"no job {job_id}")
            old = JobState(row[0])
            check_transition(old, new)
            db.execute(
                "UPDATE jobs SET state = ?, reason = ?, updated_s = ? WHERE id = ?",
                (new.value, reason, now, job_id),
            )
            db.execute(
                "INSERT INTO transitions (job_id, at_s, old, new, reason) VALUES (?, ?, ?, ?, ?)",
                (job_id, now, old.value, new.value, reason),
            )
        return self.job(job_id)

    def set_rrd(self, job_id: int, rrd: str) -> None:
        with self._tx() as db:
            db.execute("UPDATE jobs SET rrd = ? WHERE id = ?", (rrd, job_id))

    def transitions(self, job_id: int) -> list[tuple[float, str | None, str, str]]:
        """``(at_s, old, new, reason)`` in order."""
        with self._read_lock:
            rows = self._reader.execute(
                "SELECT at_s, old, new, reason FROM transitions WHERE job_id = ? ORDER BY id",
                (job_id,),
            ).fetchall()
        return [(float(a), o, n, r) for a, o, n, r in rows]

    def discard_unstarted(self, job_id: int) -> bool:
        """Forget a job that ended before it ever ran (its devices did not open): nothing was
        sent, so it leaves no entry. False, and nothing changes, if it ever ran."""
        with self._tx() as db:
            ran = db.execute(
                "SELECT 1 FROM transitions WHERE job_id = ? AND new = ? LIMIT 1",
                (job_id, JobState.RUNNING.value),
            ).fetchone()
            sent = db.execute("SELECT 1 FROM executed WHERE job_id = ? LIMIT 1", (job_id,))
            if ran is not None or sent.fetchone() is not None:
                return False
            db.execute("DELETE FROM transitions WHERE job_id = ?", (job_id,))
            db.execute("DELETE FROM jobs WHERE id = ?", (job_id,))
        return True

    def recover(self) -> list[Job]:
        """At start-up: every job left running or paused by a dead process becomes interrupted."""
        found = self.jobs((JobState.RUNNING, JobState.PAUSED))
        return [
            self.set_state(j.id, JobState.INTERRUPTED, f"found {j.state.value} at start-up")
            for j in found
        ]

    # --- execution -----------------------------------------------------------------------
    def mark_sent(self, job_id: int, index: int, run: int) -> None:
        """Record that command ``index`` is about to be sent; refuses a command sent before."""
        self.record(job_id, sent=[index], run=run)

    def mark_done(
        self, job_id: int, index: int, started_fab_s: float, finished_fab_s: float
    ) -> None:
        """Record command ``index`` executed and move the checkpoint to it."""
        self.record(job_id, done=(index, started_fab_s, finished_fab_s))

    def record(
        self,
        job_id: int,
        *,
        done: tuple[int, float, float] | None = None,
        sent: Sequence[int] = (),
        run: int = 0,
    ) -> None:
        """In one commit: command ``done[0]`` executed (from ``done[1]`` to ``done[2]``, job
        time), then ``sent`` about to be sent. One commit per block boundary instead of two
        keeps the durable write off the firmware's idle time."""
        now = time.time()
        try:
            with self._tx() as db:
                if done is not None:
                    index, started, finished = done
                    cur = db.execute(
                        "UPDATE executed SET status = 'done', started_fab_s = ?, finished_fab_s = ?"
                        " WHERE job_id = ? AND idx = ? AND status = 'sent'",
                        (started, finished, job_id, index),
                    )
                    if cur.rowcount != 1:
                        raise JournalError(
                            f"job {job_id}: command {index} finished but was not sent"
                        )
                    db.execute(
                        "UPDATE jobs SET checkpoint = MAX(checkpoint, ?), updated_s = ?"
                        " WHERE id = ?",
                        (index, now, job_id),
                    )
                db.executemany(
                    "INSERT INTO executed (job_id, idx, status, run, sent_s) VALUES (?, ?, ?, ?, ?)",
                    [(job_id, index, "sent", run, now) for index in sent],
                )
        except sqlite3.IntegrityError as e:
            raise JournalError(
                f"job {job_id}: command {', '.join(map(str, sent))} was already sent"
            ) from e

    def assume_executed(self, job_id: int, indices: list[int]) -> None:
        """After a crash: uncertain commands that ran (or that cannot be told apart from ones
        that did) count as executed, so that none runs twice; the checkpoint moves past them."""
        self._settle(job_id, indices, "assumed", move_checkpoint=True)

    def mark_partial(self, job_id: int, indices: list[int]) -> None:
        """Commands a stop cut short: never sent again, but the checkpoint stays before them,
        since they did not complete."""
        self._settle(job_id, indices, "partial", move_checkpoint=False)

    def _settle(
        self, job_id: int, indices: list[int], status: str, *, move_checkpoint: bool
    ) -> None:
        with self._tx() as db:
            db.executemany(
                "UPDATE executed SET status = ? WHERE job_id = ? AND idx = ? AND status = 'sent'",
                [(status, job_id, index) for index in indices],
            )
            if indices and move_checkpoint:
                db.execute(
                    "UPDATE jobs SET checkpoint = MAX(checkpoint, ?) WHERE id = ?",
                    (max(indices), job_id),
                )

    def unsend(self, job_id: int, indices: list[int]) -> None:
        """Forget ``sent`` records of commands known not to have run (the firmware was reset
        before they started), so that a resume sends them."""
        with self._tx() as db:
            db.executemany(
                "DELETE FROM executed WHERE job_id = ? AND idx = ? AND status = 'sent'",
                [(job_id, index) for index in indices],
            )

    def executed(self, job_id: int) -> list[Executed]:
        with self._read_lock:
            rows = self._reader.execute(
                "SELECT idx, status, run, sent_s, started_fab_s, finished_fab_s FROM executed"
                " WHERE job_id = ? ORDER BY idx",
                (job_id,),
            ).fetchall()
        return [Executed(int(i), s, int(r), float(t), a, b) for i, s, r, t, a, b in rows]

    def uncertain(self, job_id: int) -> list[int]:
        """Commands sent but not known to be done."""
        return [e.index for e in self.executed(job_id) if e.status == "sent"]

    def next_run(self, job_id: int) -> int:
        """The number of the next run of this job (0 for the first, +1 per resume)."""
        with self._read_lock:
            row = self._reader.execute(
                "SELECT COALESCE(MAX(run) + 1, 0) FROM executed WHERE job_id = ?", (job_id,)
            ).fetchone()
        return int(row[0])


def _job(row: tuple) -> Job:
    jid, name, state, reason, dry, commands, checkpoint, created, updated, uid, rrd = row
    return Job(
        id=int(jid),
        name=str(name),
        state=JobState(state),
        reason=str(reason),
        dry_run=bool(dry),
        commands=int(commands),
        checkpoint=int(checkpoint),
        created_s=float(created),
        updated_s=float(updated),
        submitted_by=None if uid is None else int(uid),
        rrd=rrd,
    )

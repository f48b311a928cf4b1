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
"""

from __future__ import annotations

import sqlite3
import threading
import time
from collections.abc import Iterator, Sequence
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path

from .jobs import Job, JobState, check_transition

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
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._lock = threading.RLock()
        self._db = sqlite3.connect(
            self.path, isolation_level=None, check_same_thread=False, timeout=10.0
        )
        self._db.execute("PRAGMA journal_mode=WAL")
        self._db.execute("PRAGMA synchronous=FULL")
        self._db.execute("PRAGMA foreign_keys=ON")
        # executescript commits on its own; the statements are idempotent
        self._db.executescript(SCHEMA)

    def close(self) -> None:
        with self._lock:
            self._db.close()

    @contextmanager
    def _tx(self) -> Iterator[sqlite3.Connection]:
        """One committed transaction; ``BEGIN IMMEDIATE`` so writers never deadlock."""
        with self._lock:
            self._db.execute("BEGIN IMMEDIATE")
            try:
                yield self._db
            except BaseException:
                self._db.execute("ROLLBACK")
                raise
            self._db.execute("COMMIT")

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
        with self._lock:
            row = self._db.execute(
                f"SELECT {_JOB_COLUMNS} FROM jobs WHERE id = ?", (job_id,)
            ).fetchone()
        if row is None:
            raise JournalError(f"no job {job_id}")
        return _job(row)

    def jobs(self, states: tuple[JobState, ...] = ()) -> list[Job]:
        """Jobs in submission order, optionally only those in ``states``."""
        with self._lock:
            rows = self._db.execute(f"SELECT {_JOB_COLUMNS} FROM jobs ORDER BY id").fetchall()
        found = [_job(r) for r in rows]
        return [j for j in found if not states or j.state in states]

    def plan_text(self, job_id: int) -> str:
        with self._lock:
            row = self._db.execute("SELECT plan FROM jobs WHERE id = ?", (job_id,)).fetchone()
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
        with self._lock:
            rows = self._db.execute(
                "SELECT at_s, old, new, reason FROM transitions WHERE job_id = ? ORDER BY id",
                (job_id,),
            ).fetchall()
        return [(float(a), o, n, r) for a, o, n, r in rows]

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
        with self._lock:
            rows = self._db.execute(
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
        with self._lock:
            row = self._db.execute(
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

"""The journal: a real SQLite file in WAL mode that survives the writer being killed."""

from __future__ import annotations

import os
import signal
import sqlite3
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import pytest

from laserfold.controller.jobs import JobState, TransitionError
from laserfold.controller.journal import Journal, JournalError


def _journal(tmp_path: Path) -> Journal:
    return Journal(tmp_path / "state" / "journal.sqlite3")


def test_file_is_wal_and_job_round_trips(tmp_path: Path) -> None:
    j = _journal(tmp_path)
    job = j.create_job("cube", '{"x": 1}', 5, dry_run=True, submitted_by=1000)
    assert job.state is JobState.QUEUED and job.checkpoint == -1 and job.dry_run
    assert j.plan_text(job.id) == '{"x": 1}'
    mode = sqlite3.connect(j.path).execute("PRAGMA journal_mode").fetchone()[0]
    assert mode == "wal"
    j.close()
    again = Journal(j.path)
    assert again.job(job.id) == job


def test_state_changes_follow_the_table_and_are_recorded(tmp_path: Path) -> None:
    j = _journal(tmp_path)
    job = j.create_job("cube", "{}", 3, dry_run=False, submitted_by=None)
    j.set_state(job.id, JobState.RUNNING, "started")
    j.set_state(job.id, JobState.PAUSED, "guard: measured 151 °C over the hard limit 145 °C")
    j.set_state(job.id, JobState.ABORTED, "requested by uid 1000")
    with pytest.raises(TransitionError, match="aborted job cannot become running"):
        j.set_state(job.id, JobState.RUNNING)
    assert [(o, n) for _, o, n, _ in j.transitions(job.id)] == [
        (None, "queued"),
        ("queued", "running"),
        ("running", "paused"),
        ("paused", "aborted"),
    ]
    assert j.job(job.id).reason == "requested by uid 1000"


def test_a_command_cannot_be_sent_twice(tmp_path: Path) -> None:
    j = _journal(tmp_path)
    job = j.create_job("cube", "{}", 3, dry_run=False, submitted_by=None)
    j.mark_sent(job.id, 0, run=0)
    with pytest.raises(JournalError, match="command 0 was already sent"):
        j.mark_sent(job.id, 0, run=1)
    with pytest.raises(JournalError, match="command 1 finished but was not sent"):
        j.mark_done(job.id, 1, 0.0, 1.0)
    j.mark_done(job.id, 0, 0.0, 1.5)
    j.mark_sent(job.id, 1, run=0)
    j.mark_sent(job.id, 2, run=0)
    assert j.job(job.id).checkpoint == 0
    assert j.uncertain(job.id) == [1, 2]
    j.assume_executed(job.id, [1, 2])
    assert j.uncertain(job.id) == [] and j.job(job.id).checkpoint == 2
    assert [e.status for e in j.executed(job.id)] == ["done", "assumed", "assumed"]
    assert j.next_run(job.id) == 1


def test_recover_marks_running_and_paused_jobs_interrupted(tmp_path: Path) -> None:
    j = _journal(tmp_path)
    a = j.create_job("a", "{}", 1, dry_run=False, submitted_by=None)
    b = j.create_job("b", "{}", 1, dry_run=False, submitted_by=None)
    c = j.create_job("c", "{}", 1, dry_run=False, submitted_by=None)
    j.set_state(a.id, JobState.RUNNING)
    j.set_state(b.id, JobState.RUNNING)
    j.set_state(b.id, JobState.PAUSED)
    recovered = {job.id for job in j.recover()}
    assert recovered == {a.id, b.id}
    assert j.job(a.id).state is JobState.INTERRUPTED
    assert j.job(a.id).reason == "found running at start-up"
    assert j.job(c.id).state is JobState.QUEUED


def test_commits_survive_kill_9_of_the_writer(tmp_path: Path) -> None:
    """A child process records commands as fast as it can and is killed mid-stream."""
    path = tmp_path / "journal.sqlite3"
    child = textwrap.dedent(
        f"""
        import sys
        from laserfold.controller.journal import Journal
        j = Journal({str(path)!r})
        job = j.create_job("k", "{{}}", 100000, dry_run=False, submitted_by=None)
        for i in range(100000):
            j.mark_sent(job.id, i, run=0)
            j.mark_done(job.id, i, float(i), float(i) + 0.5)
            if i == 20:
                print("ready", flush=True)
        """
    )
    proc = subprocess.Popen([sys.executable, "-c", child], stdout=subprocess.PIPE, text=True)
    assert proc.stdout is not None and proc.stdout.readline().strip() == "ready"
    time.sleep(0.2)
    os.kill(proc.pid, signal.SIGKILL)
    proc.wait()
    j = Journal(path)
    (job,) = j.jobs()
    done = [e for e in j.executed(job.id) if e.status == "done"]
    assert len(done) > 20
    # the checkpoint and the rows agree: the checkpoint moved in the same transaction
    assert job.checkpoint == done[-1].index
    assert [e.index for e in done] == list(range(len(done)))
    assert len(j.uncertain(job.id)) <= 1


def test_partial_and_unsent_commands(tmp_path: Path) -> None:
    j = _journal(tmp_path)
    job = j.create_job("cube", "{}", 5, dry_run=False, submitted_by=None)
    for i in range(3):
        j.mark_sent(job.id, i, run=0)
    j.mark_done(job.id, 0, 0.0, 1.0)
    j.mark_partial(job.id, [1])
    j.unsend(job.id, [2])
    assert [(e.index, e.status) for e in j.executed(job.id)] == [(0, "done"), (1, "partial")]
    # a partial command is never sent again, and the checkpoint stays before it
    assert j.job(job.id).checkpoint == 0
    with pytest.raises(JournalError, match="already sent"):
        j.mark_sent(job.id, 1, run=1)
    j.mark_sent(job.id, 2, run=1)

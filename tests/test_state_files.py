"""The state directory's files are private, one process owns it, and a full disk is met
cleanly (issue #12): modes, the exclusive lock, free space before a job, the journal reserve,
and another local user who must not read any plan."""

from __future__ import annotations

import os
import pwd
import shutil
import stat
import subprocess
import sys
import tempfile
import uuid
from collections.abc import Iterator
from pathlib import Path

import pytest

from laserfold.controller.jobs import JobState
from laserfold.controller.journal import (
    RESERVE_BYTES,
    Journal,
    JournalFull,
    StateLock,
    check_free_space,
)
from laserfold.planner.errors import InputError


def _mode(path: Path) -> int:
    return stat.S_IMODE(path.stat().st_mode)


def test_state_dir_0700_and_journal_files_0600(tmp_path: Path) -> None:
    state = tmp_path / "state"
    j = Journal(state / "journal.sqlite3")
    j.create_job("plan.json", '{"secret": 1}', 3, dry_run=False, submitted_by=None)
    assert _mode(state) == 0o700
    for name in (
        "journal.sqlite3",
        "journal.sqlite3-wal",
        "journal.sqlite3-shm",
        "journal.reserve",
    ):
        assert _mode(state / name) == 0o600, name
    j.close()


def test_an_old_open_state_dir_is_tightened_a_foreign_folder_is_not(tmp_path: Path) -> None:
    old = tmp_path / "old"
    old.mkdir(mode=0o755)
    os.chmod(old, 0o755)
    (old / "journal.sqlite3").touch(mode=0o644)
    os.chmod(old / "journal.sqlite3", 0o644)
    Journal(old / "journal.sqlite3").close()
    assert _mode(old) == 0o700 and _mode(old / "journal.sqlite3") == 0o600
    foreign = tmp_path / "home"
    foreign.mkdir()
    os.chmod(foreign, 0o755)
    (foreign / "notes.txt").write_text("mine")
    Journal(foreign / "journal.sqlite3").close()
    assert _mode(foreign) == 0o755 and _mode(foreign / "journal.sqlite3") == 0o600


def test_one_process_per_state_dir(tmp_path: Path) -> None:
    lock = StateLock(tmp_path / "state", "laserfold serve")
    # another process (a lock is per open file, so a second one in this process would do too)
    code = (
        "import sys; from pathlib import Path\n"
        "from laserfold.controller.journal import StateLock\n"
        "from laserfold.planner.errors import InputError\n"
        "try:\n    StateLock(Path(sys.argv[1]), 'test')\n"
        "except InputError as e:\n    print(e); sys.exit(2)\n"
    )
    other = subprocess.run(
        [sys.executable, "-c", code, str(tmp_path / "state")], capture_output=True, text=True
    )
    assert other.returncode == 2
    assert f"already in use by laserfold serve (pid {os.getpid()})" in other.stdout
    lock.release()
    again = subprocess.run([sys.executable, "-c", code, str(tmp_path / "state")])
    assert again.returncode == 0


def test_unstarted_jobs_leave_no_entry_but_started_ones_stay(tmp_path: Path) -> None:
    j = Journal(tmp_path / "journal.sqlite3")
    never = j.create_job("a.json", "{}", 3, dry_run=False, submitted_by=None)
    j.set_state(never.id, JobState.FAILED, "marker /dev/ttyUSB9: no such device")
    assert j.discard_unstarted(never.id)
    assert j.jobs() == [] and j.transitions(never.id) == []
    ran = j.create_job("b.json", "{}", 3, dry_run=False, submitted_by=None)
    j.set_state(ran.id, JobState.RUNNING, "started")
    j.set_state(ran.id, JobState.FAILED, "alarm")
    assert not j.discard_unstarted(ran.id)
    assert [x.id for x in j.jobs()] == [ran.id]


# --- a real full disk: a tiny tmpfs (root only) ----------------------------------------------
@pytest.fixture
def tiny_disk() -> Iterator[Path]:
    if os.geteuid() != 0 or shutil.which("mount") is None:
        pytest.skip("mounting a tmpfs needs root")
    where = Path(tempfile.mkdtemp(prefix="laserfold-full-"))
    done = subprocess.run(["mount", "-t", "tmpfs", "-o", "size=8m", "tmpfs", str(where)])
    if done.returncode != 0:
        where.rmdir()
        pytest.skip("cannot mount a tmpfs here")
    try:
        yield where
    finally:
        subprocess.run(["umount", "-l", str(where)], check=True)
        where.rmdir()


def _fill(disk: Path) -> None:
    """Take every free byte of ``disk``."""
    fd = os.open(disk / "filler", os.O_WRONLY | os.O_CREAT)
    try:
        for size in (65536, 512, 1):
            try:
                while True:
                    os.write(fd, b"\0" * size)
            except OSError:
                pass
    finally:
        os.close(fd)


def test_too_little_free_space_is_refused_before_the_job(tiny_disk: Path) -> None:
    check_free_space(tiny_disk / "state", 10_000, 100)  # fits
    with pytest.raises(InputError, match=r"KB free, the job's journal needs at least"):
        check_free_space(tiny_disk / "state", 3 * 1024 * 1024, 100)


def test_a_write_on_a_full_disk_rolls_back_and_the_reserve_records_the_fault(
    tiny_disk: Path,
) -> None:
    j = Journal(tiny_disk / "state" / "journal.sqlite3")
    assert (tiny_disk / "state" / "journal.reserve").stat().st_size == RESERVE_BYTES
    job = j.create_job("plan.json", "{}", 10_000, dry_run=False, submitted_by=None)
    j.set_state(job.id, JobState.RUNNING, "started")
    j.mark_sent(job.id, 0, 0)
    j.mark_done(job.id, 0, 0.0, 1.0)
    _fill(tiny_disk)
    with pytest.raises(JournalFull, match="disk is full.*reserve was freed"):
        for index in range(1, 10_000):  # big rows: the WAL must grow
            j.record(job.id, done=(index - 1, 0.0, 1.0) if index > 1 else None, sent=[index])
            j.set_rrd(job.id, "x" * 4000)
    # the fault path's writes fit in the freed reserve, and the journal reads back consistent
    failed = j.set_state(job.id, JobState.INTERRUPTED, "disk full")
    assert failed.state is JobState.INTERRUPTED
    statuses = {e.index: e.status for e in j.executed(job.id)}
    assert statuses[0] == "done" and set(statuses.values()) <= {"done", "sent"}
    j.close()
    again = Journal(tiny_disk / "state" / "journal.sqlite3")
    assert again.job(job.id).state is JobState.INTERRUPTED
    assert {e.index: e.status for e in again.executed(job.id)} == statuses
    again.close()


# --- another local user -----------------------------------------------------------------------
@pytest.fixture
def other_user() -> Iterator[str]:
    if os.geteuid() != 0 or shutil.which("useradd") is None:
        pytest.skip("creating a second local user needs root and useradd")
    name = f"lftest{uuid.uuid4().hex[:8]}"
    subprocess.run(["useradd", "--no-create-home", "--shell", "/bin/false", name], check=True)
    try:
        yield name
    finally:
        subprocess.run(["userdel", name], check=False)


def test_another_local_user_reads_no_plan(other_user: str) -> None:
    base = Path(tempfile.mkdtemp(prefix="laserfold-users-"))
    try:
        os.chmod(base, 0o755)  # the other user may walk up to the state directory
        state = base / "state"
        j = Journal(state / "journal.sqlite3")
        j.create_job("plan.json", '{"secret": "the plan"}', 3, dry_run=False, submitted_by=None)
        files = [state / n for n in ("journal.sqlite3", "journal.sqlite3-wal")]
        # a shell: the other user may not reach this virtual environment's Python
        probe = (
            'if ls "$1" >/dev/null 2>&1; then echo READ "$1"; else echo DENIED "$1"; fi; shift; '
            'for f; do if head -c1 "$f" >/dev/null 2>&1; then echo READ "$f"; '
            'else echo DENIED "$f"; fi; done'
        )
        out = subprocess.run(
            ["/bin/sh", "-c", probe, "probe", str(state), *map(str, files)],
            capture_output=True,
            text=True,
            user=pwd.getpwnam(other_user).pw_uid,
            check=False,
        )
        assert out.stdout.split() == [
            word for f in (state, *files) for word in ("DENIED", str(f))
        ], out.stdout + out.stderr
        j.close()
    finally:
        shutil.rmtree(base)


@pytest.mark.slow
def test_the_disk_filling_up_mid_run_interrupts_with_the_laser_off_and_resume_finishes(
    tiny_disk: Path, tmp_path: Path
) -> None:
    """A real full disk under a running job: the job holds (laser off) and is recorded
    interrupted in one line; with room again, ``run --resume`` runs the rest: over both runs
    (the simulator's log) no command twice, each once but the one the hold may cut short."""
    import json
    import sqlite3
    import time

    from test_daemon import LASERFOLD, PLAN, executions, laser_ends_off

    plan = tmp_path / "plan.json"
    plan.write_text(PLAN.model_dump_json())
    state = tiny_disk / "state"
    log = tmp_path / "exec.jsonl"

    def run(*args: str) -> subprocess.Popen[str]:
        return subprocess.Popen(
            [*LASERFOLD, "run", *args, "--marker", f"sim://?time_scale=4&log={log}",
             "--camera", "none", "--state-dir", str(state), "--json"],
            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
        )  # fmt: skip

    first = run(str(plan))
    deadline = time.monotonic() + 120
    checkpoint = -1
    while checkpoint < 20:
        assert time.monotonic() < deadline and first.poll() is None, first.communicate()
        time.sleep(0.1)
        try:
            with sqlite3.connect(f"file:{state / 'journal.sqlite3'}?mode=ro", uri=True) as db:
                row = db.execute("SELECT checkpoint FROM jobs").fetchone()
        except sqlite3.Error:
            continue
        checkpoint = row[0] if row else -1
    _fill(tiny_disk)
    out, err = first.communicate(timeout=120)
    assert first.returncode == 1, err
    result = json.loads(out)
    assert result["state"] == "interrupted" and "disk is full" in result["reason"], result
    assert "Traceback" not in err
    first_log = tmp_path / "exec-run0.jsonl"
    log.rename(first_log)
    with sqlite3.connect(f"file:{state / 'journal.sqlite3'}?mode=ro", uri=True) as db:
        journalled = db.execute("SELECT idx, status FROM executed WHERE idx > ?", (checkpoint,))
        after_stop = dict(journalled.fetchall())
    assert laser_ends_off(first_log)
    (tiny_disk / "filler").unlink()
    second = run("--resume", str(result["job"]))
    out, err = second.communicate(timeout=300)
    assert second.returncode == 0, err
    assert json.loads(out)["state"] == "completed"
    counts = executions([first_log, log])
    # never twice; at most the one pass the hold cut short, which the journal names
    twice = {i: c for i, c in counts.items() if c > 1.0 + 1e-3}
    assert not twice, f"ran more than once: {twice}; {result['reason']}; journal {after_stop}"
    short = [i for i, c in counts.items() if c != pytest.approx(1.0, abs=1e-3)]
    assert len(short) <= 1, short
    if short:  # the journal said so: cut short by the hold, or left uncertain for the resume
        assert (
            f"command {short[0]} cut short" in result["reason"] or "uncertain" in result["reason"]
        )

"""The disk fills up under a running job: every pass the marker reported is booked before the
job stops, so that a resume repeats none. Deterministic: the journal refuses one chosen write,
and the marker hands its events over in one batch that holds that finish and the passes after
it (as a loaded host sees them)."""

from __future__ import annotations

from pathlib import Path

from marker_support import executions
from runlog_support import two_face_plan

from laserfold.controller.executor import Control, RunOptions, execute_job
from laserfold.controller.jobs import JobState
from laserfold.controller.journal import Journal, JournalFull
from laserfold.controller.marker_urls import open_marker
from laserfold.hw.interfaces import MarkerEventKind
from laserfold.planner.profiles import Machine

#: the command whose finish finds the disk full
FULL_AT = 2


class _FillsUpAt(Journal):
    """A journal whose disk is full exactly when command ``FULL_AT``'s finish is written
    (rolled back, as :meth:`Journal._tx` does), and has room again for every later write."""

    refused = False

    def record(self, job_id, *, done=None, sent=(), run=0):  # type: ignore[override]
        if done is not None and done[0] == FULL_AT and not self.refused:
            self.refused = True
            raise JournalFull("the disk is full (simulated)")
        super().record(job_id, done=done, sent=sent, run=run)


class _Batching:
    """The marker, its events from command ``FULL_AT``'s finish on held back until the pass
    after it has finished too, then handed over in one batch: [finished FULL_AT, started
    FULL_AT+1, finished FULL_AT+1, ...] (as a loaded host sees them)."""

    def __init__(self, marker) -> None:
        self._marker = marker
        self._held: list = []

    def events(self, timeout_s: float = 0.0) -> list:
        self._held += self._marker.events(timeout_s)
        finished = [e.index for e in self._held if e.kind is MarkerEventKind.FINISHED]
        if FULL_AT in finished and FULL_AT + 1 not in finished:
            cut = finished.index(FULL_AT)
            first = [i for i, e in enumerate(self._held) if e.kind is MarkerEventKind.FINISHED]
            out, self._held = self._held[: first[cut]], self._held[first[cut] :]
            return out
        out, self._held = self._held, []
        return out

    def __getattr__(self, name: str):
        return getattr(self._marker, name)


def test_a_full_disk_books_the_batch_of_events_it_interrupts_and_resume_repeats_nothing(
    tmp_path: Path,
) -> None:
    plan = two_face_plan(fold_passes=3, delay_s=0.05)
    journal = _FillsUpAt(tmp_path / "journal.sqlite3")
    job = journal.create_job(
        "plan", plan.model_dump_json(), len(plan.commands), dry_run=False, submitted_by=None
    )
    logs = [tmp_path / "run0.jsonl", tmp_path / "run1.jsonl"]

    def run(log: Path, *, batching: bool) -> JobState:
        def opener(machine: Machine):
            opened = open_marker(f"sim://?time_scale=50&log={log}", machine)
            return opened._replace(marker=_Batching(opened.marker)) if batching else opened

        options = RunOptions(
            open_marker=opener, open_camera=lambda *a: None, watch_cooling_s=0, lookahead=2
        )
        return execute_job(journal, job.id, Machine(), Control(), options).state

    assert run(logs[0], batching=True) is JobState.INTERRUPTED
    assert "disk is full" in journal.job(job.id).reason
    booked = {e.index: e.status for e in journal.executed(job.id)}
    # the refused finish was written by the fault path; the pass after it, which ran in the
    # same batch, is booked done too (before the fix it was "never started" and unsent)
    assert booked[FULL_AT] == "done" and booked[FULL_AT + 1] == "done", booked
    assert run(logs[1], batching=False) is JobState.COMPLETED
    counts = executions(logs, plan)
    assert all(c <= 1.0 + 1e-3 for c in counts.values()), counts
    short = [i for i, c in counts.items() if abs(c - 1.0) > 1e-3]
    assert len(short) <= 1, counts  # at most the one pass the hold cut short

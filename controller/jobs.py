"""Job states and the job record the daemon, the journal and the CLI share.

States are an Enum with predicates rather than loose strings, so that "may this job be
resumed?" is asked in one place. The allowed transitions are a table: the journal refuses any
other, which keeps a bug in the executor from quietly turning an aborted job back into a
running one.
"""

from __future__ import annotations

import enum
from dataclasses import asdict, dataclass
from typing import Any


class JobState(enum.Enum):
    QUEUED = "queued"
    RUNNING = "running"
    PAUSED = "paused"
    COMPLETED = "completed"
    ABORTED = "aborted"
    FAILED = "failed"
    #: found running (or paused) when the daemon started: the host died mid-job
    INTERRUPTED = "interrupted"

    @property
    def finished(self) -> bool:
        """No further transition is possible."""
        return self in (JobState.COMPLETED, JobState.ABORTED, JobState.FAILED)

    @property
    def active(self) -> bool:
        """A process is executing the job (the laser may be in use)."""
        return self in (JobState.RUNNING, JobState.PAUSED)

    @property
    def resumable(self) -> bool:
        """``resume`` continues the job from its checkpoint."""
        return self in (JobState.PAUSED, JobState.INTERRUPTED)

    @property
    def abortable(self) -> bool:
        return not self.finished


#: from-state → the states it may move to
TRANSITIONS: dict[JobState, frozenset[JobState]] = {
    # a job whose devices cannot be opened fails before it runs
    JobState.QUEUED: frozenset(
        {JobState.RUNNING, JobState.ABORTED, JobState.FAILED, JobState.INTERRUPTED}
    ),
    JobState.RUNNING: frozenset(
        {
            JobState.PAUSED,
            JobState.COMPLETED,
            JobState.ABORTED,
            JobState.FAILED,
            JobState.INTERRUPTED,
        }
    ),
    JobState.PAUSED: frozenset(
        {JobState.RUNNING, JobState.ABORTED, JobState.FAILED, JobState.INTERRUPTED}
    ),
    # resuming an interrupted job queues it again behind nothing: it runs next
    JobState.INTERRUPTED: frozenset(
        {JobState.QUEUED, JobState.RUNNING, JobState.ABORTED, JobState.FAILED}
    ),
    JobState.COMPLETED: frozenset(),
    JobState.ABORTED: frozenset(),
    JobState.FAILED: frozenset(),
}


class TransitionError(RuntimeError):
    """A state change the table does not allow (a caller asked for something impossible)."""


def check_transition(old: JobState, new: JobState) -> None:
    if new not in TRANSITIONS[old]:
        raise TransitionError(f"a {old.value} job cannot become {new.value}")


@dataclass(frozen=True)
class Job:
    """One job as the journal knows it."""

    id: int
    name: str
    state: JobState
    #: why the job is in this state (the guard's reason, the fault, "requested by uid 1000")
    reason: str
    #: the beam is kept off: motion, timing and the pipeline only
    dry_run: bool
    #: number of plan commands
    commands: int
    #: index of the last plan command known to be executed, -1 before the first
    checkpoint: int
    #: wall-clock (time.time()) seconds
    created_s: float
    updated_s: float
    #: uid of the client that submitted it (SO_PEERCRED), None for foreground runs
    submitted_by: int | None
    #: the recording of the job's last run, when there is one
    rrd: str | None

    @property
    def remaining(self) -> int:
        return self.commands - 1 - self.checkpoint

    def to_json(self) -> dict[str, Any]:
        data = asdict(self)
        data["state"] = self.state.value
        return data


def job_label(recording_id: str) -> str:
    """A run's recording id (``<job>-<run>``, unique per run as rerun needs) in words: the
    first run of job 3 is "job 3", its second (a resume) "job 3, resumed (run 1)"."""
    job, sep, run = recording_id.partition("-")
    if not sep or run == "0":
        return f"job {job}"
    return f"job {job}, resumed (run {run})"

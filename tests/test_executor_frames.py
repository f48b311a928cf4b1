"""Camera frames are compared with the twin only once it knows what ran before them.

A loaded host books the marker's events late: a frame taken after a pass, compared with a twin
that has not yet heard the pass finish, reads as "the model no longer fits" and the guard stops
a healthy job (seen as 2 of 2 tetrahedron demos interrupted at 10x with three busy loops beside
them; 2 of 2 completed after). Deterministic here: the run's state is set by hand, with the
real twin and guard of a two-square plan.
"""

from __future__ import annotations

from pathlib import Path

import pytest
from runlog_support import two_face_plan

from laserfold.controller import executor
from laserfold.controller.executor import Control, RunOptions, _Run
from laserfold.controller.journal import Journal
from laserfold.planner.profiles import Machine

PLAN = two_face_plan()
#: the first cut pass: it takes the two-square sheet ~15 °C over ambient
PASS = next(c for c in PLAN.commands if c.op == "cut")
#: so the guard's margin here is 5 °C (20 by default)
MACHINE = Machine().model_copy(
    update={"guard": Machine().guard.model_copy(update={"margin_c": 5.0})}
)


def _run(tmp_path: Path) -> _Run:
    journal = Journal(tmp_path / "journal.sqlite3")
    job = journal.create_job(
        "plan", PLAN.model_dump_json(), len(PLAN.commands), dry_run=False, submitted_by=None
    )
    return _Run(journal, job, PLAN, MACHINE, Control(), RunOptions())


def _hot_frames(run: _Run, times: list[float]) -> None:
    """Frames as hot as the pass makes the sheet, at job times ``times``."""
    run.twin.execute(PASS, 0.0, 1.0)  # what the pass does, on a twin of its own
    hot = run.twin.guarded_max_c_at(1.0)
    run.twin = type(run.twin)(PLAN)  # the run's twin: the pass not yet booked
    for t in times:
        run.guard.measured(hot, t)
        run.unjudged.append((t, hot))


def test_frames_after_a_pass_the_twin_has_not_booked_wait_for_it(tmp_path: Path) -> None:
    run = _run(tmp_path)
    run.in_flight = [PASS.index]
    run.started = {PASS.index: 0.0}
    run.events_known_to = 0.5
    _hot_frames(run, [1.1, 1.2, 1.3, 1.4])
    run._judge_frames()
    assert run.guard.trip is None and len(run.unjudged) == 4  # the pass is still under way
    # its finish is booked: the twin has its heat, and the frames agree with it
    run.twin.execute(PASS, 0.0, 1.0)
    run.in_flight, run.started, run.events_known_to = [], {}, 1.5
    run._judge_frames()
    assert run.guard.trip is None and not run.unjudged


def test_frames_the_twin_has_caught_up_with_still_trip_the_guard(tmp_path: Path) -> None:
    """Nothing in flight and the twin without the heat the camera sees: a model that no longer
    fits, as before."""
    run = _run(tmp_path)
    _hot_frames(run, [1.1, 1.2, 1.3])
    run._judge_frames()
    assert run.guard.trip is not None and "above predicted" in run.guard.trip.reason


def test_frames_wait_no_longer_than_the_bound(tmp_path: Path, monkeypatch) -> None:
    monkeypatch.setattr(executor, "MAX_UNJUDGED", 3)
    run = _run(tmp_path)
    run.in_flight = [PASS.index]
    run.started = {PASS.index: 0.0}
    _hot_frames(run, [1.1, 1.2, 1.3, 1.4, 1.5, 1.6])
    run._judge_frames()
    # the three oldest compared with the twin as it is: three frames over the margin
    assert len(run.unjudged) == 3 and run.guard.trip is not None


@pytest.mark.parametrize("op", ["delay"])
def test_a_dwell_under_way_does_not_hold_frames_back(tmp_path: Path, op: str) -> None:
    run = _run(tmp_path)
    dwell = next(c for c in PLAN.commands if c.op == op)
    run.in_flight = [dwell.index]
    run.started = {dwell.index: 0.0}
    run.events_known_to = 2.0
    _hot_frames(run, [1.1, 1.2, 1.3])
    run._judge_frames()
    assert not run.unjudged and run.guard.trip is not None

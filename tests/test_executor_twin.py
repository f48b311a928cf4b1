"""The twin: the plan's model replayed at the times commands really ran."""

from __future__ import annotations

import numpy as np
import pytest
from test_plan_check import GOOD, make_plan

from laserfold.controller.twin import Twin
from laserfold.planner.planfile import DelayCommand
from laserfold.planner.thermal import simulate_commands

PLAN = make_plan(GOOD)


def _replay(twin: Twin, shift: float = 0.0) -> None:
    for k, cmd in enumerate(PLAN.commands):
        start = cmd.start_s + shift * k
        twin.execute(cmd, start, start + cmd.duration_s)


def test_on_the_plans_timeline_the_twin_is_the_plans_model() -> None:
    twin = Twin(PLAN)
    _replay(twin)
    history = simulate_commands(twin.model, PLAN.commands)
    assert twin.t_s == pytest.approx(history.command_end_s[-1])
    # the same physics; cooling a gap in one piece or in two differs only by rounding
    np.testing.assert_allclose(twin.state.field, history.final.field, atol=1e-3)
    assert twin.state.cut == history.final.cut and len(twin.state.cut) == len(PLAN.net.cuts)


def test_late_execution_cools_and_keeps_every_passs_energy() -> None:
    ideal, late = Twin(PLAN), Twin(PLAN)
    _replay(ideal)
    _replay(late, shift=0.5)
    assert late.t_s > ideal.t_s
    assert late.state.deposited_j == pytest.approx(ideal.state.deposited_j, rel=1e-12)
    assert late.state.lost_j > ideal.state.lost_j


def test_passes_reported_all_at_once_are_laid_end_to_end() -> None:
    """Status polling may report several short blocks finished at the same instant: every
    pass still gets its physical duration, one after the other."""
    twin = Twin(PLAN)
    passes = [c for c in PLAN.commands if not isinstance(c, DelayCommand)][:5]
    for cmd in passes:
        twin.execute(cmd, 1.0, 1.0)
    total = sum(twin.model.pass_seconds(c.segment, c.speed_mm_s) for c in passes)
    assert twin.t_s == pytest.approx(1.0 + total)


def test_peeking_does_not_commit_and_cools() -> None:
    twin = Twin(PLAN)
    cmd = PLAN.commands[0]
    twin.execute(cmd, 0.0, cmd.duration_s)
    hot = twin.max_c_at(twin.t_s)
    later = twin.max_c_at(twin.t_s + 5.0)
    assert later < hot and twin.max_c_at(twin.t_s) == hot
    assert twin.field_at(twin.t_s + 5.0).max() == pytest.approx(later)


def test_wait_before_a_pass_respects_t_upper() -> None:
    twin = Twin(PLAN)
    cut = PLAN.commands[0]
    for _ in range(6):
        twin.execute(cut, twin.t_s, twin.t_s)
    assert twin.wait_before(PLAN.commands[-1], twin.t_s) >= 0.0
    hotter = PLAN.model_copy(
        update={
            "machine": PLAN.machine.model_copy(
                update={"t_upper_c": twin.max_c_at(twin.t_s) - 1.0, "t_lower_c": 20.0}
            )
        }
    )
    twin2 = Twin(hotter)
    for _ in range(6):
        twin2.execute(cut, twin2.t_s, twin2.t_s)
    assert twin2.wait_before(cut, twin2.t_s) > 0.0
    assert (
        twin2.wait_before(
            DelayCommand(index=0, start_s=0, duration_s=1, predicted_max_c=30, seconds=1), 0.0
        )
        == 0.0
    )


def test_a_dry_run_heats_nothing() -> None:
    twin = Twin(PLAN, dry_run=True)
    _replay(twin)
    assert twin.state.deposited_j == 0.0 and twin.state.max_c == PLAN.material.ambient_c
    assert twin.state.cut == frozenset()
    assert twin.wait_before(PLAN.commands[0], twin.t_s) == 0.0

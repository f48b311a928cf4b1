"""Re-planning below T_u by the excess a finer replay shows (planner/margin.py).

The outside reference is the plan's timeline replayed on cells half as large
(``thermal.discretisation_check``); a coarse 20-cell grid under-reads the part's peak by more
than the bound, so a plan tuned to touch T_u there is over it on the finer cells.
"""

from __future__ import annotations

import hashlib

import pytest

from laserfold.controller.validate import validate_plan_text
from laserfold.planner.margin import MAX_REPLANS, REPLAN_MARGIN_C, plan_within_bound
from laserfold.planner.planfile import Plan
from laserfold.planner.profiles import Machine, Material
from laserfold.planner.strategies import Planner
from laserfold.planner.thermal import DISCRETISATION_BOUND_C, replay
from laserfold.planner.unfold import net_for

MATERIAL, MACHINE = Material(), Machine()
#: thresholds the tetrahedron's adaptive plan must wait for: at the defaults it needs no delay
#: at all (six lanes tried before a wait), so it never touches T_u and is not worth re-planning
WAITING = Machine(t_upper_c=85.0, t_lower_c=60.0)


def _commands_hash(plan: Plan) -> str:
    return hashlib.sha256("".join(c.model_dump_json() for c in plan.commands).encode()).hexdigest()


def _planner(grid: int | None, machine: Machine = MACHINE) -> Planner:
    return Planner(net_for("tetrahedron", machine), MATERIAL, machine, 3, 2, grid)


def test_a_plan_over_the_bound_on_finer_cells_is_replanned_below_t_upper() -> None:
    found = plan_within_bound(_planner(20, WAITING), refine=2)
    plan = found.outcome.plan
    first = found.attempts[0]
    assert first.planning_t_upper_c == WAITING.t_upper_c and first.fine_peak_part_c is not None
    assert first.fine_peak_part_c > WAITING.t_upper_c + DISCRETISATION_BOUND_C  # the premise
    assert found.replanned and 2 <= len(found.attempts) <= MAX_REPLANS + 1
    assert found.attempts[1].planning_t_upper_c == pytest.approx(
        WAITING.t_upper_c - (first.fine_peak_part_c - WAITING.t_upper_c) - REPLAN_MARGIN_C
    )
    # the finer replay of the kept plan keeps the promise
    after = found.check
    assert after.fine_peak_part_c is not None
    assert after.fine_peak_part_c <= WAITING.t_upper_c + DISCRETISATION_BOUND_C
    assert after.safe
    assert plan.summary.peak_temp_c <= plan.parameters["planning_t_upper_c"] + 1e-6
    assert plan.parameters["replans"] == [a.as_dict() for a in found.attempts]
    assert plan.parameters["discretisation_check"] == found.check.as_dict()
    # the machine section keeps the machine's own thresholds, and validation accepts the plan
    assert plan.machine.t_upper_c == WAITING.t_upper_c
    assert plan.machine.t_lower_c == WAITING.t_lower_c
    validate_plan_text(plan.model_dump_json(), "plan.json", WAITING)
    assert replay(plan, scrap=False).peak_c == pytest.approx(plan.summary.peak_temp_c, abs=0.01)


def test_a_plan_within_the_bound_is_kept_unchanged() -> None:
    """A uniform plan whose fixed delay keeps it cool: one plan, the same commands as planning
    without the loop, no re-plan recorded; a no-delay plan (over T_u on its own grid) is not
    re-planned either (it keeps no threshold)."""
    planner = _planner(20)
    plain = planner.plan("uniform", uniform_delay_s=30.0).plan
    found = plan_within_bound(planner, "uniform", uniform_delay_s=30.0, refine=2)
    assert not found.replanned and len(found.attempts) == 1 and found.check.safe
    assert _commands_hash(found.outcome.plan) == _commands_hash(plain)
    assert "planning_t_upper_c" not in found.outcome.plan.parameters
    assert "replans" not in found.outcome.plan.parameters
    hot = plan_within_bound(planner, "no-delay", refine=2)
    assert not hot.replanned and not hot.check.safe


def test_refine_must_be_positive() -> None:
    with pytest.raises(ValueError, match="refine"):
        plan_within_bound(_planner(20), refine=0)

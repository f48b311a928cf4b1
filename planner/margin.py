"""Plans that keep T_u on finer cells too: re-plan below T_u by what a finer replay showed.

An adaptive plan is tuned to touch its working threshold on its own grid, so on cells half
as large its part peaks over T_u by that grid's discretisation error (the antenna at the
resolution rule's 0.40 mm cells: 103.0 °C on 0.20 mm against T_u = 100 °C). The promise
``laserfold plan`` makes is the part at most :data:`~thermal.DISCRETISATION_BOUND_C` over
T_u on finer cells (:class:`~thermal.DiscretisationCheck`). When a plan breaks it, the
planner plans again with its working threshold lowered by the measured excess
(fine peak − T_u) plus :data:`REPLAN_MARGIN_C`, at most :data:`MAX_REPLANS` times. A plan
that already keeps the promise is returned unchanged (a re-plan costs a whole search and a
fine replay, and the promise is what is documented), so plans within the bound keep their
hash, and so are plans over T_u on their own grid (no-delay keeps no threshold). A re-plan
is replayed on the finer cells even when it stays :data:`~thermal.CHECK_MARGIN_C` below T_u.
The plan's machine section keeps the machine's own thresholds: the plan is only more
conservative than the machine asks. T_l needs no lowering: no planner strategy reads it (the
adaptive rule waits for the pass to fit under T_u, not for the sheet to reach T_l).

Pure logic, no I/O: ``laserfold plan`` and ``laserfold demo`` call :func:`plan_within_bound`.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

from .strategies import Planner, PlanOutcome, SearchName, Strategy
from .thermal import CHECK_MARGIN_C, DiscretisationCheck, ThermalState, discretisation_check

#: a re-plan aims this far below T_u on the finer cells beyond the measured excess (°C): the
#: excess itself shifts a little with the new path (antenna: README, "thermal resolution")
REPLAN_MARGIN_C = 0.5
#: re-plans after the first plan, at most
MAX_REPLANS = 2


@dataclass(frozen=True)
class Attempt:
    """One plan of the loop: the threshold it kept and what the check found."""

    planning_t_upper_c: float
    peak_part_c: float
    fine_peak_part_c: float | None
    planning_time_s: float

    def as_dict(self) -> dict[str, Any]:
        return {
            "planning_t_upper_c": self.planning_t_upper_c,
            "peak_part_c": self.peak_part_c,
            "fine_peak_part_c": self.fine_peak_part_c,
            "planning_time_s": self.planning_time_s,
        }


@dataclass
class Margined:
    """The plan that was kept, its check, and every attempt (the last is the kept one)."""

    outcome: PlanOutcome
    check: DiscretisationCheck
    attempts: list[Attempt]

    @property
    def replanned(self) -> bool:
        return len(self.attempts) > 1


def plan_within_bound(
    planner: Planner,
    strategy: Strategy = "adaptive",
    search: SearchName = "astar",
    uniform_delay_s: float | None = None,
    refine: int = 2,
    on_edge: Callable[[], None] | None = None,
    observe: Callable[[int, float, ThermalState], None] | None = None,
) -> Margined:
    """Plan, check on ``refine`` times finer cells, and re-plan below T_u while the fine part
    peak breaks the promise (module docstring). The kept plan records the check
    (``discretisation_check``), the threshold it was planned to (``planning_t_upper_c``) and
    the attempts (``replans``: each one's threshold, peaks and planning time); its
    ``planning_time_s`` covers every attempt's search (the setup once, not the checks)."""
    if refine < 1:
        raise ValueError(f"refine must be at least 1, not {refine}")
    t_upper = planner.machine.t_upper_c
    working = t_upper
    attempts: list[Attempt] = []
    spent = 0.0
    while True:
        outcome = planner.plan(strategy, search, uniform_delay_s, on_edge, t_upper_c=working)
        # a re-plan is replayed whatever its peak: the margin's premise (no error measured at
        # the rule's cells exceeds it) is what the first plan's replay just disproved
        margin = CHECK_MARGIN_C if not attempts else 0.0
        check = discretisation_check(outcome.plan, refine, margin_c=margin, observe=observe)
        taken = outcome.plan.summary.planning_time_s
        attempts.append(Attempt(working, check.peak_part_c, check.fine_peak_part_c, taken))
        # every plan's time counts the planner's setup, which the attempts share
        spent += taken if len(attempts) == 1 else taken - planner.setup_seconds
        fine = check.fine_peak_part_c
        if (
            fine is None
            or fine <= t_upper + check.bound_c
            or check.peak_part_c > working + 1e-6  # not planned to T_u (no-delay): no use
            or len(attempts) > MAX_REPLANS
        ):
            break
        working -= fine - t_upper + REPLAN_MARGIN_C
    plan = outcome.plan
    plan.parameters["discretisation_check"] = check.as_dict()
    if len(attempts) > 1:
        plan.parameters["planning_t_upper_c"] = working
        plan.parameters["replans"] = [a.as_dict() for a in attempts]
        plan.summary.planning_time_s = spent
    return Margined(outcome, check, attempts)

"""Converged by construction: the resolution rule, and default plans replayed on finer cells.

The outside reference for a plan's promise ``peak_part_c <= T_u`` is the same timeline on
cells half as large (``thermal.replay_grid``); ``bench/convergence.py`` adds 4x and the
antenna, which take minutes.
"""

from __future__ import annotations

import math

import pytest

from laserfold.planner.profiles import Machine, Material
from laserfold.planner.strategies import Planner
from laserfold.planner.thermal import (
    CELLS_PER_SIGMA,
    DISCRETISATION_BOUND_C,
    DiscretisationCheck,
    discretisation_check,
    replay,
    replay_grid,
    resolved_cells,
)
from laserfold.planner.unfold import net_for

MATERIAL, MACHINE = Material(), Machine()


@pytest.mark.parametrize("sigma", [0.5, 1.0, 2.0])
def test_the_rule_resolves_the_heat_source(sigma: float) -> None:
    net = net_for("tetrahedron", MACHINE)
    material = Material(heat_source_sigma_mm=sigma)
    planner = Planner(net, material, MACHINE, samples=0, k=1)
    cell = planner.grid.cell_mm
    assert cell <= sigma / CELLS_PER_SIGMA + 1e-9
    assert cell > sigma / CELLS_PER_SIGMA * 0.98  # not finer than it needs
    assert planner.grid_cells == resolved_cells(net, material)
    # the proxy search grid stays coarse: planning pays the fine grid on one path only
    assert planner.search_thermal.grid.cell_mm > 2 * cell


def test_replay_grid_splits_the_plan_cells() -> None:
    plan = Planner(net_for("tetrahedron", MACHINE), MATERIAL, MACHINE, 3, 2, 20).plan().plan
    spec = plan.thermal
    fine = replay_grid(spec, refine=3)
    assert fine.origin_mm == spec.origin_mm and fine.shape == (3 * spec.shape[0], 3 * spec.shape[1])
    assert math.isclose(fine.cell_mm * 3, spec.cell_mm)
    other = replay_grid(spec, cell_mm=spec.cell_mm / 2.5)
    assert other.shape[0] * other.cell_mm >= spec.shape[0] * spec.cell_mm - 1e-9
    assert replay_grid(spec).shape == spec.shape
    with pytest.raises(ValueError):
        replay_grid(spec, refine=2, cell_mm=1.0)


def test_a_plan_is_not_called_safe_when_finer_cells_raise_its_peak() -> None:
    def check(own: float, fine: float) -> DiscretisationCheck:
        return DiscretisationCheck(2, 0.2, own, fine, 100.0, DISCRETISATION_BOUND_C)

    assert check(100.0, 101.9).safe
    assert not check(100.0, 102.1).safe
    assert check(99.0, 90.0).safe and check(99.0, 90.0).error_c == -9.0
    assert not check(100.5, 100.5).safe  # over T_u on its own grid
    # not replayed: safe only with the margin below T_u
    assert DiscretisationCheck(2, 0.2, 94.0, None, 100.0, 2.0, 5.0).safe
    assert not DiscretisationCheck(2, 0.2, 96.0, None, 100.0, 2.0, 5.0).safe


@pytest.mark.slow
def test_a_default_plan_holds_t_upper_on_twice_finer_cells() -> None:
    """Tetrahedron at the rule's grid with a small roadmap: on cells half as large the part
    stays within 2 °C of T_u, the plan is called safe, and the hard limit holds where it is
    defined (the part and the large scrap)."""
    plan = Planner(net_for("tetrahedron", MACHINE), MATERIAL, MACHINE, 5, 3).plan().plan
    assert plan.thermal.cell_mm <= MATERIAL.heat_source_sigma_mm / CELLS_PER_SIGMA + 1e-9
    check = discretisation_check(plan, 2)
    assert check.safe, check.as_dict()
    assert check.fine_peak_part_c <= MACHINE.t_upper_c + 2.0
    fine = replay(plan, replay_grid(plan.thermal, refine=2))
    assert fine.peak_c == pytest.approx(check.fine_peak_part_c, abs=0.01)  # float32 vs 64
    assert fine.peak_guarded_c <= MACHINE.t_limit_c

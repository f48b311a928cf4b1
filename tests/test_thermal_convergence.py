"""Converged by construction: the resolution rule, and default plans replayed on finer cells.

The outside reference for a plan's promise ``peak_part_c <= T_u`` is the same timeline on
cells half as large (``thermal.replay_grid``); ``bench/convergence.py`` adds 4x and the
antenna, which take minutes.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.spatial import ConvexHull

from laserfold.planner.profiles import Machine, Material
from laserfold.planner.strategies import Planner
from laserfold.planner.thermal import (
    CELLS_ACROSS_FACE,
    CELLS_PER_SIGMA,
    DISCRETISATION_BOUND_C,
    DiscretisationCheck,
    discretisation_check,
    face_width_mm,
    narrowest_face_mm,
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


@pytest.mark.parametrize("seed", range(20))
def test_a_face_width_is_its_least_extent_across(seed: int) -> None:
    """Against a brute force over 36,000 directions, on the hull of random points."""
    rng = np.random.default_rng(seed)
    points = rng.random((rng.integers(3, 12), 2)) * rng.uniform(0.5, 20.0, 2)
    polygon = points[ConvexHull(points).vertices]
    angles = np.linspace(0.0, np.pi, 36000, endpoint=False)
    extent = polygon @ np.stack([np.cos(angles), np.sin(angles)])
    brute = float((extent.max(axis=0) - extent.min(axis=0)).min())
    # the sampled directions can only miss the least one, by at most the diameter times
    # half the step: brute is a bound from above
    diameter = max(np.hypot(*(a - b)) for a in polygon for b in polygon)
    assert brute - diameter * np.pi / 36000 <= face_width_mm(polygon) <= brute + 1e-12
    assert face_width_mm(polygon[::-1]) == pytest.approx(face_width_mm(polygon))


def test_the_narrowest_face_of_the_built_in_models() -> None:
    assert narrowest_face_mm(net_for("tetrahedron", MACHINE)) == pytest.approx(15 * math.sqrt(3))
    assert narrowest_face_mm(net_for("open-cube", MACHINE)) == pytest.approx(20.0)
    assert narrowest_face_mm(net_for("antenna", MACHINE)) == pytest.approx(3.215, abs=1e-3)


def test_a_check_on_cells_that_do_not_resolve_the_faces_proves_nothing() -> None:
    """The 3975-triangle dome's re-planned plan (README): 99.3 °C on the 2x check's 0.20 mm
    cells, 3.4 cells across its 0.69 mm faces, and 114.6 °C on 0.10 mm. Not safe, whatever
    the replay reads; the same numbers on faces the check resolves are."""
    unresolved = DiscretisationCheck(2, 0.2, 89.1, 99.3, 100.0, 2.0, 0.0, 0.69)
    assert unresolved.cells_across == pytest.approx(3.45)
    assert not unresolved.resolved and not unresolved.safe
    assert not unresolved.as_dict()["resolved"] and not unresolved.as_dict()["safe"]
    resolved = DiscretisationCheck(2, 0.2, 89.1, 99.3, 100.0, 2.0, 0.0, 8 * 0.2)
    assert resolved.resolved and resolved.safe
    assert CELLS_ACROSS_FACE * 0.2 == pytest.approx(1.6)


def test_a_plan_on_cells_too_coarse_for_its_faces_is_replayed_however_cool() -> None:
    """The margin (no replay for a plan far below T_u) stands only on cells that resolve the
    faces: the tetrahedron on 14 mm cells (1.9 across its 26 mm faces; 60 °C, 40 below T_u)
    is replayed, and the check (3.7 across) calls it not safe; on 1.75 mm cells (15 across;
    98 °C) a margin of 1 °C skips the replay."""
    net = net_for("tetrahedron", MACHINE)
    coarse = Planner(net, MATERIAL, MACHINE, 3, 2, 5).plan().plan
    assert coarse.summary.peak_temp_c < MACHINE.t_upper_c - 30
    check = discretisation_check(coarse, 2, margin_c=5.0)
    assert check.fine_peak_part_c is not None
    assert not check.resolved and not check.safe
    fine = Planner(net, MATERIAL, MACHINE, 3, 2, 40).plan().plan
    assert fine.summary.peak_temp_c < MACHINE.t_upper_c - 1
    skipped = discretisation_check(fine, 2, margin_c=1.0)
    assert skipped.fine_peak_part_c is None and skipped.resolved and skipped.safe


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

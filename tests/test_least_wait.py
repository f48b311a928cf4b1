"""``LocalPlanner._least_wait`` (lanes searched in the order of their guessed wait, each
search given up once it cannot beat the best) against its reference, the plain loop over the
lanes in tour order with unbounded searches: the same lane, wait, travel and state."""

from __future__ import annotations

import math
from typing import Any

import numpy as np
import pytest

from laserfold.planner.local_planner import LocalPlanner, _PlainSteps
from laserfold.planner.profiles import Machine, Material
from laserfold.planner.strategies import Planner
from laserfold.planner.unfold import net_for


def tour_order(local: LocalPlanner, line: Any, tasks: tuple) -> tuple[int, float, float, Any]:
    best: tuple[int, float, float, Any] = (0, math.inf, 0.0, None)
    for j, task in enumerate(tasks):
        travel = line.travel(task)
        ready = line.ready(travel)
        wait = local.thermal.min_wait(
            ready, task.segment, task.power_w, task.speed_mm_s, local.t_upper_c
        )
        if wait + travel < best[1] + best[2]:
            best = (j, wait, travel, ready)
    return best


@pytest.mark.parametrize("net", ["open-cube", "pyramid"])
def test_the_least_wait_is_the_tour_order_loops(net: str, monkeypatch: pytest.MonkeyPatch) -> None:
    machine = Machine(t_lower_c=60.0, t_upper_c=70.0)  # waits on most edges
    planner = Planner(net_for(net, machine), Material(), machine, 8, 4, 25, 0)
    least_wait = LocalPlanner._least_wait
    chosen = []

    def checked(self: LocalPlanner, line: Any, tasks: tuple) -> tuple[int, float, float, Any]:
        got = least_wait(self, line, tasks)
        want = tour_order(self, line, tasks)
        assert got[:3] == want[:3]
        assert (got[3] is None) == (want[3] is None)
        if got[3] is not None:
            assert np.array_equal(got[3].padded, want[3].padded)
        chosen.append((got[0], len(tasks)))
        return got

    monkeypatch.setattr(LocalPlanner, "_least_wait", checked)
    # the Python search at every wait: it is the compiled one's reference, which
    # test_tour_kernels compares with it edge by edge
    monkeypatch.setattr(_PlainSteps, "least_wait", lambda *_: None)
    planner.plan("adaptive", "astar")
    assert len(chosen) > 50
    assert sum(j > 0 for j, _ in chosen) >= 10  # not always the first lane

"""The adaptive planner's plain steps in one kernel (``tour_kernels``) and its waits in
another (``wait_kernels.least_wait``) against their reference, the Python loop
(``LocalPlanner(compiled=False)``): every edge an A* search evaluates has the same steps,
peak, waits and arrival state, to the bit; and the kernel's offer is the tour's."""

from __future__ import annotations

import collections
import math
import sys
from typing import Any

import numpy as np
import pytest

from laserfold.planner import tour_kernels as tk
from laserfold.planner import wait_kernels as wk
from laserfold.planner.local_planner import (
    _IDENT_MASK,
    _LANE_FOLD,
    Arrival,
    LocalPlanner,
    _Tour,
)
from laserfold.planner.profiles import Machine, Material
from laserfold.planner.roadmap import GOAL, START
from laserfold.planner.search import astar
from laserfold.planner.strategies import Planner
from laserfold.planner.thermal import net_model
from laserfold.planner.unfold import net_for


def test_the_kernels_offer_is_the_tours() -> None:
    rng = np.random.default_rng(5)
    offered = np.empty(6, dtype=np.int64)
    for _ in range(300):
        count = int(rng.integers(1, 12))
        keys = np.sort(rng.choice(1000, count, replace=False))
        lanes = [
            int(k) << 21 | int(rng.integers(0, 2)) * _LANE_FOLD | i for i, k in enumerate(keys)
        ]
        lanes.sort()
        tour = object.__new__(_Tour)
        tour.lanes = lanes
        tour._after_last = int(rng.choice(lanes)) | _IDENT_MASK if rng.random() < 0.9 else -1
        last = int(rng.integers(-1, count))
        tour._last = lanes[last] if last >= 0 else -1
        tour._next = {lane: None for lane in lanes}
        limit = int(rng.integers(1, 6))
        want, _ = tour.offer(limit)
        k = tk._offer(np.array(lanes, dtype=np.int64), tour._after_last, last, limit, offered)
        assert [lanes[q] for q in offered[:k]] == want


def search_edges(
    net: str, machine: Machine, radiation: bool, compiled: bool
) -> tuple[list[Any], dict]:
    """Every edge an A* search on a 25-cell model evaluates, with what the kernel did."""
    planner = Planner(net_for(net, machine), Material(), machine, 8, 4, 25, 0)
    thermal = (
        net_model(planner.net, planner.grid, Material(), radiation=True)
        if radiation
        else planner.thermal
    )
    local = LocalPlanner(
        planner.space, planner.process, thermal, "adaptive",
        t_upper_c=machine.t_upper_c, scannable=planner._scannable, compiled=compiled,
    )  # fmt: skip
    nodes = planner.roadmap.nodes
    edges = []

    def evaluate(u: int, v: int, arrival: Arrival) -> tuple[float, Arrival, Any] | None:
        edge = local.run(nodes[u], nodes[v], arrival)
        if edge is None:
            edges.append((u, v, None))
            return None
        s = edge.arrival.thermal
        edges.append((
            u, v, edge.seconds, edge.steps, edge.peak_c, edge.delay_s, edge.arrival.position,
            s.padded.tobytes(), s.time_s, s.deposited_j, s.lost_j, s.max_c, s.cut,
        ))  # fmt: skip
        return edge.seconds, edge.arrival, edge

    roadmap = planner.roadmap
    start = Arrival(thermal.initial_state(), None)
    astar(roadmap.edges, START, GOAL, start, roadmap.heuristic, evaluate, roadmap.distance)
    return edges, {"decided": local.steps_decided, "reused": local.steps_reused}


@pytest.mark.parametrize(
    ("net", "machine", "radiation"),
    [
        ("open-cube", Machine(), False),
        ("antenna", Machine(), False),
        ("open-cube", Machine(t_lower_c=60.0, t_upper_c=70.0), False),  # waits on most edges
        ("open-cube", Machine(t_lower_c=60.0, t_upper_c=70.0), True),
    ],
)
def test_the_kernels_edges_are_the_python_loops(
    net: str, machine: Machine, radiation: bool, monkeypatch: pytest.MonkeyPatch
) -> None:
    reference, counts = search_edges(net, machine, radiation, compiled=False)
    statuses: collections.Counter[int] = collections.Counter()
    waits: collections.Counter[int] = collections.Counter()
    plain = 0
    run_steps, least_wait = tk.run_steps, wk.least_wait

    def counted(*args: Any) -> tuple:
        nonlocal plain
        result = run_steps(*args)
        statuses[result[0]] += 1
        plain += result[1]
        return result

    def counted_wait(*args: Any) -> tuple:
        result = least_wait(*args)
        waits[result[0]] += 1
        return result

    monkeypatch.setattr(tk, "run_steps", counted)
    monkeypatch.setattr(wk, "least_wait", counted_wait)
    compiled, compiled_counts = search_edges(net, machine, radiation, compiled=True)
    assert compiled == reference
    assert compiled_counts == counts and counts["reused"] > 0
    # the kernel ran a good share of the steps (at 70 °C most wait), and ended runs in each
    # of its ways
    assert plain > counts["decided"] / 3
    for status in (tk.SPENT, tk.WAIT, tk.LAST, tk.MISSING_PASS):
        assert statuses[status] > 0, status
    # and the waits were searched in the kernel (wait_kernels.least_wait), a wait found
    assert waits[wk.FOUND] > 0


def test_the_kernels_travel_is_pythons_hypot() -> None:
    """The kernel's travel times are ``math.hypot``'s to the bit (libm's ``hypot`` is not:
    ``np.hypot`` differs from it on some of these), or -1 where it leaves them to Python."""
    rng = np.random.default_rng(11)
    ends = rng.uniform(-300.0, 300.0, (60_000, 4))
    moves = [(x1 - x0, y1 - y0) for x0, y0, x1, y1 in ends.tolist()]
    moves += [(x, 0.0) for x in ends[:1000, 0].tolist()] + [(0.0, 0.0), (-0.0, 3.0), (3.0, 4.0)]
    # and far outside any work area: each coordinate scaled by up to 2**±1000
    scales = 2.0 ** rng.integers(-1000, 1000, (20_000, 2))
    extreme = [(x * a, y * b) for (x, y), (a, b) in zip(moves, scales.tolist(), strict=False)]
    pairs = moves + extreme
    libm = sum(float(np.hypot(x, y)) != math.hypot(x, y) for x, y in pairs)
    assert libm > 100  # the cases that tell the two apart are among them
    left = []
    for x, y in pairs:
        got = tk._hypot(x, y)
        if got == -1.0:
            left.append((x, y))
        else:
            assert got == math.hypot(x, y), (x, y)
    # every move of a work area is the kernel's; only extreme ratios go to Python (on 3.12+,
    # where CPython's own algorithm changed, a smaller coordinate below 2**-500 of the larger:
    # 56 % of the extreme pairs there, none on 3.11)
    assert not set(left) & set(moves)
    assert len(left) < len(extreme) * (0.01 if sys.version_info < (3, 12) else 0.7)
    for x, y in ((math.inf, 1.0), (math.nan, 1.0), (5e-324, 1e-320)):
        assert tk._hypot(x, y) == -1.0

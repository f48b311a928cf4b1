"""The generic searches against brute force on synthetic path-dependent roadmaps.

The synthetic "thermal" state is a vector of independent cells that cool exponentially; an
edge is a list of passes, each heating one cell, and its cost is the greedy minimal-wait time
that keeps every cell at or below a limit. Cells do not exchange heat, so a cooler arrival can
never make the rest of a path more expensive, and label dominance is exact for this model.
"""

from __future__ import annotations

import math
import random

import numpy as np
import pytest

from laserfold.planner.search import Label, NoPath, astar, brute_force, exact_search, refine

LIMIT = 1.0
TAU = 3.0


def run_passes(
    temps: np.ndarray, passes: list[tuple[int, float, float]]
) -> tuple[float, np.ndarray]:
    """Greedy minimal waits: before each pass, cool just enough that the pass stays <= LIMIT."""
    t = temps.copy()
    total = 0.0
    for cell, heat, duration in passes:
        if t[cell] + heat > LIMIT:
            wait = TAU * math.log(t[cell] / (LIMIT - heat))
            t *= math.exp(-wait / TAU)
            total += wait
        t[cell] += heat
        t *= math.exp(-duration / TAU)
        total += duration
    return total, t


def dominates(a: Label, b: Label) -> bool:
    if a.cost > b.cost:
        return False
    return bool(np.all(a.state * math.exp(-(b.cost - a.cost) / TAU) <= b.state + 1e-12))


def random_dag(rng: random.Random, n: int, cells: int):
    """A layered DAG with random passes per edge; node 0 is the start, n - 1 the goal."""
    graph: dict[int, list[int]] = {u: [] for u in range(n)}
    edges: dict[tuple[int, int], list[tuple[int, float, float]]] = {}
    for u in range(n - 1):
        succs = rng.sample(range(u + 1, n), k=min(3, n - 1 - u))
        for v in succs:
            graph[u].append(v)
            edges[u, v] = [
                (rng.randrange(cells), rng.uniform(0.3, 0.95), rng.uniform(0.05, 0.5))
                for _ in range(rng.randint(1, 4))
            ]
    base = {e: sum(p[2] for p in ps) for e, ps in edges.items()}
    return graph, edges, base


def heuristic_for(graph, base, goal):
    """The exact no-wait distance to the goal: admissible since waits only add time."""
    h: dict[int, float] = {}

    def dist(u: int) -> float:
        if u not in h:
            h[u] = (
                0.0
                if u == goal
                else min((base[u, v] + dist(v) for v in graph[u]), default=math.inf)
            )
        return h[u]

    for u in graph:
        dist(u)
    return h


def random_problems(seed: int, trials: int, nodes: tuple[int, int] = (4, 9)):
    """``trials`` random DAGs (n, cells, graph, edges, base, h) whose goal is reachable."""
    rng = random.Random(seed)
    for _ in range(trials):
        n, cells = rng.randint(*nodes), rng.randint(1, 3)
        graph, edges, base = random_dag(rng, n, cells)
        h = heuristic_for(graph, base, n - 1)
        if not math.isinf(h[0]):
            yield n, cells, graph, edges, base, h


def evaluator(edges):
    def evaluate(u, v, state):
        cost, t = run_passes(state, edges[u, v])
        return cost, t, (u, v)

    return evaluate


def test_exact_equals_brute_force_and_astar_never_beats_it():
    misses = 0
    trials = 60
    for n, cells, graph, edges, _, h in random_problems(4, trials):
        ev = evaluator(edges)
        start = np.zeros(cells)
        ref = brute_force(graph, 0, n - 1, start, ev)
        ex = exact_search(graph, 0, n - 1, start, h.__getitem__, ev, dominates)
        a = astar(graph, 0, n - 1, start, h.__getitem__, ev)
        assert ex.cost == pytest.approx(ref.cost, abs=1e-9)
        assert a.cost >= ref.cost - 1e-9
        misses += a.cost > ref.cost + 1e-9
        assert ex.path[0] == 0 and ex.path[-1] == n - 1
        assert len(ex.payloads) == len(ex.path) - 1
    # the paper's single-label A* is not optimal on path-dependent costs, and this shows it
    assert 0 < misses < trials


def test_astar_keeps_the_cheap_hot_arrival_and_misses_the_optimum():
    # 0 -> 1 directly is fast but leaves cell 0 hot; 0 -> 2 -> 1 is slower and cool; the last
    # edge 1 -> 3 heats cell 0 again and must wait for it, so the cool arrival wins overall
    graph = {0: [1, 2], 2: [1], 1: [3], 3: []}
    edges = {
        (0, 1): [(0, 0.9, 0.1)],
        (0, 2): [(1, 0.5, 0.3)],
        (2, 1): [(0, 0.1, 0.1)],
        (1, 3): [(0, 0.9, 0.1)],
    }
    base = {e: sum(p[2] for p in ps) for e, ps in edges.items()}
    h = heuristic_for(graph, base, 3)
    ev = evaluator(edges)
    start = np.zeros(2)
    ref = brute_force(graph, 0, 3, start, ev)
    a = astar(graph, 0, 3, start, h.__getitem__, ev)
    ex = exact_search(graph, 0, 3, start, h.__getitem__, ev, dominates)
    assert ref.path == [0, 2, 1, 3]
    assert ex.path == ref.path and ex.cost == pytest.approx(ref.cost)
    assert a.path == [0, 1, 3] and a.cost > ref.cost + 1.0


def test_astar_is_optimal_when_costs_do_not_depend_on_the_state():
    """A* finds the brute-force optimum when costs do not depend on the state, and weighted
    A* (g + W·h) a path within W times it; a weight below 1 is refused."""
    rng = random.Random(11)
    worse = 0
    for _ in range(30):
        n = rng.randint(4, 10)
        graph, _, base = random_dag(rng, n, 1)
        h = heuristic_for(graph, base, n - 1)

        def evaluate(u, v, state, base=base):
            return base[u, v], state, None

        ref = brute_force(graph, 0, n - 1, None, evaluate)
        a = astar(graph, 0, n - 1, None, h.__getitem__, evaluate)
        assert a.cost == pytest.approx(ref.cost)
        for w in (1.5, 3.0):
            got = astar(graph, 0, n - 1, None, h.__getitem__, evaluate, weight=w).cost
            assert ref.cost - 1e-9 <= got <= w * ref.cost + 1e-9
            worse += got > ref.cost + 1e-9
    assert worse > 0  # the weight does trade optimality on some of these graphs
    with pytest.raises(ValueError, match="weight"):
        astar(graph, 0, n - 1, None, h.__getitem__, evaluate, weight=0.5)


def test_infeasible_edges_and_no_path():
    graph = {0: [1, 2], 1: [3], 2: [3], 3: []}

    def evaluate(u, v, state):
        return None if (u, v) == (0, 1) else (1.0, state, (u, v))

    h = {0: 0.0, 1: 0.0, 2: 0.0, 3: 0.0}
    for search in (astar, lambda *a: exact_search(*a, lambda x, y: x.cost <= y.cost)):
        result = search(graph, 0, 3, None, h.__getitem__, evaluate)
        assert result.path == [0, 2, 3] and result.payloads == [(0, 2), (2, 3)]

    def never(u, v, state):
        return None

    with pytest.raises(NoPath):
        astar(graph, 0, 3, None, h.__getitem__, never)
    with pytest.raises(NoPath):
        brute_force(graph, 0, 3, None, never)


def test_edges_are_evaluated_only_from_expanded_nodes():
    # a long chain with a cheap shortcut: A* with an exact heuristic never expands the chain
    chain = list(range(1, 20))
    graph = {0: [1, 20], 20: [21], 21: []}
    for u in chain:
        graph[u] = [u + 1] if u < 19 else [21]
    cost = {(0, 1): 5.0, (0, 20): 1.0, (20, 21): 1.0}
    cost.update({(u, graph[u][0]): 1.0 for u in chain})
    h = heuristic_for(graph, cost, 21)
    calls = []

    def evaluate(u, v, state):
        calls.append((u, v))
        return cost[u, v], state, None

    result = astar(graph, 0, 21, None, h.__getitem__, evaluate)
    assert result.path == [0, 20, 21]
    assert set(calls) == {(0, 1), (0, 20), (20, 21)}


def test_refine_takes_every_number_from_the_real_evaluation():
    # the proxy sees no heat, so it picks the direct path; the real evaluation adds its waits
    for n, cells, graph, edges, base, h in random_problems(3, 20):

        def proxy(u, v, state, base=base):
            return base[u, v], state, "proxy"

        chosen = astar(graph, 0, n - 1, None, h.__getitem__, proxy).path
        ev, start = evaluator(edges), np.zeros(cells)
        result = refine(graph, chosen, n - 1, start, h.__getitem__, ev)
        assert result.path == chosen and result.research_from == []
        assert result.edges_evaluated == len(chosen) - 1
        cost, state = 0.0, start
        for u, v in zip(chosen, chosen[1:], strict=False):
            c, state, _ = ev(u, v, state)
            cost += c
        assert result.cost == pytest.approx(cost, rel=1e-12)
        assert result.payloads == list(zip(chosen, chosen[1:], strict=False))
        assert np.array_equal(result.labels[-1].state, state)


def test_refine_searches_again_from_the_edge_the_real_evaluation_rejects():
    # the proxy likes 0 -> 1 -> 2 -> 5; the real evaluation cannot run 1 -> 2 and must go
    # 1 -> 3 -> 5 or 1 -> 4 -> 5 (cheaper) from the state it reached node 1 with
    graph = {0: [1], 1: [2, 3, 4], 2: [5], 3: [5], 4: [5], 5: []}
    real = {(0, 1): 1.0, (1, 3): 2.0, (1, 4): 1.5, (2, 5): 1.0, (3, 5): 1.0, (4, 5): 1.0}
    h = dict.fromkeys(graph, 0.0)
    seen_states = []

    def evaluate(u, v, state):
        seen_states.append((u, v, state))
        if (u, v) not in real:
            return None
        return real[u, v], state + [v], (u, v)

    result = refine(graph, [0, 1, 2, 5], 5, [0], h.__getitem__, evaluate)
    assert result.path == [0, 1, 4, 5] and result.research_from == [1]
    assert result.cost == pytest.approx(3.5)
    assert result.payloads == [(0, 1), (1, 4), (4, 5)]
    assert result.labels[-1].state == [0, 1, 4, 5]
    # the new search starts from the state the real evaluation arrived at node 1 with
    assert all(state == [0, 1] for u, _, state in seen_states if u == 1)
    assert result.edges_evaluated == len(seen_states)

    def dead_end(u, v, state):
        return None if u == 1 else (1.0, state, None)

    with pytest.raises(NoPath):
        refine(graph, [0, 1, 2, 5], 5, [0], h.__getitem__, dead_end)
    with pytest.raises(ValueError, match="ends at the goal"):
        refine(graph, [0, 1, 2], 5, [0], h.__getitem__, evaluate)


# --- configuration space and roadmap on the hand-made net of test_plan_check ---------------


def hand_space():
    from test_plan_check import FOLD_PASSES, make_net

    from laserfold.planner.configuration import ConfigurationSpace

    net = make_net()
    scanned = net.scanned_creases()
    return ConfigurationSpace(
        net,
        {c.id: [c.target_angle / FOLD_PASSES] * FOLD_PASSES for c in scanned},
        {c.id: math.dist(*c.segment) / 30.0 for c in scanned},
        {c.id: 10 * math.dist(*c.segment) / 100.0 for c in net.cuts},
    )


def test_workplane_rule_cut_sets_and_angles():
    space = hand_space()
    assert [c.id for c in space.creases] == [0, 1, 2]  # crease 3 is flat
    i0, i1, i2 = (space.index[c] for c in (0, 1, 2))
    p = space.start()
    assert space.valid(p) and space.valid(space.goal())
    assert space.eligible(p, i1) and space.eligible(p, i2) and not space.eligible(p, i0)
    p[i0] = 1  # crease 0 started while crease 1 (below it) is flat: not in the work plane
    assert not space.valid(p)
    p[i1] = 3
    assert space.valid(p) and not space.eligible(p, i1)
    assert space.cuts_done(space.start()) == frozenset()
    assert space.cuts_done(p) == {0, 1, 2, 3, 4}
    assert space.final_cuts == {8, 9, 10, 11}
    assert space.cuts_done(space.goal()) == frozenset(range(12))
    np.testing.assert_allclose(space.angles(space.goal()), [0.5, 0.3, 0.4, 0.0])
    np.testing.assert_allclose(space.angles(p), [0.5 / 3, 0.3, 0.0, 0.0])


def test_metric_is_additive_and_one_way():
    space = hand_space()
    rng = np.random.default_rng(0)
    from laserfold.planner.roadmap import schedule_samples

    chain = [space.start(), *schedule_samples(space, rng, 5), space.goal()]
    assert all(space.valid(p) for p in chain)
    for a, b, c in zip(chain, chain[1:], chain[2:], strict=False):
        assert space.leq(a, b) and space.leq(b, c)
        assert space.distance(a, c) == pytest.approx(space.distance(a, b) + space.distance(b, c))
        if not np.array_equal(a, b):
            assert space.distance(b, a) == math.inf
    total_folds = sum(3 * math.dist(*c.segment) / 30.0 for c in space.creases)
    total_cuts = sum(space.cut_seconds.values())
    assert space.distance(space.start(), space.goal()) == pytest.approx(total_folds + total_cuts)


def test_roadmap_is_seeded_forward_and_connected():
    from laserfold.planner.roadmap import GOAL, START, build_roadmap

    space = hand_space()
    a = build_roadmap(space, samples=12, k=4, seed=3)
    b = build_roadmap(space, samples=12, k=4, seed=3)
    assert a.edges == b.edges and all(
        np.array_equal(x, y) for x, y in zip(a.nodes, b.nodes, strict=True)
    )
    assert len(a.nodes) == 14
    assert len({tuple(p) for p in a.nodes}) == len(a.nodes)
    for u, succs in a.edges.items():
        for v in succs:
            assert math.isfinite(a.distance(u, v)) and u != v
    reach, stack = {START}, [START]
    while stack:
        for v in a.edges[stack.pop()]:
            if v not in reach:
                reach.add(v)
                stack.append(v)
    assert reach == set(range(len(a.nodes)))
    for u in range(len(a.nodes)):  # every node reaches the goal
        assert u == GOAL or a.edges[u]
    assert a.heuristic(GOAL) == 0.0
    assert a.heuristic(START) == pytest.approx(space.distance(space.start(), space.goal()))


def test_roadmap_rejects_configurations_the_geometry_forbids():
    from laserfold.planner.roadmap import build_roadmap

    space = hand_space()
    i2 = space.index[2]
    roadmap = build_roadmap(space, samples=8, k=3, seed=1, valid=lambda p: p[i2] == 0)
    assert len(roadmap.nodes) > 2
    assert all(p[i2] == 0 for p in roadmap.nodes[2:])


def test_roadmap_drops_edges_whose_motion_collides_and_keeps_the_goal_reachable():
    from laserfold.planner.roadmap import GOAL, build_roadmap

    space = hand_space()
    i1 = space.index[1]

    def free(p, q):  # forbid finishing crease 1 in one motion from flat
        return not (p[i1] == 0 and q[i1] == space.passes[i1])

    roadmap = build_roadmap(space, samples=10, k=3, seed=2, free=free)
    nodes = roadmap.nodes
    for u, succs in roadmap.edges.items():
        assert all(free(nodes[u], nodes[v]) for v in succs)
        can_move = any(
            v != u and space.leq(nodes[u], nodes[v]) and free(nodes[u], nodes[v])
            for v in range(len(nodes))
        )
        assert bool(succs) == (u != GOAL and can_move)


def test_lazy_roadmap_checks_motions_only_when_asked_and_ends_as_the_eager_one():
    from laserfold.planner.roadmap import GOAL, START, build_roadmap

    space = hand_space()
    i1 = space.index[1]
    calls = []

    def free(p, q):  # forbid finishing crease 1 in one motion from flat
        calls.append(1)
        return not (p[i1] == 0 and q[i1] == space.passes[i1])

    eager = build_roadmap(space, samples=10, k=3, seed=2, free=free)
    calls.clear()
    lazy = build_roadmap(space, samples=10, k=3, seed=2, free=free, lazy=True)
    assert calls == [] and lazy.checked == {}
    everything = build_roadmap(space, samples=10, k=3, seed=2)
    assert lazy.edges == everything.edges  # unchecked, it is the roadmap of free motions
    # a path's motions are checked in order, once each
    path = [START, *lazy.edges[START][:1], GOAL]
    lazy.first_blocked(path)
    lazy.first_blocked(path)
    assert len(calls) == len(lazy.checked) <= len(path) - 1
    lazy.check_all()
    assert lazy.edges == eager.edges and lazy.blocked
    assert all(not free(lazy.nodes[u], lazy.nodes[v]) for u, v in lazy.blocked)


def test_lazy_roadmap_gives_a_node_that_lost_its_last_edge_its_next_node_ahead():
    from laserfold.planner.roadmap import build_roadmap

    space = hand_space()
    roadmap = build_roadmap(space, samples=10, k=3, seed=2, free=lambda p, q: True, lazy=True)
    u = next(u for u, vs in roadmap.edges.items() if len(vs) == 1 and len(roadmap.ahead[u]) > 1)
    (v,) = roadmap.edges[u]
    roadmap.checked[u, v] = False
    roadmap.drop(u, v)
    assert roadmap.edges[u] == [next(w for w in roadmap.ahead[u] if w != v)]
    assert roadmap.blocked == [(u, v)]


def test_astar_lower_bound_skips_only_edges_whose_result_would_be_discarded():
    saved = 0
    for n, cells, graph, edges, base, h in random_problems(7, 40, nodes=(5, 10)):
        ev, start = evaluator(edges), np.zeros(cells)
        plain = astar(graph, 0, n - 1, start, h.__getitem__, ev)
        bounded = astar(
            graph, 0, n - 1, start, h.__getitem__, ev, lambda u, v, base=base: base[u, v]
        )
        assert bounded.path == plain.path and bounded.cost == plain.cost
        assert bounded.edges_evaluated <= plain.edges_evaluated
        saved += plain.edges_evaluated - bounded.edges_evaluated
    assert saved > 0


def test_weighted_astar_evaluates_fewer_edges_on_the_thermal_problems():
    """On the heat problems (costs depend on the arrival), a weight expands toward the goal:
    over the random problems it evaluates fewer edges in all, and every path is feasible."""
    plain = weighted = 0
    for _n, cells, graph, edges, _base, h in random_problems(4, 40, (8, 14)):
        start = np.zeros(cells)
        a = astar(graph, 0, max(graph), start, h.__getitem__, evaluator(edges))
        b = astar(graph, 0, max(graph), start, h.__getitem__, evaluator(edges), weight=3.0)
        plain, weighted = plain + a.edges_evaluated, weighted + b.edges_evaluated
        assert b.path[0] == 0 and b.path[-1] == max(graph)
        assert b.cost == pytest.approx(run_path(edges, b.path, cells))
    assert weighted < plain


def run_path(edges, path, cells: int) -> float:
    """The cost of a path by running its edges' passes in order from a cold sheet."""
    t, total = np.zeros(cells), 0.0
    for u, v in zip(path, path[1:], strict=False):
        cost, t = run_passes(t, edges[u, v])
        total += cost
    return total

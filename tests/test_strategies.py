"""The planner end to end on built-in models: the targets of issue 4 and the local planner.

Default profiles unless a test says otherwise. The full-size antenna runs are marked slow.
"""

from __future__ import annotations

import math
from functools import cache

import numpy as np
import pytest

from laserfold.planner.local_planner import CUT_LEAD_LEVELS, Arrival, LocalPlanner
from laserfold.planner.plan_check import check_plan
from laserfold.planner.profiles import Machine, Material
from laserfold.planner.roadmap import GOAL, START
from laserfold.planner.search import Label, brute_force
from laserfold.planner.strategies import UNIFORM_DELAY_STEP_S, Planner
from laserfold.planner.thermal import simulate_commands
from laserfold.planner.unfold import net_for

MATERIAL, MACHINE = Material(), Machine()


@cache
def net(model: str):
    """The model unfolded for the default machine (thresholds do not change the net)."""
    return net_for(model, MACHINE)


@cache
def planner(model: str, samples: int = 8, k: int = 4, grid: int = 50, seed: int = 0) -> Planner:
    return Planner(net(model), MATERIAL, MACHINE, samples, k, grid, seed)


@cache
def plans(model: str, samples: int = 8, k: int = 4):
    p = planner(model, samples, k)
    out = {s: p.plan(s).plan for s in ("adaptive", "uniform", "no-delay")}
    out["uniform-2s"] = p.plan("uniform", uniform_delay_s=2.0).plan
    return out


def assert_targets(result, t_upper: float) -> None:
    adaptive, tuned, none = result["adaptive"], result["uniform"], result["no-delay"]
    uniform = result["uniform-2s"]
    for plan in result.values():
        assert check_plan(plan) == []
    assert adaptive.summary.peak_temp_c <= t_upper + 1e-6
    assert max(c.predicted_max_c for c in adaptive.commands) <= t_upper + 1e-6
    assert none.summary.peak_temp_c > t_upper
    assert none.summary.delays == 0
    ratio_none = adaptive.summary.fabrication_time_s / none.summary.fabrication_time_s
    ratio_uniform = adaptive.summary.fabrication_time_s / uniform.summary.fabrication_time_s
    assert ratio_none <= 1.3 and ratio_uniform <= 0.6
    # the tuned uniform delay is safe and still slower than the adaptive plan
    assert tuned.summary.peak_temp_c <= t_upper
    assert adaptive.summary.fabrication_time_s < tuned.summary.fabrication_time_s


def test_open_cube_meets_the_targets():
    assert_targets(plans("open-cube"), MACHINE.t_upper_c)


@pytest.mark.slow
def test_antenna_meets_the_targets_with_the_papers_roadmap():
    result = plans("antenna", samples=20, k=10)
    assert len(net("antenna").faces) >= 150
    assert_targets(result, MACHINE.t_upper_c)


def test_plans_are_deterministic_and_carry_their_parameters():
    a = planner("open-cube").plan("adaptive").plan
    b = Planner(net("open-cube"), MATERIAL, MACHINE, 8, 4, 50, 0).plan("adaptive").plan
    assert [c.model_dump() for c in a.commands] == [c.model_dump() for c in b.commands]
    assert a.parameters["samples"] == 8 and a.parameters["k"] == 4 and a.parameters["seed"] == 0
    assert a.parameters["path"][0] == START and a.parameters["path"][-1] == GOAL
    assert a.parameters["cut_lead_levels"] == CUT_LEAD_LEVELS
    assert planner("open-cube").plan("no-delay").plan.parameters["cut_lead_levels"] is None
    assert a.thermal.shape == (50, 50)
    assert a.summary.planning_time_s > 0


def test_summary_matches_the_commands():
    plan = plans("open-cube")["adaptive"]
    s = plan.summary
    end = plan.commands[-1].start_s + plan.commands[-1].duration_s
    assert s.fabrication_time_s == pytest.approx(end)
    folds = [c for c in plan.commands if c.op == "fold"]
    rate = sum(abs(c.angle_delta) for c in folds) / sum(c.duration_s for c in folds)
    assert s.path_length_rad == pytest.approx(s.fabrication_time_s * rate)
    assert MATERIAL.ambient_c < s.avg_max_temp_c < s.peak_temp_c


def test_uniform_waits_before_every_pass_but_the_first():
    plan = plans("open-cube")["uniform-2s"]
    passes = [c for c in plan.commands if c.op != "delay"]
    delays = [c for c in plan.commands if c.op == "delay"]
    assert len(delays) == len(passes) - 1
    assert all(d.seconds == 2.0 for d in delays)
    assert plan.commands[0].op != "delay"


def test_the_tuned_uniform_delay_is_the_shortest_safe_one():
    tuned = plans("open-cube")["uniform"]
    delay = tuned.parameters["uniform_delay_s"]
    assert tuned.parameters["uniform_delay_tuned"] and delay > 0
    delays = [c.seconds for c in tuned.commands if c.op == "delay"]
    assert delays and all(d == delay for d in delays)
    assert tuned.summary.peak_temp_c <= MACHINE.t_upper_c
    p = planner("open-cube")
    shorter = p.plan("uniform", uniform_delay_s=delay - UNIFORM_DELAY_STEP_S).plan
    assert shorter.summary.peak_temp_c > MACHINE.t_upper_c
    # a path as fast as the fixed-delay baseline's once the delays are taken out (the
    # delays are one per pass but the first on every path, so they do not choose it)
    fixed = plans("open-cube")["uniform-2s"]
    assert tuned.summary.fabrication_time_s - delay * len(delays) == pytest.approx(
        fixed.summary.fabrication_time_s - 2.0 * len(delays)
    )


def test_baselines_run_one_crease_at_a_time_and_each_cut_whole():
    p = planner("open-cube")
    tasks = p.local_planner("no-delay").order(p.space.start(), p.space.goal())
    runs = [(t.op, t.ident) for t in tasks]
    changes = sum(a != b for a, b in zip(runs, runs[1:], strict=False))
    assert changes + 1 == len(set(runs))  # every cut and every crease is one contiguous run
    assert len(tasks) == p.space.passes.sum() + MATERIAL.cut_passes * len(p.net.cuts)


def test_adaptive_edges_keep_every_pass_below_t_upper_and_wait_only_when_needed():
    p = planner("open-cube")
    hot = Machine(t_lower_c=40.0, t_upper_c=60.0)
    local = LocalPlanner(p.space, p.process, p.thermal, "adaptive", t_upper_c=hot.t_upper_c)
    edge = local.run(p.space.start(), p.space.goal(), Arrival(p.thermal.initial_state(), None))
    assert edge is not None and edge.delay_s > 0
    assert edge.peak_c <= hot.t_upper_c + 1e-9
    assert all(s.peak_c <= hot.t_upper_c + 1e-9 for s in edge.steps)
    # each delay is needed: the pass after it, started without the delay, exceeds T_u
    steps = edge.steps
    state, position = p.thermal.initial_state(), None
    for s, nxt in zip(steps, steps[1:], strict=False):
        if s.op == "delay":
            travel = p.process.travel_seconds(position, nxt.segment[0])
            early = p.thermal.scan(
                p.thermal.cool(state, travel), nxt.segment, nxt.power_w, nxt.speed_mm_s
            )
            assert early[1] > hot.t_upper_c
            break
        if s.op in ("cut", "fold"):
            if position is not None:
                state = p.thermal.cool(state, p.process.travel_seconds(position, s.segment[0]))
            state, _ = p.thermal.scan(state, s.segment, s.power_w, s.speed_mm_s)
            if (
                s.op == "cut"
                and sum(x.op == "cut" and x.ident == s.ident for x in steps[: steps.index(s) + 1])
                == MATERIAL.cut_passes
            ):
                state = p.thermal.complete_cut(state, s.ident)
            position = s.segment[1]


def test_a_hidden_crease_makes_the_edge_infeasible():
    p = planner("open-cube")
    local = LocalPlanner(
        p.space, p.process, p.thermal, "adaptive", scannable=lambda progress, i: i != 0
    )
    assert (
        local.run(p.space.start(), p.space.goal(), Arrival(p.thermal.initial_state(), None)) is None
    )
    fixed = LocalPlanner(
        p.space, p.process, p.thermal, "no-delay", scannable=lambda progress, i: i != 0
    )
    assert fixed.run(p.space.start(), p.space.goal(), Arrival(None, None), simulate=False) is None


def test_dominance_of_labels():
    p = planner("open-cube")
    start = p.thermal.initial_state()
    hot, _ = p.thermal.scan(start, p.space.creases[0].segment, 20.0, 200.0)
    cool = Label(1, 10.0, Arrival(start, (0.0, 0.0)))
    warm = Label(1, 10.0, Arrival(hot, (0.0, 0.0)))
    assert p._dominates(cool, warm) and not p._dominates(warm, cool)
    # the same heat arriving a minute later and a minute cooler is no better
    later = Label(1, 70.0, Arrival(p.thermal.cool(hot, 60.0), (0.0, 0.0)))
    assert p._dominates(warm, later) and not p._dominates(later, warm)
    far = Label(1, 10.0 + 1e-4, Arrival(start, (100.0, 100.0)))
    assert not p._dominates(cool, far)  # cooler, but cannot travel there in time


@pytest.mark.parametrize("seed", [0, 1])
def test_exact_search_equals_brute_force_and_astar_is_never_better(seed):
    strict = Machine(t_lower_c=60.0, t_upper_c=70.0)
    p = Planner(net("tetrahedron"), MATERIAL, strict, samples=5, k=3, grid=12, seed=seed)
    p.roadmap.check_all()  # brute force enumerates every edge: check their motions first
    evaluate = p.evaluator(p.local_planner("adaptive"))
    best = brute_force(
        p.roadmap.edges, START, GOAL, Arrival(p.thermal.initial_state(), None), evaluate
    )
    exact = p.plan("adaptive", "exact")
    astar = p.plan("adaptive", "astar")
    assert exact.search.cost == pytest.approx(best.cost, rel=1e-9)
    assert astar.search.cost >= best.cost * (1 - 1e-9)
    assert check_plan(exact.plan) == [] and exact.plan.summary.peak_temp_c <= 70.0 + 1e-6
    assert math.isclose(exact.plan.summary.fabrication_time_s, exact.search.cost, rel_tol=1e-9)
    assert np.isfinite(exact.plan.summary.avg_max_temp_c)


def test_adaptive_search_ranks_on_the_proxy_grid_and_plans_at_the_requested_one():
    p = planner("open-cube")
    plan = plans("open-cube")["adaptive"]
    assert p.search_grid_cells == 25 < p.grid_cells == 50
    assert p.search_thermal.grid.shape == (25, 25) and plan.thermal.shape == (50, 50)
    params = plan.parameters
    assert params["search_grid"] == 25 and params["research_from"] == []
    assert params["edges_evaluated"] == params["search_edges_evaluated"] + len(params["path"]) - 1
    # every prediction is the requested grid's: replaying the commands there reproduces them
    history = simulate_commands(p.thermal, plan.commands)
    predicted = [c.predicted_max_c for c in plan.commands]
    np.testing.assert_allclose(history.command_end_c, predicted, atol=1e-6)
    assert history.peak_c <= MACHINE.t_upper_c + 1e-6
    # no proxy when the requested grid is no finer than it
    coarse = Planner(net("open-cube"), MATERIAL, MACHINE, 8, 4, 20, 0)
    assert coarse.search_thermal is coarse.thermal


@pytest.mark.parametrize("t_upper", [MACHINE.t_upper_c, 60.0])
def test_edges_from_one_arrival_reuse_each_others_decisions_to_the_bit(t_upper):
    p = planner("open-cube")

    def local() -> LocalPlanner:
        return LocalPlanner(
            p.space, p.process, p.thermal, "adaptive", t_upper_c=t_upper, scannable=p._scannable
        )

    shared = local()
    start = Arrival(p.thermal.initial_state(), None)
    nodes, succs = p.roadmap.nodes, p.roadmap.edges[START]
    waits = 0
    for v in succs:
        reused = shared.run(nodes[START], nodes[v], start)
        fresh = local().run(nodes[START], nodes[v], start)
        assert reused is not None and fresh is not None
        assert reused.steps == fresh.steps
        assert reused.seconds == fresh.seconds and reused.delay_s == fresh.delay_s
        assert np.array_equal(reused.arrival.thermal.field, fresh.arrival.thermal.field)
        waits += sum(s.op == "delay" for s in reused.steps)
    assert 0 < shared.steps_reused < shared.steps_decided
    assert (waits > 0) == (t_upper < MACHINE.t_upper_c)


def test_reuse_keeps_only_the_runs_its_memory_budget_allows(monkeypatch):
    from laserfold.planner import local_planner

    monkeypatch.setattr(local_planner, "TRACE_BUDGET_BYTES", 0)
    p = planner("open-cube")
    shared = p.local_planner("adaptive")
    start = Arrival(p.thermal.initial_state(), None)
    nodes = p.roadmap.nodes
    for v in p.roadmap.edges[START]:
        reused = shared.run(nodes[START], nodes[v], start)
        fresh = p.local_planner("adaptive").run(nodes[START], nodes[v], start)
        assert reused is not None and fresh is not None and reused.steps == fresh.steps
        assert shared._traces is not None and len(shared._traces[2]) == 1


def test_planning_checks_its_paths_motions_and_searches_around_a_blocked_one():
    p = Planner(net("open-cube"), MATERIAL, MACHINE, 8, 4, 50, 0)  # its own: the test blocks
    first = p.plan("no-delay").plan.parameters
    path = first["path"]
    assert first["blocked_motions"] == [] and first["motion_checks"] == len(path) - 1
    u, v = path[0], path[1]
    nodes, real = p.roadmap.nodes, p.roadmap.free
    assert real is not None

    def free(a, b):
        return not (np.array_equal(a, nodes[u]) and np.array_equal(b, nodes[v])) and real(a, b)

    p.roadmap.free = free
    del p.roadmap.checked[u, v]
    again = p.plan("no-delay").plan
    assert again.parameters["blocked_motions"] == [[u, v]]
    assert (u, v) not in zip(again.parameters["path"], again.parameters["path"][1:], strict=False)
    assert check_plan(again) == []
    assert all(
        p.roadmap.checked[e]
        for e in zip(again.parameters["path"], again.parameters["path"][1:], strict=False)
    )


def test_the_lower_bound_is_below_every_plan_and_counts_every_pass():
    result = plans("open-cube")
    bound = planner("open-cube").lower_bound
    for plan in result.values():
        assert plan.parameters["lower_bound_s"] == pytest.approx(bound.seconds)
        assert bound.seconds <= plan.summary.fabrication_time_s
        beam = sum(c.duration_s for c in plan.commands if c.op != "delay")
        assert bound.beam_s == pytest.approx(beam)  # every plan runs every pass once
        travel = (
            plan.summary.fabrication_time_s
            - beam
            - sum(c.duration_s for c in plan.commands if c.op == "delay")
        )
        assert 0 < bound.travel_s <= travel + 1e-9


def test_the_travel_bound_on_two_segments():
    # one pass along each of two parallel 10 mm lines 3 mm apart, both left to right: the one
    # move goes from a right end to the other line's left end (10.44 mm); the bound sends each
    # unit to its nearest point of the other kind (10 mm each) and drops the longest move
    from collections import Counter

    from laserfold.planner.bounds import _nearest_travel

    balance = Counter({(10.0, 0.0): 1, (0.0, 0.0): -1, (10.0, 3.0): 1, (0.0, 3.0): -1})
    assert _nearest_travel(balance) == pytest.approx(10.0)  # each unit to its nearest: 10 mm


@pytest.mark.parametrize("rings", [3, 6])
def test_every_strategy_plans_the_benchmark_domes_validly(rings):
    # bench/planning.py's growth models (dome(50, 8, rings=R): 50 and 191 triangles) on a
    # small roadmap and grid; the bench checks its full-size plans with check_plan too
    from laserfold.planner.mesh_io import validate_mesh
    from laserfold.planner.models import dome
    from laserfold.planner.unfold import unfold

    name = f"dome-{rings}"
    dome_net = unfold(validate_mesh(dome(50.0, 8.0, rings=rings), name), name, MACHINE)
    p = Planner(dome_net, MATERIAL, MACHINE, samples=6, k=4, grid=16, seed=0)
    for strategy, delay in (("adaptive", None), ("no-delay", None), ("uniform", None),
                            ("uniform", 2.0)):  # fmt: skip
        plan = p.plan(strategy, uniform_delay_s=delay).plan
        assert check_plan(plan) == [], (strategy, delay)
        assert plan.summary.fabrication_time_s >= p.lower_bound.seconds
    assert p.plan("adaptive").plan.summary.peak_temp_c <= MACHINE.t_upper_c


def test_adaptive_cuts_start_once_the_creases_two_levels_below_have_opened():
    # the antenna's tree is 13 creases deep: a crease's own cuts (those no crease below it
    # needs) start after every crease CUT_LEAD_LEVELS + 1 or more levels below it is
    # finished, before its own first fold, and for some crease before its children finish
    p = Planner(net("antenna"), MATERIAL, MACHINE, samples=4, k=3, grid=16, seed=0)
    space = p.space
    edge = p.local_planner("adaptive").run(
        space.start(), space.goal(), Arrival(p.thermal.initial_state(), None)
    )
    assert edge is not None
    first_cut: dict[int, float] = {}
    first_fold: dict[int, float] = {}
    last_fold: dict[int, float] = {}
    for s in edge.steps:
        if s.op == "cut":
            first_cut.setdefault(s.ident, s.start_s)
        elif s.op == "fold":
            first_fold.setdefault(s.ident, s.start_s)
            last_fold[s.ident] = s.start_s
    ident = {i: c.id for i, c in enumerate(space.creases)}
    earlier_than_the_papers_rule = 0
    for a in range(space.n):
        below = [int(j) for j in space.below[a]]
        own = space.frees[a].difference(*(space.frees[j] for j in below))
        if not own or not below:
            continue
        start = min(first_cut[c] for c in own)
        levels = {j: len(space.above[j]) - len(space.above[a]) for j in below}
        far = [j for j in below if levels[j] > CUT_LEAD_LEVELS]
        assert all(last_fold[ident[j]] < start for j in far), a
        assert max(first_cut[c] for c in own) < first_fold[ident[a]]
        earlier_than_the_papers_rule += start < max(last_fold[ident[j]] for j in below)
    assert earlier_than_the_papers_rule > 0


def test_a_small_visibility_memo_changes_nothing_but_its_size(monkeypatch):
    """The visibility memo keeps only the latest answers; forgetting the rest only asks the
    checker again, so the plan is the same, and the memo never exceeds its bound."""
    from laserfold.planner import strategies

    full = planner("open-cube").plan("adaptive", "astar").plan
    monkeypatch.setattr(strategies, "SCANNABLE_MEMO", 8)
    small = Planner(net("open-cube"), Material(), Machine(), 8, 4, 50, 0)
    plan = small.plan("adaptive", "astar").plan
    assert len(small._scannable_memo) <= 8
    assert [c.model_dump() for c in plan.commands] == [c.model_dump() for c in full.commands]


def test_a_search_weight_trusts_the_local_planner_and_is_recorded():
    """Weighted A* on the antenna's roadmap: far fewer edges evaluated than Algorithm 1, a
    plan that passes the checker at or below T_u and within the weight of A*'s fabrication
    time; the weight is recorded for the adaptive plan, not for the exact baselines; weight 1
    is the default search, and a weight below 1 is refused."""
    paper = planner("antenna").plan("adaptive").plan
    weighted_planner = Planner(net("antenna"), MATERIAL, MACHINE, 8, 4, 50, 0, search_weight=3.0)
    weighted = weighted_planner.plan("adaptive").plan
    assert check_plan(weighted) == []
    assert weighted.summary.peak_temp_c <= MACHINE.t_upper_c + 1e-6
    assert weighted.parameters["search_weight"] == 3.0 and paper.parameters["search_weight"] == 1.0
    assert (
        weighted.parameters["search_edges_evaluated"] < paper.parameters["search_edges_evaluated"]
    )
    assert weighted.summary.fabrication_time_s <= 3.0 * paper.summary.fabrication_time_s
    assert weighted_planner.plan("no-delay").plan.parameters["search_weight"] is None
    one = Planner(net("antenna"), MATERIAL, MACHINE, 8, 4, 50, 0, search_weight=1.0)
    assert [c.model_dump() for c in one.plan("adaptive").plan.commands] == [
        c.model_dump() for c in paper.commands
    ]
    for bad in (0.5, math.inf, math.nan, True):
        with pytest.raises(ValueError, match="search weight"):
            Planner(net("tetrahedron"), MATERIAL, MACHINE, 3, 2, 12, 0, search_weight=bad)

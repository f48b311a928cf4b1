"""Planning benchmark: the antenna-class model with 20 samples and K = 10 (the paper's setup).

Runs the adaptive planner with A* at 50 x 50 and 200 x 200 cells and the exact search at
50 x 50, plus the two baselines at 50 x 50 for the ratios of issue 4 (adaptive <= 1.3 x
no-delay and <= 0.6 x uniform). A* ranks edges on the planner's proxy grid
(``search_grid``, 25 cells) and plans the chosen path at the requested grid; ``astar_50_full``
is A* searching at 50 x 50 itself, and ``proxy_fabrication_ratio`` what the proxy costs in
plan quality (its fabrication time over the full search's, same roadmap). Then, on small
models and small roadmaps where every path can be enumerated, it counts how often the
paper's single-label A* misses the brute-force optimum and checks that the exact search never
does.

Then ``growth``: the adaptive A* on shallow domes ``dome(50, 8, rings=R)`` of 50, 191, 519,
1007 and 2039 triangles at 50 and 200 cells (20 samples, K 10), one row each with the plan's
fabrication time, the no-delay baseline's (the same roadmap; its timing does not depend on the
grid), the lower bound (beam time + least travel, ``planner/bounds.py``), their ratio and the
peak, and for the 50-cell rows the part's peak replayed on cells half as large
(``peak_part_2x_c``, with ``resolved_2x``: whether those cells resolve the net's narrowest
face, ``thermal.CELLS_ACROSS_FACE``); ``growth_slope`` is the log-log slope of planning time
over triangles from 191 to 2039 per grid. ``growth_weighted`` (and its slopes) repeats the
rows at both grids with the weighted search (``--search-weight 3``; ``astar_50_weighted`` for
the antenna), which trusts the local planner's order and evaluates a tenth of the edges; from
519 triangles up its plans are weight 1's, so there its 200-cell rows time little more than
the fine run. ``--quick`` leaves out 2039 triangles
(CI). ``cli_startup_s`` is ``bench/cli_startup.py``'s figure (min of 5 fresh processes).

    .venv/bin/python bench/planning.py [--json] [--model antenna] [--skip-optimality]
                                       [--quick] [--skip-growth]

The paper reports 175 s of planning in single-threaded C++ at 50 x 50 for its antenna; the
targets (issue #14) are <= 1 s at 50 x 50 for the antenna, <= 10 s at 200 x 200 for 1007
triangles, <= 30 s for 2039, a growth slope <= 1.2, and adaptive / no-delay <= 1.15 on the
antenna and <= 1.30 at 1007 triangles.
"""

from __future__ import annotations

import itertools
import math
import sys
import time
from typing import Any

from _common import bench_parser, report
from cli_startup import cli_startup

from laserfold.planner.local_planner import Arrival
from laserfold.planner.mesh_io import validate_mesh
from laserfold.planner.models import dome
from laserfold.planner.plan_check import check_plan
from laserfold.planner.planfile import Plan
from laserfold.planner.profiles import Machine, Material
from laserfold.planner.roadmap import GOAL, START
from laserfold.planner.search import SearchLimit, brute_force
from laserfold.planner.strategies import Planner
from laserfold.planner.thermal import discretisation_check
from laserfold.planner.unfold import net_for, unfold

#: small models, seeds and roadmap sizes for the optimality count (brute force is exponential),
#: with a low T_u so that the delays, which make the cost depend on the path, are not rare
OPTIMALITY_MODELS = ("tetrahedron", "open-cube", "pyramid")
OPTIMALITY_SEEDS = range(4)
OPTIMALITY_SAMPLES, OPTIMALITY_K, OPTIMALITY_GRID = 5, 3, 12
OPTIMALITY_T_UPPER_C, OPTIMALITY_T_LOWER_C = 70.0, 60.0
#: label budget of the exact search on the antenna (each label is one edge's thermal run)
EXACT_LABELS = 400
#: the growth rows: triangles -> rings of ``dome(50, 8, rings=R)``, and the grids
GROWTH_RINGS = {50: 3, 191: 6, 519: 10, 1007: 14, 2039: 20}
GROWTH_GRIDS = (50, 200)
#: the largest model ``--quick`` runs
QUICK_TRIANGLES = 1007
#: the weighted search's weight the benchmark also reports (``--search-weight``)
FAST_SEARCH_WEIGHT = 3.0


#: the plan parameters a row reports about how the search ran
SEARCH_PARAMETERS = (
    "search_grid",
    "search_edges_evaluated",
    "search_steps",
    "search_steps_reused",
    "research_from",
)


def run(
    planner: Planner, strategy: str, search: str = "astar", uniform_delay_s: float | None = None
) -> dict[str, Any]:
    started = time.perf_counter()
    try:
        outcome = planner.plan(
            strategy,  # type: ignore[arg-type]
            search,  # type: ignore[arg-type]
            uniform_delay_s,
            max_labels=EXACT_LABELS,
        )
    except SearchLimit as e:
        return {"failed": str(e), "planning_time_s": round(time.perf_counter() - started, 4)}
    wall = time.perf_counter() - started + planner.setup_seconds
    plan = outcome.plan
    s = plan.summary
    return {
        "planning_time_s": round(wall, 4),
        "fabrication_time_s": round(s.fabrication_time_s, 3),
        "peak_temp_c": round(s.peak_temp_c, 2),
        "avg_max_temp_c": round(s.avg_max_temp_c, 2),
        "delays": s.delays,
        "commands": len(plan.commands),
        "edges_evaluated": outcome.search.edges_evaluated,
        "labels_kept": outcome.search.labels_kept,
        "roadmap_and_geometry_s": round(planner.setup_seconds, 4),
        "checker_problems": len(check_plan(plan)),
        **{k: plan.parameters[k] for k in SEARCH_PARAMETERS if k in plan.parameters},
    }


def optimality(material: Material) -> dict[str, Any]:
    """How often A* (one label per node) misses the optimum over the roadmap's paths."""
    machine = Machine(t_lower_c=OPTIMALITY_T_LOWER_C, t_upper_c=OPTIMALITY_T_UPPER_C)
    trials = misses = exact_wrong = 0
    worst = 0.0
    for model in OPTIMALITY_MODELS:
        net = net_for(model, machine)
        for seed in OPTIMALITY_SEEDS:
            planner = Planner(
                net, material, machine, OPTIMALITY_SAMPLES, OPTIMALITY_K, OPTIMALITY_GRID, seed
            )
            planner.roadmap.check_all()  # brute force enumerates every edge's motion
            evaluate = planner.evaluator(planner.local_planner("adaptive"))
            start = Arrival(planner.thermal.initial_state(), None)
            best = brute_force(planner.roadmap.edges, START, GOAL, start, evaluate).cost
            a = planner.plan("adaptive", "astar").search.cost
            e = planner.plan("adaptive", "exact").search.cost
            trials += 1
            misses += a > best * (1 + 1e-9)
            exact_wrong += abs(e - best) > 1e-9 * best
            worst = max(worst, a / best - 1)
    return {
        "trials": trials,
        "astar_misses": misses,
        "exact_misses": exact_wrong,
        "astar_worst_excess": round(worst, 5),
        "setup": {
            "models": list(OPTIMALITY_MODELS),
            "seeds": len(OPTIMALITY_SEEDS),
            "samples": OPTIMALITY_SAMPLES,
            "k": OPTIMALITY_K,
            "grid": OPTIMALITY_GRID,
            "t_upper_c": OPTIMALITY_T_UPPER_C,
        },
    }


def growth(
    material: Material, machine: Machine, quick: bool
) -> tuple[list[dict[str, Any]], list[dict[str, Any]]]:
    """One row per dome and grid: planning time, fabrication time, baseline, bound, peak; and
    the same rows with the weighted search (:data:`FAST_SEARCH_WEIGHT`)."""
    rows, weighted = [], []
    for triangles, rings in GROWTH_RINGS.items():
        if quick and triangles > QUICK_TRIANGLES:
            continue
        name = f"dome-{triangles}"
        net = unfold(validate_mesh(dome(50.0, 8.0, rings=rings), name), name, machine)
        no_delay_s = None
        for weight, grid in itertools.product((1.0, FAST_SEARCH_WEIGHT), GROWTH_GRIDS):
            started = time.perf_counter()
            planner = Planner(
                net, material, machine, samples=20, k=10, grid=grid, seed=0, search_weight=weight
            )
            plan = planner.plan("adaptive", "astar").plan
            planning = time.perf_counter() - started
            if no_delay_s is None:  # a timing: the same on every grid
                no_delay_s = planner.plan("no-delay", "astar").plan.summary.fabrication_time_s
            s = plan.summary
            row = {
                "triangles": triangles,
                "grid": grid,
                "planning_time_s": round(planning, 3),
                "fabrication_time_s": round(s.fabrication_time_s, 3),
                "no_delay_s": round(no_delay_s, 3),
                "lower_bound_s": round(planner.lower_bound.seconds, 3),
                "ratio_vs_no_delay": round(s.fabrication_time_s / no_delay_s, 4),
                "peak_temp_c": round(s.peak_temp_c, 2),
                "checker_problems": len(check_plan(plan)),
                **_finer_peak(plan, grid),
            }
            if weight == 1.0:
                rows.append(row)
            else:
                weighted.append({**row, "search_weight": weight})
            print(row, weight, file=sys.stderr, flush=True)
    return rows, weighted


def _finer_peak(plan: Plan, grid: int) -> dict[str, Any]:
    """For a 50-cell row, the part's peak on cells half as large and whether those resolve the
    net's faces (``thermal.discretisation_check``): the 1.27 mm cells the issue fixed for the
    timings resolve none of these domes, so their peaks are not what a finer model reads
    (README, #14). None on 200 cells, whose 400-cell replay would double the benchmark."""
    if grid != 50:
        return {"peak_part_2x_c": None, "resolved_2x": None}
    check = discretisation_check(plan, 2)
    assert check.fine_peak_part_c is not None
    return {"peak_part_2x_c": round(check.fine_peak_part_c, 2), "resolved_2x": check.resolved}


def growth_slope(rows: list[dict[str, Any]]) -> dict[str, float]:
    """Per grid: the least-squares slope of log planning time over log triangles, 191 up."""
    out = {}
    for grid in GROWTH_GRIDS:
        pts = [(r["triangles"], r["planning_time_s"]) for r in rows if r["grid"] == grid]
        pts = [(math.log(n), math.log(t)) for n, t in pts if n >= 191]
        if len(pts) < 2:
            continue
        mx = sum(x for x, _ in pts) / len(pts)
        my = sum(y for _, y in pts) / len(pts)
        slope = sum((x - mx) * (y - my) for x, y in pts) / sum((x - mx) ** 2 for x, _ in pts)
        out[str(grid)] = round(slope, 3)
    return out


def warm_up(material: Material, machine: Machine) -> None:
    """Plan a small model once, untimed: numba compiles the thermal and geometry kernels on
    first use (about 10 s, once per install thanks to its cache), which is not planning."""
    planner = Planner(net_for("tetrahedron", machine), material, machine, 4, 3, 12, 0)
    planner.plan("adaptive", "astar")


def main() -> int:
    ap = bench_parser(__doc__)
    ap.add_argument("--model", default="antenna")
    ap.add_argument("--skip-optimality", action="store_true")
    ap.add_argument("--skip-growth", action="store_true", help="leave out the growth rows")
    ap.add_argument("--quick", action="store_true", help="growth rows up to 1007 triangles")
    args = ap.parse_args()
    material, machine = Material(), Machine()
    warm_up(material, machine)
    net = net_for(args.model, machine)
    out: dict[str, Any] = {"model": args.model, "faces": len(net.faces), "samples": 20, "k": 10}
    p50 = Planner(net, material, machine, samples=20, k=10, grid=50, seed=0)
    out["search_grid"] = p50.search_grid_cells
    out["astar_50"] = run(p50, "adaptive", "astar")
    full = Planner(net, material, machine, samples=20, k=10, grid=50, seed=0, search_grid=50)
    out["astar_50_full"] = run(full, "adaptive", "astar")
    out["proxy_fabrication_ratio"] = round(
        out["astar_50"]["fabrication_time_s"] / out["astar_50_full"]["fabrication_time_s"], 4
    )
    weighted = Planner(
        net, material, machine, samples=20, k=10, grid=50, seed=0,
        search_weight=FAST_SEARCH_WEIGHT,
    )  # fmt: skip
    out["astar_50_weighted"] = {"search_weight": FAST_SEARCH_WEIGHT, **run(weighted, "adaptive")}
    out["exact_50"] = run(p50, "adaptive", "exact")
    out["no_delay_50"] = run(p50, "no-delay")
    out["uniform_50"] = run(p50, "uniform")  # the tuned delay
    out["uniform_2s_50"] = run(p50, "uniform", uniform_delay_s=2.0)
    out["lower_bound_s"] = round(p50.lower_bound.seconds, 3)
    out["astar_200"] = run(
        Planner(net, material, machine, samples=20, k=10, grid=200, seed=0), "adaptive"
    )
    adaptive = out["astar_50"]["fabrication_time_s"]
    out["ratio_vs_no_delay"] = round(adaptive / out["no_delay_50"]["fabrication_time_s"], 4)
    out["ratio_vs_uniform"] = round(adaptive / out["uniform_50"]["fabrication_time_s"], 4)
    out["ratio_vs_uniform_2s"] = round(adaptive / out["uniform_2s_50"]["fabrication_time_s"], 4)
    out["ratio_vs_lower_bound"] = round(adaptive / out["lower_bound_s"], 4)
    out["ratio_vs_no_delay_weighted"] = round(
        out["astar_50_weighted"]["fabrication_time_s"] / out["no_delay_50"]["fabrication_time_s"],
        4,
    )
    out["t_upper_c"] = machine.t_upper_c
    if not args.skip_optimality:
        out["optimality"] = optimality(material)
    if not args.skip_growth:
        out["growth"], out["growth_weighted"] = growth(material, machine, args.quick)
        out["growth_slope"] = growth_slope(out["growth"])
        out["growth_slope_weighted"] = growth_slope(out["growth_weighted"])
    # `laserfold --help` / `models` in fresh processes, min of 5 (bench/cli_startup.py)
    out["cli_startup_s"] = cli_startup(5)["cli_startup_s"]
    report(out, args.json)
    return 0


if __name__ == "__main__":
    sys.exit(main())

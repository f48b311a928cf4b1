"""Thermal convergence: default plans replayed on cells 2x and 4x finer, and the planning price.

For each model, the adaptive A* plan at default settings (its grid from the resolution rule,
``thermal.resolved_cells``: cells of ``heat_source_sigma_mm / 2.5``) is replayed unchanged on
its own grid and on cells split 2 and 4 times (``thermal.replay_grid``, float32: ~0.002 °C from
float64), the outside reference for its promise ``peak_part_c <= T_u``. Reported per model and
refinement: the part's peak, the peak where the hard limit holds (part and large isolated
scrap), the isolated scrap's peak, the seconds the part spends above T_u. Then the price: the
planning time at the rule's grid against the previous default (50 cells), the same model and
roadmap, measured in one run (min of ``--repeat``), and the 50-cell plan's own replays for the
comparison (the convergence table of the README).

    .venv/bin/python bench/convergence.py [--json] [--models antenna,tetrahedron,open-cube]
        [--refine 1,2,4] [--repeat 1] [--scrap-up-to 2] [--skip-old]

``convergence`` is ``{model: {refine: peak_part_c}}``; ``richardson`` per model the observed
order and the extrapolated converged peak (:func:`richardson`). A 4x replay of the antenna is
about 4·10^5 cells for 4·10^5 steps: 10+ CPU minutes and ~6 GB of memory (measured, README).
"""

from __future__ import annotations

import json
import math
import sys
import time
from typing import Any

import numpy as np
from _common import bench_parser, report

from laserfold.planner.margin import plan_within_bound
from laserfold.planner.planfile import Plan
from laserfold.planner.profiles import Machine, Material
from laserfold.planner.strategies import Planner
from laserfold.planner.thermal import plan_model, replay_grid, simulate_commands
from laserfold.planner.unfold import net_for

MODELS = ("antenna", "tetrahedron", "open-cube")
#: the grid every plan was made on before the resolution rule (the paper's 50²)
OLD_GRID = 50


def replays(plan: Plan, refinements: list[int], scrap_up_to: int = 8) -> dict[str, dict[str, Any]]:
    """The plan on its grid and on finer cells: peaks, time above T_u, grid, seconds. Replays
    finer than ``scrap_up_to`` keep the part's maxima only (the scrap's take two thirds of a
    fine replay's time; their ``peak_scrap_c`` and ``peak_guarded_c`` are then None)."""
    out: dict[str, dict[str, Any]] = {}
    for k in refinements:
        grid = replay_grid(plan.thermal, refine=k)
        model = plan_model(plan, grid, dtype=np.float32 if k > 1 else np.float64)
        started = time.perf_counter()
        scrap = k <= scrap_up_to
        h = simulate_commands(model, plan.commands, scrap=scrap)
        out[str(k)] = {
            "cell_mm": grid.cell_mm,
            "shape": list(grid.shape),
            "peak_part_c": h.peak_c,
            "peak_guarded_c": h.peak_guarded_c if scrap else None,
            "peak_scrap_c": h.peak_scrap_c if scrap and np.isfinite(h.peak_scrap_c) else None,
            "seconds_above_t_upper_part": h.seconds_above(plan.machine.t_upper_c),
            "replay_s": time.perf_counter() - started,
        }
        # each replay as soon as it is done: a 4x replay takes minutes
        print(json.dumps({"refine": k, **out[str(k)]}), file=sys.stderr, flush=True)
    return out


def richardson(peaks: dict[str, float]) -> dict[str, float | None]:
    """The observed order of convergence ``p = log2((P2 - P1) / (P4 - P2))`` of the part's peak
    from the replays at 1x, 2x and 4x finer cells, and the Richardson estimate of the converged
    peak ``P4 + (P4 - P2) / (2^p - 1)``; None where the differences do not shrink with one sign
    (the sequence is not in its asymptotic range: an adaptive plan is tuned to touch T_u on its
    own grid, so its 1x peak is not a sample of the same error curve)."""
    if not {"1", "2", "4"} <= peaks.keys():
        return {"order": None, "converged_peak_part_c": None}
    d1, d2 = peaks["2"] - peaks["1"], peaks["4"] - peaks["2"]
    if d1 == 0 or d2 == 0 or (d1 > 0) != (d2 > 0) or abs(d2) >= abs(d1):
        return {"order": None, "converged_peak_part_c": None}
    order = math.log2(d1 / d2)
    return {"order": order, "converged_peak_part_c": peaks["4"] + d2 / (2**order - 1)}


def plan_timed(net: Any, material: Material, machine: Machine, grid: int | None, repeat: int):  # noqa: ANN201
    """The default adaptive A* plan on ``grid`` (None: the rule) and its best planning time:
    at the rule's grid what ``laserfold plan`` makes, re-planned below T_u when its 2x-finer
    replay is more than the bound over it (``margin.plan_within_bound``; the time includes
    those checks); on the old grid the plan as it was made then (no check)."""
    best, plan = float("inf"), None
    for _ in range(repeat):
        started = time.perf_counter()
        planner = Planner(net, material, machine, grid=grid)
        if grid is None:
            plan = plan_within_bound(planner).outcome.plan
        else:
            plan = planner.plan("adaptive").plan
        best = min(best, time.perf_counter() - started)
    return plan, best


def main() -> None:
    ap = bench_parser(__doc__)
    ap.add_argument("--models", default=",".join(MODELS))
    ap.add_argument("--refine", default="1,2,4")
    ap.add_argument("--repeat", type=int, default=1)
    ap.add_argument("--skip-old", action="store_true", help="skip the 50-cell comparison")
    ap.add_argument(
        "--scrap-up-to",
        type=int,
        default=8,
        help="replays finer than this refinement report the part only (a third of the time)",
    )
    args = ap.parse_args()
    refinements = [int(k) for k in args.refine.split(",")]
    material, machine = Material(), Machine()
    result: dict[str, Any] = {
        "t_upper_c": machine.t_upper_c,
        "t_limit_c": machine.t_limit_c,
        "convergence": {},
        "models": {},
    }
    for name in args.models.split(","):
        net = net_for(name, machine)
        plan, seconds = plan_timed(net, material, machine, None, args.repeat)
        row: dict[str, Any] = {
            "grid": list(plan.thermal.shape),
            "cell_mm": plan.thermal.cell_mm,
            "planning_s": seconds,
            "fabrication_time_s": plan.summary.fabrication_time_s,
            "planning_t_upper_c": plan.parameters.get("planning_t_upper_c", machine.t_upper_c),
            "replays": replays(plan, refinements, args.scrap_up_to),
        }
        if not args.skip_old:
            old, old_seconds = plan_timed(net, material, machine, OLD_GRID, args.repeat)
            row["old_grid"] = {
                "grid": list(old.thermal.shape),
                "cell_mm": old.thermal.cell_mm,
                "planning_s": old_seconds,
                "fabrication_time_s": old.summary.fabrication_time_s,
                "replays": replays(old, [k for k in refinements if k <= 2]),
            }
            row["planning_price"] = seconds / old_seconds
        reps = row["replays"]
        row["within_t_upper_plus_2"] = all(
            r["peak_part_c"] <= machine.t_upper_c + 2.0 for r in reps.values()
        )
        row["hard_limit_holds"] = all(
            r["peak_guarded_c"] <= machine.t_limit_c
            for r in reps.values()
            if r["peak_guarded_c"] is not None
        )
        result["models"][name] = row
        result["convergence"][name] = {k: r["peak_part_c"] for k, r in reps.items()}
        row["richardson"] = richardson(result["convergence"][name])
        # each model's row as soon as it is done: a 4x replay takes minutes
        print(json.dumps({name: row}), file=sys.stderr, flush=True)
    report(result, args.json)


if __name__ == "__main__":
    main()

"""Calibration benchmark: bias and coverage of `laserfold calibrate` over seeded simulated runs.

Each run is the two-face test plan (six cuts, fold passes with delays, a long final delay) on
its own timeline in the simulated world (0.25 mm cells, its parameters perturbed by factors drawn
from the seed), measured as the controller measures it: the simulated camera's frames (pixel
footprints, lens blur, seeded noise) registered onto the plan's grid. Each run is calibrated on
its own. Per parameter:

- ``bias_pct``: the mean of (fitted / true − 1) over the runs, in per cent; ``max_error_pct``
  the largest such error;
- ``coverage``: how many of the runs have the true value inside the reported 95 % interval,
  and ``naive_coverage`` the same for the textbook interval (±1.96 naive standard errors, every
  cell taken as independent), for comparison;
- ``std_error_pct``: the median reported standard error relative to the value.

Also ``seconds_per_run`` (writing the run and calibrating it; the machine was shared, so these
are loaded-machine figures) and the world's cost on the same job at 0.25 mm and 1 mm cells.

    .venv/bin/python bench/calibration.py [--runs 10] [--frames 120] [--json]

Acceptance (issue 13): |bias| ≤ 0.5 % for absorptivity, convection and conductivity; the true
value inside the 95 % interval in at least 9 of 10 runs.
"""

from __future__ import annotations

import statistics
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
from _common import bench_parser, report

sys.path.insert(0, str(Path(__file__).resolve().parent.parent / "tests"))

from runlog_support import two_face_plan, write_world_run  # noqa: E402

from laserfold.controller.calibrate import calibrate  # noqa: E402
from laserfold.controller.rrd_read import read_recording  # noqa: E402
from laserfold.sim_hw.execution_log import MotionSegment  # noqa: E402
from laserfold.sim_hw.world import Perturbation, SimWorld  # noqa: E402

#: the ranges the true factors are drawn from (uniform), per seed
RANGES = {
    "absorptivity": (0.8, 1.3),
    "convection_w_m2k": (0.6, 1.4),
    "conductivity_w_mk": (0.8, 1.3),
}


def truth_of(seed: int) -> Perturbation:
    rng = np.random.default_rng(1000 + seed)
    a, h, k = (float(rng.uniform(*RANGES[n])) for n in RANGES)
    return Perturbation(absorptivity_scale=a, convection_scale=h, conductivity_scale=k)


def world_seconds(cell_mm: float) -> float:
    """Wall seconds the world takes for the plan's passes, sampled at 8.7 Hz."""
    plan = two_face_plan(fold_passes=4, final_delay_s=60.0)
    spec = plan.thermal
    size = (spec.shape[1] * spec.cell_mm, spec.shape[0] * spec.cell_mm)
    world = SimWorld(spec.origin_mm, size, plan.material, cell_mm=cell_mm)
    for cmd in plan.commands:
        if cmd.op != "delay":
            (x0, y0), (x1, y1) = cmd.segment
            end = cmd.start_s + cmd.duration_s
            world.on_record(MotionSegment(cmd.start_s, end, x0, y0, x1, y1, cmd.power_w, 1))
    started = time.perf_counter()
    for t in np.arange(0.0, plan.summary.fabrication_time_s, 1 / 8.7):
        world.field_at(float(t))
    return time.perf_counter() - started


def main() -> None:
    ap = bench_parser(__doc__)
    ap.add_argument("--runs", type=int, default=10, help="seeded runs (default 10)")
    ap.add_argument("--frames", type=int, default=120, help="measured grids per run")
    args = ap.parse_args()
    plan = two_face_plan(fold_passes=4, final_delay_s=60.0)
    errors: dict[str, list[float]] = {n: [] for n in RANGES}
    inside: dict[str, int] = dict.fromkeys(RANGES, 0)
    naive_inside: dict[str, int] = dict.fromkeys(RANGES, 0)
    relative_se: dict[str, list[float]] = {n: [] for n in RANGES}
    seconds = []
    with tempfile.TemporaryDirectory() as tmp:
        for seed in range(args.runs):
            started = time.perf_counter()
            truth = truth_of(seed)
            path = Path(tmp) / f"run{seed}.rrd"
            write_world_run(path, plan, truth, seed=seed)
            result = calibrate([read_recording(path)], max_frames=args.frames)
            seconds.append(time.perf_counter() - started)
            base = plan.material
            true = {
                "absorptivity": base.absorptivity * truth.absorptivity_scale,
                "convection_w_m2k": base.convection_w_m2k * truth.convection_scale,
                "conductivity_w_mk": base.conductivity_w_mk * truth.conductivity_scale,
            }
            for name, value in true.items():
                fitted = result.fitted[name]
                errors[name].append(fitted / value - 1)
                low, high = result.intervals[name]
                inside[name] += int(low <= value <= high)
                naive = 1.96 * result.naive_std_errors[name]
                naive_inside[name] += int(abs(fitted - value) <= naive)
                relative_se[name].append(result.std_errors[name] / fitted)
    out = {
        name: {
            "bias_pct": 100 * statistics.fmean(errors[name]),
            "max_error_pct": 100 * max(abs(e) for e in errors[name]),
            "coverage": f"{inside[name]}/{args.runs}",
            "naive_coverage": f"{naive_inside[name]}/{args.runs}",
            "std_error_pct": 100 * statistics.median(relative_se[name]),
        }
        for name in RANGES
    }
    result_json = {
        "runs": args.runs,
        "frames": args.frames,
        "parameters": out,
        "seconds_per_run": statistics.median(seconds),
        "world_s_at_0_25_mm": min(world_seconds(0.25) for _ in range(2)),
        "world_s_at_1_mm": min(world_seconds(1.0) for _ in range(2)),
        "job_machine_s": plan.summary.fabrication_time_s,
    }
    report(result_json, args.json)


if __name__ == "__main__":
    main()

"""Benchmark: review the recording of a 16-minute job (target: review_seconds ≤ 5).

Writes the recording the controller would write for a 16-minute job through the real
:class:`RunLog` at the controller's rates (twin ticks 10 Hz, camera frames 8.7 Hz of 160 × 120,
a 50 × 50 thermal grid, a pass every 1.7 s with its start/end events), then times what
``laserfold review --json`` does (read back with rerun's reader + metrics: ``review_seconds``),
the figures and HTML page, and the whole command as a process (imports included). Also reports the recording's size per minute of job and the cost of the
writer per call, since the writer runs inside the job's control loop.

Usage: ``python bench/review.py [--json] [--minutes M]``.
"""

from __future__ import annotations

import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
from _common import bench_parser, report

sys.path.insert(0, str(Path(__file__).resolve().parent.parent / "tests"))

from runlog_support import bump, two_face_plan  # noqa: E402

from laserfold.controller import review_report  # noqa: E402
from laserfold.controller.review import review  # noqa: E402
from laserfold.controller.rrd_read import read_recording  # noqa: E402
from laserfold.controller.runlog import RunLog  # noqa: E402
from laserfold.planner.planfile import ThermalGridSpec  # noqa: E402

TWIN_HZ, CAMERA_HZ = 10.0, 8.7


def write_job(path: Path, minutes: float) -> dict[str, float]:
    """A synthetic job of ``minutes`` written at the controller's rates; returns write costs."""
    passes = int(minutes * 60 / (20 / 30 + 1.0))
    plan = two_face_plan(fold_passes=passes, delay_s=1.0)
    plan.thermal = ThermalGridSpec(origin_mm=(0.0, 0.0), cell_mm=1.2, shape=(50, 50))
    rng = np.random.default_rng(0)
    end = plan.summary.fabrication_time_s
    ticks = [(k / TWIN_HZ, 0) for k in range(int(end * TWIN_HZ))]
    frames = [(0.031 + k / CAMERA_HZ, 1) for k in range(int(end * CAMERA_HZ))]
    starts = [(c.start_s, 2, c) for c in plan.commands]
    timeline = sorted(
        [(t, kind, None) for t, kind in ticks + frames] + starts, key=lambda e: (e[0], e[1])
    )
    calls = 0
    t0 = time.perf_counter()
    log = RunLog(path, job_id="bench", plan=plan)
    current = plan.commands[0]
    for t, kind, cmd in timeline:
        if cmd is not None:
            current = cmd
            log.set_time(t, cmd.index)
            log.event(f"start {cmd.op} {cmd.index}")
            if cmd.op != "delay":
                log.laser_path(np.asarray(cmd.segment), cmd.power_w)
            calls += 3
            continue
        since = t - current.start_s
        amp = 60.0 if current.op != "delay" else 60.0 * np.exp(-since / 0.4)
        field = bump(plan, (30.0, 20.0 + 5 * np.sin(t / 30)), amp)
        log.set_time(t)
        if kind == 0:
            log.predicted(field, float(field.max()))
            calls += 2
        else:
            measured = field + rng.normal(0.0, 0.5, field.shape)
            log.measured(measured, float(measured.max()))
            log.camera_frame(
                np.full((120, 160), 25.0, np.float32) + rng.normal(0.0, 0.5, (120, 160))
            )
            calls += 3
    log.close("completed")
    write_s = time.perf_counter() - t0
    return {
        "job_seconds": end,
        "write_seconds": write_s,
        "write_us_per_call": 1e6 * write_s / calls,
    }


def main() -> None:
    parser = bench_parser(__doc__)
    parser.add_argument("--minutes", type=float, default=16.0)
    args = parser.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "job.rrd"
        result = write_job(path, args.minutes)
        size = path.stat().st_size
        t0 = time.perf_counter()
        rec = read_recording(path)
        read_s = time.perf_counter() - t0
        rev = review(rec)
        review_s = time.perf_counter() - t0
        t1 = time.perf_counter()
        review_report.save_png(rec, rev, Path(tmp) / "review.png")
        review_report.write_html(rec, rev, Path(tmp) / "review.html")
        report_s = time.perf_counter() - t1
        t2 = time.perf_counter()
        command = subprocess.run(
            [str(Path(sys.executable).with_name("laserfold")), "review", str(path), "--json"],
            capture_output=True,
            text=True,
            timeout=300,
        )
        command_s = time.perf_counter() - t2
        if command.returncode != 0:
            raise SystemExit(f"laserfold review failed: {command.stderr.strip()}")
    result |= {
        "review_seconds": review_s,
        "read_seconds": read_s,
        "report_seconds": report_s,
        # the whole `laserfold review --json` process, interpreter and imports included
        "review_command_seconds": command_s,
        "target_review_seconds": 5.0,
        "meets_target": review_s <= 5.0,
        "file_bytes": size,
        "bytes_per_minute": size / (result["job_seconds"] / 60),
        "samples": {
            "predicted_max": len(rec.predicted_max),
            "measured_max": len(rec.measured_max),
            "predicted_grids": len(rec.predicted),
            "measured_grids": len(rec.measured),
            "passes": len(rec.passes),
            "events": len(rec.events),
        },
    }
    report(result, args.json)


if __name__ == "__main__":
    main()

"""What the controller costs while a job runs: CPU share and recording size.

The controller process (executor, twin at 10 Hz, guard, journal, the marker driver, frame
registration and the rerun recording) runs a real job in real time against the simulated GRBL
marker in *another* process (``laserfold simhw``), so the firmware simulation is not counted.
Frames come from a replay camera (a ``.npy`` recording, so reading one costs about what a
V4L2 buffer hand-over does): 160 × 120 at 8.7 Hz (Lepton-class) and 640 × 480 at 30 Hz.
Each run is stopped (aborted, laser off) after ``--seconds`` of job.

``--json`` prints ``{"cpu_fraction_8_7hz", "cpu_fraction_30hz", "rrd_bytes_per_minute", …}``:
CPU seconds of this process per wall second (1.0 = one core busy). Target: ≤ 0.10 at 8.7 Hz.
"""

from __future__ import annotations

import json
import os
import resource
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

import numpy as np
from _common import bench_parser, report

from laserfold.controller.executor import Control, RunOptions, execute_job
from laserfold.controller.journal import Journal
from laserfold.controller.validate import validate_plan_text
from laserfold.planner.profiles import Machine, Material
from laserfold.planner.strategies import Planner
from laserfold.planner.unfold import net_for


def _cpu_s() -> float:
    usage = resource.getrusage(resource.RUSAGE_SELF)
    return usage.ru_utime + usage.ru_stime


def _frames(path: Path, width: int, height: int, count: int) -> None:
    """A warm spot drifting over an ambient sheet, as uint16 centi-kelvin (what cameras give),
    mild enough that the guard never trips on it (the run measures cost, not the guard)."""
    yy, xx = np.mgrid[0:height, 0:width]
    stack = np.empty((count, height, width), dtype=np.uint16)
    for i in range(count):
        cx, cy = width * (0.3 + 0.4 * (i % 50) / 50), height / 2
        celsius = 25.0 + 8.0 * np.exp(-((xx - cx) ** 2 + (yy - cy) ** 2) / (0.01 * width**2))
        stack[i] = np.round((celsius + 273.15) * 100).astype(np.uint16)
    np.save(path, stack)


def _machine(port: str, frames: Path, width: int, height: int, rate_hz: float) -> Machine:
    base = Machine()
    sx, sy = width / 160.0, height / 120.0
    camera = base.camera.model_copy(
        update={
            "url": f"replay:{frames}",
            "frame_rate_hz": rate_hz,
            "resolution_px": (width, height),
            "reference_px": tuple((x * sx, y * sy) for x, y in base.camera.reference_px),
        }
    )
    marker = base.marker.model_copy(update={"url": port})
    return base.model_copy(update={"camera": camera, "marker": marker})


def _run(
    tmp: Path, port: str, plan_text: str, width: int, height: int, rate_hz: float, seconds: float
) -> dict[str, float]:
    frames = tmp / f"frames-{width}x{height}.npy"
    _frames(frames, width, height, int(rate_hz * (seconds + 10)))
    machine = _machine(port, frames, width, height, rate_hz)
    plan = validate_plan_text(plan_text, "bench plan", machine)
    journal = Journal(tmp / f"journal-{rate_hz:g}.sqlite3")
    job = journal.create_job(
        "bench", plan_text, len(plan.commands), dry_run=False, submitted_by=None
    )
    rrd = tmp / f"run-{rate_hz:g}.rrd"
    control = Control()
    snap: dict[str, float] = {}
    started: list[float] = []

    def tick(s: dict) -> None:
        snap.update(s)
        if not started and s.get("done", 0) > 0:
            started.append(time.monotonic())
            started.append(_cpu_s())

    options = RunOptions(rrd=rrd, twin_hz=10.0, on_tick=tick)
    timer = threading.Timer(seconds + 3.0, control.request, ("abort", "benchmark over"))
    timer.start()
    try:
        final = execute_job(journal, job.id, machine, control, options)
    finally:
        timer.cancel()
    wall, cpu = time.monotonic() - started[0], _cpu_s() - started[1]
    fab_minutes = max(snap.get("fab_time_s", 0.0), 1e-9) / 60.0
    return {
        "cpu_fraction": cpu / wall,
        "wall_s": wall,
        "rrd_bytes_per_minute": (final.rrd and os.path.getsize(final.rrd) or 0) / fab_minutes,
        "commands_done": float(snap.get("done", 0)),
    }


def main() -> None:
    parser = bench_parser(__doc__)
    parser.add_argument("--seconds", type=float, default=20.0, help="job seconds per run")
    args = parser.parse_args()
    machine = Machine()
    net = net_for("open-cube", machine)
    planner = Planner(net, Material(), machine, samples=8, k=6)
    plan_text = planner.plan("uniform", "astar", 2.0).plan.model_dump_json()
    laserfold = str(Path(sys.executable).with_name("laserfold"))
    results = {}
    with tempfile.TemporaryDirectory() as tmpdir:
        tmp = Path(tmpdir)
        for key, (w, h, hz) in {"8_7hz": (160, 120, 8.7), "30hz": (640, 480, 30.0)}.items():
            device = subprocess.Popen(
                [laserfold, "simhw", "--options", "time_scale=1", "--json"],
                stdout=subprocess.PIPE,
                text=True,
            )
            try:
                assert device.stdout is not None
                port = json.loads(device.stdout.readline())["port"]
                results[key] = _run(tmp, port, plan_text, w, h, hz, args.seconds)
            finally:
                device.terminate()
                device.wait(10)
    out = {
        "cpu_fraction_8_7hz": results["8_7hz"]["cpu_fraction"],
        "cpu_fraction_30hz": results["30hz"]["cpu_fraction"],
        "rrd_bytes_per_minute": results["8_7hz"]["rrd_bytes_per_minute"],
        "rrd_bytes_per_minute_30hz": results["30hz"]["rrd_bytes_per_minute"],
        "seconds_per_run": args.seconds,
        "target_cpu_fraction_8_7hz": 0.10,
    }
    report(out, args.json, "{}: {:.4g}")


if __name__ == "__main__":
    main()

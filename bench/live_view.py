"""Benchmark: what streaming a job to the live view costs the job, and what a dying proxy costs.

Runs the real ``rerun`` proxy (:class:`LiveView`) and the real :class:`RunLog` at the
controller's rates (twin ticks at 10 Hz with both grids, camera frames of 160 × 120) and reports:

- ``start_s``: starting the proxy and web viewer until both ports listen;
- ``cpu_per_tick_ms_file`` / ``cpu_per_tick_ms_live``: process CPU per twin tick (every thread,
  rerun's included) writing the file alone and the file plus the live stream, and their ratio
  ``live_cpu_ratio``, measured in the same run;
- ``close_s_*``: ``RunLog.close()`` with the proxy killed mid-job (after ``--after`` seconds of
  job), frozen (SIGSTOP), never there, and alive: the job's shutdown must not wait for a viewer;
- ``proxy_rss_mb``: the proxy's resident memory after ``--megabytes`` of images streamed with no
  viewer connected, with ``memory_limit_mb`` as its limit (rerun drops the oldest beyond it).

Usage: ``python bench/live_view.py [--json] [--after S] [--megabytes MB]``.
"""

from __future__ import annotations

import os
import signal
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import rerun as rr
from _common import bench_parser, report

sys.path.insert(0, str(Path(__file__).resolve().parent.parent / "tests"))

from runlog_support import bump, two_face_plan  # noqa: E402
from test_live_view import free_port_pair  # noqa: E402

from laserfold.controller.live_view import LiveView  # noqa: E402
from laserfold.controller.runlog import RunLog  # noqa: E402
from laserfold.planner.planfile import Plan  # noqa: E402

TWIN_HZ = 10.0


def tick(log: RunLog, plan: Plan, i: int) -> None:
    """One twin tick as the executor logs it: both grids and maxima, a camera frame."""
    log.set_time(i / TWIN_HZ, i // 10)
    field = bump(plan, (20.0 + 0.01 * (i % 100), 20.0), 20.0 + (i % 40))
    log.predicted(field, float(field.max()))
    log.measured(field + 0.5, float(field.max()) + 0.5)
    log.camera_frame(np.full((120, 160), float(field.max()), dtype=np.float32))
    if i % 17 == 0:
        log.event(f"pass end {i}")


def cpu_per_tick_ms(path: Path, plan: Plan, live_url: str | None, ticks: int) -> float:
    log = RunLog(path, job_id="bench", plan=plan, live_url=live_url)
    c0 = time.process_time()
    for i in range(ticks):
        tick(log, plan, i)
    log.close("completed")
    return (time.process_time() - c0) / ticks * 1e3


def close_s(path: Path, plan: Plan, view: LiveView, fault: str, after_s: float) -> float:
    """Close time of a RunLog streaming to ``view`` that suffers ``fault`` mid-job."""
    view.start()
    assert view._proc is not None
    url = view.grpc_url
    if fault == "never there":
        view.stop()
    log = RunLog(path, job_id=fault, plan=plan, live_url=url)
    for i in range(20):
        tick(log, plan, i)
    pid = view._proc.pid
    if fault == "killed":
        os.kill(pid, signal.SIGKILL)
    elif fault == "frozen":
        os.kill(pid, signal.SIGSTOP)
        time.sleep(0.2)
    # the job goes on in real time, so rerun's client sees the broken connection as it would
    t_end = time.monotonic() + after_s
    i = 20
    while time.monotonic() < t_end:
        tick(log, plan, i)
        i += 1
        time.sleep(1.0 / TWIN_HZ)
    t0 = time.monotonic()
    log.close("completed")
    elapsed = time.monotonic() - t0
    view.stop()
    return elapsed


def proxy_rss_mb(memory_limit_mb: int, megabytes: float) -> float:
    frame = 240 * 320 * 2
    rng = np.random.default_rng(0)
    with LiveView(free_port_pair(), memory_limit_mb=memory_limit_mb) as view:
        assert view._proc is not None
        rec = rr.RecordingStream("laserfold", recording_id="rss")
        rec.set_sinks(rr.GrpcSink(view.grpc_url))
        for i in range(int(megabytes * 1e6 / frame)):
            rec.set_time("fab_time", duration=i / TWIN_HZ)
            img = rng.integers(0, 65535, (240, 320), dtype=np.uint16)
            rec.log("img", rr.DepthImage(img, meter=100.0))
        rec.flush(timeout_sec=30)
        time.sleep(1.0)
        pages = int(Path(f"/proc/{view._proc.pid}/statm").read_text().split()[1])
        rec.disconnect()
    return pages * os.sysconf("SC_PAGE_SIZE") / 1e6


def main() -> None:
    ap = bench_parser(__doc__)
    ap.add_argument("--after", type=float, default=3.0, help="job seconds after the fault")
    ap.add_argument("--megabytes", type=float, default=300.0, help="images streamed, MB")
    ap.add_argument("--ticks", type=int, default=600, help="twin ticks for the CPU figures")
    args = ap.parse_args()
    plan = two_face_plan()
    result: dict[str, float] = {}
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "run.rrd"
        port = free_port_pair()
        view = LiveView(port)
        t0 = time.monotonic()
        view.start()
        result["start_s"] = time.monotonic() - t0
        result["cpu_per_tick_ms_file"] = cpu_per_tick_ms(path, plan, None, args.ticks)
        result["cpu_per_tick_ms_live"] = cpu_per_tick_ms(path, plan, view.grpc_url, args.ticks)
        result["live_cpu_ratio"] = result["cpu_per_tick_ms_live"] / result["cpu_per_tick_ms_file"]
        view.stop()
        for fault in ("alive", "killed", "frozen", "never there"):
            key = "close_s_" + fault.replace(" ", "_")
            result[key] = close_s(path, plan, LiveView(port), fault, args.after)
    limit = 32
    result["memory_limit_mb"] = limit
    result["streamed_mb"] = args.megabytes
    result["proxy_rss_mb"] = proxy_rss_mb(limit, args.megabytes)
    report(result, args.json)


if __name__ == "__main__":
    main()

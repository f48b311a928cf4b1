"""The daemon under load: 20 clients polling ``status`` at 10 Hz while a job runs.

The real daemon (``laserfold serve``) runs a planned job (the open cube, adaptive) on the
simulated GRBL marker in its own process (``laserfold simhw``, like a real controller), and
``--clients`` clients, spread over ``--processes`` client processes so that their own
interpreter lock does not add to what is measured, each keep a connection and ask ``status``
every ``1/--hz`` s for ``--seconds``. A request is failed when it raises, times out (1 s) or
is answered with an error. The marker's idle time is read from the simulator's execution log
over the same window: the fraction of it in which the firmware was neither moving nor
dwelling (``stream_idle_fraction``; delays the plan itself asks for are dwells, so they count
busy), which is what a daemon too busy answering clients would show; the same window without
clients just before is the baseline (``stream_idle_fraction_without_clients``).

``--json`` prints ``status_p50_ms``, ``status_p99_ms``, ``status_max_ms``, ``requests``,
``failed_requests``, ``stream_idle_fraction``, the job's state at the end and the 1-minute
load average. Targets (issue 12): 0 failed requests and p99 ≤ 50 ms at 20 clients × 10 Hz × 60 s.
"""

from __future__ import annotations

import json
import multiprocessing as mp
import os
import signal
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path
from typing import Any

from _common import bench_parser, report

LASERFOLD = str(Path(sys.executable).with_name("laserfold"))


def _client_process(socket_path: str, clients: int, hz: float, seconds: float, out: Any) -> None:
    """``clients`` threads polling ``status``; puts (latencies_ms, failures) on ``out``."""
    from laserfold.controller.rpc import RpcClient

    latencies: list[float] = []
    failures = [0]
    lock = threading.Lock()

    def poll() -> None:
        mine: list[float] = []
        failed = 0
        client = RpcClient(socket_path, timeout_s=1.0)
        start = time.monotonic()
        k = 0
        while (now := time.monotonic()) < start + seconds:
            t0 = time.perf_counter()
            try:
                result = client.call("status")
                if not isinstance(result, dict):
                    failed += 1
            except Exception:
                failed += 1
                client.close()
                client = RpcClient(socket_path, timeout_s=1.0)
            mine.append(1e3 * (time.perf_counter() - t0))
            k += 1
            time.sleep(max(0.0, start + k / hz - time.monotonic()))
            del now
        client.close()
        with lock:
            latencies.extend(mine)
            failures[0] += failed

    threads = [threading.Thread(target=poll) for _ in range(clients)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    out.put((latencies, failures[0]))


def _idle_fraction(log: Path, t_from: float, t_to: float) -> float:
    """Fraction of [t_from, t_to] (machine s) the simulated firmware neither moved nor dwelt."""
    from laserfold.sim_hw.execution_log import DeviceEvent, MotionSegment, read_log

    spans = []
    for r in read_log(log):
        if isinstance(r, MotionSegment):
            spans.append((r.t0, r.t1))
        elif isinstance(r, DeviceEvent) and r.event == "dwell":
            spans.append((r.t, r.t + float(r.detail or 0.0)))
    busy, reach = 0.0, t_from
    for a, b in sorted(spans):
        a, b = max(a, reach), min(b, t_to)
        if b > a:
            busy += b - a
            reach = b
    return 1.0 - busy / (t_to - t_from)


def _last_t(log: Path) -> float:
    """The machine time of the simulator's latest record."""
    from laserfold.sim_hw.execution_log import read_log

    return max(getattr(r, "t1", getattr(r, "t", 0.0)) for r in read_log(log))


def _percentile(values: list[float], q: float) -> float:
    ordered = sorted(values)
    return ordered[min(len(ordered) - 1, int(q * len(ordered)))]


def main() -> None:
    ap = bench_parser(__doc__)
    ap.add_argument("--clients", type=int, default=20)
    ap.add_argument("--processes", type=int, default=4)
    ap.add_argument("--hz", type=float, default=10.0)
    ap.add_argument("--seconds", type=float, default=60.0)
    # the open cube's 249 s job must outlast both windows (without and with clients)
    ap.add_argument("--time-scale", type=float, default=1.8, help="simulated marker speed-up")
    args = ap.parse_args()

    from laserfold.controller.rpc import RpcClient
    from laserfold.planner.profiles import Machine, Material
    from laserfold.planner.strategies import Planner
    from laserfold.planner.unfold import net_for

    machine = Machine()
    plan = Planner(net_for("open-cube", machine), Material(), machine, samples=6, seed=1)
    plan_text = plan.plan("adaptive", "astar").plan.model_dump_json()
    with tempfile.TemporaryDirectory() as tmp_name:
        tmp = Path(tmp_name)
        log = tmp / "exec.jsonl"
        device = subprocess.Popen(
            [LASERFOLD, "simhw", "--options", f"time_scale={args.time_scale:g}&log={log}",
             "--json"],
            stdout=subprocess.PIPE,
            text=True,
        )  # fmt: skip
        assert device.stdout is not None
        port = json.loads(device.stdout.readline())["port"]
        sock = tmp / "control.sock"
        config = tmp / "daemon.toml"
        config.write_text(
            f'state_dir = "{tmp / "state"}"\nsocket = "{sock}"\n'
            f'marker_url = "{port}"\ncamera_url = "none"\n'
        )
        daemon = subprocess.Popen(
            [LASERFOLD, "serve", "--config", str(config)],
            stderr=open(tmp / "daemon.log", "w"),  # noqa: SIM115
        )
        try:
            deadline = time.monotonic() + 60
            while True:
                try:
                    with RpcClient(sock, timeout_s=2) as c:
                        c.call("status")
                    break
                except Exception:
                    if time.monotonic() > deadline or daemon.poll() is not None:
                        raise SystemExit((tmp / "daemon.log").read_text()) from None
                    time.sleep(0.1)
            with RpcClient(sock, timeout_s=120) as c:  # validation may take seconds
                job = c.call("submit", plan=plan_text, name="open-cube.json")
            with RpcClient(sock) as c:  # load only once the job runs
                while (info := c.call("status", job=job["id"])["job"])["checkpoint"] < 5:
                    if info["state"] not in ("queued", "running"):
                        raise SystemExit(f"the job ended before the load: {info['reason']}")
                    time.sleep(0.1)
            t_quiet = _last_t(log)
            time.sleep(args.seconds)  # the same window without clients: the baseline
            t_from = _last_t(log)
            out: Any = mp.get_context("spawn").Queue()
            per = [args.clients // args.processes] * args.processes
            per[0] += args.clients - sum(per)
            procs = [
                mp.get_context("spawn").Process(
                    target=_client_process, args=(str(sock), n, args.hz, args.seconds, out)
                )
                for n in per
                if n
            ]
            for p in procs:
                p.start()
            latencies: list[float] = []
            failed = 0
            for _ in procs:
                lat, f = out.get(timeout=args.seconds + 120)
                latencies += lat
                failed += f
            for p in procs:
                p.join()
            t_to = _last_t(log)
            with RpcClient(sock) as c:
                final = c.call("status", job=job["id"])["job"]
        finally:
            daemon.send_signal(signal.SIGTERM)
            daemon.wait(60)
            device.send_signal(signal.SIGINT)
            try:
                device.wait(10)
            except subprocess.TimeoutExpired:
                device.kill()
        idle = _idle_fraction(log, t_from, t_to)
        quiet = _idle_fraction(log, t_quiet, t_from)
    result = {
        "clients": args.clients,
        "hz": args.hz,
        "seconds": args.seconds,
        "requests": len(latencies),
        "failed_requests": failed,
        "status_p50_ms": round(_percentile(latencies, 0.5), 2),
        "status_p99_ms": round(_percentile(latencies, 0.99), 2),
        "status_max_ms": round(max(latencies), 2),
        "stream_idle_fraction": round(idle, 4),
        "stream_idle_fraction_without_clients": round(quiet, 4),
        "job_state_at_end": final["state"],
        "job_progress": f"{final['checkpoint'] + 1}/{final['commands']}",
        "load_average_1min": round(os.getloadavg()[0], 1),
    }
    report(result, args.json)


if __name__ == "__main__":
    main()

"""LMC benchmark: list packets through the USB seam, abort to laser-off, and machine time.

All three run the real backend (``hw.lmc.LmcMarker``) against the simulated board in this
process, through its pyusb-shaped device object.

- ``list_packets_per_s``: full list packets (256 commands each, one self-contained list of short
  dark jumps) loaded into the board as a run loads them (``ResetList``, the packet,
  ``SetEndOfList``, answers read), timed at the seam: encoding excluded, the simulated board's
  parsing included. Best of ``--repeats``.
- ``abort_ms_median`` / ``abort_ms_p99``: a 1.5 s mark is running; ``emergency_stop()`` is called
  at a random moment; from the call to the ``laser_off`` record the board writes for
  ``StopExecute`` (machine time at ``time_scale`` 1, so milliseconds are real ones).
- ``machine_time_ratio``: the antenna demo's plan (planned as ``laserfold demo`` does) run by
  the executor on the simulated board, camera off: the board's machine time from its first motion
  to the end of its last list, over the plan's fabrication time. Run at ``--time-scale`` (default
  1, real time, so the host's per-list latency counts as it would on hardware; this takes as
  long as the plan, about 3.5 minutes); ``board_time_ratio`` is the same with the gaps between
  lists left out (the board's own timing against the plan's).

The machine is shared with other work while this runs: figures are noisy; ``load_average_1min``
says how busy it was.
"""

from __future__ import annotations

import os
import random
import statistics
import sys
import tempfile
import time
from pathlib import Path

from _common import bench_parser, report, run_demo_plan

from laserfold.controller.marker_urls import open_marker
from laserfold.hw.interfaces import Mark, MarkerEventKind, MotionBlock, Travel
from laserfold.hw.lmc_encoder import LmcList
from laserfold.hw.lmc_protocol import Cmd, ListCommand, ListOp, single
from laserfold.planner.profiles import Machine
from laserfold.sim_hw.execution_log import DeviceEvent, MotionSegment, read_log


def list_packets_per_s(n: int, repeats: int) -> float:
    marker = open_marker("sim-lmc://?time_scale=1", Machine()).marker
    marker.connect()
    try:
        jumps = [ListCommand(ListOp.JUMP_TO, (0x8000 + (k % 7), 0x8000, 0, 1)) for k in range(254)]
        lst = LmcList(0, [ListCommand(ListOp.READY_MARK), *jumps, ListCommand(ListOp.END_OF_LIST)])
        transfers = lst.transfers()[:-1]  # loaded, never executed
        best = 0.0
        for _ in range(repeats):
            t0 = time.perf_counter()
            for _ in range(n):
                for t in transfers:
                    marker._transfer(t, answer=len(t) == 12)
            best = max(best, n / (time.perf_counter() - t0))
        marker._transfer(single(Cmd.RESET_LIST), answer=True)
        return best
    finally:
        marker.shutdown()


def abort_latencies(trials: int, seed: int) -> list[float]:
    rng = random.Random(seed)
    out = []
    for _ in range(trials):
        with tempfile.TemporaryDirectory() as tmp:
            log = Path(tmp) / "exec.jsonl"
            opened = open_marker(f"sim-lmc://?time_scale=1&log={log}", Machine())
            marker = opened.marker
            marker.connect()
            marker.submit(MotionBlock(0, (Travel(10, 50), Mark(55, 50, 2.0, 30.0)), 1.5))
            while not any(e.kind is MarkerEventKind.STARTED for e in marker.events(0.5)):
                pass
            time.sleep(rng.uniform(0.05, 1.0))
            asked = opened.clock()
            marker.emergency_stop()
            marker.shutdown()
            stops = [
                r.t
                for r in read_log(log)
                if isinstance(r, DeviceEvent) and r.event == "laser_off" and r.t >= asked
            ]
            out.append((min(stops) - asked) * 1000.0)
    return out


def machine_time(time_scale: float, samples: int) -> dict[str, float]:
    run = run_demo_plan(lambda log: f"sim-lmc://?time_scale={time_scale:g}&log={log}", samples)
    plan, records = run["plan"], run["records"]
    first = min(r.t0 for r in records if isinstance(r, MotionSegment))
    ends = {
        r.line: r.t for r in records if isinstance(r, DeviceEvent) and r.detail == "end of list"
    }
    starts: dict[int | None, float] = {}
    for r in records:
        if isinstance(r, MotionSegment):
            starts.setdefault(r.line, r.t0)
        elif isinstance(r, DeviceEvent) and r.event == "dwell":
            starts.setdefault(r.line, r.t)
    busy = sum(ends[n] - starts[n] for n in ends if n in starts)
    planned = plan.summary.fabrication_time_s
    return {
        "machine_time_ratio": (max(ends.values()) - first) / planned,
        "board_time_ratio": busy / planned,
        "plan_fabrication_s": planned,
        "lists": len(ends),
        "commands": len(plan.commands),
        "job_state": run["state"],
        "time_scale": time_scale,
        "wall_s": run["wall_s"],
    }


def main() -> None:
    ap = bench_parser(__doc__)
    ap.add_argument("--packets", type=int, default=500)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--aborts", type=int, default=30)
    ap.add_argument("--time-scale", type=float, default=1.0)
    ap.add_argument("--samples", type=int, default=20, help="roadmap samples (as the demo)")
    ap.add_argument("--skip-demo", action="store_true", help="leave machine_time_ratio out")
    args = ap.parse_args()
    result: dict[str, object] = {"load_average_1min": os.getloadavg()[0]}
    result["list_packets_per_s"] = list_packets_per_s(args.packets, args.repeats)
    aborts = sorted(abort_latencies(args.aborts, seed=1))
    result["abort_ms_median"] = statistics.median(aborts)
    result["abort_ms_p99"] = aborts[min(len(aborts) - 1, round(0.99 * (len(aborts) - 1)))]
    result["abort_ms_max"] = aborts[-1]
    if not args.skip_demo:
        result.update(machine_time(args.time_scale, args.samples))
    report(result, args.json)
    sys.exit(0)


if __name__ == "__main__":
    main()

"""Both simulated markers for tests that run on either: their URLs, and what ran per command.

The GRBL simulator's log ties each record to its G-code ``N`` number, which encodes the plan
command. The LMC simulator only sees list bytes and numbers the lists it ran, so its log is
tied back to the plan by geometry: a lit segment belongs to the pass whose segment it lies on,
a dwell to the delay of its length, each taken in plan order. Both answer the same question
from the simulator's own log: how many times did each plan command run?
"""

from __future__ import annotations

import math
from collections import Counter, defaultdict
from pathlib import Path

from laserfold.hw.gcode import index_of_line
from laserfold.planner.planfile import Plan
from laserfold.sim_hw.execution_log import DeviceEvent, MotionSegment, read_log

#: the simulated markers' URL schemes, as test parameters
MARKERS = ["sim", "sim-lmc"]
#: a lit segment lies on a pass when within this of its line (mm): galvo units are 1.7 µm
ON_PASS_MM = 0.005


def marker_url(kind: str, options: str = "") -> str:
    return f"{kind}://?" + options


def executions(log: Path | list[Path], plan: Plan) -> dict[int, float]:
    """Per plan command: how many times it ran. A pass counts its lit length over its segment's
    length (1.0 = exactly once), a delay its dwells."""
    records = [r for path in (log if isinstance(log, list) else [log]) for r in read_log(path)]
    lmc = any(isinstance(r, DeviceEvent) and r.detail == "end of list" for r in records)
    return _by_geometry(records, plan) if lmc else _by_line(records, plan)


def _by_line(records: list, plan: Plan) -> dict[int, float]:
    lit: dict[int, float] = defaultdict(float)
    dwells: Counter[int] = Counter()
    for r in records:
        if isinstance(r, MotionSegment) and r.power_w > 0 and r.line is not None:
            lit[index_of_line(r.line)] += math.hypot(r.x1 - r.x0, r.y1 - r.y0)
        elif isinstance(r, DeviceEvent) and r.event == "dwell" and r.line is not None:
            dwells[index_of_line(r.line)] += 1
    out: dict[int, float] = {}
    for cmd in plan.commands:
        if cmd.op == "delay":
            out[cmd.index] = float(dwells[cmd.index])
        else:
            out[cmd.index] = lit[cmd.index] / math.dist(*cmd.segment)
    return out


def _on(segment: tuple, r: MotionSegment) -> bool:
    (ax, ay), (bx, by) = segment
    length = math.hypot(bx - ax, by - ay)
    ux, uy = (bx - ax) / length, (by - ay) / length
    for px, py in ((r.x0, r.y0), (r.x1, r.y1)):
        along = (px - ax) * ux + (py - ay) * uy
        across = abs(-(px - ax) * uy + (py - ay) * ux)
        if across > ON_PASS_MM or not -ON_PASS_MM <= along <= length + ON_PASS_MM:
            return False
    return True


def _by_geometry(records: list, plan: Plan) -> dict[int, float]:
    passes = [c for c in plan.commands if c.op != "delay"]
    keys = {c.index: tuple(tuple(round(v, 6) for v in p) for p in c.segment) for c in passes}
    lit: dict[tuple, float] = defaultdict(float)
    for r in records:
        if isinstance(r, MotionSegment) and r.power_w > 0:
            key = next((k for k in dict.fromkeys(keys.values()) if _on(k, r)), None)
            assert key is not None, f"lit motion on no planned pass: {r}"
            lit[key] += math.hypot(r.x1 - r.x0, r.y1 - r.y0)
    out: dict[int, float] = {}
    for c in passes:  # the passes on one line in plan order, each taking up to its length
        length = math.dist(*c.segment)
        share = min(lit[keys[c.index]], length)
        lit[keys[c.index]] -= share
        out[c.index] = share / length
    leftover = {k: v for k, v in lit.items() if v > 1e-3}
    for c in reversed(passes):  # more light than the plan has passes: the last one ran again
        if keys[c.index] in leftover:
            out[c.index] += leftover.pop(keys[c.index]) / math.dist(*c.segment)
    dwells = [float(r.detail) for r in records if isinstance(r, DeviceEvent) and r.event == "dwell"]
    delays = [c for c in plan.commands if c.op == "delay"]
    for c in delays:  # in plan order: the next dwell of this delay's length is this delay
        hit = bool(dwells) and math.isclose(dwells[0], c.seconds, abs_tol=1e-4)
        if hit:
            dwells.pop(0)
        out[c.index] = float(hit)
    for seconds in dwells:  # dwells beyond the plan's: the last delay of that length ran again
        again = [c for c in delays if math.isclose(c.seconds, seconds, abs_tol=1e-4)]
        if again:
            out[again[-1].index] += 1.0
    return out

"""Both simulated markers for tests that run on either: their URLs, and what ran per command.

The GRBL simulator's log ties each record to its G-code ``N`` number, which encodes the plan
command. The LMC simulator only sees list bytes and numbers the lists it ran, so its log is
tied back to the plan by geometry: a lit segment belongs to the pass whose segment it lies on,
a dwell to the delay of its length, each taken in plan order. Both answer the same question
from the simulator's own log: how many times did each plan command run? Geometry cannot tell
identical passes in a row apart (the same crease folded again): which of them the LMC count
calls short is arbitrary, so tests compare such passes as one group (``identical_passes``).
"""

from __future__ import annotations

import math
from collections import Counter, defaultdict
from pathlib import Path

from laserfold.hw.gcode import index_of_line
from laserfold.planner.planfile import Command, Plan
from laserfold.sim_hw.execution_log import DeviceEvent, MotionSegment, read_log

#: the simulated markers' URL schemes, as test parameters
MARKERS = ["sim", "sim-lmc"]
#: a lit segment lies on a pass when within this of its line (mm): galvo units are 1.7 µm
ON_PASS_MM = 0.005
#: lit length a pass may gain or lose to galvo units rounding its ends (mm)
QUANTUM_MM = 0.01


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


def identical_passes(plan: Plan, index: int) -> set[int]:
    """The run of consecutive passes identical to command ``index`` (same op, segment, power
    and speed) that contains it: passes the LMC simulator's log cannot tell apart."""
    commands = plan.commands
    key = _pass_key(commands[index])
    first = last = index
    while first > 0 and _pass_key(commands[first - 1]) == key:
        first -= 1
    while last + 1 < len(commands) and _pass_key(commands[last + 1]) == key:
        last += 1
    return set(range(first, last + 1)) if key is not None else {index}


def _pass_key(command: Command) -> tuple | None:
    if command.op == "delay":
        return None
    return (command.op, command.segment, command.power_w, command.speed_mm_s)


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


def _starts(segment: tuple, r: MotionSegment) -> bool:
    """``r`` lies on ``segment`` and begins at its start: the first light of that pass."""
    return _on(segment, r) and math.dist((r.x0, r.y0), segment[0]) <= ON_PASS_MM


def _by_geometry(records: list, plan: Plan) -> dict[int, float]:
    """Lit motion in time order: a piece that starts where the pass being marked stopped
    continues it; any other piece starts the next pass (after the last one marked) whose
    segment it lies on and starts at; one that fits no later pass repeats an earlier one."""
    passes = [c for c in plan.commands if c.op != "delay"]
    done: dict[int, float] = defaultdict(float)
    current: int | None = None  # position in ``passes`` of the pass being marked
    tip: tuple[float, float] | None = None  # where its light stopped
    for r in records:
        if not (isinstance(r, MotionSegment) and r.power_w > 0):
            continue
        if math.hypot(r.x1 - r.x0, r.y1 - r.y0) == 0:
            continue  # the beam's off delay at a pass end: no length to count
        start = (r.x0, r.y0)
        if current is not None and tip is not None and math.dist(start, tip) <= ON_PASS_MM:
            if _on(passes[current].segment, r):
                done[passes[current].index] += math.hypot(r.x1 - r.x0, r.y1 - r.y0)
                tip = (r.x1, r.y1)
                continue

        after = range((current + 1) if current is not None else 0, len(passes))
        found = next((k for k in after if _starts(passes[k].segment, r)), None)
        if found is None:  # nothing later: an earlier pass ran again
            found = next(
                (k for k in reversed(range(len(passes))) if _starts(passes[k].segment, r)), None
            )
        assert found is not None, f"lit motion on no planned pass: {r}"
        current, tip = found, (r.x1, r.y1)
        done[passes[found].index] += math.hypot(r.x1 - r.x0, r.y1 - r.y0)
    out: dict[int, float] = {}
    for c in passes:
        length = math.dist(*c.segment)
        ran = done[c.index]
        out[c.index] = 0.0 if ran < QUANTUM_MM else ran / length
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

"""The independent plan checker: is this plan safe and meaningful to send to a laser?

The controller runs it before anything reaches the marker, and the tests run it on every plan
the planner writes. It re-derives everything it needs from the plan's own net and profiles and
shares no logic with the planner, so that a planner bug cannot hide behind the same bug here.

Each rule that fails yields a :class:`PlanProblem` with a stable ``name``:

- ``unknown-crease`` / ``unknown-cut`` / ``flat-crease``: a command names something the net
  does not have, or scans a flat joint (never scanned by definition).
- ``segment-mismatch``: a pass does not run along the crease or cut it names.
- ``fold-before-cut``: a fold pass on a crease before every cut that frees the crease's
  subtree (the cuts touching any face below the crease) has all its passes.
- ``cut-lead``: a cut starts earlier than the plan's recorded ``cut_lead_levels`` L allows: a
  cut may start once, for some crease whose subtree it frees, every scanned crease L or more
  levels below that crease (the crease itself at L = 0) has opened -- every crease below it
  has all its fold passes. ``"all"`` allows any start, None (the fixed-delay rules, which cut
  as late as possible) is L = 0, and a plan that records no lead is not held to one.
- ``workplane-order``: a fold pass on a crease after an ancestor crease has started folding; the
  crease is then out of the work plane (outside-in rule).
- ``angle-sum`` / ``angle-sign``: the passes on a crease do not add up to its target angle, or a
  pass folds against the target's direction (laser forming is monotonic).
- ``cut-passes``: a cut does not get exactly the material's number of cut passes.
- ``outside-work-area`` / ``power-limit`` / ``speed-limit``: against the machine profile.
- ``timeline``: indices out of order, a command starting before the previous one ended, a
  delay whose duration is not its seconds, a pass shorter than its length at its speed, or a
  laser pass starting sooner than the travel move from the previous pass allows.
- ``summary``: the summary's time or counts disagree with the commands.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from .netfile import Net
from .planfile import CutCommand, DelayCommand, FoldCommand, Plan
from .process import ProcessModel
from .profiles import Machine
from .tolerances import tol


@dataclass(frozen=True)
class PlanProblem:
    """One failed rule: a stable ``name``, a one-line ``message``, the command ``index``."""

    name: str
    message: str
    index: int | None = None

    def __str__(self) -> str:
        where = f"command {self.index}: " if self.index is not None else ""
        return f"{self.name}: {where}{self.message}"


def check_plan(plan: Plan) -> list[PlanProblem]:
    """Every problem of ``plan``, in command order; an empty list means the plan may run."""
    net = plan.net
    problems: list[PlanProblem] = []
    creases = {c.id: c for c in net.creases}
    cuts = {c.id: c for c in net.cuts}
    scanned = {c.id for c in net.scanned_creases()}
    needs = _cuts_freeing(net)
    above = _scanned_ancestors(net, scanned)
    cut_passes: dict[int, int] = dict.fromkeys(cuts, 0)
    fold_passes: dict[int, int] = dict.fromkeys(creases, 0)
    angle: dict[int, float] = dict.fromkeys(creases, 0.0)

    for cmd in plan.commands:
        problems.extend(_machine_limits(cmd, plan.machine))
        if isinstance(cmd, CutCommand):
            if cmd.cut not in cuts:
                problems.append(
                    PlanProblem("unknown-cut", f"cut {cmd.cut} is not in the net", cmd.index)
                )
                continue
            problems.extend(
                _same_segment(cmd.segment, cuts[cmd.cut].segment, f"cut {cmd.cut}", cmd.index)
            )
            cut_passes[cmd.cut] += 1
        elif isinstance(cmd, FoldCommand):
            crease = creases.get(cmd.crease)
            if crease is None:
                problems.append(
                    PlanProblem(
                        "unknown-crease", f"crease {cmd.crease} is not in the net", cmd.index
                    )
                )
                continue
            if crease.id not in scanned:
                problems.append(
                    PlanProblem("flat-crease", f"crease {crease.id} is a flat joint", cmd.index)
                )
                continue
            problems.extend(
                _same_segment(cmd.segment, crease.segment, f"crease {crease.id}", cmd.index)
            )
            missing = sorted(
                c for c in needs[crease.id] if cut_passes[c] < plan.material.cut_passes
            )
            if missing:
                problems.append(
                    PlanProblem(
                        "fold-before-cut",
                        f"crease {crease.id} folded before cut(s) {missing} free its subtree",
                        cmd.index,
                    )
                )
            started = sorted(a for a in above[crease.id] if fold_passes[a] > 0)
            if started:
                problems.append(
                    PlanProblem(
                        "workplane-order",
                        f"crease {crease.id} folded after ancestor crease(s) {started} left the work plane",
                        cmd.index,
                    )
                )
            if cmd.angle_delta * crease.target_angle <= 0:
                problems.append(
                    PlanProblem(
                        "angle-sign",
                        f"pass adds {cmd.angle_delta:+.6f} rad to crease {crease.id} "
                        f"whose target is {crease.target_angle:+.6f} rad",
                        cmd.index,
                    )
                )
            fold_passes[crease.id] += 1
            angle[crease.id] += cmd.angle_delta

    for cid in sorted(scanned):
        target = creases[cid].target_angle
        if not math.isclose(angle[cid], target, rel_tol=0.0, abs_tol=tol.angle_rad):
            problems.append(
                PlanProblem(
                    "angle-sum",
                    f"passes on crease {cid} add up to {angle[cid]:.6f} rad, target {target:.6f} rad",
                )
            )
    for cid, n in sorted(cut_passes.items()):
        if n != plan.material.cut_passes:
            problems.append(
                PlanProblem(
                    "cut-passes",
                    f"cut {cid} gets {n} pass(es), the material needs {plan.material.cut_passes}",
                )
            )
    problems.extend(_cut_lead(plan, needs, above, scanned))
    problems.extend(_timeline(plan))
    return problems


def _cut_lead(
    plan: Plan, needs: dict[int, set[int]], above: dict[int, set[int]], scanned: set[int]
) -> list[PlanProblem]:
    """The ``cut-lead`` rule (module docstring): each cut's first pass against the plan's lead."""
    if "cut_lead_levels" not in plan.parameters:
        return []
    lead = plan.parameters["cut_lead_levels"]
    if lead == "all":
        return []
    lead = 0 if lead is None else int(lead)
    # the index of each crease's last fold pass, and each cut's first pass
    finished: dict[int, int] = {}
    first_cut: dict[int, int] = {}
    for cmd in plan.commands:
        if isinstance(cmd, FoldCommand):
            finished[cmd.crease] = cmd.index
        elif isinstance(cmd, CutCommand):
            first_cut.setdefault(cmd.cut, cmd.index)
    below: dict[int, list[int]] = {a: [] for a in scanned}
    for j in scanned:
        for a in above[j]:
            below[a].append(j)
    # the command after which a crease opens: the last fold pass of the creases below it
    opened = {j: max((finished.get(k, math.inf) for k in below[j]), default=-1) for j in scanned}
    # the command after which a crease's freeing cuts may start
    allowed = {
        a: max(
            (opened[j] for j in [a, *below[a]] if len(above[j]) - len(above[a]) >= lead),
            default=-1,
        )
        for a in scanned
    }
    # per cut: the earliest it may start by any crease it frees (cuts no crease needs: any)
    earliest: dict[int, float] = {}
    for a in scanned:
        for cut in needs[a]:
            earliest[cut] = min(earliest.get(cut, math.inf), allowed[a])
    out = []
    for cut, index in sorted(first_cut.items(), key=lambda item: item[1]):
        if index <= earliest.get(cut, -1):
            out.append(
                PlanProblem(
                    "cut-lead",
                    f"cut {cut} starts before the creases {lead} or more levels below every "
                    f"crease it frees have opened (the plan's cut_lead_levels is {lead})",
                    index,
                )
            )
    return out


def _cuts_freeing(net: Net) -> dict[int, set[int]]:
    """Per crease: the cuts touching a face of its child's subtree, which must be done first."""
    cuts_of_face: dict[int, set[int]] = {f.id: set() for f in net.faces}
    for cut in net.cuts:
        for fid in cut.faces:
            cuts_of_face[fid].add(cut.id)
    return {
        c.id: set().union(*(cuts_of_face[f] for f in net.subtree(c.child))) for c in net.creases
    }


def _scanned_ancestors(net: Net, scanned: set[int]) -> dict[int, set[int]]:
    """Per crease: the scanned creases between it and the root."""
    crease_of_child = {c.child: c.id for c in net.creases}
    return {
        c.id: {crease_of_child[f] for f in net.ancestors(c.child) if f in crease_of_child} & scanned
        for c in net.creases
    }


def _same_segment(
    seg: tuple[tuple[float, float], tuple[float, float]],
    ref: tuple[tuple[float, float], tuple[float, float]],
    what: str,
    index: int,
) -> list[PlanProblem]:
    """A pass may run along its segment in either direction, within the merge tolerance."""

    def near(p: tuple[float, float], q: tuple[float, float]) -> bool:
        return math.dist(p, q) <= tol.merge_mm

    if (near(seg[0], ref[0]) and near(seg[1], ref[1])) or (
        near(seg[0], ref[1]) and near(seg[1], ref[0])
    ):
        return []
    return [PlanProblem("segment-mismatch", f"pass does not run along {what}", index)]


def _machine_limits(
    cmd: CutCommand | FoldCommand | DelayCommand, machine: Machine
) -> list[PlanProblem]:
    if isinstance(cmd, DelayCommand):
        return []
    out = []
    (x0, y0), (w, h) = machine.work_area_origin_mm, machine.work_area_size_mm
    for x, y in cmd.segment:
        if not (
            x0 - tol.merge_mm <= x <= x0 + w + tol.merge_mm
            and y0 - tol.merge_mm <= y <= y0 + h + tol.merge_mm
        ):
            out.append(
                PlanProblem(
                    "outside-work-area",
                    f"point ({x:.3f}, {y:.3f}) mm is outside the work area "
                    f"[{x0}, {x0 + w}] x [{y0}, {y0 + h}] mm",
                    cmd.index,
                )
            )
            break
    if cmd.power_w > machine.max_power_w:
        out.append(
            PlanProblem(
                "power-limit",
                f"{cmd.power_w} W exceeds the machine's {machine.max_power_w} W",
                cmd.index,
            )
        )
    if cmd.speed_mm_s > machine.max_speed_mm_s:
        out.append(
            PlanProblem(
                "speed-limit",
                f"{cmd.speed_mm_s} mm/s exceeds the machine's {machine.max_speed_mm_s} mm/s",
                cmd.index,
            )
        )
    return out


def _timeline(plan: Plan) -> list[PlanProblem]:
    """Indices, contiguity, durations and travel gaps of the plan's own timeline."""
    out: list[PlanProblem] = []
    eps = tol.timeline_s
    end = 0.0
    last_point: tuple[float, float] | None = None
    last_laser_end = 0.0
    delays_since = 0.0
    # a stepper GRBL machine's travel is a trapezoid: the process model times it
    travel_seconds = ProcessModel(plan.material, plan.machine).travel_seconds
    for position, cmd in enumerate(plan.commands):
        if cmd.index != position:
            out.append(
                PlanProblem("timeline", f"index {cmd.index} at position {position}", cmd.index)
            )
        if cmd.start_s < end - eps:
            out.append(
                PlanProblem(
                    "timeline",
                    f"starts at {cmd.start_s:.6f} s before the previous command ends at {end:.6f} s",
                    cmd.index,
                )
            )
        if isinstance(cmd, DelayCommand):
            if abs(cmd.duration_s - cmd.seconds) > eps:
                out.append(
                    PlanProblem(
                        "timeline",
                        f"delay of {cmd.seconds} s lasts {cmd.duration_s} s",
                        cmd.index,
                    )
                )
            delays_since += cmd.duration_s
        else:
            (ax, ay), (bx, by) = cmd.segment
            scan = math.hypot(bx - ax, by - ay) / cmd.speed_mm_s
            if cmd.duration_s < scan - eps:
                out.append(
                    PlanProblem(
                        "timeline",
                        f"pass lasts {cmd.duration_s:.6f} s, shorter than its scan of {scan:.6f} s",
                        cmd.index,
                    )
                )
            if last_point is not None:
                travel = travel_seconds(last_point, cmd.segment[0])
                if cmd.start_s < last_laser_end + delays_since + travel - eps:
                    out.append(
                        PlanProblem(
                            "timeline",
                            f"starts {cmd.start_s - last_laser_end:.6f} s after the previous pass; "
                            f"its delays and the travel move need {delays_since + travel:.6f} s",
                            cmd.index,
                        )
                    )
            last_point = cmd.segment[1]
            last_laser_end = cmd.start_s + cmd.duration_s
            delays_since = 0.0
        end = max(end, cmd.start_s + cmd.duration_s)

    summary = plan.summary
    if abs(summary.fabrication_time_s - end) > eps * max(1.0, end):
        out.append(
            PlanProblem(
                "summary",
                f"fabrication time {summary.fabrication_time_s:.6f} s, commands end at {end:.6f} s",
            )
        )
    counts = {
        "cuts": sum(isinstance(c, CutCommand) for c in plan.commands),
        "folds": sum(isinstance(c, FoldCommand) for c in plan.commands),
        "delays": sum(isinstance(c, DelayCommand) for c in plan.commands),
    }
    for key, n in counts.items():
        if getattr(summary, key) != n:
            out.append(
                PlanProblem("summary", f"summary says {getattr(summary, key)} {key}, plan has {n}")
            )
    return out

"""The laser process: how many passes each crease and cut needs and how long they take.

This is the planner's metric ``d`` (fabrication time without thermal delays): every cut and
fold is a whole number of passes of the beam along a segment at the profile's speed, with a
laser-off travel move back to the segment's start between passes (markers scan every pass in
the same direction, so the travel is part of the cost of a repeated pass). The thermal model
decides the delays on top of this; ``d`` never includes them, so it is a lower bound of the
real time and an admissible heuristic for the search.

On a stepper GRBL machine (the machine profile's ``[grbl]`` section) the moves are timed as the
firmware runs them, trapezoids at the machine's acceleration from rest to rest
(:mod:`.machine_motion`): exact for passes repeated on a segment, whose reversals stop the
machine, and a bound within the junction speeds (a few mm/s at ``$11 = 0.01``) otherwise. A pass
keeps its beam time, length over speed, which is what the thermal model deposits its energy over
(under ``M4`` the energy per millimetre is the programmed one while the speed ramps); the time its
ramps add is laser-off time of the approach to it (:meth:`ProcessModel.approach_seconds`), in
which the sheet cools, so the planner, the replay of a plan and the twin keep one timeline. A
galvo's travel is length over its travel speed and its passes need no approach time.

Fold angles come from the material's calibration (fold angle against number of passes): the
``k``-th pass on a crease adds ``angle(k) - angle(k - 1)``, the last pass adds exactly what is
left, so the passes of a crease add up to its target.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Sequence
from typing import Any

from .machine_motion import MotionLimits, move_seconds
from .netfile import Net
from .planfile import CutCommand, DelayCommand, FoldCommand
from .profiles import Machine, Material
from .tolerances import tol

Point = Sequence[float]
Segment = Sequence[Point]


def segment_length(segment: Segment) -> float:
    """Length (mm) of a segment ``((x0, y0), (x1, y1))``."""
    (x0, y0), (x1, y1) = segment
    return math.hypot(x1 - x0, y1 - y0)


class ProcessModel:
    """Passes, angles and durations of cuts and folds for one material on one machine."""

    def __init__(self, material: Material, machine: Machine) -> None:
        self.material = material
        self.machine = machine
        self.cut_passes: int = material.cut_passes
        self._calibration = material.fold_calibration
        grbl = machine.grbl
        #: the stepper machine's motion limits; None for a galvo (timeline = length / speed)
        self.motion: MotionLimits | None = (
            None
            if grbl is None
            else MotionLimits(
                grbl.max_rate_mm_s, grbl.acceleration_mm_s2, grbl.junction_deviation_mm
            )
        )

    # --- fold angles ---------------------------------------------------------------------
    def angle_after(self, target_angle: float, passes: int) -> float:
        """Signed fold angle (rad) of a crease with ``target_angle`` after ``passes`` passes.

        Never beyond the target: the last pass stops at it.
        """
        reached = math.radians(self._calibration.angle_deg_after(passes))
        return math.copysign(min(reached, abs(target_angle)), target_angle)

    def fold_passes(self, target_angle: float) -> int:
        """Number of passes that take a flat crease to ``target_angle`` (0 for a flat joint)."""
        return self.passes_to_reach(target_angle, target_angle)

    def passes_to_reach(self, target_angle: float, angle: float) -> int:
        """Passes from flat until a crease heading for ``target_angle`` is at ``angle`` or past it.

        ``angle`` has the sign of the target (or is 0); the planner uses this to turn a
        configuration's fold progress into a pass count.
        """
        goal = min(abs(angle), abs(target_angle))
        if goal <= tol.flat_angle_rad:
            return 0
        goal_deg = math.degrees(goal) - math.degrees(tol.angle_rad)
        cal = self._calibration
        # the calibration is monotone: bracket, then bisect on whole passes
        hi = 1
        while cal.angle_deg_after(hi) < goal_deg:
            hi *= 2
        lo = hi // 2
        while hi - lo > 1:
            mid = (lo + hi) // 2
            if cal.angle_deg_after(mid) >= goal_deg:
                hi = mid
            else:
                lo = mid
        return hi

    def fold_angle_deltas(self, target_angle: float) -> list[float]:
        """Signed angle each pass adds, in order; they add up to ``target_angle`` exactly."""
        n = self.fold_passes(target_angle)
        if n == 0:
            return []
        cumulative = [self.angle_after(target_angle, k) for k in range(n)]
        deltas = [b - a for a, b in zip(cumulative, cumulative[1:], strict=False)]
        deltas.append(target_angle - math.fsum(deltas))
        # make the plain left-to-right float sum, which readers will compute, hit the target
        deltas[-1] += target_angle - sum(deltas)
        return deltas

    # --- durations -------------------------------------------------------------------------
    def fold_pass_seconds(self, segment: Segment) -> float:
        """Beam-on time of one fold pass along ``segment``."""
        return segment_length(segment) / self.material.fold_speed_mm_s

    def cut_pass_seconds(self, segment: Segment) -> float:
        """Beam-on time of one cut pass along ``segment``."""
        return segment_length(segment) / self.material.cut_speed_mm_s

    def travel_seconds(self, p0: Point, p1: Point) -> float:
        """Laser-off move from ``p0`` to ``p1``: at the travel speed, or a GRBL rapid."""
        return self.line_seconds(p0, p1, None)

    def ramp_seconds(self, segment: Segment, speed_mm_s: float) -> float:
        """What a stepper machine's acceleration adds to a pass's length over speed (0 for a
        galvo)."""
        if self.motion is None:
            return 0.0
        run = self.line_seconds(segment[0], segment[1], speed_mm_s)
        return max(run - segment_length(segment) / speed_mm_s, 0.0)

    def approach_seconds(self, p0: Point, segment: Segment, speed_mm_s: float) -> float:
        """From ``p0`` until a pass along ``segment`` begins its beam time: the travel to its
        start and, on a stepper machine, its ramps."""
        return self.travel_seconds(p0, segment[0]) + self.ramp_seconds(segment, speed_mm_s)

    def line_seconds(self, p0: Point, p1: Point, speed_mm_s: float | None) -> float:
        """A straight move at ``speed_mm_s`` (None: travel), as this machine runs it."""
        dx, dy = p1[0] - p0[0], p1[1] - p0[1]
        length = math.hypot(dx, dy)
        motion = self.motion
        if motion is None:
            return length / (self.machine.travel_speed_mm_s if speed_mm_s is None else speed_mm_s)
        if length == 0:
            return 0.0
        unit = (dx / length, dy / length)
        rate = motion.rate_along(unit)
        speed = rate if speed_mm_s is None else min(speed_mm_s, rate)
        return move_seconds(length, speed, motion.accel_along(unit))

    def return_seconds(self, segment: Segment) -> float:
        """The travel back to a segment's start before the next pass along it."""
        return self.travel_seconds(segment[1], segment[0])

    def fold_seconds(self, segment: Segment, passes: int) -> float:
        """Time of ``passes`` consecutive fold passes on one crease, travel back included."""
        if passes <= 0:
            return 0.0
        return passes * self.fold_pass_seconds(segment) + (passes - 1) * self.return_seconds(
            segment
        )

    def cut_seconds(self, segment: Segment) -> float:
        """Time of all the passes that cut through along ``segment``, travel back included."""
        return self.cut_passes * self.cut_pass_seconds(segment) + (
            self.cut_passes - 1
        ) * self.return_seconds(segment)

    def metric_seconds(
        self,
        folds: Iterable[tuple[Segment, int]] = (),
        cuts: Iterable[Segment] = (),
        *,
        travel: bool = True,
    ) -> float:
        """The planner's metric ``d``: time of these fold passes and cuts without any delay.

        ``folds`` are ``(crease segment, number of passes)``; every cut is done whole. With
        ``travel`` each pass costs its beam time plus the move back to its start (exact for
        passes repeated on one segment, as a marker runs them); without, only the beam time,
        a strict lower bound whatever order the passes are interleaved in.
        """
        total = 0.0
        for segment, passes in folds:
            back = self.return_seconds(segment) if travel else 0.0
            total += max(passes, 0) * (self.fold_pass_seconds(segment) + back)
        for segment in cuts:
            back = self.return_seconds(segment) if travel else 0.0
            total += self.cut_passes * (self.cut_pass_seconds(segment) + back)
        return total


def fixed_order_commands(
    net: Net, process: ProcessModel, delay_s: float = 0.0
) -> list[CutCommand | FoldCommand | DelayCommand]:
    """A plain, thermally unplanned command sequence for a net (benchmarks, tests, and the
    reference the planner is compared with): all cut passes first, round-robin over the cuts,
    then every crease's passes, deepest creases first (the workplane rule: a crease is done
    before any crease between it and the root starts), with ``delay_s`` after every pass.

    The timeline includes the laser-off travel between passes; ``predicted_max_c`` is left
    at 0 for the thermal model to fill in.
    """
    material = process.material
    commands: list[CutCommand | FoldCommand | DelayCommand] = []
    t = 0.0
    position: Point | None = None

    def add_pass(cmd_type: type, segment: Segment, power: float, speed: float, **ids: Any) -> None:
        nonlocal t, position
        if position is not None:
            t += process.approach_seconds(position, segment, speed)
        duration = segment_length(segment) / speed
        commands.append(
            cmd_type(index=len(commands), start_s=t, duration_s=duration, predicted_max_c=0.0,
                     segment=segment, power_w=power, speed_mm_s=speed, **ids)
        )  # fmt: skip
        t += duration
        position = segment[1]
        if delay_s > 0:
            commands.append(
                DelayCommand(index=len(commands), start_s=t, duration_s=delay_s,
                             predicted_max_c=0.0, seconds=delay_s)
            )  # fmt: skip
            t += delay_s

    for _ in range(process.cut_passes):
        for cut in net.cuts:
            add_pass(CutCommand, cut.segment, material.cut_power_w, material.cut_speed_mm_s,
                     cut=cut.id)  # fmt: skip
    depth = {f.id: sum(1 for _ in net.ancestors(f.id)) for f in net.faces}
    for crease in sorted(net.scanned_creases(), key=lambda c: (-depth[c.child], c.id)):
        for delta in process.fold_angle_deltas(crease.target_angle):
            add_pass(FoldCommand, crease.segment, material.fold_power_w,
                     material.fold_speed_mm_s, crease=crease.id, angle_delta=delta)  # fmt: skip
    return commands

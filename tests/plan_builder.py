"""Hand-made plans for the tests: passes and delays laid end to end on one clock, then a
:class:`Plan` whose summary agrees with its commands.

Tests of the plan checker, the controller and the run log build their plans by hand, not with
the planner, so that they do not depend on it and their answers are obvious; this is the one
place that turns such a hand-made sequence into commands, so they all build plans alike.
"""

from __future__ import annotations

import math

from laserfold.planner.netfile import Net
from laserfold.planner.planfile import (
    CutCommand,
    DelayCommand,
    FoldCommand,
    Plan,
    PlanSummary,
    ThermalGridSpec,
)
from laserfold.planner.profiles import Machine, Material
from laserfold.planner.schema import Segment2

Point = tuple[float, float]


class PlanBuilder:
    """Appends commands at the clock ``t``, each pass at the material's power and speed.

    The clock only moves by what is appended: a travel move between passes is the caller's
    choice (:meth:`travel_to`), so a test can build a plan with or without the gaps the plan
    checker asks for.
    """

    def __init__(self, net: Net, material: Material, machine: Machine) -> None:
        self.net, self.material, self.machine = net, material, machine
        self.commands: list[CutCommand | FoldCommand | DelayCommand] = []
        self.t = 0.0
        self._pos: Point | None = None

    def travel_to(self, point: Point) -> None:
        """Advance the clock by the travel from where the last pass ended to ``point`` (no
        travel before the first pass)."""
        if self._pos is not None:
            self.t += math.dist(self._pos, point) / self.machine.travel_speed_mm_s

    def cut(self, cut: int, segment: Segment2, predicted_max_c: float) -> None:
        """One cutting pass along ``segment`` of cut ``cut``."""
        m = self.material
        self._scan(CutCommand, segment, m.cut_power_w, m.cut_speed_mm_s, predicted_max_c, cut=cut)

    def fold(
        self, crease: int, segment: Segment2, angle_delta: float, predicted_max_c: float
    ) -> None:
        """One folding pass along ``segment`` of crease ``crease``, adding ``angle_delta``."""
        m = self.material
        self._scan(
            FoldCommand,
            segment,
            m.fold_power_w,
            m.fold_speed_mm_s,
            predicted_max_c,
            crease=crease,
            angle_delta=angle_delta,
        )

    def delay(self, seconds: float, predicted_max_c: float) -> None:
        """A wait of ``seconds``."""
        self._append(DelayCommand, seconds, predicted_max_c, seconds=seconds)

    def _scan(
        self,
        cls: type[CutCommand] | type[FoldCommand],
        segment: Segment2,
        power_w: float,
        speed_mm_s: float,
        predicted_max_c: float,
        **fields: float,
    ) -> None:
        duration = math.dist(*segment) / speed_mm_s
        self._append(
            cls,
            duration,
            predicted_max_c,
            segment=segment,
            power_w=power_w,
            speed_mm_s=speed_mm_s,
            **fields,
        )
        self._pos = segment[1]

    def _append(
        self,
        cls: type[CutCommand] | type[FoldCommand] | type[DelayCommand],
        duration: float,
        predicted_max_c: float,
        **fields: object,
    ) -> None:
        """The next command, starting at the clock, which then moves past it."""
        self.commands.append(
            cls(
                index=len(self.commands),
                start_s=self.t,
                duration_s=duration,
                predicted_max_c=predicted_max_c,
                **fields,
            )
        )
        self.t += duration

    def replayed_plan(self, *, created: str, strategy: str, thermal: ThermalGridSpec) -> Plan:
        """The plan of the commands so far with the predictions the controller checks: every
        ``predicted_max_c`` and the summary's peak and average from the planner's thermal
        replay on ``thermal``, so that the plan passes validation when its passes do."""
        from laserfold.planner.thermal import replay

        plan = self.plan(
            created=created, strategy=strategy, thermal=thermal, path_length_rad=0.0,
            peak_temp_c=0.0, avg_max_temp_c=0.0, planning_time_s=0.0,
        )  # fmt: skip
        history = replay(plan)
        for cmd, end_c in zip(plan.commands, history.command_end_c, strict=True):
            cmd.predicted_max_c = float(end_c)
        plan.summary.peak_temp_c = history.peak_c
        plan.summary.avg_max_temp_c = history.avg_max_c
        return plan

    def plan(
        self,
        *,
        created: str,
        strategy: str,
        thermal: ThermalGridSpec,
        path_length_rad: float,
        peak_temp_c: float,
        avg_max_temp_c: float,
        planning_time_s: float,
    ) -> Plan:
        """The plan of the commands so far, its time and command counts taken from them."""
        ops = [c.op for c in self.commands]
        return Plan(
            created=created,
            strategy=strategy,
            net=self.net,
            material=self.material,
            machine=self.machine,
            thermal=thermal,
            commands=self.commands,
            summary=PlanSummary(
                fabrication_time_s=self.t,
                path_length_rad=path_length_rad,
                peak_temp_c=peak_temp_c,
                avg_max_temp_c=avg_max_temp_c,
                planning_time_s=planning_time_s,
                cuts=ops.count("cut"),
                folds=ops.count("fold"),
                delays=ops.count("delay"),
            ),
        )

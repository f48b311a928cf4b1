"""The digital twin: the plan's thermal model advanced with the *actual* execution times.

The plan predicted temperatures on its own ideal timeline; at the machine, streaming and
status polling add gaps (which only cool the sheet). The twin replays what really happened:
each command at the machine time it really ran, cooling through every gap, so "predicted" in
the log is what the model says about this run, and the guard compares the camera with that.

Timing of a pass: the marker reports a block started at its first motion (the travel move
comes first) and finished at its last, from status reports polled a few times a second, so
both times are late by up to a poll period and several short blocks may be reported at
once. The twin puts the lit pass at the end of the reported interval, never before the end
of the previous command, and always gives it its physical duration (length / speed): the
energy of every pass is deposited exactly once, and clock jitter only shifts it in time.

Same grid, material and cut bookkeeping as the planner (``ThermalGrid.from_spec`` of the
plan, a cut complete after ``cut_passes`` passes), so on the plan's own timeline the twin
reproduces the plan's predictions.
"""

from __future__ import annotations

import numpy as np

from laserfold.planner.planfile import CutCommand, DelayCommand, FoldCommand, Plan
from laserfold.planner.thermal import ThermalGrid, ThermalState, plan_model

#: uncommitted cooled states kept (a frame's time may fall just before the last tick's)
_PEEKS = 4


class Twin:
    """``dry_run``: the beam stays off, so passes take their time but deposit nothing."""

    def __init__(self, plan: Plan, *, dry_run: bool = False) -> None:
        self.plan = plan
        self.dry_run = dry_run
        self.grid = ThermalGrid.from_spec(plan.thermal)
        self.model = plan_model(plan, self.grid)
        self.state: ThermalState = self.model.initial_state()
        #: job time (s) the state describes
        self.t_s = 0.0
        self._cut_passes: dict[int, int] = {}
        #: the last few uncommitted cooled states (time, state), latest last: frames and
        #: ticks ask in nearly increasing time, so each cools on from the one before it
        self._peeks: list[tuple[float, ThermalState]] = []

    @property
    def sheet_mask(self) -> np.ndarray:
        """(ny, nx) cells that are sheet (the rest is void)."""
        return self.grid.sheet

    @property
    def part_mask(self) -> np.ndarray:
        """(ny, nx) the cells T_u protects now: the part (``planner.thermal_mask``)."""
        return self.model.part_mask(self.state)

    @property
    def guarded_mask(self) -> np.ndarray:
        """(ny, nx) the cells the hard limit covers now: the part and the large isolated
        scrap; the guard ignores the rest (``planner.thermal_mask``)."""
        return self.model.guarded_mask(self.state)

    def cool_to(self, t_s: float) -> None:
        if t_s > self.t_s:
            self.state = self._at(t_s)
            self.t_s = t_s
            self._peeks = []

    def execute(
        self, cmd: CutCommand | FoldCommand | DelayCommand, started_s: float, finished_s: float
    ) -> None:
        """Command ``cmd`` ran from ``started_s`` to ``finished_s`` (job time, as reported)."""
        if isinstance(cmd, DelayCommand):
            self.cool_to(finished_s)
            return
        duration = self.model.pass_seconds(cmd.segment, cmd.speed_mm_s)
        self.cool_to(max(finished_s - duration, started_s))
        power = 0.0 if self.dry_run else cmd.power_w
        self.state, _ = self.model.scan(self.state, cmd.segment, power, cmd.speed_mm_s)
        self.t_s += duration
        self._peeks = []
        if isinstance(cmd, CutCommand) and not self.dry_run:
            done = self._cut_passes.get(cmd.cut, 0) + 1
            self._cut_passes[cmd.cut] = done
            if done == self.plan.material.cut_passes:
                self.state = self.model.complete_cut(self.state, cmd.cut)

    def _at(self, t_s: float) -> ThermalState:
        """The state cooled to ``t_s`` without committing it. Cooled on from the latest
        earlier ask since the last command rather than from that command: between two
        passes the guard asks at every frame and tick, and cooling each time from the pass
        made the loop's work grow with the gap until it fell behind the machine."""
        if t_s <= self.t_s:
            return self.state
        since, base = self.t_s, self.state
        for at, state in reversed(self._peeks):
            if at == t_s:
                return state
            if at < t_s:
                since, base = at, state
                break
        state = self.model.cool(base, t_s - since)
        self._peeks = sorted([*self._peeks, (t_s, state)], key=lambda p: p[0])[-_PEEKS:]
        return state

    def field_at(self, t_s: float) -> np.ndarray:
        """(ny, nx) predicted temperatures (°C) at job time ``t_s``."""
        return self._at(t_s).field

    def max_c_at(self, t_s: float) -> float:
        """The part's predicted maximum (``peak_part_c``) at job time ``t_s``."""
        return float(self._at(t_s).max_c)

    def guarded_max_c_at(self, t_s: float) -> float:
        """The predicted maximum over :attr:`guarded_mask` at job time ``t_s``: what the
        guard holds against the hard limit and compares the camera with."""
        return float(np.max(self.field_at(t_s)[self.guarded_mask]))

    def wait_before(self, cmd: CutCommand | FoldCommand | DelayCommand, t_s: float) -> float:
        """How long to wait from ``t_s`` before ``cmd`` so that it keeps the part at or below
        the plan's T_u (0 for a delay: waiting is what it does)."""
        if isinstance(cmd, DelayCommand) or self.dry_run:
            return 0.0
        return self.model.min_wait(
            self._at(t_s), cmd.segment, cmd.power_w, cmd.speed_mm_s, self.plan.machine.t_upper_c
        )

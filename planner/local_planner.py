"""The thermal local planner: the passes of one roadmap edge, in order, with minimal waits.

An edge goes from configuration ``p`` to ``q >= p``. Its passes are the fold passes
``q - p`` of every crease plus the cut passes that free each crease starting in this edge
(and, on the edge into the goal, the final cuts). Two decisions make up the local plan:

**Order (where heat goes).** The workplane rule opens a crease once every crease below it is
finished; an open crease first gets the passes of the cuts that free it (cut as late as
possible), then its fold passes. The ``adaptive`` rule keeps every open *lane* -- a cut
segment, or a crease whose freeing cuts are done -- on a tour in order of the angle of the
lane midpoints around the root face and visits the tour cyclically: a line is left for the
next ones on the tour as soon as its next pass would not be safe (it cools meanwhile), and
consecutive passes are close on the sheet (short travel moves). The open lanes form a front
around the root (outside-in folding), which a sweep around the root follows; a Hilbert-curve
order crossed it back and forth (dome of 1007 triangles at 50²: 54.2 -> 38.8 s of travel,
334.3 -> 326.4 s; antenna 188.2 -> 183.2 s). The fixed-delay rules run what a plain marker job runs: one
crease at a time, the nearest ready one next, each cut's passes back to back.

**Waits (how long to let it cool).** Before each pass the beam travels from where it is. The
``adaptive`` rule simulates the lane it is on and the next ``TRY_LANES`` lanes of the tour from
the current state and takes the first whose pass keeps the sheet at or below ``T_u``; when none
does, it asks the thermal model for each of them for the shortest wait after which it does, and
takes the lane that is safe soonest (travel and wait). Skipping a hot lane
instead of waiting for it is what keeps the delays small; it also makes the order depend on
the temperatures, so the exact search's dominance rule (a cooler, earlier arrival continues at
least as cheaply) is checked against brute force rather than proven. ``uniform`` waits a fixed
time before every pass but the plan's first (the paper's 2 s, no thermal check); ``no-delay``
never waits. The model is advanced through every travel, wait and pass, so each step carries
the predicted sheet maximum.

Cuts are made whole (all their passes) before the crease they free gets its first fold pass,
and a cut's links are removed from the thermal model when its last pass ends. The adaptive
rule starts a crease's freeing cuts earlier than the paper's "as late as possible": once every
crease ``cut_lead`` (default ``CUT_LEAD_LEVELS``) or more levels below it has opened, so they
run beside the folds of its subtree's last creases rather than alone on the hot centre of the
sheet at the end, where the creases next to the root wait for each other (antenna at 50²:
196.0 -> 188.2 s). The cuts stay within the edge that folds the crease, so
``ConfigurationSpace.cuts_done`` still says which cuts a node has; the fixed-delay rules keep
the paper's rule (a lead of 0).

**Reuse across edges.** A* evaluates the edges out of a node one after another from the same
arrival, and their adaptive tours agree step for step until their lanes differ (a crease one
edge folds and the other does not, a lane that finishes in one only): on the antenna about
40 % of the steps the search simulates repeat an earlier edge's. The adaptive rule therefore
records each run's decisions (the tasks it tried, the one it took, the wait) with a snapshot
of its timeline every ``CHECKPOINT_STEPS`` steps; the next edge from the same arrival replays
the bookkeeping of its own tour against those decisions while they fit, then resumes the
thermal simulation from the last snapshot before they part (re-running the few decided steps
after it). Decisions are a deterministic function of the tour and the state, so the result
is the same, to the bit, as a run from scratch.

**Scans per step.** Each try is the travel move and the pass in one model call
(``travel_try``); the pass that is run is the try's result, not a second simulation, and a
try is stopped at its first step above ``T_u`` (its state is never used). The plain steps
(a pass on a lane that stays open, no wait) run back to back in one numba call
(:mod:`tour_kernels`), replayed on the tour's Python bookkeeping, and a wait's search over
the tried lanes in another (:func:`wait_kernels.least_wait`); the rest here. A bound
cannot save a try here: by linearity and the maximum principle a pass from ``s`` peaks at most
at ``max(s) + rise`` (its rise from an ambient sheet), which can prove a try feasible, but the
state after the pass is needed anyway, so the scan is run in either case; and the peak has no
lower bound short of simulating it that could prove a try infeasible (the start's maximum,
which the peak includes, is never above ``T_u``).
"""

from __future__ import annotations

import array
import bisect
import gc
import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any, Literal, NamedTuple

import numpy as np

from . import tour_kernels as tk
from . import wait_kernels as wk
from .configuration import ConfigurationSpace, Progress
from .process import ProcessModel
from .thermal import WAIT_GUESS_RATE_C_S

Point = tuple[float, float]
DelayRuleName = Literal["adaptive", "uniform", "no-delay"]
#: lanes the adaptive rule tries (one scan each) before it waits for the first of them. With
#: the polar tour, A* at 50², 4 -> 6 lanes: 1007 triangles 326.4 -> 321.0 s, 519: 250.3 ->
#: 249.9, antenna 183.2 -> 182.9, 50: 145.3 -> 141.9 (3 lanes: 333.1 s at 1007; 8: 324.0;
#: 12: 321.5): a wider look finds a cool lane before it waits, at more scans per step
TRY_LANES = 6
#: the adaptive rule starts a crease's freeing cuts once every crease this many levels or
#: more below it has opened (module docstring). Antenna A* at 50², polar tour, 6 tried lanes,
#: fabrication s (ratio to no-delay 166.0 s): the paper's rule 194.1 (1.169), 1 level 185.8
#: (1.119), 2: 182.9 (1.101), 3: 183.5 (1.105), all 176.1 (1.061). Two levels: a flap stays joined to its neighbours until its
#: subtree is nearly folded (the paper cuts late for support, which no model here weighs).
CUT_LEAD_LEVELS = 2
#: a cut lead: levels (0: the paper's rule, a crease's cuts when it opens), or ``"all"``: every
#: crease's cuts as soon as its edge starts (``laserfold plan --cut-lead``)
CutLead = int | Literal["all"]
#: the adaptive rule snapshots its timeline every this many steps for reuse across edges
#: (a snapshot keeps a thermal state alive; the replay re-runs at most this many steps)
CHECKPOINT_STEPS = 32
#: the plain steps run in one kernel call (tour_kernels) on thermal models of at most this
#: many padded cells: there a step's Python is most of its cost (25-cell proxy: ~10 µs around
#: ~2.6 µs of stencil), at 200² under 3 % of it, and the kernel's copy of the passes' deposit
#: patterns would be ~0.4 MB a pass (145 MB on the antenna)
PLAIN_STEPS_MAX_CELLS = 102 * 102
#: the snapshots kept for reuse across edges hold at most about this many bytes of thermal
#: state (the oldest runs are dropped first): a few MB on a 25-cell proxy grid, but an exact
#: search at 200 x 200 would otherwise keep ~10 MB per edge out of a node
TRACE_BUDGET_BYTES = 64 * 2**20


@dataclass(frozen=True)
class Task:
    """One pass of the edge's order: a cut pass or a fold pass."""

    op: Literal["cut", "fold"]
    #: cut id or crease id
    ident: int
    segment: tuple[Point, Point]
    #: this pass completes its cut (the thermal model then removes the cut's links)
    completes: bool = False
    angle_delta: float = 0.0
    #: beam-on time of the pass (s), and the beam's power and speed during it
    duration_s: float = 0.0
    power_w: float = 0.0
    speed_mm_s: float = 0.0


class Step(NamedTuple):
    """A command of the local plan, timed from the start of the edge (a named tuple: the
    planner makes one per pass of every edge it evaluates)."""

    op: Literal["cut", "fold", "delay"]
    ident: int
    segment: tuple[Point, Point] | None
    power_w: float
    speed_mm_s: float
    angle_delta: float
    start_s: float
    duration_s: float
    #: sheet maximum at the end of the step (°C)
    end_max_c: float
    #: sheet maximum over the step (°C)
    peak_c: float


@dataclass
class Arrival:
    """What a path brings to a node: the thermal state and where the beam is."""

    thermal: Any
    position: Point | None


@dataclass
class EdgePlan:
    """The local plan of one edge: its cost d*, the arrival at its end, its steps."""

    seconds: float
    arrival: Arrival
    steps: list[Step]
    peak_c: float
    delay_s: float


class LocalPlanner:
    """Orders and times the passes of roadmap edges on one net with one thermal model.

    ``thermal`` is a ``planner.thermal.ThermalModel``; ``scannable(progress, crease_index)``
    (optional) says whether the laser can see a crease in a configuration (visibility).
    """

    def __init__(
        self,
        space: ConfigurationSpace,
        process: ProcessModel,
        thermal: Any,
        rule: DelayRuleName = "adaptive",
        t_upper_c: float = math.inf,
        uniform_delay_s: float = 2.0,
        scannable: Callable[[Progress, int], bool] | None = None,
        tries: int = TRY_LANES,
        cut_lead: CutLead = CUT_LEAD_LEVELS,
        compiled: bool = True,
    ) -> None:
        """``compiled`` False runs every adaptive step in Python (the reference of
        :mod:`tour_kernels`, which otherwise runs the plain steps)."""
        self.space, self.process, self.thermal = space, process, thermal
        #: the adaptive rule's cut lead (the fixed-delay rules cut as late as possible)
        self.cut_lead = cut_lead
        self.rule, self.t_upper_c, self.uniform_delay_s = rule, t_upper_c, uniform_delay_s
        self.scannable = scannable
        self.tries = tries
        cuts = space.net.cuts
        mids = np.array(
            [np.mean(c.segment, axis=0) for c in space.creases]
            + [np.mean(c.segment, axis=0) for c in cuts]
        ).reshape(-1, 2)
        keys = _polar_keys(mids, np.mean(space.net.face(space.net.root).polygon, axis=0))
        self._crease_key = keys[: space.n]
        self._cut_key = {c.id: key for c, key in zip(cuts, keys[space.n :], strict=True)}
        self._orders: dict[tuple[tuple[int, ...], tuple[int, ...]], list[Task] | None] = {}
        self._cut_segment = {c.id: c.segment for c in space.net.cuts}
        # every pass there is, made once: the tours compare them by identity
        material = process.material
        self._fold_tasks = [
            [
                Task("fold", c.id, c.segment, angle_delta=float(d),
                     duration_s=process.fold_pass_seconds(c.segment),
                     power_w=material.fold_power_w, speed_mm_s=material.fold_speed_mm_s)
                for d in space.deltas[i]
            ]
            for i, c in enumerate(space.creases)
        ]  # fmt: skip
        # per cut: a pass that does not complete it, and its last pass
        self._cut_tasks: dict[int, tuple[Task, Task]] = {
            c.id: (self._cut_task(c.id, c.segment, False), self._cut_task(c.id, c.segment, True))
            for c in cuts
        }
        self._order = _PartialOrder(space)
        self._far_above = _far_above(self._order.parent, cut_lead)
        #: the adaptive runs from the last arrival, for reuse by the next edge from it
        self._traces: tuple[bytes, Arrival, list[_Trace]] | None = None
        #: adaptive steps decided, and how many of them were an earlier run's decisions
        self.steps_decided = self.steps_reused = 0
        # the plain steps in one kernel call where the model and the machine allow it: a
        # float64 model, and a galvo's travel (a stepper's approach is the process model's)
        constants = getattr(thermal, "step_constants", lambda: None)()
        self._plain: _PlainSteps | None = (
            _PlainSteps(self, constants)
            if compiled
            and constants is not None
            and process.motion is None
            and constants[0].size <= PLAIN_STEPS_MAX_CELLS
            else None
        )

    def _cut_task(self, ident: int, segment: tuple[Point, Point], last: bool) -> Task:
        duration = self.process.cut_pass_seconds(segment)
        m = self.process.material
        return Task(
            "cut", ident, segment, completes=last, duration_s=duration,
            power_w=m.cut_power_w, speed_mm_s=m.cut_speed_mm_s,
        )  # fmt: skip

    # --- order ------------------------------------------------------------------------------
    def order(self, p: Progress, q: Progress) -> list[Task] | None:
        """The fixed rules' passes from ``p`` to ``q``; None if a crease is hidden."""
        key = (tuple(int(x) for x in p), tuple(int(x) for x in q))
        if key not in self._orders:
            self._orders[key] = self._sequential_order(self._frontier(p, q))
        return self._orders[key]

    def tour(self, p: Progress, q: Progress) -> _Tour:
        """The adaptive rule's rotation over the open lanes of the edge ``p -> q``."""
        return _Tour(
            self._frontier(p, q), self._cut_key, self._crease_key, self._cut_tasks,
            self.process.cut_passes, self._far_above, self.cut_lead,
        )  # fmt: skip

    def _frontier(self, p: Progress, q: Progress) -> _Frontier:
        return _Frontier(
            self.space, np.array(p), np.array(q), self.scannable, self._fold_tasks, self._order
        )

    def _sequential_order(self, f: _Frontier) -> list[Task] | None:
        """One crease at a time, the nearest ready one next; its cuts whole, then its folds."""
        tasks: list[Task] = []
        here: Point | None = None
        while True:
            ready = f.ready_list()
            if not ready:
                if f.final_due():
                    final = sorted(
                        f.open_final(), key=lambda c: self._near(here, self._cut_segment[c])
                    )
                    tasks.extend(self._whole_cuts(final))
                return f.finish(tasks)
            i = min(ready, key=lambda j: (self._near(here, self.space.creases[j].segment), j))
            if not f.scannable_now(i):
                return None
            _, own = f.open(i, take=True)
            tasks.extend(self._whole_cuts(own))
            for c in own:
                f.cut_done(c)
            for _ in range(f.folds_left(i)):
                tasks.append(f.fold_task(i))
            f.crease_done(i)
            here = tasks[-1].segment[1]

    def _whole_cuts(self, cuts: list[int]) -> list[Task]:
        n = self.process.cut_passes
        return [self._cut_tasks[c][k == n - 1] for c in cuts for k in range(n)]

    @staticmethod
    def _near(here: Point | None, segment: tuple[Point, Point]) -> float:
        return 0.0 if here is None else _dist(here, segment[0])

    # --- timing -----------------------------------------------------------------------------
    def run(
        self, p: Progress, q: Progress, arrival: Arrival, simulate: bool = True
    ) -> EdgePlan | None:
        """The timed local plan from ``p`` to ``q`` starting from ``arrival``.

        None when the edge cannot be run: a crease is hidden from the laser, or (adaptive) a
        pass would exceed ``T_u`` even after the sheet has cooled to ambient. Without
        ``simulate`` (fixed-delay rules only) the thermal model is not run: the timing is the
        same and the temperatures are left at NaN, for searches that do not need them.

        The garbage collector is paused during an adaptive edge: its ~1000 steps allocate
        tens of thousands of tuples and no reference cycle, and the collections they would
        trigger mostly re-scan the earlier edges' kept plans and traces (~10 % of an antenna
        search); it runs again as soon as the edge is planned.
        """
        if self.rule == "adaptive":
            if not simulate:
                raise ValueError("the adaptive rule needs the thermal simulation")
            was_enabled = gc.isenabled()
            gc.disable()
            try:
                return self._run_adaptive(p, q, arrival)
            finally:
                if was_enabled:
                    gc.enable()
        tasks = self.order(p, q)
        if tasks is None:
            return None
        line = _Timeline(self.thermal if simulate else _NoThermal(), arrival, self.process)
        for task in tasks:
            if self.rule == "uniform" and line.position is not None:
                line.wait(self.uniform_delay_s)
            travel = line.travel(task)
            line.run(task, line.scan(task, travel), travel)
        return line.edge()

    def _run_adaptive(self, p: Progress, q: Progress, arrival: Arrival) -> EdgePlan | None:
        """The adaptive local plan, resumed from an earlier edge's run from the same arrival
        where their decisions agree (module docstring)."""
        tour = self.tour(p, q)
        line = _Timeline(self.thermal, arrival, self.process)
        key = np.asarray(p).tobytes()
        kept = self._traces
        if kept is None or kept[0] != key or kept[1] is not arrival:
            kept = self._traces = (key, arrival, [])
        trace = _Trace(line.steps)
        if kept[2]:
            self._replay(tour, line, trace, kept[2])
        kept[2].append(trace)
        reused = len(trace.decisions)
        try:
            return self._advance(tour, line, trace)
        finally:
            self.steps_reused += reused
            self.steps_decided += len(trace.decisions)
            _within_budget(kept[2], TRACE_BUDGET_BYTES)

    def _advance(self, tour: _Tour, line: _Timeline, trace: _Trace) -> EdgePlan | None:
        """Take the first of the next ``tries`` lanes whose pass stays at or below ``T_u``
        now; when none does, wait the minimal time for the first of them."""
        model = self.thermal
        travel_try = model.travel_try
        decisions, checkpoints = trace.decisions, trace.checkpoints
        t_upper, tries = self.t_upper_c, self.tries
        lanes_open = tour.lanes
        plain = self._plain
        while lanes_open:
            if tour.hidden:
                return None
            i = len(decisions)
            if i % CHECKPOINT_STEPS == 0 and len(checkpoints) == i // CHECKPOINT_STEPS:
                checkpoints.append(line.snapshot())
            tried = False  # the kernel found no safe try: this step waits
            if plain is not None:
                status, pending = plain.run(
                    tour, line, decisions, CHECKPOINT_STEPS - i % CHECKPOINT_STEPS
                )
                if status == tk.LAST:
                    assert pending is not None
                    j, scanned, travel = pending
                    lanes, tasks = tour.offer(tries)
                    decisions.append(_Decision(tasks[: j + 1], j, False, 0.0))
                    tour.take(lanes[j])
                    line.run(tasks[j], scanned, travel)
                    continue
                if status != tk.PYTHON and status != tk.WAIT:
                    continue
                tried = status == tk.WAIT
            lanes, tasks = tour.offer(tries)
            state = line.state
            for j, task in enumerate(() if tried else tasks):
                travel = line.travel(task)
                scanned = travel_try(
                    state, travel, task.segment, task.power_w, task.speed_mm_s, t_upper
                )
                if scanned is not None:
                    decisions.append(_Decision(tasks[: j + 1], j, False, 0.0))
                    break
            else:
                found = None if plain is None else plain.least_wait(line, lanes, tasks)
                if found is None:
                    j, wait, travel, ready = self._least_wait(line, tasks)
                    if not math.isfinite(wait):
                        return None
                    scanned = self._after_wait(line, tasks[j], wait, ready)
                else:
                    j, wait, travel, scanned, cooled_max = found
                    if not math.isfinite(wait):
                        return None
                    line.delay(wait, cooled_max)
                task = tasks[j]
                decisions.append(_Decision(tasks, j, True, wait))
            tour.take(lanes[j])
            line.run(task, scanned, travel)
        return None if tour.hidden else line.edge()

    def _least_wait(
        self, line: _Timeline, tasks: tuple[Task, ...]
    ) -> tuple[int, float, float, Any]:
        """Of the tried lanes, the one whose pass is safe soonest (travel and wait; the first
        in tour order among equals), with its wait, travel and the travelled state:
        ``(index, wait, travel, state)``.

        Each lane's search gives up once it cannot beat the best so far (``min_wait``'s
        ``beaten_s``), so the lanes are searched in the order of their guessed wait (the
        search's own first guess, from its first candidate, the pass with no wait, run here
        for all of them): the likely winner first, the others mostly given up after a
        candidate or two (the winner was spread evenly over the five places in tour order).
        The answer is the tour-order one: a lane after the best loses a tie, one before it
        wins it (``beaten_s`` just above the best's sum)."""
        model, t_upper = self.thermal, self.t_upper_c
        lanes = []
        for j, task in enumerate(tasks):
            travel = line.travel(task)
            ready = line.ready(travel)
            first = model.travel_scan(ready, 0.0, task.segment, task.power_w, task.speed_mm_s)
            guess = travel + (first[1] - t_upper) / WAIT_GUESS_RATE_C_S
            lanes.append((guess, j, travel, ready, first))
        lanes.sort(key=lambda lane: (lane[0], lane[1]))
        best: tuple[int, float, float, Any] = (0, math.inf, 0.0, None)
        for _, j, travel, ready, first in lanes:
            task = tasks[j]
            total = best[1] + best[2]
            beaten = total if j > best[0] else math.nextafter(total, math.inf)
            wait = model.min_wait(
                ready, task.segment, task.power_w, task.speed_mm_s, t_upper,
                beaten_s=beaten, offset_s=travel, first=first,
            )  # fmt: skip
            mine = wait + travel
            if mine < total or (mine == total and j < best[0]):
                best = (j, wait, travel, ready)
        return best

    def _after_wait(self, line: _Timeline, task: Task, wait: float, ready: Any) -> Any:
        """Wait, then the pass exactly as min_wait proved it: from the travelled state,
        cooled (the timeline records the wait before the travel); the model remembers that
        pass from min_wait, so it is not simulated again."""
        scanned = self.thermal.travel_scan(ready, wait, task.segment, task.power_w, task.speed_mm_s)
        line.wait(wait)
        return scanned

    def _replay(self, tour: _Tour, line: _Timeline, trace: _Trace, earlier: list[_Trace]) -> None:
        """Advance ``tour`` through the decisions it shares with an earlier run from the same
        arrival, and bring ``line`` and ``trace`` to the same point."""
        alive, n = earlier, 0
        lanes_open, tries = tour.lanes, self.tries
        while lanes_open and not tour.hidden:
            lanes, tasks = tour.offer(tries)
            # traces replayed from one another share their decisions: each is checked once
            fits, last, ok = [], None, False
            for t in alive:
                decisions = t.decisions
                if n < len(decisions):
                    d = decisions[n]
                    if d is not last:
                        last, ok = d, d.fits(tasks)
                    if ok:
                        fits.append(t)
            if not fits:
                break
            alive = fits
            tour.take(lanes[fits[0].decisions[n].chosen])
            n += 1
        if n == 0:
            return
        source = alive[0]
        c = min(n // CHECKPOINT_STEPS, len(source.checkpoints) - 1)
        line.restore(source.checkpoints[c], source.steps)
        trace.decisions[:] = source.decisions[:n]
        trace.checkpoints[:] = source.checkpoints[: c + 1]
        for d in source.decisions[c * CHECKPOINT_STEPS : n]:
            task = d.considered[d.chosen]
            travel = line.travel(task)
            if d.waited:
                scanned = self._after_wait(line, task, d.wait_s, line.ready(travel))
            else:
                scanned = line.scan(task, travel)
            line.run(task, scanned, travel)


_NO_LANES = np.zeros(0, dtype=np.int64)


class _PlainSteps:
    """What :func:`tour_kernels.run_steps` reads of a planner, by pass id (the creases in
    order, then the cuts): where the passes start and end, and the passes on its thermal
    model, each added when the kernel first asks for it; and the replay of the kernel's steps
    on the tour and the timeline, which keeps their Python state (and the decisions) as the
    Python loop leaves them."""

    def __init__(self, planner: LocalPlanner, constants: tuple[Any, ...]) -> None:
        space, m = planner.space, planner.process.material
        cuts = space.net.cuts
        self.thermal, self.constants, self.tries = planner.thermal, constants, planner.tries
        self.t_upper = planner.t_upper_c
        self.travel_speed = planner.process.machine.travel_speed_mm_s
        #: per pass id: the pass (segment, power, speed) and the clock's duration of its tasks
        self.passes = [(c.segment, m.fold_power_w, m.fold_speed_mm_s) for c in space.creases] + [
            (c.segment, m.cut_power_w, m.cut_speed_mm_s) for c in cuts
        ]
        self.durations = [planner.process.fold_pass_seconds(c.segment) for c in space.creases]
        self.durations += [planner._cut_tasks[c.id][0].duration_s for c in cuts]
        self.cut_pid = {c.id: space.n + k for k, c in enumerate(cuts)}
        #: the pass id of each pass end (passes ending at one point travel alike)
        self.end_pid = {segment[1]: b for b, (segment, _, _) in enumerate(self.passes)}
        count = len(self.passes)
        self.starts = np.array([segment[0] for segment, _, _ in self.passes]).reshape(-1, 2)
        self.ends = np.array([segment[1] for segment, _, _ in self.passes]).reshape(-1, 2)
        self.pass_n = np.full(count, -2, dtype=np.int64)
        self.pass_coef = np.zeros((count, 6))
        #: the deposit patterns of the passes added, end to end (grown by doubling), and
        #: where each pass's starts in ``ptrs`` and in ``indexes``/``weights``
        self.pass_at = np.zeros((count, 2), dtype=np.int64)
        self.ptrs = np.zeros(0, dtype=np.int64)
        self.indexes = np.zeros(0, dtype=np.int64)
        self.weights = np.zeros(0)
        self._used = [0, 0]
        self.out = np.empty((CHECKPOINT_STEPS, 6))
        self.ambient, self.resolution, self.guess_rate = planner.thermal.wait_constants()
        #: each pass's ambient rise with the links ``_rise_links`` (NaN: not known yet), for
        #: the wait kernel: one pattern's, as a cut completion changes them every few waits
        self.rises = np.full(count, np.nan)
        self._rise_links: Any = None
        #: each lane's pass id, and the open lanes of the last call as the kernel reads them
        #: (with their pass ids), for a tour and its version
        self._pid = _PassIds(self.cut_pid)
        self._lanes: tuple[_Tour | None, int, np.ndarray, np.ndarray] = (
            None, -1, _NO_LANES, _NO_LANES
        )  # fmt: skip

    def run(
        self, tour: _Tour, line: _Timeline, decisions: list[_Decision], budget: int
    ) -> tuple[int, tuple[int, tuple[Any, float], float] | None]:
        """Run plain steps from ``line``'s state, at most ``budget``, and replay them on
        ``tour``, ``line`` and ``decisions``. Returns the kernel's status and, for ``LAST``,
        the chosen offered index, its try's result and its travel."""
        here = self.end_pid.get(line.position) if line.position is not None else None
        if here is None:
            return tk.PYTHON, None
        lanes = tour.lanes
        if tour is not self._lanes[0] or tour.version != self._lanes[1]:  # a lane came or went
            self._lanes = (tour, tour.version, np.array(lanes, dtype=np.int64), self._pids(lanes))
        _, _, lane_array, pid_array = self._lanes
        left = np.fromiter(map(tour._left.__getitem__, lanes), np.int64, len(lanes))
        last = bisect.bisect_left(lanes, tour._last) if tour._last in tour._next else -1
        state = line.state
        links, padded = state.links, state.padded
        scratch, ta, *stepping, capacity = self.constants
        (status, steps, field, time_s, deposited_j, lost_j, max_c, peak, index, travel,
         missing) = tk.run_steps(
            padded, np.empty_like(padded), np.empty_like(padded), scratch,
            links.wx, links.wy, links.watch, links.masked, ta,
            lane_array, left, pid_array, last, tour._after_last, _IDENT_MASK, self.tries,
            here, budget, self.starts, self.ends, self.travel_speed, self.pass_n,
            self.pass_coef, self.pass_at, self.ptrs, self.indexes, self.weights,
            *stepping, self.t_upper, line.t, state.time_s, state.deposited_j, state.lost_j,
            state.max_c, capacity, self.out,
        )  # fmt: skip
        if steps:
            self._replay(tour, line, decisions, steps)
            if status != tk.LAST:
                line.state = self.thermal.state_from(
                    state, field, time_s, deposited_j, lost_j, max_c
                )
        if status == tk.MISSING_PASS:
            self._add_pass(missing)
        elif status == tk.LAST:
            scanned = self.thermal.state_from(state, field, time_s, deposited_j, lost_j, max_c)
            return status, (index, (scanned, peak), travel)
        return status, None

    def least_wait(
        self, line: _Timeline, lanes: list[Lane], tasks: tuple[Task, ...]
    ) -> tuple[int, float, float, tuple[Any, float], float] | None:
        """``LocalPlanner._least_wait`` and the pass after the wait in one kernel call
        (:func:`wait_kernels.least_wait`): ``(index, wait, travel, (state, peak),
        cooled_max)`` with the sheet maximum after the wait (its delay step's), the wait
        ``inf`` when no lane is ever safe; None when the kernel leaves the search to
        Python (a pass of no length, a travel or candidate on the fast cooling path). A wait
        was ~18 kernel calls and their Python (a cooling, a first candidate and a search per
        lane): 250 µs on the 1007-triangle dome's proxy, where the waits are twice as
        frequent per step as on the antenna and try 5.9 lanes instead of 4.0."""
        pids = self._pids(lanes)
        for b in pids.tolist():
            if self.pass_n[b] == -2:
                self._add_pass(b)
            if self.pass_n[b] < 0:
                return None
        state = line.state
        links, padded = state.links, state.padded
        if links is not self._rise_links:
            self.rises.fill(np.nan)
            self._rise_links = links
        scratch, ta, *stepping, capacity = self.constants
        (status, j, wait, field, time_s, deposited_j, lost_j, max_c, peak,
         cooled_max) = wk.least_wait(
            padded, scratch, self.ambient, links.wx, links.wy, links.watch, links.masked, ta,
            state.time_s, state.deposited_j, state.lost_j, state.max_c, capacity, *stepping,
            pids, np.array([line.travel(t) for t in tasks]),
            self.pass_n, self.pass_coef, self.pass_at, self.ptrs, self.indexes, self.weights,
            self.rises, self.t_upper, self.resolution, self.guess_rate,
        )  # fmt: skip
        if status == wk.FALLBACK:
            return None
        if status == wk.NEVER:
            return 0, math.inf, 0.0, (state, math.inf), math.nan
        if math.isnan(cooled_max):  # a wait on the fast cooling path
            cooled_max = self.thermal.cool(state, wait).max_c
        travel = line.travel(tasks[j])
        scanned = self.thermal.state_from(state, field, time_s, deposited_j, lost_j, max_c)
        return j, wait, travel, (scanned, peak), cooled_max

    def _pids(self, lanes: Sequence[Lane]) -> np.ndarray:
        """The pass id of each lane's passes."""
        return np.fromiter(map(self._pid.__getitem__, lanes), np.int64, len(lanes))

    def _replay(self, tour: _Tour, line: _Timeline, decisions: list[_Decision], steps: int) -> None:
        """The kernel's plain steps on the tour, the decisions and the timeline's steps."""
        tries, out = self.tries, line.steps
        task = None
        for j_float, _, start, duration, end_max, peak in self.out[:steps].tolist():
            j = int(j_float)
            lanes, tasks = tour.offer(tries)
            task = tasks[j]
            decisions.append(_Decision(tasks[: j + 1], j, False, 0.0))
            tour.take(lanes[j])
            out.append(
                Step(
                    task.op, task.ident, task.segment, task.power_w, task.speed_mm_s,
                    task.angle_delta, start, duration, end_max, peak,
                )
            )  # fmt: skip
            if peak > line.peak:
                line.peak = peak
        assert task is not None
        line.t = start + duration
        line.position = task.segment[1]

    def _add_pass(self, b: int) -> None:
        args = self.thermal.pass_arguments(*self.passes[b])
        if args is None:
            self.pass_n[b] = -1
            return
        n, r, decay, rad, ptr, index, weight, amount, duration = args
        self.pass_coef[b] = (r, decay, rad, amount, duration, self.durations[b])
        p0, e0 = self._used
        self.ptrs = _room(self.ptrs, p0 + len(ptr))
        self.indexes = _room(self.indexes, e0 + len(index))
        self.weights = _room(self.weights, e0 + len(weight))
        self.ptrs[p0 : p0 + len(ptr)] = ptr
        self.indexes[e0 : e0 + len(index)] = index
        self.weights[e0 : e0 + len(weight)] = weight
        self.pass_at[b] = (p0, e0)
        self._used = [p0 + len(ptr), e0 + len(index)]
        self.pass_n[b] = n


class _PassIds(dict[int, int]):
    """Lane -> the pass id of its passes, worked out on first sight: the kernels read the
    ids of every open lane at each change of the lane set (some 60 lanes a call at 1007
    triangles, 120 at 2039), where the bit arithmetic per lane was 1.5 µs a step at 2039."""

    def __init__(self, cut_pid: Mapping[int, int]) -> None:
        super().__init__()
        self._cut_pid = cut_pid

    def __missing__(self, lane: Lane) -> int:
        ident = lane & _IDENT_MASK
        pid = self[lane] = ident if lane & _LANE_FOLD else self._cut_pid[ident]
        return pid


def _room(array: np.ndarray, size: int) -> np.ndarray:
    """``array``, or a copy at least twice as long when it is shorter than ``size``."""
    if len(array) >= size:
        return array
    grown = np.zeros(max(size, 2 * len(array)), dtype=array.dtype)
    grown[: len(array)] = array
    return grown


class _Timeline:
    """The local plan as it is built: the thermal state, the beam position, the clock, the
    steps. Travel moves are laser-off time before each pass (the sheet cools during them)."""

    def __init__(self, model: Any, arrival: Arrival, process: ProcessModel) -> None:
        self.model, self.process = model, process
        self.state, self.position = arrival.thermal, arrival.position
        self.t = self.waited = 0.0
        self.peak = model.max_c(self.state)
        self.steps: list[Step] = []
        self._travel_speed = process.machine.travel_speed_mm_s
        #: a stepper GRBL machine's approach (trapezoid travel and ramps) is asked of the process
        self._approach = process.approach_seconds if process.motion is not None else None
        self._max_c = model.max_c

    def travel(self, task: Task) -> float:
        """Seconds of the travel move to ``task``'s start (``ProcessModel.travel_seconds``,
        inlined: it is asked for every pass tried); on a stepper GRBL machine the approach,
        which adds the pass's ramps (``ProcessModel.approach_seconds``)."""
        here = self.position
        if here is None:
            return 0.0
        to = task.segment[0]
        if self._approach is not None:
            return self._approach(here, task.segment, task.speed_mm_s)
        return math.hypot(to[0] - here[0], to[1] - here[1]) / self._travel_speed

    def snapshot(self) -> _Snapshot:
        return _Snapshot(self.state, self.position, self.t, self.waited, self.peak, len(self.steps))

    def restore(self, snap: _Snapshot, steps: list[Step]) -> None:
        """Back to ``snap``, taken on a timeline whose steps are ``steps``."""
        self.state, self.position, self.t = snap.state, snap.position, snap.t
        self.waited, self.peak = snap.waited, snap.peak
        self.steps[:] = steps[: snap.steps]

    def ready(self, travel: float) -> Any:
        """The state when the beam has made a travel move of ``travel`` s without waiting."""
        return self.model.cool(self.state, travel) if travel > 0 else self.state

    def scan(self, task: Task, travel: float) -> tuple[Any, float]:
        """The state after ``task`` run now, ``travel`` s away, and the sheet maximum during
        it (the travel move and the pass in one call of the model)."""
        return self.model.travel_scan(
            self.state, travel, task.segment, task.power_w, task.speed_mm_s
        )

    def wait(self, seconds: float) -> None:
        if seconds <= 0:
            return
        cooled = self.model.cool(self.state, seconds)
        self.delay(seconds, self.model.max_c(cooled))
        self.state = cooled

    def delay(self, seconds: float, cooled_max: float) -> None:
        """Record a wait whose cooled state is not needed (the pass run after it replaces
        it: the compiled waits), only its maximum ``cooled_max``; :meth:`run` follows."""
        if seconds <= 0:
            return
        self.steps.append(
            Step(
                "delay", -1, None, 0.0, 0.0, 0.0, self.t, seconds,
                cooled_max, self.model.max_c(self.state),
            )
        )  # fmt: skip
        self.t, self.waited = self.t + seconds, self.waited + seconds

    def run(self, task: Task, scanned: tuple[Any, float], travel: float) -> None:
        """Record ``task`` as run now, after a travel move of ``travel`` s, with the result
        ``scanned`` of :meth:`scan`."""
        state, pass_peak = scanned
        if task.completes:
            state = self.model.complete_cut(state, task.ident)
        start = self.t + travel
        duration = task.duration_s
        self.steps.append(
            Step(
                task.op, task.ident, task.segment, task.power_w, task.speed_mm_s,
                task.angle_delta, start, duration, self._max_c(state), pass_peak,
            )
        )  # fmt: skip
        self.state, self.t = state, start + duration
        if pass_peak > self.peak:
            self.peak = pass_peak
        self.position = task.segment[1]

    def edge(self) -> EdgePlan:
        return EdgePlan(
            self.t, Arrival(self.state, self.position), self.steps, self.peak, self.waited
        )


class _Snapshot(NamedTuple):
    """A timeline's fields at one step (its steps by count)."""

    state: Any
    position: Point | None
    t: float
    waited: float
    peak: float
    steps: int


class _Decision(NamedTuple):
    """One step of an adaptive run: the tasks whose scans it read, in tour order, the index
    of the one it ran, and whether it waited (for the first, ``wait_s``) before running it."""

    considered: tuple[Task, ...]
    chosen: int
    waited: bool
    wait_s: float

    def fits(self, tasks: tuple[Task, ...]) -> bool:
        """The same decision follows from the same state when a tour offers ``tasks``."""
        considered = self.considered
        if self.waited:
            return tasks == considered
        return tasks[: len(considered)] == considered


@dataclass
class _Trace:
    """An adaptive run's decisions and its timeline's snapshots every ``CHECKPOINT_STEPS``
    decisions (snapshot ``k`` before decision ``k * CHECKPOINT_STEPS``)."""

    steps: list[Step]
    decisions: list[_Decision] = field(default_factory=list)
    checkpoints: list[_Snapshot] = field(default_factory=list)


def _within_budget(traces: list[_Trace], budget: int) -> None:
    """Drop the oldest traces until their snapshots' thermal states fit in ``budget`` bytes
    (the newest is kept whatever its size)."""
    sizes = [sum(c.state.padded.nbytes for c in t.checkpoints) for t in traces]
    while len(traces) > 1 and sum(sizes) > budget:
        del traces[0], sizes[0]


class _NoThermal:
    """Stands in for the thermal model when only the timing of fixed-delay rules is wanted."""

    def max_c(self, state: Any) -> float:
        return math.nan

    def cool(self, state: Any, seconds: float) -> Any:
        return state

    def travel_scan(
        self, state: Any, travel_s: float, segment: Any, power: float, speed: float
    ) -> tuple[Any, float]:
        return state, math.nan

    def complete_cut(self, state: Any, cut_id: int) -> Any:
        return state


#: a lane is one int that sorts as (polar key, cuts before creases, id): the key above
#: ``_LANE_FOLD``, the kind in it, the cut or crease id in the low ``_IDENT_BITS`` bits (the
#: tour hashes and compares lanes on every pass, which ints make cheap)
Lane = int
_IDENT_BITS = 20
_IDENT_MASK = (1 << _IDENT_BITS) - 1
_LANE_FOLD = 1 << _IDENT_BITS


class _Tour:
    """The adaptive order: every open lane (a cut segment, or a crease whose freeing cuts are
    done) in order of its midpoint's angle around the root, visited cyclically, one pass per
    visit."""

    def __init__(
        self,
        frontier: _Frontier,
        cut_key: Mapping[int, int],
        crease_key: Sequence[int],
        cut_tasks: Mapping[int, tuple[Task, Task]],
        cut_passes: int,
        far_above: Sequence[list[int]],
        cut_lead: CutLead = CUT_LEAD_LEVELS,
    ) -> None:
        """``far_above``: per crease, the creases ``cut_lead`` or more levels above it."""
        self.f = frontier
        self._far_above = far_above
        self._cut_key, self._crease_key = cut_key, crease_key
        self._cut_tasks, self._cut_passes = cut_tasks, cut_passes
        self.lanes: list[Lane] = []  # sorted
        #: counts the changes of ``lanes`` (a compiled caller keeps its arrays of them)
        self.version = 0
        #: passes left on each open lane, and the pass it runs next
        self._left: dict[Lane, int] = {}
        self._next: dict[Lane, Task] = {}
        self._waiting: dict[int, set[int]] = {}
        #: sorts right after the last lane visited (and before the lanes following it)
        self._after_last = -1
        self._last: Lane = -1
        #: per crease of the edge not yet started: the creases ``cut_lead`` or more levels
        #: below it that have not opened yet; at 0 its freeing cuts start (``_cut_early``).
        #: A lead of 0 is the paper's rule: a crease's cuts start when it opens.
        f = frontier
        self._unopened = {a: 0 for a in f.pending if f.count[a] == 0 and cut_lead != 0}
        for j in self._unopened:
            for a in far_above[j]:
                if a in self._unopened:
                    self._unopened[a] += 1
        #: a crease that had to open could not be seen by the laser: the edge is infeasible
        self.hidden = not self._open_ready()
        for a, left in list(self._unopened.items()):
            if left == 0:
                self._cut_early(a)

    def offer(self, limit: int) -> tuple[list[Lane], tuple[Task, ...]]:
        """The lane visited last, if it is still open, then the next ``limit`` lanes in
        rotation order after it, and the pass each of them would run next. Staying on a lane
        whose next pass is safe saves the travel to another one (the move back along it is
        short): antenna, start to goal at 50², 199.8 -> 196.0 s, 24.2 -> 21.2 s of travel."""
        lanes = self.lanes
        start = bisect.bisect_right(lanes, self._after_last)
        out = lanes[start : start + limit]
        if len(out) < limit:
            out += lanes[: min(limit, len(lanes)) - len(out)]
        last = self._last
        if last in self._next and last not in out:
            out.insert(0, last)
        return out, tuple(map(self._next.__getitem__, out))

    def take(self, lane: Lane) -> Task:
        """Run the lane's next pass in the bookkeeping; opens what it unblocks."""
        following = self._next
        task = following[lane]
        self._after_last = lane | _IDENT_MASK
        self._last = lane
        left = self._left[lane] - 1
        ident = lane & _IDENT_MASK
        f = self.f
        if left:
            self._left[lane] = left
            if lane & _LANE_FOLD:
                count = f.count
                done = count[ident] + 1
                count[ident] = done
                following[lane] = f.fold_tasks[ident][done]
            else:
                following[lane] = self._cut_tasks[ident][left == 1]
            return task
        lanes = self.lanes
        del lanes[bisect.bisect_left(lanes, lane)]
        self.version += 1
        del self._left[lane], following[lane]
        if lane & _LANE_FOLD:
            f.count[ident] += 1
            del self._waiting[ident]
            f.crease_done(ident)
            self.hidden = self.hidden or not self._open_ready()
        else:
            f.cut_done(ident)
            for i, cuts in self._waiting.items():
                if ident in cuts:
                    cuts.discard(ident)
                    if not cuts:
                        self._enter_fold(i, f.folds_left(i))
        if not lanes:
            f.check_complete()
        return task

    def _open_ready(self) -> bool:
        ready = self.f.take_ready()
        if ready is None:
            return False
        for i in ready:
            needed, own = self.f.open(i)
            for c in own:
                self._enter_cut(c, self._cut_passes)
            self._waiting[i] = set(needed)
            if not needed:
                self._enter_fold(i, self.f.folds_left(i))
            if self._unopened.pop(i, None) is None:
                continue  # started on an earlier edge: not counted
            for a in self._far_above[i]:
                if a in self._unopened:
                    self._unopened[a] -= 1
                    if self._unopened[a] == 0:
                        self._cut_early(a)
        if not self.lanes and self.f.final_due():
            for c in self.f.open_final():
                self._enter_cut(c, self._cut_passes)
        return True

    def _cut_early(self, a: int) -> None:
        """Start the cuts that free crease ``a`` (those not claimed yet) as cut lanes."""
        if a not in self._unopened:
            return
        for c in self.f.claim(a):
            self._enter_cut(c, self._cut_passes)

    def _enter_cut(self, ident: int, passes: int) -> None:
        lane = self._cut_key[ident] << (_IDENT_BITS + 1) | ident
        self._next[lane] = self._cut_tasks[ident][passes == 1]
        self._enter(lane, passes)

    def _enter_fold(self, ident: int, passes: int) -> None:
        lane = self._crease_key[ident] << (_IDENT_BITS + 1) | _LANE_FOLD | ident
        self._next[lane] = self.f.fold_task(ident, advance=False)
        self._enter(lane, passes)

    def _enter(self, lane: Lane, passes: int) -> None:
        bisect.insort(self.lanes, lane)
        self.version += 1
        self._left[lane] = passes


class _Frontier:
    """The bookkeeping of an edge's order: progress, which creases may open, which cuts are
    claimed and done. Shared by both orders, so both obey the same workplane and cut rules."""

    def __init__(
        self,
        space: ConfigurationSpace,
        p: Progress,
        q: Progress,
        scannable: Callable[[Progress, int], bool] | None,
        fold_tasks: Sequence[Sequence[Task]],
        order: _PartialOrder,
    ) -> None:
        self.space, self.p, self.q, self.scannable = space, p, q, scannable
        self.fold_tasks, self.order = fold_tasks, order
        #: passes done per crease: a C array of int64, which the tours count every fold pass
        #: in as cheaply as in a list, and which :attr:`progress` copies as one block (a
        #: list's conversion was O(creases) of Python per opening: 1.7 µs a step at 1007
        #: triangles)
        self.count = array.array("q", p.astype(np.int64).tobytes())
        self._target = array.array("q", q.astype(np.int64).tobytes())
        self.done_cuts = set(space.cuts_done(p))
        self.claimed = set(self.done_cuts)
        self.pending = {i for i in range(space.n) if q[i] > p[i]}
        # scanned creases below each one that are not finished: a crease may open at 0
        self.unfinished_below: list[int] = (order.below @ (p < space.passes)).tolist()
        self.ready = sorted(i for i in self.pending if self.unfinished_below[i] == 0)

    @property
    def progress(self) -> Progress:
        """The configuration reached so far (of ``p``'s dtype: visibility is keyed by it)."""
        return np.frombuffer(self.count, dtype=np.int64).astype(self.p.dtype)

    def ready_list(self) -> list[int]:
        return list(self.ready)

    def take_ready(self) -> list[int] | None:
        """Every ready crease, removed from the ready set; None when one is hidden."""
        out, self.ready = self.ready, []
        if out and self.scannable is not None:
            progress = self.progress
            if not all(self.scannable(progress, i) for i in out):
                return None
        return out

    def scannable_now(self, i: int) -> bool:
        return self.scannable is None or self.scannable(self.progress, i)

    def open(self, i: int, take: bool = False) -> tuple[frozenset[int], list[int]]:
        """Open crease ``i``: the cuts it needs (not done) and those it makes itself."""
        if take:
            self.ready.remove(i)
        space = self.space
        needed = space.frees[i] - self.done_cuts if self.count[i] == 0 else frozenset()
        own = sorted(needed - self.claimed)
        self.claimed.update(needed)
        return frozenset(needed), own

    def claim(self, i: int) -> list[int]:
        """Claim the cuts that free crease ``i`` before it opens: those not claimed yet."""
        own = sorted(self.space.frees[i] - self.claimed)
        self.claimed.update(own)
        return own

    def folds_left(self, i: int) -> int:
        return self._target[i] - self.count[i]

    def fold_task(self, i: int, advance: bool = True) -> Task:
        """The next fold pass of crease ``i`` (counted as done unless ``advance`` is False)."""
        task = self.fold_tasks[i][self.count[i]]
        if advance:
            self.count[i] += 1
        return task

    def cut_done(self, cut: int) -> None:
        self.done_cuts.add(cut)

    def crease_done(self, i: int) -> None:
        self.pending.discard(i)
        unfinished = self.unfinished_below
        for a in self.order.above[i]:
            unfinished[a] -= 1
            if unfinished[a] == 0 and a in self.pending:
                self.ready.append(a)

    def final_due(self) -> bool:
        """Every crease of the edge is folded and the edge ends at the goal."""
        return (
            not self.pending
            and self.space.is_goal(self.q)
            and bool(self.space.final_cuts - self.claimed)
        )

    def open_final(self) -> list[int]:
        final = sorted(self.space.final_cuts - self.claimed)
        self.claimed.update(final)
        return final

    def check_complete(self) -> None:
        """Every crease of the edge reached its target progress (a planner invariant)."""
        if self.pending or self.count != self._target:
            raise ValueError(f"edge {self.p.tolist()} -> {self.q.tolist()} leaves creases unfolded")

    def finish(self, tasks: list[Task]) -> list[Task]:
        self.check_complete()
        return tasks


class _PartialOrder:
    """The workplane order of the creases in the forms the frontiers read it (one per edge):
    ``below[i, j]`` is 1 when crease ``j`` is strictly below ``i``, ``above[i]`` the creases
    strictly above ``i`` as ints.

    ``below`` is a sparse (CSR) matrix: each crease is below as many creases as it is deep,
    so it has creases x depth entries, and a frontier's product with the dense one was
    O(creases²) (a 2039-crease tree 60 deep: 5.9 ms an edge dense, 0.07 ms sparse; 33 MB)."""

    def __init__(self, space: ConfigurationSpace) -> None:
        import scipy.sparse as sp  # here, not at import: the CLI's start-up stays light

        cols = [np.unique(np.asarray(b, dtype=np.int64)) for b in space.below]
        rows = np.repeat(np.arange(space.n), [len(c) for c in cols])
        flat = np.concatenate(cols) if cols else np.zeros(0, dtype=np.int64)
        ones = np.ones(len(flat), dtype=np.int64)
        self.below = sp.csr_matrix((ones, (rows, flat)), shape=(space.n, space.n))
        self.above: list[list[int]] = [[int(a) for a in above] for above in space.above]
        #: the scanned crease right above each one (-1 below none)
        self.parent = [max(a, key=lambda j: len(self.above[j]), default=-1) for a in self.above]


def _far_above(parent: Sequence[int], lead: CutLead) -> list[list[int]]:
    """Per crease ``j``, the creases ``lead`` or more levels above it (none for ``"all"``),
    from the scanned crease right above each one (``parent``): made once per planner, as the
    tours ask for them at every opening and a walk up the tree is as long as the net is deep
    (a quarter of a µs a step at 1007 triangles)."""
    if lead == "all":
        return [[] for _ in parent]
    table = []
    for j in range(len(parent)):
        out = []
        a, levels = parent[j], 1
        while a >= 0:
            if levels >= lead:
                out.append(a)
            a, levels = parent[a], levels + 1
        table.append(out)
    return table


def _polar_keys(points: np.ndarray, centre: np.ndarray, bits: int = 20) -> list[int]:
    """The angle of each point (n, 2) around ``centre`` (2,), as an int in ``[0, 2**bits]``:
    visiting lanes in key order sweeps around the root, along the front of open lanes."""
    angles = np.arctan2(points[:, 1] - centre[1], points[:, 0] - centre[0])
    return [int(k) for k in np.rint((angles + np.pi) / (2 * np.pi) * (1 << bits))]


def _dist(a: Point, b: Point) -> float:
    return math.hypot(a[0] - b[0], a[1] - b[1])

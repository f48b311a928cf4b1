"""From a net to a plan: the adaptive planner and the two baselines of the paper's Table I.

- ``adaptive``: the roadmap searched with the thermal cost d* (A* per Algorithm 1, or the exact
  label-setting search), the local planner inserting the minimal waits that keep every pass at
  or below ``T_u``.
- ``uniform``: a fixed delay before every pass but the first, no thermal check in the loop: by
  default the shortest delay (to :data:`UNIFORM_DELAY_STEP_S`) that keeps the whole job at or
  below ``T_u``, found by bisection on the thermal model as a lab would tune its marker's delay
  on test sheets; or a delay given by the user (the paper's 2 s, ``--uniform-delay 2``).
- ``no-delay``: no delay at all.

**Search grid (multi-fidelity).** The adaptive A* only has to *rank* the roadmap's edges; every
number written to the plan must come from the thermal model at the grid the user asked for. So
A* runs the local planner on a coarse proxy grid (``search_grid``, default
:data:`SEARCH_GRID` cells along the sheet, never finer than the requested grid), and the local
planner is then run again over the chosen path at the requested grid: the pass order, the waits
and every prediction of the plan come from that run, so ``T_u`` holds at the requested grid by
construction. If an edge of the chosen path is infeasible at the requested grid, A* at the
requested grid searches again from that edge's tail (:func:`search.refine`); the plan records
where (``research_from``). The price is plan quality, not safety: the proxy's ranking can pick
a path that is slower at the fine grid than the one a fine search finds (``bench/planning.py``
reports both, and ``proxy_fabrication_ratio``: on the antenna at 50 x 50 the proxy's plan
takes under 2 % longer to fabricate, 209.4 s against 205.9 s). Proxies of 12 to 40 cells
all landed within 3 % of the fine search there, and cost about the same: at that size the
search's cost is its Python per pass, not the grid; 25 cells are about the heat source's 2σ
footprint on the antenna. The exact search (``--search exact``) is the optimality reference,
and its guarantee (no label dominates the optimum's) is about the model it runs, so it runs
at the requested grid; the refined A* path only gives it its upper bound, which is the
fine-grid cost of a feasible path and so never cuts the optimum.

**Search weight.** ``search_weight`` W > 1 makes the adaptive A* weighted A* (g + W·d): it
trusts the local planner more than the roadmap. The adaptive local planner chooses its pass
order itself, so the direct start-goal edge is usually the best path or close to it, and A*
at W = 1 evaluates nearly every edge to find out (the docstring of :func:`search.astar`).
Measured at 50 cells (20 samples, K 10; CPU s of set-up and plan, W 1 -> W 3): antenna
2.9 -> 0.84 s, fabrication 182.9 -> 185.2 s (+1.2 %); domes of 519, 1007, 2039 triangles
9.5 -> 2.2, 24.6 -> 4.5, 74 -> 11 s with the same plans (A* at W 1 picks the direct edge
there too); the small built-in models +0.25 to +1.6 % (open-cube, closed-cube, cross;
tetrahedron and pyramid the same). At 200 cells the fine run of the chosen path dominates
(antenna 8.9 s at W 3). The default stays 1, the paper's Algorithm 1: on small nets its search
is cheap and finds the shorter jobs; ``--search-weight 3`` is for large nets.

The baselines, as in the paper, check geometry only: their roadmap path minimises the time they
would take (passes, travel and fixed delays, which does not depend on temperatures), and the
thermal model is run once over the chosen path to predict what the sheet sees. All three share
the roadmap, the pass order of the local planner and the plan assembly, so that the comparison
isolates the delays.
"""

from __future__ import annotations

import math
import time
from collections import OrderedDict
from collections.abc import Callable
from dataclasses import asdict, dataclass
from datetime import UTC, datetime
from typing import Any, Literal

import numpy as np

from .bounds import LowerBound, fabrication_lower_bound
from .configuration import ConfigurationSpace, Progress
from .constraints import GeometryChecker
from .errors import InputError
from .local_planner import CUT_LEAD_LEVELS, Arrival, CutLead, EdgePlan, LocalPlanner, Step
from .netfile import Net
from .planfile import (
    CutCommand,
    DelayCommand,
    FoldCommand,
    Plan,
    PlanSummary,
)
from .process import ProcessModel
from .profiles import Machine, Material
from .roadmap import GOAL, START, Roadmap, build_roadmap
from .search import Evaluate, Label, NoPath, SearchResult, astar, exact_search, refine
from .thermal import ThermalGrid, ThermalModel, face_width_mm, net_model, resolved_cells

Strategy = Literal["adaptive", "uniform", "no-delay"]
SearchName = Literal["astar", "exact"]
STRATEGIES: tuple[Strategy, ...] = ("adaptive", "uniform", "no-delay")
SEARCHES: tuple[SearchName, ...] = ("astar", "exact")
#: the exact search gives up (rather than return an unproven path) past this many labels;
#: every label costs one local plan (a thermal simulation of its edge)
EXACT_MAX_LABELS = 2_000
#: cells along the sheet's longer side of the adaptive A*'s proxy grid (see the module
#: docstring): 2.5 mm cells on the antenna, about the heat source's 2σ footprint
SEARCH_GRID = 25
#: the tuned uniform delay's resolution (s): the bisection stops when the shortest safe delay
#: is known to within this
UNIFORM_DELAY_STEP_S = 0.01
#: the tuning's first guess (the paper's delay, s), doubled until it is safe, up to the next
UNIFORM_FIRST_DELAY_S = 2.0
UNIFORM_MAX_DELAY_S = 600.0
#: the runs of ``compare`` (the paper's Table I), on one roadmap: strategy, search, and for
#: ``uniform`` a fixed delay (None: tuned); ``--search exact`` adds the exact search, whose
#: cost can grow exponentially with the roadmap; ``--uniform-delay`` replaces the fixed delay
COMPARE_RUNS: tuple[tuple[Strategy, SearchName, float | None], ...] = (
    ("uniform", "astar", None),
    ("uniform", "astar", UNIFORM_FIRST_DELAY_S),
    ("no-delay", "astar", None),
    ("adaptive", "astar", None),
)


#: visibility answers :meth:`Planner._scannable` remembers (the most recent ones)
SCANNABLE_MEMO = 4096


def search_cells(grid: int, search_grid: int | None = None) -> int:
    """The adaptive A*'s proxy grid: ``search_grid`` (default :data:`SEARCH_GRID`), never
    finer than the requested ``grid``."""
    wanted = SEARCH_GRID if search_grid is None else search_grid
    if wanted < 2:
        raise ValueError("a search grid needs at least 2 cells along the sheet")
    return min(grid, wanted)


def _check_faces_formable(net: Net, material: Material) -> None:
    """Refuse a net with a face narrower than the sheet is thick.

    Such a face is no plate: the cut's kerf (~30 µm) takes a good part of it, a crease along
    it has nothing to bend, and no thermal grid resolves it (a 30 x 20 x 0.01 mm box's
    0.01 mm sides would need 20,000 cells along the sheet). It comes from a mesh that is
    not the part (a sheet modelled as a thin box, a sliver triangle), so it is bad input,
    named, rather than a plan that cannot be made."""
    widths = [(face_width_mm(face.polygon), face.id) for face in net.faces]
    width, face = min(widths)
    if width < material.thickness_mm:
        thinner = sum(w < material.thickness_mm for w, _ in widths)
        others = f", and {thinner - 1} more face(s) are" if thinner > 1 else ""
        raise InputError(
            f"{net.name}: face {face} is {width:.3g} mm wide{others} narrower than the sheet is "
            f"thick ({material.thickness_mm:g} mm): such a face cannot be cut out and folded"
        )


@dataclass(frozen=True)
class PlannerSettings:
    """The planner's parameters, recorded in the plan as given."""

    strategy: Strategy = "adaptive"
    search: SearchName = "astar"
    samples: int = 20
    k: int = 10
    #: thermal grid cells along the sheet; None: the resolution rule (thermal.resolved_cells)
    grid: int | None = None
    seed: int = 0
    #: the uniform strategy's fixed delay (s); None: tuned (the shortest that keeps T_u)
    uniform_delay_s: float | None = None
    #: the adaptive A*'s proxy grid (cells along the sheet); None: the default
    search_grid: int | None = None


@dataclass
class PlanOutcome:
    """A plan with what the search did to find it (for benchmarks and reports)."""

    plan: Plan
    search: SearchResult[Arrival]
    roadmap: Roadmap


class Planner:
    """Everything that stays fixed across strategies for one net and one pair of profiles.

    Building it costs the geometry checker, the roadmap with its configuration checks and the
    thermal grids; the motions along the roadmap's edges are checked lazily, those of the path
    a search finds, and a blocked one sends the search round again (:mod:`roadmap`, Lazy PRM):
    a search uses a few of the ~120 edges, and every motion check was ~15 ms of a 2 s setup on
    the antenna. ``plan`` can be called for each strategy, which is what ``compare`` does; the
    checks are shared, and every strategy's planning time includes this setup.
    """

    def __init__(
        self,
        net: Net,
        material: Material,
        machine: Machine,
        samples: int = 20,
        k: int = 10,
        grid: int | None = None,
        seed: int = 0,
        search_grid: int | None = None,
        cut_lead: CutLead = CUT_LEAD_LEVELS,
        search_weight: float = 1.0,
    ) -> None:
        self.net, self.material, self.machine = net, material, machine
        if not net.creases:
            # a flat mesh unfolds into one face: a cut-only job, which the marker's own
            # software runs; every rule here (roadmap, tour, cut timing) is about folds
            raise InputError(
                f"{net.name}: the net has no creases (the part is flat): nothing to fold, "
                "so nothing to plan"
            )
        _check_faces_formable(net, material)
        if isinstance(search_weight, bool) or not (
            isinstance(search_weight, int | float)
            and math.isfinite(search_weight)
            and search_weight >= 1.0
        ):
            raise ValueError(f"a search weight is a finite number >= 1, not {search_weight!r}")
        #: the adaptive A*'s weight on its heuristic (1: the paper's Algorithm 1; module
        #: docstring); the baselines' searches, whose costs do not depend on heat, stay exact
        self.search_weight = float(search_weight)
        if cut_lead != "all" and (
            isinstance(cut_lead, bool) or not isinstance(cut_lead, int) or cut_lead < 0
        ):
            raise ValueError(f"a cut lead is a number of levels >= 0 or 'all', not {cut_lead!r}")
        #: how early the adaptive rule starts a crease's freeing cuts (``local_planner``)
        self.cut_lead = cut_lead
        # the plan's grid: given, or by the resolution rule (converged on the part's peak)
        if grid is None:
            grid = resolved_cells(net, material)
        self.samples, self.k, self.grid_cells, self.seed = samples, k, grid, seed
        self.search_grid_cells = search_cells(grid, search_grid)
        self._scannable_memo: OrderedDict[tuple[bytes, int], bool] = OrderedDict()
        started = time.perf_counter()
        self.process = ProcessModel(material, machine)
        self.space = ConfigurationSpace.from_process(net, self.process)
        #: no plan of this net can be faster (beam time and the least travel, no heat)
        self.lower_bound: LowerBound = fabrication_lower_bound(self.space, self.process)
        self.geometry = GeometryChecker(net, machine)
        self.roadmap = build_roadmap(
            self.space, samples, k, seed,
            valid=self._configuration_ok, free=self._motion_free, lazy=True,
        )  # fmt: skip
        self.grid = ThermalGrid.for_net(net, grid)
        # T_u on the part mask (the faces and what still conducts into them): thermal_mask
        self.thermal = net_model(net, self.grid, material)
        #: the model the adaptive A* ranks edges with (the fine one when no proxy is coarser)
        self.search_thermal = (
            self.thermal
            if self.search_grid_cells == grid
            else net_model(net, ThermalGrid.for_net(net, self.search_grid_cells), material)
        )
        self.setup_seconds = time.perf_counter() - started

    # --- geometry -----------------------------------------------------------------------------
    def _configuration_ok(self, p: Progress) -> bool:
        return self.geometry.configuration(self.space.angles(p)) is None

    def _scannable(self, p: Progress, i: int) -> bool:
        """Visibility of crease ``i`` at ``p``, remembered for the last
        :data:`SCANNABLE_MEMO` questions: the edges out of one node, evaluated one after the
        other, open creases at the same configurations (30-45 % of the questions repeat
        one). The memo is bounded because each key holds a whole configuration: unbounded,
        it held 72 MB of keys after a 519-triangle plan and grows with the net's size
        times its passes (2 GB at 2000 triangles)."""
        memo = self._scannable_memo
        key = (p.tobytes(), i)
        seen = memo.get(key)
        if seen is None:
            seen = self.geometry.scannable(self.space.angles(p), self.space.creases[i].id) is None
            memo[key] = seen
            if len(memo) > SCANNABLE_MEMO:
                memo.popitem(last=False)
        else:
            memo.move_to_end(key)
        return seen

    def _motion_free(self, p: Progress, q: Progress) -> bool:
        return self.geometry.motion(self.space.angles(p), self.space.angles(q)) is None

    # --- planning -----------------------------------------------------------------------------
    def local_planner(
        self,
        strategy: Strategy,
        uniform_delay_s: float = 0.0,
        thermal: ThermalModel | None = None,
        t_upper_c: float | None = None,
    ) -> LocalPlanner:
        """The local planner of ``strategy`` on ``thermal`` (default: the requested grid),
        keeping ``t_upper_c`` (default: the machine's T_u; :mod:`margin` plans below it)."""
        return LocalPlanner(
            self.space,
            self.process,
            self.thermal if thermal is None else thermal,
            rule=strategy,
            t_upper_c=self.machine.t_upper_c if t_upper_c is None else t_upper_c,
            uniform_delay_s=uniform_delay_s,
            scannable=self._scannable,
            cut_lead=self.cut_lead,
        )

    def plan(
        self,
        strategy: Strategy = "adaptive",
        search: SearchName = "astar",
        uniform_delay_s: float | None = None,
        on_edge: Callable[[], None] | None = None,
        max_labels: int = EXACT_MAX_LABELS,
        t_upper_c: float | None = None,
    ) -> PlanOutcome:
        """Plan with one strategy; ``on_edge`` is called after every edge the search evaluates.

        ``uniform_delay_s`` is the uniform strategy's fixed delay; None tunes it
        (:meth:`_tuned_uniform`). The other strategies do not read it. ``t_upper_c`` is the
        working threshold the plan keeps (default: the machine's T_u; :mod:`margin` lowers it
        by what finer cells showed); the plan's machine section keeps the machine's own.
        """
        started = time.perf_counter()
        if strategy == "uniform" and uniform_delay_s is None:
            return self._tuned_uniform(search, on_edge, started, t_upper_c)
        delay = 0.0 if uniform_delay_s is None else uniform_delay_s
        local = self.local_planner(strategy, delay, t_upper_c=t_upper_c)
        roadmap = self.roadmap
        simulate = strategy == "adaptive"
        evaluate = self.evaluator(local, simulate, on_edge)
        start = Arrival(self.thermal.initial_state() if simulate else None, None)
        extra: dict[str, Any] = {}
        if simulate:
            result = self._checked(
                lambda: self._search_adaptive(local, evaluate, start, extra, on_edge)
            )
        else:
            result = self._checked(lambda: self._astar(start, evaluate))
        if strategy == "adaptive" and search == "exact":
            extra["exact_grid"] = self.grid_cells
            first = result
            # the bound is a path whose motions are checked: it never cuts the optimum
            result = self._checked(
                lambda: exact_search(
                    roadmap.edges, START, GOAL, start, roadmap.heuristic, evaluate,
                    self._dominates, upper_bound=first.cost, max_labels=max_labels,
                )
            )  # fmt: skip
            result.edges_evaluated += first.edges_evaluated
        edges: list[EdgePlan] = result.payloads
        if not simulate:
            edges = self._simulate_path(local, result.path)
        return self._outcome(strategy, search, uniform_delay_s, edges, started, result, extra)

    def _outcome(
        self,
        strategy: Strategy,
        search: SearchName,
        uniform_delay_s: float | None,
        edges: list[EdgePlan],
        started: float,
        result: SearchResult[Arrival],
        extra: dict[str, Any],
    ) -> PlanOutcome:
        roadmap = self.roadmap
        extra.update(
            motion_checks=len(roadmap.checked), blocked_motions=[list(e) for e in roadmap.blocked]
        )
        settings = PlannerSettings(
            strategy, search, self.samples, self.k, self.grid_cells, self.seed, uniform_delay_s,
            self.search_grid_cells,
        )  # fmt: skip
        elapsed = self.setup_seconds + time.perf_counter() - started
        plan = assemble_plan(self, settings, edges, elapsed, result, extra)
        return PlanOutcome(plan, result, roadmap)

    def _tuned_uniform(
        self,
        search: SearchName,
        on_edge: Callable[[], None] | None,
        started: float,
        t_upper_c: float | None = None,
    ) -> PlanOutcome:
        """The uniform strategy with the shortest fixed delay that keeps the job at or below
        ``T_u``, to :data:`UNIFORM_DELAY_STEP_S`.

        The path does not depend on the delay: every plan has one delay per pass but the
        first, and the passes are the same on every path, so the roadmap path is chosen once
        by timing alone. The delay is then bracketed (0, then the paper's 2 s doubled until
        safe) and bisected in whole steps on the simulated job's peak; a run stops at the
        first edge that exceeds ``T_u``. The bisection assumes a longer delay is never less
        safe (true of the sheet maximum under pure cooling, and in every job measured); the
        delay it returns is one whose job was simulated and found safe, whatever it assumes.
        """
        timing = self.local_planner("uniform", 0.0)
        start = Arrival(None, None)
        result = self._checked(lambda: self._astar(start, self.evaluator(timing, False, on_edge)))
        t_upper = self.machine.t_upper_c if t_upper_c is None else t_upper_c
        runs = 0

        def safe(steps: int) -> list[EdgePlan] | None:
            nonlocal runs
            runs += 1
            local = self.local_planner("uniform", steps * UNIFORM_DELAY_STEP_S, t_upper_c=t_upper)
            edges = self._simulate_path(local, result.path, stop_above_c=t_upper)
            return edges if all(e.peak_c <= t_upper for e in edges) else None

        best, steps = safe(0), 0
        if best is None:
            lo, hi = 0, round(UNIFORM_FIRST_DELAY_S / UNIFORM_DELAY_STEP_S)
            while (best := safe(hi)) is None:
                lo, hi = hi, 2 * hi
                if hi * UNIFORM_DELAY_STEP_S > UNIFORM_MAX_DELAY_S:
                    raise NoPath(
                        f"no fixed delay up to {UNIFORM_MAX_DELAY_S:g} s keeps the uniform "
                        f"job at or below T_u = {t_upper:g} °C"
                    )
            while hi - lo > 1:
                mid = (lo + hi) // 2
                edges = safe(mid)
                if edges is None:
                    lo = mid
                else:
                    hi, best = mid, edges
            steps = hi
        delay = steps * UNIFORM_DELAY_STEP_S
        extra: dict[str, Any] = {"uniform_delay_tuned": True, "uniform_delay_runs": runs}
        return self._outcome("uniform", search, delay, best, started, result, extra)

    def _astar(
        self, start: Arrival, evaluate: Evaluate[Arrival], weight: float = 1.0
    ) -> SearchResult[Arrival]:
        """Algorithm 1 on the roadmap, with ``d`` as the heuristic and the edges' lower bound
        (weighted by ``weight``: :func:`search.astar`)."""
        roadmap = self.roadmap
        return astar(
            roadmap.edges, START, GOAL, start, roadmap.heuristic, evaluate, roadmap.distance,
            weight,
        )  # fmt: skip

    def _checked(self, search: Callable[[], SearchResult[Arrival]]) -> SearchResult[Arrival]:
        """``search()`` until the path it finds has only free motions, dropping the first
        blocked edge each time (Lazy PRM); its counts add up over the rounds."""
        evaluated = expansions = 0
        while True:
            result = search()
            evaluated += result.edges_evaluated
            expansions += result.expansions
            blocked = self.roadmap.first_blocked(result.path)
            if blocked is None:
                result.edges_evaluated, result.expansions = evaluated, expansions
                return result
            self.roadmap.drop(*blocked)

    def _search_adaptive(
        self,
        local: LocalPlanner,
        evaluate: Callable[[int, int, Arrival], tuple[float, Arrival, EdgePlan] | None],
        start: Arrival,
        extra: dict[str, Any],
        on_edge: Callable[[], None] | None,
    ) -> SearchResult[Arrival]:
        """A* on the proxy grid, then the chosen path at the requested grid (module docstring).

        ``extra`` receives what the plan records about it besides ``search_grid``: the steps
        A*'s local plans decided and how many of them were replayed from an earlier edge's
        run (:mod:`local_planner`); with a proxy, also how many edges A* evaluated on it and
        the nodes from which the requested grid had to search again.
        """
        roadmap = self.roadmap
        if self.search_thermal is self.thermal:
            result = self._astar(start, evaluate, self.search_weight)
            extra.update(search_steps=local.steps_decided, search_steps_reused=local.steps_reused)
            return result
        proxy_local = self.local_planner(
            local.rule, local.uniform_delay_s, self.search_thermal, local.t_upper_c
        )
        proxy = self._astar(
            Arrival(self.search_thermal.initial_state(), None),
            self.evaluator(proxy_local, True, on_edge),
            self.search_weight,
        )
        result = refine(
            roadmap.edges, proxy.path, GOAL, start, roadmap.heuristic, evaluate, roadmap.distance,
            self.search_weight,
        )  # fmt: skip
        extra.update(
            search_steps=proxy_local.steps_decided,
            search_steps_reused=proxy_local.steps_reused,
            search_edges_evaluated=proxy.edges_evaluated,
            research_from=result.research_from,
        )
        result.edges_evaluated += proxy.edges_evaluated
        result.expansions += proxy.expansions
        return result

    def evaluator(
        self, local: LocalPlanner, simulate: bool = True, on_edge: Callable[[], None] | None = None
    ) -> Callable[[int, int, Arrival], tuple[float, Arrival, EdgePlan] | None]:
        """The search's edge cost: the local plan of a roadmap edge (its motion is free)."""
        nodes = self.roadmap.nodes

        def evaluate(u: int, v: int, arrival: Arrival) -> tuple[float, Arrival, EdgePlan] | None:
            if on_edge is not None:
                on_edge()
            edge = local.run(nodes[u], nodes[v], arrival, simulate=simulate)
            return None if edge is None else (edge.seconds, edge.arrival, edge)

        return evaluate

    def _simulate_path(
        self, local: LocalPlanner, path: list[int], stop_above_c: float = math.inf
    ) -> list[EdgePlan]:
        """Run the thermal model over a path chosen without it (the baselines), up to the
        first edge that peaks above ``stop_above_c``."""
        arrival = Arrival(self.thermal.initial_state(), None)
        out = []
        for u, v in zip(path, path[1:], strict=False):
            edge = local.run(self.roadmap.nodes[u], self.roadmap.nodes[v], arrival, simulate=True)
            if edge is None:
                raise RuntimeError(f"edge {u} -> {v} of the chosen path cannot be run")
            out.append(edge)
            if edge.peak_c > stop_above_c:
                break
            arrival = edge.arrival
        return out

    def _dominates(self, a: Label[Arrival], b: Label[Arrival]) -> bool:
        """``a`` can do whatever ``b`` can: it is there no later, with the same cuts, and after
        travelling to where ``b`` is and cooling until ``b`` arrives it is nowhere hotter."""
        slack = b.cost - a.cost
        if slack < 0:
            return False
        sa, sb = a.state.thermal, b.state.thermal
        if sa.cut != sb.cut:
            return False
        pa, pb = a.state.position, b.state.position
        if pa is not None and pb is not None and self.process.travel_seconds(pa, pb) > slack:
            return False
        cooled = self.thermal.cool(sa, slack) if slack > 0 else sa
        return bool(np.all(cooled.field <= sb.field))


def assemble_plan(
    planner: Planner,
    settings: PlannerSettings,
    edges: list[EdgePlan],
    planning_seconds: float,
    result: SearchResult[Arrival],
    extra: dict[str, Any] | None = None,
) -> Plan:
    """The plan file: the edges' steps on one timeline, with the summary of DESIGN.md;
    ``extra`` parameters (how the search ran) are recorded with the settings."""
    commands: list[CutCommand | FoldCommand | DelayCommand] = []
    peaks: list[float] = []
    offset = 0.0
    for edge in edges:
        for step in edge.steps:
            commands.append(_command(len(commands), step, offset))
            peaks.append(step.peak_c)
        offset += edge.seconds
    parameters: dict[str, Any] = asdict(settings)
    parameters.update(
        roadmap_nodes=len(planner.roadmap.nodes),
        roadmap_edges=planner.roadmap.edge_count,
        edges_evaluated=result.edges_evaluated,
        expansions=result.expansions,
        path=result.path,
        t_upper_c=planner.machine.t_upper_c,
        lower_bound_s=planner.lower_bound.seconds,
        # how early the adaptive rule cuts (the fixed-delay rules cut as late as possible);
        # plan_check holds the plan's cuts to it
        cut_lead_levels=planner.cut_lead if settings.strategy == "adaptive" else None,
        # the adaptive A*'s heuristic weight (1: Algorithm 1); the baselines search exactly
        search_weight=planner.search_weight if settings.strategy == "adaptive" else None,
    )
    parameters.update(extra or {})
    start_c = planner.thermal.max_c(planner.thermal.initial_state())
    return Plan(
        created=datetime.now(UTC).isoformat(timespec="seconds"),
        strategy=settings.strategy,
        parameters=parameters,
        net=planner.net,
        material=planner.material,
        machine=planner.machine,
        thermal=planner.grid.spec(),
        commands=commands,
        summary=summarise(commands, peaks, offset, planning_seconds, start_c),
    )


def _command(index: int, step: Step, offset: float) -> CutCommand | FoldCommand | DelayCommand:
    start, duration, end_c = offset + step.start_s, step.duration_s, step.end_max_c
    if step.op == "delay":
        return DelayCommand(
            index=index, start_s=start, duration_s=duration, predicted_max_c=end_c, seconds=duration
        )
    assert step.segment is not None  # every pass has one
    if step.op == "cut":
        return CutCommand(
            index=index, start_s=start, duration_s=duration, predicted_max_c=end_c,
            cut=step.ident, segment=step.segment, power_w=step.power_w,
            speed_mm_s=step.speed_mm_s,
        )  # fmt: skip
    return FoldCommand(
        index=index, start_s=start, duration_s=duration, predicted_max_c=end_c,
        crease=step.ident, segment=step.segment, power_w=step.power_w,
        speed_mm_s=step.speed_mm_s, angle_delta=step.angle_delta,
    )  # fmt: skip


def summarise(
    commands: list[CutCommand | FoldCommand | DelayCommand],
    peaks: list[float],
    end_s: float,
    planning_seconds: float,
    start_c: float,
) -> PlanSummary:
    """Fabrication time, the paper's path length, peak and time-averaged sheet maximum.

    ``peaks[i]`` is the sheet maximum during command ``i``. The path length converts time to
    radians at the fold rate (total fold angle over total fold-pass time), as the paper's
    Table I does. The time average of the sheet maximum integrates the maximum at the ends of
    the commands: linear across a command, held across the travel move before it.
    """
    folds = [c for c in commands if isinstance(c, FoldCommand)]
    fold_time = sum(c.duration_s for c in folds)
    rate = sum(abs(c.angle_delta) for c in folds) / fold_time if fold_time > 0 else 0.0
    area, t, level = 0.0, 0.0, start_c
    for c in commands:
        area += level * (c.start_s - t) + 0.5 * (level + c.predicted_max_c) * c.duration_s
        t, level = c.start_s + c.duration_s, c.predicted_max_c
    return PlanSummary(
        fabrication_time_s=end_s,
        path_length_rad=end_s * rate,
        peak_temp_c=max(peaks, default=start_c),
        avg_max_temp_c=area / end_s if end_s > 0 else start_c,
        planning_time_s=planning_seconds,
        cuts=sum(isinstance(c, CutCommand) for c in commands),
        folds=len(folds),
        delays=sum(isinstance(c, DelayCommand) for c in commands),
    )

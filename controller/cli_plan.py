"""``laserfold plan`` and ``laserfold compare``: the thermal-aware planner on the command line.

Both check every plan they produce with the independent plan checker before writing or
reporting it: a plan that fails is a planner bug, reported as a failure (exit 1), never written.
"""

from __future__ import annotations

import inspect
import math
from collections.abc import Callable
from pathlib import Path
from typing import TYPE_CHECKING, Any, Literal, TypeVar

import typer

from laserfold.planner.errors import InputError

from .cli_common import JsonOption, command, emit, fail, progress

if TYPE_CHECKING:
    from laserfold.planner.netfile import Net
    from laserfold.planner.planfile import Plan
    from laserfold.planner.profiles import Machine
    from laserfold.planner.strategies import Planner, PlannerSettings, SearchName, Strategy
    from laserfold.planner.thermal import DiscretisationCheck

F = TypeVar("F", bound=Callable[..., Any])
#: the finest grid ``--grid`` and ``--search-grid`` accept (cells along the sheet's longer side)
MAX_GRID_CELLS = 1024

SourceArg = typer.Argument(..., help="A built-in model name, a mesh file, or a net.json.")

#: the options ``plan`` and ``compare`` share, in ``--help`` order: name -> (type, option)
PLANNER_OPTIONS: dict[str, tuple[Any, Any]] = {
    "samples": (int, typer.Option(20, "--samples", help="Sampled roadmap configurations.")),
    "k": (int, typer.Option(10, "--k", help="Nearest neighbours per roadmap node (by d).")),
    "grid": (
        int | None,
        typer.Option(
            None,
            "--grid",
            help="Thermal grid cells along the sheet's longer side; by default cells of "
            "heat_source_sigma_mm / 2.5 (the resolution rule, README).",
        ),
    ),
    "search_grid": (
        int,
        typer.Option(
            25,
            "--search-grid",
            help="Cells per side of the grid the adaptive A* ranks edges on (the plan is then "
            "made at --grid; give --grid's value to search at it).",
        ),
    ),
    "cut_lead": (
        str,
        typer.Option(
            "2",
            "--cut-lead",
            metavar="LEVELS",
            help="An int >= 0 or 'all': the adaptive rule starts the cuts that free a crease "
            "once every crease LEVELS or more levels below it may fold (its own subtree is "
            "folded; 0: once the crease itself may fold, the paper's 'as late as possible'; all: at the start of "
            "its roadmap edge). Earlier cuts give shorter jobs (the cuts run beside the subtree's "
            "folds, not alone on the hot centre at the end); how early a flap may be cut free is "
            "a mechanical question -- it must stay supported while its subtree folds -- that the "
            "planner does not model, which is why the default is 2. Recorded in the plan and "
            "checked against it.",
        ),
    ),
    "search_weight": (
        float,
        typer.Option(
            1.0,
            "--search-weight",
            metavar="W",
            help="Weight >= 1 on the adaptive A*'s heuristic: 1 is the paper's A*; larger "
            "values search far fewer roadmap edges and trust the local planner's own order "
            "(weighted A*: at most W times the optimum when costs do not depend on heat). "
            "3 plans large nets 5-10x faster, at the same or up to 2 percent longer jobs "
            "(README). Recorded in the plan.",
        ),
    ),
    "material": (Path | None, typer.Option(None, "--material", help="Material profile (TOML).")),
    "machine": (Path | None, typer.Option(None, "--machine", help="Machine profile (TOML).")),
    "seed": (int, typer.Option(0, "--seed", help="Seed of the roadmap sampling.")),
    "uniform_delay": (
        float | None,
        typer.Option(
            None,
            "--uniform-delay",
            help="Fixed delay of the uniform strategy (s); by default the shortest that keeps "
            "the job at or below T_u, found on the thermal model.",
        ),
    ),
}


def planner_options(before: str) -> Callable[[F], F]:
    """Give a command the :data:`PLANNER_OPTIONS`, placed just before its parameter ``before``.

    Typer reads a command's options from its signature and has no option groups, so the
    command takes ``**planner_options`` and this decorator writes the shared options into the
    signature typer sees; they reach the command as keyword arguments for :func:`_planner`.
    """
    shared = [
        inspect.Parameter(name, inspect.Parameter.KEYWORD_ONLY, default=option, annotation=kind)
        for name, (kind, option) in PLANNER_OPTIONS.items()
    ]

    def wrap(fn: F) -> F:
        own = [
            p.replace(kind=inspect.Parameter.KEYWORD_ONLY)
            for p in inspect.signature(fn, eval_str=True).parameters.values()
            if p.kind is not inspect.Parameter.VAR_KEYWORD
        ]
        at = [p.name for p in own].index(before)
        fn.__signature__ = inspect.Signature([*own[:at], *shared, *own[at:]])  # type: ignore[attr-defined]
        return fn

    return wrap


def _planner(
    source: str,
    *,
    strategy: str = "adaptive",
    search: str = "astar",
    samples: int,
    k: int,
    grid: int | None,
    search_grid: int,
    material: Path | None,
    machine: Path | None,
    seed: int,
    uniform_delay: float | None,
    cut_lead: str,
    search_weight: float,
) -> tuple[PlannerSettings, Machine, Net, Planner]:
    """The checked settings, the machine, the net and its roadmap planner, from the options."""
    from laserfold.planner.profiles import load_machine, load_material
    from laserfold.planner.strategies import Planner

    settings = _settings(strategy, search, samples, k, grid, seed, uniform_delay, search_grid)
    lead = parse_cut_lead(cut_lead)
    if not (math.isfinite(search_weight) and 1.0 <= search_weight <= 100.0):
        raise InputError(f"--search-weight must be between 1 and 100, not {search_weight}")
    mat, mach = load_material(material), load_machine(machine)
    net = load_source(source, mach)
    planner = Planner(
        net, mat, mach, settings.samples, settings.k, settings.grid, settings.seed,
        settings.search_grid, lead, search_weight,
    )  # fmt: skip
    return settings, mach, net, planner


def _settings(
    strategy: str,
    search: str,
    samples: int,
    k: int,
    grid: int | None,
    seed: int,
    uniform_delay: float | None,
    search_grid: int,
) -> PlannerSettings:
    """Planner settings from the options, every bad value an InputError naming the option."""
    from laserfold.planner.strategies import SEARCHES, STRATEGIES, PlannerSettings

    if strategy not in STRATEGIES:
        raise InputError(f"--strategy must be one of {', '.join(STRATEGIES)}, not {strategy!r}")
    if search not in SEARCHES:
        raise InputError(f"--search must be one of {', '.join(SEARCHES)}, not {search!r}")
    if not 0 <= samples <= 1000:
        raise InputError(f"--samples must be between 0 and 1000, not {samples}")
    if not 1 <= k <= 1000:
        raise InputError(f"--k must be between 1 and 1000, not {k}")
    if grid is not None and not 4 <= grid <= MAX_GRID_CELLS:
        raise InputError(f"--grid must be between 4 and {MAX_GRID_CELLS} cells, not {grid}")
    if not 4 <= search_grid <= MAX_GRID_CELLS:
        raise InputError(
            f"--search-grid must be between 4 and {MAX_GRID_CELLS} cells, not {search_grid}"
        )
    if uniform_delay is not None and not 0 <= uniform_delay <= 600:
        raise InputError(f"--uniform-delay must be between 0 and 600 s, not {uniform_delay}")
    return PlannerSettings(  # type: ignore[arg-type]
        strategy, search, samples, k, grid, seed, uniform_delay, search_grid
    )


def parse_cut_lead(text: str) -> int | Literal["all"]:
    """``--cut-lead``: a number of levels >= 0 or ``all``; anything else an InputError."""
    if text.strip().lower() == "all":
        return "all"
    try:
        levels = int(text)
    except ValueError:
        raise InputError(
            f"--cut-lead must be a number of levels >= 0 or 'all', not {text!r}"
        ) from None
    if levels < 0:
        raise InputError(f"--cut-lead must be a number of levels >= 0 or 'all', not {levels}")
    return levels


def load_source(source: str, machine: Machine) -> Net:
    """A net.json as it is, or a built-in model or mesh file unfolded for ``machine``."""
    from laserfold.planner.netfile import load_net
    from laserfold.planner.unfold import net_for

    path = Path(source)
    if path.suffix.lower() == ".json":
        return load_net(path)
    return net_for(source, machine)


def _checked(plan: Plan) -> Plan:
    from laserfold.planner.plan_check import check_plan

    problems = check_plan(plan)
    if problems:
        more = f" (and {len(problems) - 1} more)" if len(problems) > 1 else ""
        raise fail(f"the planner produced an invalid {plan.strategy} plan: {problems[0]}{more}", 1)
    return plan


def _row(plan: Plan) -> dict[str, Any]:
    s = plan.summary
    return {
        "strategy": plan.strategy,
        "search": plan.parameters.get("search"),
        "uniform_delay_s": plan.parameters.get("uniform_delay_s"),
        "uniform_delay_tuned": bool(plan.parameters.get("uniform_delay_tuned", False)),
        "fabrication_time_s": s.fabrication_time_s,
        "path_length_rad": s.path_length_rad,
        "avg_max_temp_c": s.avg_max_temp_c,
        "peak_temp_c": s.peak_temp_c,
        "delays": s.delays,
        "planning_time_s": s.planning_time_s,
        "lower_bound_s": plan.parameters.get("lower_bound_s"),
    }


@command("plan")
@planner_options(before="as_json")
def plan_command(
    source: str = SourceArg,
    output: Path = typer.Option(..., "-o", "--output", help="Plan file to write."),
    strategy: str = typer.Option("adaptive", "--strategy", help="adaptive | uniform | no-delay"),
    search: str = typer.Option("astar", "--search", help="astar (the paper's) | exact"),
    check_refine: int = typer.Option(
        2,
        "--check-refine",
        help="Replay the plan on cells this many times smaller to estimate the discretisation "
        "error of its peak; the plan is called safe only when its part stays within 2 °C of "
        "T_u there, and is re-planned below T_u (at most twice) when it does not (0: skip).",
    ),
    as_json: bool = JsonOption,
    **options: Any,
) -> None:
    """Plan the cuts, folds and delays of a model: PRM + A* with the thermal model in the loop."""
    from laserfold.planner.planfile import save_plan

    if not 0 <= check_refine <= 8:
        raise InputError(f"--check-refine must be between 0 and 8, not {check_refine}")
    settings, mach, net, planner = _planner(source, strategy=strategy, search=search, **options)
    plan, check, edges = plan_checked(
        planner, settings.strategy, settings.search, settings.uniform_delay_s, check_refine, as_json
    )
    save_plan(plan, output)
    result = {"output": str(output), "model": net.name, "faces": len(net.faces), **_row(plan)}
    result.update(
        t_upper_c=mach.t_upper_c,
        exceeds_t_upper=plan.summary.peak_temp_c > mach.t_upper_c,
        peak_part_c=plan.summary.peak_temp_c,
        commands=len(plan.commands),
        edges_evaluated=edges,
        search_grid=plan.parameters.get("search_grid"),
        grid=list(plan.thermal.shape),
        cell_mm=plan.thermal.cell_mm,
        discretisation=check,
        safe=check["safe"] if check else None,
        planning_t_upper_c=plan.parameters.get("planning_t_upper_c", mach.t_upper_c),
        replans=plan.parameters.get("replans", []),
    )
    verdict = ""
    if check and check["replayed"]:
        verdict = (
            f"; on {check['refine']}x finer cells the part peaks at "
            f"{check['fine_peak_part_c']:.1f} °C ({check['error_c']:+.1f} °C): "
            + ("safe" if check["safe"] else "NOT SAFE")
        )
    elif check:
        verdict = f"; {check['margin_c']:g} °C or more below T_u: " + (
            "safe" if check["safe"] else "NOT SAFE"
        )
    replans = result["replans"]
    if replans and check:
        tried = ", ".join(
            f"{r['planning_t_upper_c']:.1f} °C → "
            + (
                "not replayed"
                if r["fine_peak_part_c"] is None
                else f"{r['fine_peak_part_c']:.1f} °C"
            )
            for r in replans
        )
        verdict += (
            f"\nre-planned below T_u for finer cells: working threshold {tried} "
            f"(on {check['refine']}x finer cells); kept {result['planning_t_upper_c']:.1f} °C"
        )
    delay = ""
    if plan.strategy == "uniform":
        tuned = ", the shortest that keeps T_u" if result["uniform_delay_tuned"] else ""
        delay = f" ({result['uniform_delay_s']:g} s delays{tuned})"
    emit(
        result,
        as_json,
        f"{output}: {plan.strategy}{delay} plan of {net.name}, {len(plan.commands)} commands, "
        f"{plan.summary.fabrication_time_s:.1f} s, peak {plan.summary.peak_temp_c:.1f} °C "
        f"(T_u {mach.t_upper_c:g} °C), planned in {plan.summary.planning_time_s:.2f} s" + verdict,
    )


def _grid_resolving(plan: Plan, check: DiscretisationCheck, refine: int) -> int:
    """The ``--grid`` whose cells, split ``refine`` times, resolve the net's narrowest face
    :data:`~laserfold.planner.thermal.CELLS_ACROSS_FACE` times across."""
    from laserfold.planner.thermal import CELLS_ACROSS_FACE

    longer = max(plan.thermal.shape) * plan.thermal.cell_mm
    return math.ceil(longer * CELLS_ACROSS_FACE / (check.narrowest_face_mm * refine))


def _resolving_advice(cells: int) -> str:
    """What to re-plan with: the ``--grid`` that resolves the faces, when one is accepted."""
    if cells <= MAX_GRID_CELLS:
        return f"--grid {cells} or more resolves it"
    return (
        f"resolving it would take {cells} cells along the sheet, more than --grid accepts "
        f"({MAX_GRID_CELLS}): faces this narrow are finer than the thermal model can vouch for"
    )


def plan_checked(
    planner: Planner,
    strategy: Strategy,
    search: SearchName,
    uniform_delay_s: float | None,
    refine: int,
    quiet: bool,
) -> tuple[Plan, dict[str, Any] | None, int]:
    """The checked plan, its discretisation check (None when ``refine`` is 0) and the edges its
    search evaluated: planned, replayed on ``refine`` times finer cells and re-planned below T_u
    while the part breaks the promise there (:func:`laserfold.planner.margin.plan_within_bound`).
    A plan still not safe is kept, and stderr says why (``plan`` and ``demo``)."""
    from laserfold.planner.margin import plan_within_bound
    from laserfold.planner.search import NoPath, SearchLimit
    from laserfold.planner.thermal import CELLS_ACROSS_FACE

    name = planner.net.name
    with progress(planner.roadmap.edge_count, f"planning {name}", quiet) as advance:
        try:
            if refine == 0:
                outcome = planner.plan(strategy, search, uniform_delay_s, advance)
                return _checked(outcome.plan), None, outcome.search.edges_evaluated
            found = plan_within_bound(planner, strategy, search, uniform_delay_s, refine, advance)
        except NoPath as e:
            raise fail(f"{name}: {e} (try more --samples or a larger --k)", 1) from None
        except SearchLimit as e:
            raise fail(f"{name}: {e} (use --search astar or a smaller roadmap)", 1) from None
    plan, check = _checked(found.outcome.plan), found.check
    if not check.safe:
        if check.peak_part_c > check.t_upper_c + 1e-6:
            over = f"its part peaks at {check.peak_part_c:.1f} °C, over T_u {check.t_upper_c:g} °C"
        elif not check.resolved:
            over = (
                f"its narrowest face ({check.narrowest_face_mm:.2f} mm) is "
                f"{check.cells_across:.1f} cells across on the {check.cell_mm:.2f} mm cells "
                f"of the {refine}x check, fewer than {CELLS_ACROSS_FACE:g}, so finer cells "
                f"can raise its peak by more than the check shows; "
                + _resolving_advice(_grid_resolving(plan, check, refine))
            )
        else:
            over = (
                f"its part peaks at {check.fine_peak_part_c:.1f} °C on {refine}x finer cells, "
                f"over T_u {check.t_upper_c:g} °C by more than {check.bound_c:g} °C after "
                f"{len(found.attempts) - 1} re-plans"
            )
        typer.echo(f"warning: the plan is not safe: {over}", err=True)
    return plan, check.as_dict(), found.outcome.search.edges_evaluated


@command("compare")
@planner_options(before="plans")
def compare_command(
    source: str = SourceArg,
    plans: Path | None = typer.Option(None, "--plans", help="Directory to write every plan to."),
    search: str = typer.Option(
        "astar",
        "--search",
        help="astar: every strategy with the paper's A*; exact: the adaptive strategy with the "
        "exact search too (can be slow). The same words as plan --search.",
    ),
    as_json: bool = JsonOption,
    **options: Any,
) -> None:
    """Every strategy on one roadmap, side by side: the paper's Table I for this model."""
    from laserfold.planner.planfile import save_plan
    from laserfold.planner.search import NoPath, SearchLimit
    from laserfold.planner.strategies import COMPARE_RUNS

    settings, mach, net, planner = _planner(source, search=search, **options)
    fixed = settings.uniform_delay_s
    runs = [
        (strategy, run_search, fixed if delay is not None and fixed is not None else delay)
        for strategy, run_search, delay in COMPARE_RUNS
    ]
    if search == "exact":
        runs.append(("adaptive", "exact", None))
    rows, written = [], []
    with progress(len(runs), f"comparing strategies on {net.name}", as_json) as advance:
        for strategy, run_search, delay in runs:
            name = _name(strategy, run_search, delay)
            try:
                outcome = planner.plan(strategy, run_search, delay)
            except (NoPath, SearchLimit) as e:
                raise fail(f"{net.name}: {name}: {e}", 1) from None
            plan = _checked(outcome.plan)
            if plans is not None:
                plans.mkdir(parents=True, exist_ok=True)
                written.append(plans / f"{net.name}-{_name(strategy, run_search, delay, '-')}.json")
                save_plan(plan, written[-1])
            rows.append(_row(plan))
            advance(1.0, name)
    result = {"model": net.name, "faces": len(net.faces), "t_upper_c": mach.t_upper_c, "rows": rows}
    result["plans"] = [str(w) for w in written]
    human = _table(result) + (f"\nwrote {len(written)} plans to {plans}" if written else "")
    emit(result, as_json, human)


def _name(strategy: str, search: str, fixed_delay: float | None, sep: str = "/") -> str:
    """A run of ``compare``: ``adaptive/astar``, ``uniform`` (tuned delay), ``uniform/2s``."""
    if strategy == "adaptive":
        return f"{strategy}{sep}{search}"
    if strategy == "uniform" and fixed_delay is not None:
        return f"{strategy}{sep}{fixed_delay:g}s"
    return strategy


def _table(result: dict[str, Any]) -> str:
    head = f"{result['model']} ({result['faces']} faces), T_u = {result['t_upper_c']:g} °C"
    cols = [
        "strategy",
        "delay s",
        "fabrication s",
        "path rad",
        "avg max °C",
        "peak °C",
        "delays",
        "planning s",
    ]
    lines = [head, "  ".join(f"{c:>14}" for c in cols)]
    for r in result["rows"]:
        delay = r["uniform_delay_s"] if r["strategy"] == "uniform" else None
        name = _name(r["strategy"], r["search"], None if r["uniform_delay_tuned"] else delay)
        values = [
            name,
            "-" if delay is None else f"{delay:g}" + (" tuned" if r["uniform_delay_tuned"] else ""),
            f"{r['fabrication_time_s']:.1f}",
            f"{r['path_length_rad']:.2f}",
            f"{r['avg_max_temp_c']:.1f}",
            f"{r['peak_temp_c']:.1f}",
            str(r["delays"]),
            f"{r['planning_time_s']:.2f}",
        ]
        lines.append("  ".join(f"{v:>14}" for v in values))
    return "\n".join(lines)

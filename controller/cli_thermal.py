"""``laserfold simulate``: a plan's thermal history, replayed on the thermal model.

The replay uses the grid, material and cuts the plan itself records, so its numbers are what
the planner predicted, recomputed independently of the planner's bookkeeping: a plan whose
recorded ``predicted_max_c`` disagrees with the replay is reported (``max_deviation_c``).
``--refine K`` or ``--cell-mm X`` replays the same timeline on finer (or other) cells over the
same sheet: the outside reference for the plan's promise, whose error the plan's own grid
cannot show. The numbers are the part's (``peak_part_c``, ``planner.thermal_mask``) beside
the isolated scrap's and the whole sheet's.
"""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING, Any

import typer

from laserfold.planner.errors import InputError

from .cli_common import JsonOption, command, emit, progress

if TYPE_CHECKING:
    from laserfold.planner.planfile import Plan
    from laserfold.planner.thermal import ThermalHistory, ThermalModel, ThermalState

PlanArg = typer.Argument(..., help="A plan file (laserfold.plan/1).")
RrdOption = typer.Option(None, "--rrd", help="Write the predicted history as a rerun .rrd.")
PlotOption = typer.Option(None, "--plot", help="Write a PNG of the part's maximum over time.")
RefineOption = typer.Option(
    None, "--refine", help="Replay on cells this many times smaller than the plan's (1 to 8)."
)
CellOption = typer.Option(
    None, "--cell-mm", help="Replay on cells of this size (mm) over the plan's sheet."
)


def make_model(plan: Plan, refine: int | None = None, cell_mm: float | None = None) -> ThermalModel:
    """The thermal model of the plan's material, cuts and part mask on its own grid, or on
    cells ``refine`` times smaller, or of ``cell_mm``."""
    from laserfold.planner.thermal import plan_model, replay_grid

    if refine is not None and cell_mm is not None:
        raise InputError("give --refine or --cell-mm, not both")
    if refine is not None and not 1 <= refine <= 8:
        raise InputError(f"--refine must be between 1 and 8, not {refine}")
    longest = max(plan.thermal.shape) * plan.thermal.cell_mm
    if cell_mm is not None and not (cell_mm > 0 and longest / cell_mm <= 4096):
        raise InputError(
            f"--cell-mm must be positive and give at most 4096 cells along the sheet, "
            f"not {cell_mm:g}"
        )
    try:
        return plan_model(plan, replay_grid(plan.thermal, refine, cell_mm))
    except ValueError as e:
        raise InputError(str(e)) from None


def summarize(plan: Plan, history: ThermalHistory, model: ThermalModel) -> dict[str, Any]:
    """The numbers ``simulate --json`` prints: the part's (what T_u bounds), the isolated
    scrap's, the whole sheet's (``peak_temp_c``), and the peak where the hard limit holds (the
    part and the large scrap, ``peak_guarded_c``), on the grid ``model`` replayed on."""
    import math

    import numpy as np

    from laserfold.planner.planfile import DelayCommand

    machine = plan.machine
    recorded = np.array([c.predicted_max_c for c in plan.commands])
    deviation = float(np.abs(recorded - history.command_end_c).max()) if len(recorded) else 0.0
    grid = model.grid
    scrap = history.peak_scrap_c
    return {
        "plan": plan.net.name,
        "strategy": plan.strategy,
        "grid": {
            "origin_mm": list(grid.origin_mm),
            "cell_mm": grid.cell_mm,
            "shape": list(grid.shape),
        },
        "plan_grid": {"cell_mm": plan.thermal.cell_mm, "shape": list(plan.thermal.shape)},
        "peak_part_c": history.peak_c,
        # JSON has no infinity: null while no scrap was isolated
        "peak_scrap_c": scrap if math.isfinite(scrap) else None,
        "peak_temp_c": history.peak_sheet_c,
        "peak_guarded_c": history.peak_guarded_c,
        "avg_max_temp_c": history.avg_max_c,
        "fabrication_time_s": history.duration_s,
        "seconds_above_t_upper_part": history.seconds_above(machine.t_upper_c),
        "exceeds_t_upper": bool(history.peak_c > machine.t_upper_c),
        "exceeds_t_limit": bool(history.peak_guarded_c > machine.t_limit_c),
        "t_upper_c": machine.t_upper_c,
        "t_lower_c": machine.t_lower_c,
        "t_limit_c": machine.t_limit_c,
        "commands": len(plan.commands),
        "cuts": sum(c.op == "cut" for c in plan.commands),
        "folds": sum(c.op == "fold" for c in plan.commands),
        "delays": sum(c.op == "delay" for c in plan.commands),
        "delay_s": float(sum(c.seconds for c in plan.commands if isinstance(c, DelayCommand))),
        "planned_peak_temp_c": plan.summary.peak_temp_c,
        "planned_fabrication_time_s": plan.summary.fabrication_time_s,
        "max_deviation_c": deviation,
    }


def write_plot(plan: Plan, history: ThermalHistory, path: Path) -> None:
    """The part's maximum over time with the thresholds, cut passes and fold passes marked."""
    import matplotlib
    import numpy as np

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    m = plan.machine
    fig, ax = plt.subplots(figsize=(10, 4.5), dpi=110)
    ax.plot(history.times, history.max_c, color="black", lw=0.8, label="part maximum")
    for value, name, color in (
        (m.t_limit_c, "hard limit", "darkred"),
        (m.t_upper_c, "T_u", "red"),
        (m.t_lower_c, "T_l", "orange"),
    ):
        ax.axhline(value, color=color, lw=0.8, ls="--", label=f"{name} {value:g} °C")
    ops = np.array([c.op for c in plan.commands])
    for op, color in (("cut", "tab:red"), ("fold", "tab:green")):
        sel = ops == op
        if sel.any():
            ax.scatter(
                history.command_end_s[sel], history.command_peak_c[sel], s=4, color=color,
                label=f"{op} pass peak", zorder=3,
            )  # fmt: skip
    ax.set_xlabel("fabrication time (s)")
    ax.set_ylabel("temperature (°C)")
    ax.set_title(
        f"{plan.net.name} — {plan.strategy}: peak {history.peak_c:.1f} °C, "
        f"mean max {history.avg_max_c:.1f} °C, {history.duration_s:.0f} s"
    )
    ax.legend(loc="upper right", fontsize=8)
    ax.grid(alpha=0.3)
    fig.tight_layout()
    try:
        fig.savefig(path)
    except OSError as e:
        raise InputError(f"{path}: cannot write the plot ({e.strerror})") from e
    finally:
        plt.close(fig)


def write_rrd(plan: Plan, model: ThermalModel, path: Path, quiet: bool) -> ThermalHistory:
    """Replay the plan into a run recording (the run log's layout, predicted side only): the
    field and maximum at the end of every command, the laser path, one event per command."""

    from laserfold.planner.thermal import simulate_commands

    from .runlog import RunLog

    with (
        progress(len(plan.commands), "simulating", quiet) as advance,
        RunLog(path, job_id="simulate", plan=plan, dry_run=True, grid=model.grid.spec()) as log,
    ):

        def observe(i: int, end_s: float, state: ThermalState) -> None:
            cmd = plan.commands[i]
            log.set_time(end_s, cmd.index)
            log.predicted(state.field, state.max_c)
            log.pass_done(cmd)
            log.event(f"{cmd.op} {cmd.index} ends at {state.max_c:.1f} °C")
            advance()

        history = simulate_commands(model, plan.commands, observe=observe)
        log.close("completed", "simulated")
    return history


@command("simulate")
def simulate(
    plan_file: Path = PlanArg,
    refine: int = RefineOption,
    cell_mm: float = CellOption,
    rrd: Path = RrdOption,
    plot: Path = PlotOption,
    as_json: bool = JsonOption,
) -> None:
    """Replay a plan on the thermal model (its own grid, or finer cells): the part's peak,
    the scrap's and the sheet's, and the time above T_u."""
    from laserfold.planner.planfile import load_plan
    from laserfold.planner.thermal import simulate_commands

    plan = load_plan(plan_file)
    model = make_model(plan, refine, cell_mm)
    if rrd is not None:
        history = write_rrd(plan, model, rrd, as_json)
    else:
        with progress(len(plan.commands), "simulating", as_json) as advance:
            history = simulate_commands(model, plan.commands, observe=lambda *_: advance())
    result = summarize(plan, history, model)
    if plot is not None:
        write_plot(plan, history, plot)
        result["plot"] = str(plot)
    if rrd is not None:
        result["rrd"] = str(rrd)
    scrap = result["peak_scrap_c"]
    human = (
        f"{plan.net.name} ({plan.strategy}) on {model.grid.cell_mm:.3g} mm cells "
        f"{model.grid.shape[1]}x{model.grid.shape[0]}: {result['fabrication_time_s']:.1f} s, "
        f"part peak {result['peak_part_c']:.1f} °C, mean part maximum "
        f"{result['avg_max_temp_c']:.1f} °C, {result['seconds_above_t_upper_part']:.1f} s "
        f"above T_u {plan.machine.t_upper_c:g} °C; isolated scrap peak "
        + (f"{scrap:.1f} °C" if scrap is not None else "none")
        + f", hard-limit peak {result['peak_guarded_c']:.1f} °C (limit "
        f"{plan.machine.t_limit_c:g} °C)"
    )
    written = [str(p) for p in (rrd, plot) if p is not None]
    if written:
        human += f"\nwrote {', '.join(written)}"
    emit(result, as_json, human)

"""What an operator sees of a run recording in rerun's viewer: the layout and its legends.

A recording without a blueprint leaves the layout to the viewer, which splits every entity
into its own view: the thresholds as three nearly empty plots, the heat maps without a scale,
the plan as a wall of JSON. :func:`blueprint` answers the question that matters during a job,
"how close is the sheet to T_u?", in one screen:

- one time series: predicted and measured sheet maxima with T_u, T_l and the hard limit as
  lines, on a fixed °C axis from ambient to above the hard limit;
- side by side, the predicted and measured heat maps on one shared °C colour scale with a fixed
  range (ambient … hard limit, :func:`heat_range`) and the measured − predicted map on a
  symmetric one (:func:`difference_range`), each next to a labelled colour bar drawn in the
  scene (``sheet/scale/...``), over the net's outline;
- the camera frame (same scale), the laser path so far over the net, the folded shape (the
  model's mesh posed by the crease angles reached so far, ``model/folded``), the events log,
  and a short summary of the plan (:func:`plan_summary`).

The maps hold °C (float16: hovering reads °C), see :mod:`runlog`. They are depth images
because in rerun 0.41 only ``DepthImage`` maps one scalar channel through a colormap over a
fixed range inside a 2D view, where the outline and the colour bar can lie over it: ``Image``
takes no colormap or range, and ``Tensor`` (with ``value_range``) shows only in a tensor view
of its own. So the tooltip reads "Depth 51.6 Val 51.6": rerun's wording, °C values.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import rerun as rr
import rerun.blueprint as rrb

from laserfold.planner.planfile import DelayCommand, Plan, ThermalGridSpec

from .jobs import job_label

#: colour maps: a sequential one for temperatures, a diverging one for their difference
HEAT_COLORMAP = rr.components.Colormap.Inferno
DIFFERENCE_COLORMAP = rr.components.Colormap.CyanToYellow
#: width of a colour bar and its gap to the sheet, as fractions of the sheet's size
_BAR_WIDTH, _BAR_GAP = 0.06, 0.05
_BAR_STEPS = 128
#: how far right of its bar a tick's label is centred, as a fraction of the sheet's width
_LABEL_OFFSET = 0.2

#: the entities of the views (the layout the run log writes: :mod:`runlog`)
OUTLINE, CREASES = "sheet/outline", "sheet/creases"
PREDICTED, MEASURED, DIFFERENCE = "sheet/predicted", "sheet/measured", "sheet/difference"
HEAT_SCALE, DIFFERENCE_SCALE = "sheet/scale/heat", "sheet/scale/difference"
SUMMARY = "plan/summary"
FOLDED = "model/folded"


def heat_range(plan: Plan) -> tuple[float, float]:
    """The fixed °C range of every temperature map: ambient … the hard limit."""
    return float(plan.material.ambient_c), float(plan.machine.t_limit_c)


def difference_range(plan: Plan) -> tuple[float, float]:
    """The symmetric °C range of measured − predicted: twice the guard's disagreement margin,
    so a map at the end of the scale is a guard trip (``[guard] margin_c``) and then some."""
    bound = 2.0 * float(plan.machine.guard.margin_c)
    return -bound, bound


def _extent(spec: ThermalGridSpec) -> tuple[float, float, float, float]:
    """The sheet's grid in mm: x0, y0, width, height."""
    ny, nx = spec.shape
    return spec.origin_mm[0], spec.origin_mm[1], nx * spec.cell_mm, ny * spec.cell_mm


def log_sheet_frame(rec: rr.RecordingStream) -> None:
    """Mirror ``sheet/**`` and ``laser/**`` about y: rerun's 2D views point y down, the sheet's
    y points up (DESIGN.md), so without this the viewer would show the sheet mirrored."""
    for root in ("sheet", "laser"):
        rec.log(root, rr.Transform3D(scale=[1.0, -1.0, 1.0]), static=True)


def log_scales(rec: rr.RecordingStream, plan: Plan, grid: ThermalGridSpec) -> None:
    """Static colour bars beside the sheet (``grid``, the recorded maps' cells), one per
    scale, with their ticks labelled in °C."""
    x0, y0, w, h = _extent(grid)
    lo, hi = heat_range(plan)
    m = plan.machine
    heat_ticks = [(lo, f"{lo:g} °C"), (m.t_lower_c, f"{m.t_lower_c:g} T_l"),
                  (m.t_upper_c, f"{m.t_upper_c:g} T_u"), (hi, f"{hi:g} limit")]  # fmt: skip
    d_lo, d_hi = difference_range(plan)
    diff_ticks = [(d_lo, f"{d_lo:+g} °C"), (0.0, "0 equal"), (d_hi, f"{d_hi:+g}")]
    for path, (a, b), colormap, ticks in (
        (HEAT_SCALE, (lo, hi), HEAT_COLORMAP, heat_ticks),
        (DIFFERENCE_SCALE, (d_lo, d_hi), DIFFERENCE_COLORMAP, diff_ticks),
    ):
        left, width = x0 + w * (1 + _BAR_GAP), w * _BAR_WIDTH
        ramp = np.linspace(a, b, _BAR_STEPS, dtype=np.float32)[:, None].repeat(2, axis=1)
        rec.log(
            f"{path}/bar",
            rr.Transform3D(translation=[left, y0, 0.0], scale=[width / 2, h / _BAR_STEPS, 1.0]),
            rr.DepthImage(
                ramp.astype(np.float16), meter=1.0, colormap=colormap, depth_range=[a, b]
            ),
            static=True,
        )
        ys = [y0 + h * (v - a) / (b - a) for v, _ in ticks]
        # rerun centres a label on its point: the points sit half a label's width to the right
        rec.log(
            f"{path}/ticks",
            rr.Points2D(
                [[left + width + _LABEL_OFFSET * w, y] for y in ys],
                labels=[text for _, text in ticks],
                radii=[0.01],
                colors=[(20, 20, 20)],
                show_labels=True,
            ),
            static=True,
        )


def plan_summary(plan: Plan, *, job_id: str, dry_run: bool, started_utc: str) -> str:
    """The plan in a few lines of Markdown: model, strategy, counts, planned time, thresholds."""
    s, m, spec = plan.summary, plan.machine, plan.thermal
    delay_s = sum(c.seconds for c in plan.commands if isinstance(c, DelayCommand))
    search = plan.parameters.get("search")
    minutes, seconds = divmod(round(s.fabrication_time_s), 60)
    rows = [
        ("model", f"{plan.net.name}: {len(plan.net.faces)} faces, "
                  f"{len(plan.net.scanned_creases())} creases to fold"),
        ("strategy", plan.strategy + (f" ({search} search)" if search else "")),
        ("commands", f"{len(plan.commands)}: {s.cuts} cuts, {s.folds} fold passes"),
        ("delays", f"{s.delays}, {delay_s:.0f} s in all"),
        ("planned time", f"{s.fabrication_time_s:.0f} s ({minutes} min {seconds:02d} s)"),
        ("planned peak", f"{s.peak_temp_c:.1f} °C, time-averaged maximum {s.avg_max_temp_c:.1f} °C"),
        ("thresholds", f"T_u {m.t_upper_c:g} °C (no pass above), T_l {m.t_lower_c:g} °C "
                       f"(resume level), hard limit {m.t_limit_c:g} °C (the job stops)"),
        ("thermal grid", f"{spec.shape[1]} × {spec.shape[0]} cells of {spec.cell_mm:.2f} mm"),
        ("machine", f"{m.name}, cut {plan.material.cut_power_w:g} W, "
                    f"fold {plan.material.fold_power_w:g} W"),
    ]  # fmt: skip
    head = f"# {plan.net.name}: {job_label(job_id)}" + (" (dry run, beam off)" if dry_run else "")
    table = "\n".join(f"| {k} | {v} |" for k, v in rows)
    return (
        f"{head}\n\nstarted {started_utc} UTC, planned {plan.created}\n\n"
        f"| | |\n|---|---|\n{table}\n\n"
        "Heat maps: °C on one fixed scale, ambient to the hard limit (bar at the right); "
        "the difference map is measured − predicted. Hover a map to read °C "
        '(rerun calls a depth image\'s value "Depth": here it is the temperature).\n'
    )


def blueprint(plan: Plan, grid: ThermalGridSpec) -> rrb.Blueprint:
    """The layout of a run recording (live or from the file) of ``plan`` whose maps are on
    ``grid`` (the plan's own, or a replay's finer cells)."""
    x0, y0, w, h = _extent(grid)
    lo, hi = heat_range(plan)
    d_lo, d_hi = difference_range(plan)
    margin = 0.08 * max(w, h)
    bar_right = x0 + w * (1 + _BAR_GAP + _BAR_WIDTH + 2 * _LABEL_OFFSET)  # room for the labels
    # in the views' space, which is the sheet's mirrored about y (log_sheet_frame)
    sheet_bounds = rrb.VisualBounds2D(
        x_range=[x0 - margin, bar_right], y_range=[-(y0 + h + margin), -(y0 - margin)]
    )

    def heat_map(name: str, image: str, scale: str) -> rrb.Spatial2DView:
        return rrb.Spatial2DView(
            name=name,
            origin="/",
            contents=[f"/{image}", f"/{OUTLINE}", f"/{scale}/**"],
            visual_bounds=sheet_bounds,
        )

    start, now = (
        rrb.TimeRangeBoundary.infinite(),
        rrb.TimeRangeBoundary.cursor_relative(seconds=0.0),
    )
    every_pass_so_far = rrb.VisibleTimeRange("fab_time", start=start, end=now)
    whole_job_so_far = rr.encodings.TimeRange(start=start, end=now)
    return rrb.Blueprint(
        rrb.Vertical(
            rrb.Horizontal(
                rrb.TimeSeriesView(
                    name="Sheet maximum (°C): predicted, measured, T_u, T_l, hard limit",
                    origin="/temperature",
                    axis_y=rrb.ScalarAxis(range=[lo - 5.0, hi + 0.1 * (hi - lo)]),
                    # the whole job up to the cursor (rerun's default is a window around it)
                    axis_x=rrb.TimeAxis(view_range=whole_job_so_far),
                    plot_legend=rrb.PlotLegend(corner="LeftTop", visible=True),
                ),
                rrb.TextDocumentView(name="Plan", origin=f"/{SUMMARY}"),
                column_shares=[2.2, 1],
            ),
            rrb.Horizontal(
                heat_map(f"Predicted (°C, {lo:g} … {hi:g})", PREDICTED, HEAT_SCALE),
                heat_map(f"Measured (°C, {lo:g} … {hi:g})", MEASURED, HEAT_SCALE),
                heat_map(
                    f"Measured − predicted (°C, {d_lo:+g} … {d_hi:+g})",
                    DIFFERENCE,
                    DIFFERENCE_SCALE,
                ),
            ),
            rrb.Horizontal(
                rrb.Spatial2DView(name=f"Camera (°C, {lo:g} … {hi:g})", origin="/camera"),
                rrb.Spatial2DView(
                    name="Laser path so far (cut red, fold green) over the net",
                    origin="/",
                    contents=[f"/{OUTLINE}", f"/{CREASES}", "/laser/**"],
                    time_ranges=[every_pass_so_far],
                    visual_bounds=sheet_bounds,
                ),
                rrb.Spatial3DView(name="Folded so far (angles reached)", origin=f"/{FOLDED}"),
                rrb.TextLogView(name="Events", origin="/events"),
                column_shares=[1, 1, 1, 1.4],
            ),
            row_shares=[2, 2.2, 1.8],
        ),
        # the newest data: live, the moment now; from a finished file, its end (rerun would
        # otherwise start a file paused or playing from its first second)
        rrb.TimePanel(state="collapsed", timeline="fab_time", play_state="following"),
        collapse_panels=True,
    )


def threshold_styles(plan: Plan) -> list[tuple[str, Any]]:
    """The three threshold series, named with their values, styled apart from the maxima."""
    m = plan.machine
    return [
        ("temperature/threshold/upper", rr.SeriesLines(colors=[(230, 60, 40)], names=[f"T_u {m.t_upper_c:g} °C"], widths=[1.5])),
        ("temperature/threshold/lower", rr.SeriesLines(colors=[(240, 170, 40)], names=[f"T_l {m.t_lower_c:g} °C"], widths=[1.0])),
        ("temperature/threshold/limit", rr.SeriesLines(colors=[(150, 20, 20)], names=[f"hard limit {m.t_limit_c:g} °C"], widths=[2.0])),
    ]  # fmt: skip

"""Figures and the self-contained HTML page of a post-run review (matplotlib, Agg backend).

Three panels: the sheet maximum over time (predicted, measured, the plan's own prediction,
T_u / T_l / the hard limit, passes and faults marked), the residual map measured − predicted at
the hottest moment over the net outline, and the per-crease peaks. The HTML page embeds the
same figure as a base64 PNG, so it is one file that can be mailed or archived with the part.
"""

from __future__ import annotations

import base64
import html
import io
from pathlib import Path
from typing import Any

import matplotlib

matplotlib.use("Agg")

import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from matplotlib.figure import Figure  # noqa: E402

from .review import Review  # noqa: E402
from .rrd_read import Recording  # noqa: E402

_PRED, _MEAS, _PLAN = "#3c78dc", "#dc5a28", "#888888"
_CUT, _FOLD = "#e63c28", "#28b450"


def figure(rec: Recording, rev: Review) -> Figure:
    """The review figure (three panels) for ``rec`` and its review ``rev``."""
    fig = plt.figure(figsize=(13, 8.5), layout="constrained")
    grid = fig.add_gridspec(2, 2, height_ratios=[1.1, 1])
    _timeline(fig.add_subplot(grid[0, :]), rec, rev)
    _residual_map(fig, fig.add_subplot(grid[1, 0]), rec, rev)
    _crease_peaks(fig.add_subplot(grid[1, 1]), rev)
    state = rev.final_state or "not closed"
    fig.suptitle(f"laserfold run {rev.job_id}: {state}" + (" (dry run)" if rev.dry_run else ""))
    return fig


def _timeline(ax: Any, rec: Recording, rev: Review) -> None:
    # one collection per kind: a job has thousands of passes, an artist each would be slow
    threshold = 0.5 * (rec.plan.material.cut_power_w + rec.plan.material.fold_power_w)
    for is_cut, color in ((True, _CUT), (False, _FOLD)):
        times = [p.t for p in rec.passes if (p.power_w >= threshold) == is_cut]
        if times:
            ax.vlines(
                times, 0, 1, transform=ax.get_xaxis_transform(), color=color, alpha=0.25, lw=0.6
            )
    plan_t = [rev.first_start_s + c.start_s + c.duration_s for c in rec.plan.commands]
    plan_v = [c.predicted_max_c for c in rec.plan.commands]
    ax.plot(plan_t, plan_v, color=_PLAN, lw=0.8, ls=":", label="plan (own timeline)")
    if len(rec.predicted_max):
        ax.plot(
            rec.predicted_max.t, rec.predicted_max.value, color=_PRED, lw=1.0, label="predicted"
        )
    if len(rec.measured_max):
        ax.plot(rec.measured_max.t, rec.measured_max.value, color=_MEAS, lw=1.0, label="measured")
    for value, name, style in (
        (rev.t_upper_c, "T_u", "--"),
        (rev.t_lower_c, "T_l", ":"),
        (rev.t_limit_c, "limit", "-"),
    ):
        ax.axhline(value, color="k", ls=style, lw=0.8)
        ax.annotate(
            name,
            (0.995, value),
            xycoords=("axes fraction", "data"),
            fontsize=8,
            va="top",
            ha="right",
        )
    for f in rev.faults:
        ax.plot([f["t"]], [rev.t_limit_c], marker="x", color="crimson", ms=10, mew=2)
    for h in rev.holds:
        ax.axvline(h["t"], color="purple", ls="--", lw=1.0)
    ax.set_xlabel("fabrication time (s)")
    ax.set_ylabel("sheet maximum (°C)")
    ax.set_title("Maximum temperature (passes: cut red, fold green; × fault, dashed purple hold)")
    ax.legend(loc="upper left", fontsize=8)
    ax.grid(alpha=0.3)


def _residual_map(fig: Figure, ax: Any, rec: Recording, rev: Review) -> None:
    spec = rec.grid
    ny, nx = spec.shape
    x0, y0 = spec.origin_mm
    extent = (x0, x0 + nx * spec.cell_mm, y0, y0 + ny * spec.cell_mm)
    hot = rev.hottest
    if hot is not None and hot.residual is not None and np.isfinite(hot.residual).any():
        bound = float(np.nanmax(np.abs(hot.residual))) or 1.0
        img = ax.imshow(
            hot.residual, origin="lower", extent=extent, cmap="RdBu_r", vmin=-bound, vmax=bound
        )
        fig.colorbar(img, ax=ax, label="measured − predicted (°C)")
        ax.set_title(f"Residual at the hottest moment, t = {hot.t:.1f} s")
    elif hot is not None and hot.predicted is not None:
        img = ax.imshow(hot.predicted, origin="lower", extent=extent, cmap="inferno")
        fig.colorbar(img, ax=ax, label="predicted (°C)")
        ax.set_title(f"Predicted at the hottest moment, t = {hot.t:.1f} s (nothing measured)")
    else:
        ax.set_title("No temperature grids recorded")
    for face in rec.plan.net.faces:
        poly = np.asarray([*face.polygon, face.polygon[0]])
        ax.plot(poly[:, 0], poly[:, 1], color="k", lw=0.6)
    ax.set_xlabel("x (mm)")
    ax.set_ylabel("y (mm)")
    ax.set_aspect("equal")


def _crease_peaks(ax: Any, rev: Review) -> None:
    rows = rev.per_crease
    if not rows:
        ax.set_title("No creases in the plan")
        return
    ids = np.arange(len(rows))
    width = 0.28

    def values(key: str) -> np.ndarray:
        return np.array([np.nan if getattr(r, key) is None else getattr(r, key) for r in rows])

    ax.bar(ids - width, values("planned_peak_c"), width, color=_PLAN, label="plan")
    ax.bar(ids, values("predicted_peak_c"), width, color=_PRED, label="predicted")
    ax.bar(ids + width, values("measured_peak_c"), width, color=_MEAS, label="measured")
    ax.axhline(rev.t_upper_c, color="k", ls="--", lw=0.8)
    step = max(1, len(rows) // 20)
    ax.set_xticks(ids[::step], [str(r.id) for r in rows][::step])
    ax.set_xlabel("crease")
    ax.set_ylabel("peak while its passes ran (°C)")
    ax.set_title("Per-crease peaks")
    ax.legend(fontsize=8)


def save_png(rec: Recording, rev: Review, path: str | Path) -> None:
    fig = figure(rec, rev)
    fig.savefig(path, dpi=110)
    plt.close(fig)


def _png_base64(rec: Recording, rev: Review) -> str:
    buf = io.BytesIO()
    fig = figure(rec, rev)
    fig.savefig(buf, format="png", dpi=100)
    plt.close(fig)
    return base64.b64encode(buf.getvalue()).decode("ascii")


def _fmt(value: Any) -> str:
    if value is None:
        return "—"
    if isinstance(value, float):
        return f"{value:.2f}"
    return str(value)


SUMMARY_ROWS = (
    ("planned_time_s", "planned time (s)"),
    ("actual_time_s", "actual time (s)"),
    ("planned_peak_c", "plan's peak (°C)"),
    ("predicted_peak_c", "predicted peak (°C)"),
    ("measured_peak_c", "measured peak (°C)"),
    ("predicted_avg_max_c", "predicted time-averaged maximum (°C)"),
    ("measured_avg_max_c", "measured time-averaged maximum (°C)"),
    ("rmse_max_c", "RMSE of the maximum (°C)"),
    ("bias_max_c", "bias of the maximum, measured − predicted (°C)"),
    ("rmse_max_between_passes_c", "RMSE of the maximum between passes (°C)"),
    ("rmse_field_c", "RMSE over the sheet (°C)"),
    ("seconds_above_t_upper", "time above T_u (s)"),
    ("commands_run", "commands run"),
    ("commands_total", "commands planned"),
)


def summary_lines(rev: Review) -> list[str]:
    """The human-readable summary printed by ``laserfold review`` without ``--json``."""
    data = rev.to_json()
    lines = [f"{label}: {_fmt(data[key])}" for key, label in SUMMARY_ROWS]
    lines.append(f"final state: {rev.final_state or 'not closed'} {rev.final_reason}".rstrip())
    if rev.stopped_at:
        lines.append(f"stopped at: {rev.stopped_at}")
    lines += [f"fault at {f['t']:.1f} s: {f['text']}" for f in rev.faults]
    lines += [f"hold at {h['t']:.1f} s: {h['text']}" for h in rev.holds]
    lines += [f"problem: {p}" for p in rev.problems]
    return lines


def write_html(rec: Recording, rev: Review, path: str | Path) -> None:
    """One self-contained page: the figure, the summary table, per-crease/cut tables, events."""
    data = rev.to_json()
    esc = html.escape

    def table(rows: list[Any], title: str) -> str:
        if not rows:
            return ""
        head = "".join(f"<th>{esc(k)}</th>" for k in rows[0])
        body = "".join(
            "<tr>" + "".join(f"<td>{esc(_fmt(v))}</td>" for v in row.values()) + "</tr>"
            for row in rows
        )
        return f"<h2>{esc(title)}</h2><table><tr>{head}</tr>{body}</table>"

    summary = "".join(
        f"<tr><th>{esc(label)}</th><td>{esc(_fmt(data[key]))}</td></tr>"
        for key, label in SUMMARY_ROWS
    )
    state = esc(f"{rev.final_state or 'not closed'} {rev.final_reason}")
    problems = "".join(f"<li>{esc(p)}</li>" for p in rev.problems)
    page = f"""<!DOCTYPE html>
<html lang="en"><head><meta charset="utf-8"><title>laserfold review {esc(rev.job_id)}</title>
<style>body{{font-family:sans-serif;margin:2em;max-width:1300px}}table{{border-collapse:collapse;margin-bottom:1em}}
td,th{{border:1px solid #ccc;padding:2px 8px;text-align:left}}img{{max-width:100%}}</style></head>
<body><h1>laserfold run {esc(rev.job_id)}{" (dry run)" if rev.dry_run else ""}</h1>
<p>Final state: <b>{state}</b>. Recording: {esc(str(rec.path))}.</p>
{f"<ul>{problems}</ul>" if problems else ""}
<img alt="review figure" src="data:image/png;base64,{_png_base64(rec, rev)}">
<h2>Summary</h2><table>{summary}</table>
{table(data["faults"], "Faults")}{table(data["holds"], "Holds")}
{table(data["per_crease"], "Per crease")}{table(data["per_cut"], "Per cut")}
</body></html>
"""
    Path(path).write_text(page)

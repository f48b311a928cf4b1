"""Figures and the self-contained HTML page of a post-run review (matplotlib, Agg backend).

Written to be read at 200 creases. Three panels:

- the sheet maximum over time: predicted and measured as the curves they are, the plan's own
  prediction drawn at the times its commands *actually* ran (so it covers the run, delays
  and streaming included), T_u / T_l / the hard limit labelled inside the axes, the passes as
  two thin rows of ticks along the bottom (cuts, folds) instead of shading over the curves,
  faults and holds marked;
- the residual map measured − predicted at the hottest moment over the net outline;
- the creases ranked by their peak: one line each for plan, predicted and measured, sorted,
  with T_u, and the hottest few named (every crease, readable at any count).

The title names the model, the job, the date and the final state. The HTML page embeds the
same figure as a base64 PNG, so it is one file that can be mailed or archived with the part;
its tables have headers in words with units, the per-crease table lists the hottest
:data:`TOP_CREASES` and summarises the rest.
"""

from __future__ import annotations

import base64
import html
import io
from dataclasses import asdict
from pathlib import Path
from typing import Any

import matplotlib

matplotlib.use("Agg")

import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from matplotlib.figure import Figure  # noqa: E402
from matplotlib.ticker import MaxNLocator  # noqa: E402

from .jobs import job_label  # noqa: E402
from .review import PartPeak, Review, executed  # noqa: E402
from .rrd_read import Recording  # noqa: E402

_PRED, _MEAS, _PLAN = "#3c78dc", "#dc5a28", "#888888"
_CUT, _FOLD = "#e63c28", "#28b450"
#: creases (cuts) listed in the HTML tables, hottest first; the rest in one sentence
TOP_PARTS = 15
_NAMED_IN_FIGURE = 5


def title(rec: Recording, rev: Review) -> str:
    """Model, job, date and final state: what a figure or page is about, in one line."""
    state = rev.final_state or "not closed"
    date = rec.started_utc.replace("T", " ").replace("+00:00", " UTC") or "date unknown"
    dry = " (dry run, beam off)" if rev.dry_run else ""
    return f"{rec.plan.net.name}: {job_label(rev.job_id)}, {date}, {state}{dry}"


def figure(rec: Recording, rev: Review) -> Figure:
    """The review figure (three panels) for ``rec`` and its review ``rev``."""
    fig = plt.figure(figsize=(13, 8.5), layout="constrained")
    grid = fig.add_gridspec(2, 2, height_ratios=[1.1, 1])
    _timeline(fig.add_subplot(grid[0, :]), rec, rev)
    _residual_map(fig, fig.add_subplot(grid[1, 0]), rec, rev)
    _crease_peaks(fig.add_subplot(grid[1, 1]), rev)
    fig.suptitle(title(rec, rev), fontsize=13)
    return fig


def plan_on_actual_times(rec: Recording) -> tuple[np.ndarray, np.ndarray]:
    """The plan's ``predicted_max_c`` of every command that ran, at the moment it actually
    ended: the plan's prediction on the run's own timeline."""
    commands, _, ends = executed(rec)
    if not commands:
        return np.zeros(0), np.zeros(0)
    return ends, np.array([c.predicted_max_c for c in commands])


def _timeline(ax: Any, rec: Recording, rev: Review) -> None:
    plan_t, plan_v = plan_on_actual_times(rec)
    if len(plan_t):
        ax.plot(
            plan_t,
            plan_v,
            color=_PLAN,
            lw=0.9,
            ls=":",
            label="plan's prediction (at the actual times)",
        )
    if len(rec.predicted_max):
        ax.plot(
            rec.predicted_max.t,
            rec.predicted_max.value,
            color=_PRED,
            lw=1.1,
            label="predicted (twin)",
        )
    if len(rec.measured_max):
        ax.plot(
            rec.measured_max.t,
            rec.measured_max.value,
            color=_MEAS,
            lw=1.1,
            label="measured (camera)",
        )
    for value, name, style in (
        (rev.t_limit_c, "hard limit", "-"),
        (rev.t_upper_c, "T_u", "--"),
        (rev.t_lower_c, "T_l", ":"),
    ):
        ax.axhline(value, color="k", ls=style, lw=0.8)
        ax.annotate(
            f"{name} {value:g} °C", (0.005, value), xycoords=("axes fraction", "data"),
            xytext=(0, 2), textcoords="offset points", fontsize=8, va="bottom", ha="left",
            bbox={"boxstyle": "square,pad=0.1", "fc": "white", "ec": "none", "alpha": 0.8},
        )  # fmt: skip
    # the passes as two thin rows of ticks along the bottom, not shading over the curves
    threshold = 0.5 * (rec.plan.material.cut_power_w + rec.plan.material.fold_power_w)
    rows = ((True, _CUT, "cuts", 0.045), (False, _FOLD, "folds", 0.0))
    for is_cut, color, label, bottom in rows:
        times = [p.t for p in rec.passes if (p.power_w >= threshold) == is_cut]
        if times:
            ax.vlines(times, bottom, bottom + 0.04, transform=ax.get_xaxis_transform(),
                      color=color, lw=0.6)  # fmt: skip
        ax.annotate(label, (1.0, bottom + 0.02), xycoords="axes fraction", xytext=(3, 0),
                    textcoords="offset points", fontsize=8, va="center", color=color)  # fmt: skip
    for f in rev.faults:
        ax.plot([f["t"]], [rev.t_limit_c], marker="x", color="crimson", ms=10, mew=2)
    for h in rev.holds:
        ax.axvline(h["t"], color="purple", ls="--", lw=1.0)
    if rev.faults:
        ax.plot([], [], marker="x", color="crimson", ls="none", label="fault")
    if rev.holds:
        ax.plot([], [], color="purple", ls="--", label="hold")
    low = min([rec.plan.material.ambient_c, *plan_v] or [0.0])
    ax.set_ylim(low - 0.12 * (rev.t_limit_c - low), rev.t_limit_c + 0.08 * (rev.t_limit_c - low))
    ax.set_xlabel("fabrication time (s, from the job's start)")
    ax.set_ylabel("sheet maximum (°C)")
    # the legend above the axes: inside, it hides the late curves and the faults at the limit
    ax.legend(loc="lower left", bbox_to_anchor=(0.0, 1.0), fontsize=8, ncol=5, frameon=False)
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
    order = ranked(rows)
    rank = np.arange(1, len(order) + 1)

    def values(key: str) -> np.ndarray:
        return np.array([np.nan if getattr(r, key) is None else getattr(r, key) for r in order])

    for key, color, label, style in (
        ("planned_peak_c", _PLAN, "plan", ":"),
        ("predicted_peak_c", _PRED, "predicted", "-"),
        ("measured_peak_c", _MEAS, "measured", "-"),
    ):
        v = values(key)
        if np.isfinite(v).any():
            ax.plot(rank, v, color=color, lw=1.1, ls=style, marker="." if len(rank) < 40 else None,
                    label=label)  # fmt: skip
    ax.axhline(rev.t_upper_c, color="k", ls="--", lw=0.8)
    ax.annotate(f"T_u {rev.t_upper_c:g} °C", (0.99, rev.t_upper_c), xycoords=("axes fraction", "data"),
                xytext=(0, 2), textcoords="offset points", fontsize=8, ha="right", va="bottom")  # fmt: skip
    key = _rank_key(rows)
    for i, r in enumerate(order[:_NAMED_IN_FIGURE]):
        value = getattr(r, key)
        if value is None:  # ranked last: no crease after it has the figure either
            break
        ax.annotate(f"crease {r.id}", (i + 1, value), xytext=(40 + 6 * i, 6 - 11 * i),
                    textcoords="offset points", fontsize=7,
                    arrowprops={"arrowstyle": "-", "lw": 0.5, "color": "0.4"})  # fmt: skip
    ax.set_xlim(0.5, len(order) + 0.5)
    ax.xaxis.set_major_locator(MaxNLocator(integer=True))
    ax.set_xlabel(f"creases ranked by {key.split('_')[0]} peak (1 = hottest of {len(order)})")
    ax.set_ylabel("peak while its passes ran (°C)")
    ax.set_title("Per-crease peaks, hottest first", fontsize=11)
    ax.legend(fontsize=8, loc="lower left")
    ax.grid(alpha=0.3)


def _rank_key(parts: list[PartPeak]) -> str:
    """Rank by what was measured when there is a measurement, else by the twin's figure."""
    for key in ("measured_peak_c", "predicted_peak_c"):
        if any(getattr(r, key) is not None for r in parts):
            return key
    return "planned_peak_c"


def ranked(parts: list[PartPeak]) -> list[PartPeak]:
    """Creases (or cuts) hottest first, by measured peak, else predicted, else planned; those
    without that figure (not run) last."""
    key = _rank_key(parts)
    return sorted(parts, key=lambda r: (getattr(r, key) is None, -(getattr(r, key) or 0.0), r.id))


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
        return "none recorded"
    if isinstance(value, float):
        return f"{value:.2f}"
    return str(value)


#: the HTML tables' columns: key -> header in words with units
PART_COLUMNS = {
    "id": "id",
    "passes_planned": "passes planned",
    "passes_run": "passes run",
    "planned_peak_c": "plan's peak (°C)",
    "predicted_peak_c": "predicted peak (°C)",
    "measured_peak_c": "measured peak (°C)",
}
EVENT_COLUMNS = {"t": "time (s)", "command": "command", "level": "level", "text": "what happened"}


SUMMARY_ROWS = (
    ("planned_time_s", "planned time (s)"),
    ("actual_time_s", "actual time (s)"),
    ("planned_peak_c", "plan's peak (°C)"),
    ("predicted_peak_c", "predicted peak (°C)"),
    ("peak_part_c", "predicted peak of the part, what T_u bounds (°C)"),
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


def _rest_summary(rest: list[dict[str, Any]], key: str, noun: str) -> str:
    """One sentence on the creases (cuts) a table leaves out: their range and median peak."""
    values = np.array([r[key] for r in rest if r[key] is not None], dtype=float)
    what = key.split("_")[0]
    if not len(values):
        return f"The other {len(rest)} {noun}s have no {what} peak."
    return (
        f"The other {len(rest)} {noun}s: {what} peak {values.min():.1f} … {values.max():.1f} °C, "
        f"median {np.median(values):.1f} °C."
    )


def write_html(rec: Recording, rev: Review, path: str | Path) -> None:
    """One self-contained page: the figure, the summary table, per-crease/cut tables, events."""
    data = rev.to_json()
    esc = html.escape

    def table(
        rows: list[dict[str, Any]], columns: dict[str, str], heading: str, note: str = ""
    ) -> str:
        if not rows:
            return ""
        # a column nobody has a value in (no camera: nothing measured) says so once, above
        shown = [k for k in columns if any(r.get(k) is not None for r in rows)]
        head = "".join(f"<th>{esc(columns[k])}</th>" for k in shown)
        body = "".join(
            "<tr>" + "".join(f"<td>{esc(_fmt(r.get(k)))}</td>" for k in shown) + "</tr>"
            for r in rows
        )
        extra = f"<p>{esc(note)}</p>" if note else ""
        return f"<h2>{esc(heading)}</h2><table><tr>{head}</tr>{body}</table>{extra}"

    def top_table(parts: list[PartPeak], noun: str) -> str:
        rows = [asdict(r) for r in ranked(parts)]
        top, rest = rows[:TOP_PARTS], rows[TOP_PARTS:]
        heading = (
            f"The {len(top)} hottest of {len(rows)} {noun}s" if rest else f"{noun.capitalize()}s"
        )
        note = _rest_summary(rest, _rank_key(parts), noun) if rest else ""
        return table(top, PART_COLUMNS | {"id": noun}, heading, note)

    summary = "".join(
        f"<tr><th>{esc(label)}</th><td>{esc(_fmt(data[key]))}</td></tr>"
        for key, label in SUMMARY_ROWS
    )
    reason = f" ({rev.final_reason})" if rev.final_reason else ""
    state = esc(f"{rev.final_state or 'not closed'}{reason}")
    problems = "".join(f"<li>{esc(p)}</li>" for p in rev.problems)
    page = f"""<!DOCTYPE html>
<html lang="en"><head><meta charset="utf-8"><title>{esc(title(rec, rev))}</title>
<style>body{{font-family:sans-serif;margin:2em;max-width:1300px}}table{{border-collapse:collapse;margin-bottom:1em}}
td,th{{border:1px solid #ccc;padding:2px 8px;text-align:left}}img{{max-width:100%}}</style></head>
<body><h1>{esc(title(rec, rev))}</h1>
<p>Final state: <b>{state}</b>. Recording: {esc(str(rec.path))}.</p>
{f"<ul>{problems}</ul>" if problems else ""}
<img alt="review figure" src="data:image/png;base64,{_png_base64(rec, rev)}">
<h2>Summary</h2><table>{summary}</table>
{table(data["faults"], EVENT_COLUMNS, "Faults")}{table(data["holds"], EVENT_COLUMNS, "Holds")}
{top_table(rev.per_crease, "crease")}{top_table(rev.per_cut, "cut")}
</body></html>
"""
    Path(path).write_text(page)

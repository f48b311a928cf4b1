"""Commands ``laserfold review`` (post-run thermal review) and ``laserfold calibrate``."""

from __future__ import annotations

from pathlib import Path

import typer

from laserfold.planner.errors import InputError

from .cli_common import JsonOption, command, emit


def _output(path: Path | None, what: str) -> Path | None:
    """Check an output path before any work, so a typo fails fast with exit 2."""
    if path is not None and not path.parent.is_dir():
        raise InputError(f"{path}: cannot write the {what}, directory {path.parent} does not exist")
    return path


@command("review")
def review_command(
    rrd: Path = typer.Argument(..., help="The run recording (.rrd) of a job."),
    plot: Path | None = typer.Option(None, "--plot", help="Write the review figure (PNG)."),
    html: Path | None = typer.Option(None, "--html", help="Write a self-contained HTML report."),
    as_json: bool = JsonOption,
) -> None:
    """Post-run thermal review: planned vs actual, predicted vs measured, per crease, faults."""
    from .review import review
    from .rrd_read import read_recording

    plot, html = _output(plot, "plot"), _output(html, "HTML report")
    rec = read_recording(rrd)
    rev = review(rec)
    written = [str(p) for p in (plot, html) if p is not None]
    if as_json and not written:
        # the report module imports matplotlib (seconds on a busy machine): only when drawn
        emit(rev.to_json() | {"written": written}, as_json)
        return
    from . import review_report

    if plot is not None:
        review_report.save_png(rec, rev, plot)
    if html is not None:
        review_report.write_html(rec, rev, html)
    lines = review_report.summary_lines(rev) + ([f"wrote {', '.join(written)}"] if written else [])
    emit(rev.to_json() | {"written": written}, as_json, "\n".join(lines))


@command("calibrate")
def calibrate_command(
    rrd: list[Path] = typer.Argument(..., help="Run recordings (.rrd) with camera measurements."),
    output: Path = typer.Option(
        ..., "-o", "--output", help="Write the fitted material profile (TOML)."
    ),
    fit: str = typer.Option(
        "absorptivity,convection_w_m2k,conductivity_w_mk",
        "--fit",
        help="Comma-separated parameters to fit: absorptivity, convection_w_m2k, "
        "conductivity_w_mk, heat_source_sigma_mm.",
    ),
    max_frames: int = typer.Option(240, "--max-frames", min=3, help="Measured grids used per run."),
    model_cell_mm: float = typer.Option(
        0.7,
        "--model-cell-mm",
        help="Largest cell (mm) of the model replay: the plan's grid is refined to it.",
    ),
    as_json: bool = JsonOption,
) -> None:
    """Fit the thermal model to logged runs and write a material profile for ``plan --material``."""
    from .calibrate import calibrate, write_material
    from .rrd_read import read_recording

    _output(output, "material profile")
    names = [n.strip() for n in fit.split(",") if n.strip()]
    recordings = [read_recording(path) for path in rrd]
    result = calibrate(recordings, names, max_frames, model_cell_mm)
    write_material(result, output)
    data = result.to_json() | {"output": str(output)}
    lines = [
        f"{k}: {result.initial[k]:.4g} -> {v:.4g} ± {result.std_errors[k]:.2g} "
        f"(95 %: {result.intervals[k][0]:.4g} to {result.intervals[k][1]:.4g})"
        for k, v in result.fitted.items()
    ]
    lines.append(
        f"standard errors from {result.blocks} time blocks (the model on "
        f"{result.model_cell_mm:.3g} mm cells, seen through the camera's optics)"
    )
    lines.append(
        f"field RMSE: {result.rmse_before_c:.2f} °C before, {result.rmse_after_c:.2f} °C after"
    )
    lines.append(f"wrote {output}")
    emit(data, as_json, "\n".join(lines))

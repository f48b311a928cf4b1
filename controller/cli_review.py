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
    from . import review_report
    from .review import review
    from .rrd_read import read_recording

    plot, html = _output(plot, "plot"), _output(html, "HTML report")
    rec = read_recording(rrd)
    rev = review(rec)
    if plot is not None:
        review_report.save_png(rec, rev, plot)
    if html is not None:
        review_report.write_html(rec, rev, html)
    emit(rev.to_json(), as_json, "\n".join(review_report.summary_lines(rev)))

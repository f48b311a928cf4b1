"""Post-run review: metrics on recordings with known temperatures, faults, crashes, the CLI."""

from __future__ import annotations

import json
import subprocess
import sys
import textwrap
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest
import typer
from runlog_support import two_face_plan, write_synthetic_run
from typer.testing import CliRunner

import laserfold.controller.cli_review  # noqa: F401  (registers review and calibrate)
from laserfold.controller.cli_common import app
from laserfold.controller.review import (
    _peak_of_passes,
    max_residuals,
    review,
    seconds_above,
    time_average,
)
from laserfold.controller.rrd_read import Series, read_recording

#: the ``laserfold`` commands registered so far, as a group even when only ours are imported
#: (typer runs a lone command without its name); the commands are the app's own, wrapped ones
CLI = typer.Typer()
CLI.registered_commands = app.registered_commands
CLI.callback()(lambda: None)


def _series(t: list[float], v: list[float], c: list[int] | None = None) -> Series:
    cmd = np.asarray(c if c is not None else [0] * len(t), dtype=np.int64)
    return Series(np.asarray(t, float), cmd, np.asarray(v, float))


def test_time_average_and_seconds_above_by_hand() -> None:
    s = _series([0, 1, 2, 4], [20, 40, 20, 20])
    assert time_average(s) == pytest.approx((30 + 30 + 40) / 4)
    # above 30 only the sample at t=1, held until t=2; the last sample holds to end_s
    assert seconds_above(s, 30.0, end_s=5.0) == pytest.approx(1.0)
    assert seconds_above(_series([0, 1], [50, 50]), 30.0, end_s=3.0) == pytest.approx(3.0)


def test_a_pass_shorter_than_the_sampling_interval_gets_the_series_at_its_end() -> None:
    # samples 1 s apart (a simulated machine at time_scale=10); pass 3 ran from 0.3 to 0.5 s
    # between them, so no sample is tagged with it: its peak is the series at its end
    s = _series([0.0, 1.0, 2.0], [40.0, 60.0, 90.0], c=[2, 4, 5])
    assert _peak_of_passes(s, {3}, np.array([0.5])) == pytest.approx(50.0)
    # a tagged sample counts as well, and a pass end outside the samples is not extrapolated
    assert _peak_of_passes(s, {4, 3}, np.array([0.5])) == pytest.approx(60.0)
    assert _peak_of_passes(s, {7}, np.array([3.0])) is None


def test_saturated_measurements_are_left_out_of_the_residuals() -> None:
    pred = _series([0, 1, 2, 3], [100, 140, 160, 100])
    meas = _series([0.5, 1.5, 2.5, 5.0], [122, 150, 150, 99])  # t=5 outside the prediction
    _, res, saturated = max_residuals(pred, meas, saturation_c=150.0)
    np.testing.assert_allclose(res, [2.0])
    assert saturated == 2


def test_review_of_a_complete_run(tmp_path: Path) -> None:
    plan = two_face_plan(fold_passes=4)
    path = tmp_path / "run.rrd"
    write_synthetic_run(path, plan, measured_offset_c=2.0)
    rev = review(read_recording(path))
    assert rev.completed and rev.faults == [] and rev.stopped_at is None
    assert rev.planned_time_s == pytest.approx(plan.summary.fabrication_time_s)
    assert rev.actual_time_s == pytest.approx(plan.summary.fabrication_time_s)
    assert rev.predicted_peak_c == pytest.approx(75.0)  # ambient 25 + 50 K hot spot
    assert rev.measured_peak_c == pytest.approx(77.0)
    assert rev.bias_max_c == pytest.approx(2.0)
    assert rev.rmse_max_c == pytest.approx(2.0)
    assert rev.rmse_field_c == pytest.approx(2.0, abs=0.01)
    assert rev.seconds_above_t_upper == 0.0
    assert rev.commands_run == rev.commands_total == len(plan.commands)
    [crease] = rev.per_crease
    assert (crease.id, crease.passes_planned, crease.passes_run) == (0, 4, 4)
    assert crease.measured_peak_c == pytest.approx(77.0)
    assert crease.planned_peak_c == pytest.approx(73.0)
    assert [c.id for c in rev.per_cut] == list(range(6))
    assert rev.hottest is not None and rev.hottest.residual_mean_c == pytest.approx(2.0, abs=0.01)
    data = rev.to_json()
    json.dumps(data)  # plain JSON, no arrays
    for key in (
        "planned_time_s",
        "actual_time_s",
        "predicted_peak_c",
        "peak_part_c",
        "measured_peak_c",
        "rmse_max_c",
        "bias_max_c",
        "seconds_above_t_upper",
        "per_crease",
        "faults",
        "completed",
    ):
        assert key in data


def test_time_above_t_upper_is_counted(tmp_path: Path) -> None:
    plan = two_face_plan()
    plan.machine.t_lower_c = 50.0
    plan.machine.t_upper_c = 76.0  # measured peaks at 77 during every pass, predicted at 75
    path = tmp_path / "hot.rrd"
    write_synthetic_run(path, plan, measured_offset_c=2.0)
    rev = review(read_recording(path))
    assert rev.seconds_above_t_upper_predicted == 0.0
    passes_s = sum(c.duration_s for c in plan.commands if c.op != "delay")
    # every sample of a pass and the first ~0.25 s of each following delay are above 76 °C
    assert passes_s * 0.8 < rev.seconds_above_t_upper < passes_s + 4 * 0.5


def test_review_of_a_run_that_ended_in_a_fault(tmp_path: Path) -> None:
    plan = two_face_plan(fold_passes=4)
    path = tmp_path / "fault.rrd"
    write_synthetic_run(path, plan, stop_after=8)  # commands 6, 8 are folds
    rev = review(read_recording(path))
    assert not rev.completed
    assert (rev.final_state, rev.final_reason) == ("failed", "marker alarm 3")
    assert rev.stopped_at == {
        "command": 8,
        "t": pytest.approx(rev.actual_time_s),
        "op": "fold",
        "crease": 0,
    }
    assert [f["text"] for f in rev.faults] == ["ALARM:3 reset while in motion at command 8"]
    assert rev.per_crease[0].passes_run == 2
    assert rev.planned_time_to_stop_s == pytest.approx(
        plan.commands[8].start_s + plan.commands[8].duration_s
    )
    assert rev.actual_time_s < rev.planned_time_s


def test_review_of_a_crashed_run_says_it_was_never_closed(tmp_path: Path) -> None:
    """The writer process dies (os._exit) in the middle of the job."""
    path = tmp_path / "crash.rrd"
    script = textwrap.dedent(
        f"""
        import os, sys, time
        sys.path.insert(0, {str(Path(__file__).parent)!r})
        from runlog_support import two_face_plan, write_synthetic_run
        write_synthetic_run(__import__("pathlib").Path({str(path)!r}), two_face_plan(), stop_after=9, close=False)
        time.sleep(0.6)  # rerun's batcher writes every 0.2 s
        os._exit(3)
        """
    )
    assert subprocess.run([sys.executable, "-c", script], timeout=60).returncode == 3
    rev = review(read_recording(path))
    assert not rev.completed and rev.final_state is None
    assert rev.stopped_at is not None and rev.stopped_at["command"] == 9
    assert any("never closed" in p for p in rev.problems)
    assert [f["text"] for f in rev.faults] == ["ALARM:3 reset while in motion at command 9"]


def test_review_command_json_plot_html(tmp_path: Path) -> None:
    plan = two_face_plan()
    path = tmp_path / "run.rrd"
    write_synthetic_run(path, plan)
    png, page = tmp_path / "r.png", tmp_path / "r.html"
    result = CliRunner().invoke(
        CLI, ["review", str(path), "--json", "--plot", str(png), "--html", str(page)]
    )
    assert result.exit_code == 0, result.output
    data = json.loads(result.stdout)
    assert data["completed"] is True and data["bias_max_c"] == pytest.approx(2.0)
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and png.stat().st_size > 20_000
    text = page.read_text()
    assert "data:image/png;base64," in text and "<th>crease</th>" in text and "<script" not in text
    human = CliRunner().invoke(CLI, ["review", str(path)])
    assert human.exit_code == 0 and "RMSE of the maximum (°C): 2.00" in human.stdout


@pytest.mark.parametrize("content", [b"", b"not an rrd file at all"])
def test_review_command_bad_file_exit_2_one_line(tmp_path: Path, content: bytes) -> None:
    bad = tmp_path / "bad.rrd"
    bad.write_bytes(content)
    result = CliRunner().invoke(CLI, ["review", str(bad), "--json"])
    assert result.exit_code == 2
    assert result.stdout == ""
    assert len(result.stderr.strip().splitlines()) == 1 and "bad.rrd" in result.stderr
    assert "Traceback" not in result.stderr


def test_review_command_on_a_truncated_file_is_a_partial_review(tmp_path: Path) -> None:
    plan = two_face_plan()
    path = tmp_path / "run.rrd"
    write_synthetic_run(path, plan)
    cut = tmp_path / "cut.rrd"
    cut.write_bytes(path.read_bytes()[: path.stat().st_size // 2])
    result = CliRunner().invoke(CLI, ["review", str(cut), "--json"])
    assert result.exit_code == 0, result.stderr
    data = json.loads(result.stdout)
    assert any("cut off" in p for p in data["problems"])


def test_review_command_bad_output_directory(tmp_path: Path) -> None:
    path = tmp_path / "run.rrd"
    write_synthetic_run(path, two_face_plan())
    result = CliRunner().invoke(
        CLI, ["review", str(path), "--plot", str(tmp_path / "no" / "x.png")]
    )
    assert result.exit_code == 2 and "does not exist" in result.stderr


@pytest.mark.slow
def test_review_of_a_real_run_stopped_by_a_marker_alarm(tmp_path: Path) -> None:
    """The whole pipeline: plan, run on the simulated marker with an alarm injected at a line,
    review the recording the controller wrote."""
    exe = Path(sys.executable).with_name("laserfold")

    def laserfold(*args: str) -> subprocess.CompletedProcess:
        return subprocess.run(
            [str(exe), *args, "--json"], cwd=tmp_path, capture_output=True, text=True, timeout=600
        )

    # the 2x-finer check of the plan is not what this test is about (minutes when loaded)
    assert laserfold("plan", "open-cube", "-o", "plan.json", "--check-refine", "0").returncode == 0
    # the default 2 s silence bound took a starved simulator for a dead one on a loaded host
    # (the job failed "stopped answering" before line 60); 10 s only bounds a hang
    (tmp_path / "machine.toml").write_text("[marker]\nreply_timeout_s = 10.0\n")
    run = laserfold("run", "plan.json", "--marker", "sim://?time_scale=50&alarm_at=60",
                    "--machine", "machine.toml",
                    "--camera", "sim://", "--rrd", "run.rrd", "--state-dir", "state")  # fmt: skip
    assert run.returncode == 1, run.stderr  # a failure during work
    ran = json.loads(run.stdout)
    result = laserfold("review", "run.rrd")
    assert result.returncode == 0, result.stderr
    rev = json.loads(result.stdout)
    assert not rev["completed"] and rev["final_state"] == "failed"
    assert "ALARM:1" in rev["final_reason"]
    assert rev["commands_run"] == ran["executed"]
    # the last command done, or the one the alarm interrupted if its start was reported
    assert rev["stopped_at"]["command"] in (ran["executed"] - 1, ran["executed"])
    assert any("ALARM:1" in f["text"] for f in rev["faults"])
    assert rev["actual_time_s"] < rev["planned_time_s"]


def test_the_crease_plot_names_only_creases_with_the_ranked_figure() -> None:
    """A fast run's camera may see only two of the creases' passes: the plot ranks by the
    measured peak, names those two, and draws the rest without a name (it used to annotate a
    crease at y = None, and `laserfold demo` failed writing its review PNG)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from laserfold.controller.review import PartPeak
    from laserfold.controller.review_report import _crease_peaks

    rows = [PartPeak(k, 3, 3, 90.0 + k, 80.0 + k, 85.0 + k if k < 2 else None) for k in range(6)]
    fig, ax = plt.subplots()
    _crease_peaks(ax, SimpleNamespace(per_crease=rows, t_upper_c=100.0))
    fig.canvas.draw()  # the layout pass that met the None
    names = sorted(t.get_text() for t in ax.texts if t.get_text().startswith("crease"))
    plt.close(fig)
    assert names == ["crease 0", "crease 1"]

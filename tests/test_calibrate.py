"""Calibration: recover known perturbed parameters of the simulated world from a recording."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import typer
from runlog_support import two_face_plan, write_world_run
from typer.testing import CliRunner

import laserfold.controller.cli_review  # noqa: F401  (registers review and calibrate)
from laserfold.controller.calibrate import (
    calibrate,
    field_residuals,
    max_errors,
    prepare,
)
from laserfold.controller.cli_common import app
from laserfold.controller.rrd_read import read_recording
from laserfold.controller.runlog import RunLog
from laserfold.planner.profiles import Material, load_material
from laserfold.sim_hw.world import Perturbation

CLI = typer.Typer()
CLI.registered_commands = app.registered_commands
CLI.callback()(lambda: None)

TRUE = Perturbation(absorptivity_scale=1.25, convection_scale=0.7, conductivity_scale=1.3)


@pytest.fixture(scope="module")
def world_run(tmp_path_factory: pytest.TempPathFactory) -> Path:
    path = tmp_path_factory.mktemp("world") / "run.rrd"
    write_world_run(path, two_face_plan(fold_passes=4, final_delay_s=60.0), TRUE)
    return path


def test_calibration_recovers_the_world_parameters(world_run: Path) -> None:
    rec = read_recording(world_run)
    result = calibrate([rec], max_frames=60)
    base = rec.plan.material
    truth = {
        "absorptivity": base.absorptivity * 1.25,
        "convection_w_m2k": base.convection_w_m2k * 0.7,
        "conductivity_w_mk": base.conductivity_w_mk * 1.3,
    }
    # the model seen through the camera's optics on 0.5 mm cells: unbiased to well under 1 %
    # (it was 2 % low on absorptivity compared with the registered cells directly)
    # and the standard errors cover the error actually made: within 3 of them (the old
    # ones were 30 times too small); coverage over seeded runs is bench/calibration.py's
    for name, value in truth.items():
        assert result.fitted[name] == pytest.approx(value, rel=0.005), name
        assert abs(result.fitted[name] - value) < 3 * result.std_errors[name], name
        low, high = result.intervals[name]
        assert low < result.fitted[name] < high
    assert result.model_cell_mm == 0.5 and result.blocks == 12  # the 1 mm plan grid halved
    assert result.rmse_after_c < 0.5 * result.rmse_before_c
    assert result.material.absorptivity == result.fitted["absorptivity"]
    assert result.material.density_kg_m3 == base.density_kg_m3  # not fitted: unchanged
    # the errors are small next to the parameters the runs pin down
    assert all(result.std_errors[k] < 0.01 * v for k, v in result.fitted.items())


def test_a_parameter_left_out_biases_the_others(world_run: Path) -> None:
    """Why conductivity is fitted by default: the world's differs, and without it the two
    others absorb the difference and the fit is worse."""
    rec = read_recording(world_run)
    full = calibrate([rec], max_frames=60)
    partial = calibrate([rec], fit=("absorptivity", "convection_w_m2k"), max_frames=60)
    assert partial.rmse_after_c > 1.2 * full.rmse_after_c
    true_absorptivity = rec.plan.material.absorptivity * 1.25
    assert abs(partial.fitted["absorptivity"] / true_absorptivity - 1) > abs(
        full.fitted["absorptivity"] / true_absorptivity - 1
    )


def test_fitted_profile_predicts_another_run_better(world_run: Path, tmp_path: Path) -> None:
    """Fit on one run, check on a different one (other passes and delays) of the same world."""
    fitted = calibrate([read_recording(world_run)], max_frames=60)
    other = tmp_path / "other.rrd"
    write_world_run(
        other, two_face_plan(fold_passes=6, delay_s=2.5, final_delay_s=30.0), TRUE, seed=7
    )
    run = prepare(read_recording(other), max_frames=80)
    default_rmse = np.sqrt(np.mean(field_residuals([run], {}) ** 2))
    fitted_rmse = np.sqrt(np.mean(field_residuals([run], fitted.fitted) ** 2))
    assert fitted_rmse < 0.5 * default_rmse


def test_calibration_on_two_runs_at_once(world_run: Path, tmp_path: Path) -> None:
    other = tmp_path / "other.rrd"
    write_world_run(
        other, two_face_plan(fold_passes=3, delay_s=4.0, final_delay_s=20.0), TRUE, seed=3
    )
    result = calibrate([read_recording(world_run), read_recording(other)], max_frames=40)
    factors = result.to_json()["factors"]
    assert factors["absorptivity"] == pytest.approx(1.25, rel=0.05)
    assert factors["convection_w_m2k"] == pytest.approx(0.7, rel=0.05)
    assert factors["conductivity_w_mk"] == pytest.approx(1.3, rel=0.05)
    assert len(result.runs) == 2


def test_calibrate_command_writes_a_profile_plan_loads(world_run: Path, tmp_path: Path) -> None:
    out = tmp_path / "fitted.toml"
    result = CliRunner().invoke(
        CLI, ["calibrate", str(world_run), "-o", str(out), "--json", "--max-frames", "40"]
    )
    assert result.exit_code == 0, result.stderr
    data = json.loads(result.stdout)
    assert data["rmse_after_c"] < data["rmse_before_c"]
    material = load_material(out)
    assert material.absorptivity == pytest.approx(data["fitted"]["absorptivity"], rel=1e-6)
    assert material.convection_w_m2k == pytest.approx(data["fitted"]["convection_w_m2k"], rel=1e-6)
    assert out.read_text().startswith("# material profile fitted by `laserfold calibrate`")


def test_calibrate_command_bad_inputs(world_run: Path, tmp_path: Path) -> None:
    out = tmp_path / "m.toml"
    bad = CliRunner().invoke(CLI, ["calibrate", str(world_run), "-o", str(out), "--fit", "density"])
    assert bad.exit_code == 2 and "cannot fit density" in bad.stderr and not out.exists()
    nocam = tmp_path / "nocam.rrd"  # a run without a camera: predicted only
    plan = two_face_plan()
    with RunLog(nocam, job_id="nocam", plan=plan) as log:
        for cmd in plan.commands:
            log.set_time(cmd.start_s, cmd.index)
            log.event(f"start {cmd.index}")
            log.predicted(np.full(plan.thermal.shape, 30.0), 30.0)
    none = CliRunner().invoke(CLI, ["calibrate", str(nocam), "-o", str(out)])
    assert none.exit_code == 2 and "measured grids" in none.stderr and not out.exists()
    dry = tmp_path / "dry.rrd"
    with RunLog(dry, job_id="dry", plan=plan, dry_run=True) as log:
        log.set_time(0.0, 0)
        log.measured(np.full(plan.thermal.shape, 25.0), 25.0)
    refused = CliRunner().invoke(CLI, ["calibrate", str(dry), "-o", str(out)])
    assert refused.exit_code == 2 and "dry run" in refused.stderr
    missing = CliRunner().invoke(CLI, ["calibrate", str(tmp_path / "absent.rrd"), "-o", str(out)])
    assert missing.exit_code == 2 and "no such" in missing.stderr
    nodir = CliRunner().invoke(
        CLI, ["calibrate", str(world_run), "-o", str(tmp_path / "x" / "m.toml")]
    )
    assert nodir.exit_code == 2 and "does not exist" in nodir.stderr


def _laserfold(*args: str, cwd: Path) -> dict:
    """Run the real ``laserfold`` console script with ``--json``; its one JSON object."""
    exe = Path(sys.executable).with_name("laserfold")
    proc = subprocess.run(
        [str(exe), *args, "--json"], cwd=cwd, capture_output=True, text=True, timeout=600
    )
    assert proc.returncode == 0, f"laserfold {' '.join(args)}: {proc.stderr}"
    return json.loads(proc.stdout)


@pytest.mark.slow
@pytest.mark.timeout(900)  # two runs and a calibration on 0.67 mm cells: minutes when loaded
def test_end_to_end_on_the_simulated_machine(tmp_path: Path) -> None:
    """The issue's test: plan, run on the simulated marker and camera whose world has known
    perturbed parameters, calibrate from the recording, plan again with the fitted profile, run
    again: the parameters come back within 10 % and the fitted model predicts the second run
    better than the default one does."""
    world = "sim://?absorptivity_scale=1.25&convection_scale=0.7&conductivity_scale=1.3"
    marker = "sim://?time_scale=50"
    # 50× time: status polls, so the twin's placing of passes, are ~10 machine seconds apart;
    # a wide guard margin keeps that latency from pausing the job (the guard is not tested here)
    (tmp_path / "machine.toml").write_text("[guard]\nmargin_c = 80.0\n")
    machine = ("--machine", "machine.toml")
    # the plan's 2x-finer check is not under test here, and neither is the resolution rule: on
    # the old 1.33 mm plan cells the model is replayed on 0.67 mm (calibrate's MODEL_CELL_MM),
    # the configuration measured within 0.7 % of the truth; on the rule's 0.40 mm cells each of
    # the fit's replays costs ~20x more and the calibration alone outran its 600 s
    check = ("--check-refine", "0", "--grid", "50")
    _laserfold("plan", "open-cube", *machine, *check, "-o", "p0.json", cwd=tmp_path)
    _laserfold("run", "p0.json", *machine, "--marker", marker, "--camera", world,
               "--rrd", "r1.rrd", "--state-dir", "s1", cwd=tmp_path)  # fmt: skip
    fit = _laserfold("calibrate", "r1.rrd", "-o", "fitted.toml", cwd=tmp_path)
    # within 3 % through the real driver's timing (0.5-0.9 % measured with the world on
    # 0.49 mm cells; 0.74 mm at this time scale now, the model on 0.67 mm seen through the
    # camera's optics)
    assert fit["factors"]["absorptivity"] == pytest.approx(1.25, rel=0.03)
    assert fit["factors"]["convection_w_m2k"] == pytest.approx(0.7, rel=0.03)
    assert fit["factors"]["conductivity_w_mk"] == pytest.approx(1.3, rel=0.03)
    assert fit["rmse_after_c"] < fit["rmse_before_c"]

    _laserfold("plan", "open-cube", *machine, *check, "--material", "fitted.toml", "-o", "p1.json",
               cwd=tmp_path)  # fmt: skip
    # the simulated camera builds its world from the plan's material times the URL's scales:
    # the scales that keep the world's true parameters those of the first run
    fitted = load_material(tmp_path / "fitted.toml")
    default = Material()
    same_world = (
        f"sim://?absorptivity_scale={default.absorptivity * 1.25 / fitted.absorptivity:.6f}"
        f"&convection_scale={default.convection_w_m2k * 0.7 / fitted.convection_w_m2k:.6f}"
        f"&conductivity_scale={default.conductivity_w_mk * 1.3 / fitted.conductivity_w_mk:.6f}"
    )
    _laserfold("run", "p1.json", *machine, "--marker", marker, "--camera", same_world,
               "--rrd", "r2.rrd", "--state-dir", "s2", cwd=tmp_path)  # fmt: skip
    review = _laserfold("review", "r2.rrd", cwd=tmp_path)
    assert review["completed"] and review["measured_peak_c"] is not None
    # on the second run, the fitted profile predicts better than the default one
    run2 = prepare(read_recording(tmp_path / "r2.rrd"))
    as_default = {
        "absorptivity": default.absorptivity,
        "convection_w_m2k": default.convection_w_m2k,
        "conductivity_w_mk": default.conductivity_w_mk,
    }
    rmse_default = np.sqrt(np.mean(field_residuals([run2], as_default) ** 2))
    rmse_fitted = np.sqrt(np.mean(field_residuals([run2], {}) ** 2))
    assert rmse_fitted < 0.5 * rmse_default
    max_default, max_fitted = max_errors([run2], as_default), max_errors([run2], {})
    assert max_fitted[0] < max_default[0] and abs(max_fitted[1]) < abs(max_default[1])

"""Profiles: strict TOML, the fold calibration table and CSV, threshold rules."""

from pathlib import Path

import pytest

from laserfold.planner.errors import InputError
from laserfold.planner.profiles import (
    FoldCalibration,
    Machine,
    load_fold_calibration,
    load_machine,
    load_material,
)


def test_defaults_are_the_papers() -> None:
    m = load_material(None)
    assert (m.thickness_mm, m.conductivity_w_mk, m.density_kg_m3) == (0.1, 16.3, 8000.0)
    assert (m.specific_heat_j_kgk, m.convection_w_m2k, m.ambient_c) == (500.0, 10.0, 25.0)
    assert (m.cut_power_w, m.fold_power_w, m.fold_speed_mm_s) == (20.0, 2.0, 30.0)
    machine = load_machine(None)
    assert machine.t_lower_c < machine.t_upper_c < machine.t_limit_c < 150.0


def test_material_toml_with_csv_calibration(tmp_path: Path) -> None:
    (tmp_path / "cal.csv").write_text("# measured\npasses,angle_deg\n0,0\n10,15\n40,50\n80,80\n")
    (tmp_path / "m.toml").write_text('absorptivity = 0.4\nfold_calibration = "cal.csv"\n')
    m = load_material(tmp_path / "m.toml")
    assert m.absorptivity == 0.4
    assert m.fold_calibration.passes == [0, 10, 40, 80]
    # PCHIP is monotone between the points and exact at them
    cal = m.fold_calibration
    values = [cal.angle_deg_after(p / 2) for p in range(0, 161)]
    assert all(b >= a for a, b in zip(values, values[1:], strict=False))
    assert cal.angle_deg_after(40) == pytest.approx(50)


@pytest.mark.parametrize(
    ("text", "needle"),
    [
        ("passes,angle\n0,0\n80,82\n", "header"),
        ("passes,angle_deg\n0,0\n10,x\n", ":3: expected two numbers"),
        ("passes,angle_deg\n0,0\n10,20\n5,30\n", "increase strictly"),
        ("passes,angle_deg\n0,0\n10,20\n20,10\n", "must not decrease"),
        ("passes,angle_deg\n0,0\n", "at least two"),
        ("passes,angle_deg\n5,0\n10,20\n", "start at 0"),
    ],
)
def test_bad_calibration_csv_names_the_problem(tmp_path: Path, text: str, needle: str) -> None:
    path = tmp_path / "cal.csv"
    path.write_text(text)
    with pytest.raises(InputError, match=needle):
        load_fold_calibration(path)


def test_missing_calibration_csv(tmp_path: Path) -> None:
    (tmp_path / "m.toml").write_text('fold_calibration = "nope.csv"\n')
    with pytest.raises(InputError, match="nope.csv"):
        load_material(tmp_path / "m.toml")


@pytest.mark.parametrize(
    ("text", "needle"),
    [
        ("absorptivity = 1.5\n", "absorptivity"),
        ("conductivity = 16\n", "conductivity"),
        ("heat_source_sigma_mm = 0\n", "heat_source_sigma_mm"),
        ("cut_passes = 0\n", "cut_passes"),
        ("thickness_mm = nan\n", "thickness_mm"),
    ],
)
def test_bad_material_toml_names_the_key(tmp_path: Path, text: str, needle: str) -> None:
    (tmp_path / "m.toml").write_text(text)
    with pytest.raises(InputError, match=needle):
        load_material(tmp_path / "m.toml")


def test_hard_limit_must_stay_below_camera_saturation(tmp_path: Path) -> None:
    (tmp_path / "machine.toml").write_text("t_limit_c = 160.0\n")
    with pytest.raises(InputError, match="saturation"):
        load_machine(tmp_path / "machine.toml")
    # without a camera nothing saturates
    assert Machine(t_limit_c=160.0, camera={"url": "none"}).t_limit_c == 160.0


def test_thresholds_must_be_ordered() -> None:
    with pytest.raises(ValueError, match="t_lower_c < t_upper_c"):
        Machine(t_upper_c=60.0, t_lower_c=70.0)


def test_extrapolation_keeps_the_last_slope() -> None:
    cal = FoldCalibration()
    assert cal.angle_deg_after(160) == pytest.approx(2 * 82.9)
    assert cal.angle_deg_after(-1) == 0.0

"""The file contracts: strict profiles and plan/net loading with one-line reasons."""

import json

import pytest

from laserfold.planner.errors import InputError
from laserfold.planner.netfile import load_net
from laserfold.planner.planfile import load_plan
from laserfold.planner.profiles import Machine, Material, load_machine, load_material


def test_defaults_are_the_papers_setup():
    m = Material()
    assert (m.conductivity_w_mk, m.density_kg_m3, m.specific_heat_j_kgk) == (16.3, 8000.0, 500.0)
    assert m.thickness_mm == 0.1 and m.convection_w_m2k == 10.0
    assert (m.cut_power_w, m.fold_power_w, m.fold_speed_mm_s) == (20.0, 2.0, 30.0)
    assert Machine().galvo == (55.0, 55.0, 200.0)


def test_unknown_key_is_named(tmp_path):
    p = tmp_path / "m.toml"
    p.write_text("thickness_mm = 0.1\nconductivity = 3\n")
    with pytest.raises(InputError, match="conductivity"):
        load_material(p)


def test_out_of_range_is_named(tmp_path):
    p = tmp_path / "m.toml"
    p.write_text("absorptivity = 1.5\n")
    with pytest.raises(InputError, match="absorptivity"):
        load_material(p)


def test_thresholds_must_be_ordered(tmp_path):
    p = tmp_path / "machine.toml"
    p.write_text("t_upper_c = 200.0\n")
    with pytest.raises(InputError, match="t_lower_c < t_upper_c < t_limit_c"):
        load_machine(p)


def test_bad_toml_and_missing_file(tmp_path):
    p = tmp_path / "m.toml"
    p.write_text("thickness_mm = = 1\n")
    with pytest.raises(InputError, match="not valid TOML"):
        load_material(p)
    with pytest.raises(InputError, match="cannot read"):
        load_material(tmp_path / "missing.toml")


@pytest.mark.parametrize("loader", [load_net, load_plan])
def test_wrong_format_and_truncated_json(tmp_path, loader):
    p = tmp_path / "f.json"
    p.write_text(json.dumps({"format": "something/9"}))
    with pytest.raises(InputError, match="format"):
        loader(p)
    p.write_text('{"format": "laserfold.')
    with pytest.raises(InputError, match="not valid JSON"):
        loader(p)


@pytest.mark.parametrize("loader", [load_net, load_plan])
def test_missing_binary_and_deeply_nested_files(tmp_path, loader):
    p = tmp_path / "f.json"
    with pytest.raises(InputError, match="cannot read"):
        loader(p)
    p.write_bytes(b'{"format": "\xff\xfe"}')
    with pytest.raises(InputError, match="not UTF-8 text"):
        loader(p)
    p.write_text("[" * 100_000 + "]" * 100_000)
    with pytest.raises(InputError, match="nested too deeply"):
        loader(p)

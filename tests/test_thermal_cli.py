"""``laserfold simulate`` on a plan built here from a small net and a fixed order."""

import json
from pathlib import Path

import numpy as np
import pytest
from thermal_support import two_square_net
from typer.testing import CliRunner

from laserfold.controller.cli import register_commands
from laserfold.controller.cli_common import app
from laserfold.planner.planfile import Plan, PlanSummary, save_plan
from laserfold.planner.process import ProcessModel, fixed_order_commands
from laserfold.planner.profiles import Machine, Material
from laserfold.planner.thermal import ThermalGrid, net_model, simulate_commands

register_commands()
runner = CliRunner()


def fixed_order_plan(delay_s: float) -> Plan:
    """The net's passes in the plain fixed order, ``delay_s`` after each, with predictions."""
    net, material, machine = two_square_net(), Material(), Machine()
    commands = fixed_order_commands(net, ProcessModel(material, machine), delay_s)
    grid = ThermalGrid.for_net(net, 40)
    model = net_model(net, grid, material)
    history = simulate_commands(model, commands)
    for cmd, end_max in zip(commands, history.command_end_c, strict=True):
        cmd.predicted_max_c = float(end_max)
    summary = PlanSummary(
        fabrication_time_s=commands[-1].start_s + commands[-1].duration_s, path_length_rad=0.0,
        peak_temp_c=history.peak_c, avg_max_temp_c=history.avg_max_c, planning_time_s=0.0,
        cuts=sum(c.op == "cut" for c in commands), folds=sum(c.op == "fold" for c in commands),
        delays=sum(c.op == "delay" for c in commands),
    )  # fmt: skip
    return Plan(
        created="2026-01-01T00:00:00Z", strategy="fixed", net=net, material=material,
        machine=machine, thermal=grid.spec(), commands=commands, summary=summary,
    )  # fmt: skip


@pytest.fixture(scope="module")
def plans(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    folder = tmp_path_factory.mktemp("plans")
    out = {}
    for name, delay in (("no-delay", 0.0), ("uniform", 2.0)):
        out[name] = folder / f"{name}.json"
        save_plan(fixed_order_plan(delay), out[name])
    return out


def run_json(*args: str) -> dict:
    result = runner.invoke(app, ["simulate", *args, "--json"])
    assert result.exit_code == 0, result.output
    return json.loads(result.stdout)


def test_simulate_reports_the_history(plans: dict[str, Path]) -> None:
    fast = run_json(str(plans["no-delay"]))
    slow = run_json(str(plans["uniform"]))
    for out in (fast, slow):
        assert out["max_deviation_c"] < 1e-9  # replay equals the recorded predictions
        assert out["fabrication_time_s"] == pytest.approx(out["planned_fabrication_time_s"])
        assert 25 < out["avg_max_temp_c"] < out["peak_temp_c"]
        assert out["folds"] == 87 and out["cuts"] == 72
    # back to back the cut passes overheat the small part; 2 s after every pass does not
    assert fast["exceeds_t_upper"] and fast["seconds_above_t_upper_part"] > 0
    assert not slow["exceeds_t_upper"]
    assert slow["fabrication_time_s"] > fast["fabrication_time_s"] + 2 * 146
    assert slow["avg_max_temp_c"] < fast["avg_max_temp_c"]


def test_simulate_writes_plot_and_recording(plans: dict[str, Path], tmp_path: Path) -> None:
    from laserfold.controller.rrd_read import read_recording

    png, rrd = tmp_path / "max.png", tmp_path / "sim.rrd"
    out = run_json(str(plans["uniform"]), "--plot", str(png), "--rrd", str(rrd))
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    rec = read_recording(rrd)
    assert rec.closed and not rec.problems
    assert len(rec.predicted_max) == out["commands"]
    assert float(np.max(rec.predicted_max.value)) <= out["peak_temp_c"] + 1e-9
    assert len(rec.passes) == out["cuts"] + out["folds"]
    assert rec.predicted.fields.shape[1:] == tuple(out["grid"]["shape"])


def test_simulate_replays_on_finer_cells(plans: dict[str, Path]) -> None:
    """The same timeline on cells half and a third as large (--refine, --cell-mm): the
    grid used is reported, the part's peak moves by less than the rise it bounds, and the
    whole sheet's peak is the part's or the isolated scrap's."""
    own = run_json(str(plans["uniform"]))
    fine = run_json(str(plans["uniform"]), "--refine", "2")
    ny, nx = own["grid"]["shape"]
    assert fine["grid"]["shape"] == [2 * ny, 2 * nx]
    assert fine["grid"]["cell_mm"] == pytest.approx(own["grid"]["cell_mm"] / 2)
    assert fine["grid"]["origin_mm"] == own["grid"]["origin_mm"]
    assert fine["fabrication_time_s"] == pytest.approx(own["fabrication_time_s"])
    for out in (own, fine):
        assert out["peak_temp_c"] == max(out["peak_part_c"], out["peak_scrap_c"])
        assert out["peak_part_c"] <= out["peak_guarded_c"] <= out["peak_temp_c"]
    rise = own["peak_part_c"] - 25.0
    assert abs(fine["peak_part_c"] - own["peak_part_c"]) < 0.2 * rise
    assert fine["max_deviation_c"] > 0  # other cells, other numbers than recorded
    third = run_json(str(plans["uniform"]), "--cell-mm", str(own["grid"]["cell_mm"] / 3))
    assert third["grid"]["shape"] == [3 * ny, 3 * nx]


@pytest.mark.parametrize(
    "args",
    [
        ["--refine", "0"],
        ["--refine", "9"],
        ["--cell-mm", "-1"],
        ["--refine", "2", "--cell-mm", "1"],
    ],
)
def test_bad_replay_grid_exits_2(plans: dict[str, Path], args: list[str]) -> None:
    result = runner.invoke(app, ["simulate", str(plans["uniform"]), *args, "--json"])
    assert result.exit_code == 2 and result.stdout == ""
    assert len(result.stderr.strip().splitlines()) == 1


@pytest.mark.parametrize(
    ("content", "needle"),
    [
        (None, "cannot read plan file"),
        ("{", "not valid JSON"),
        ('{"format": "laserfold.net/1"}', "not a plan file"),
    ],
)
def test_bad_plan_file_exits_2_with_one_line(
    tmp_path: Path, content: str | None, needle: str
) -> None:
    path = tmp_path / "plan.json"
    if content is not None:
        path.write_text(content)
    result = runner.invoke(app, ["simulate", str(path), "--json"])
    assert result.exit_code == 2
    assert needle in result.stderr and len(result.stderr.strip().splitlines()) == 1
    assert result.stdout == ""


def test_plan_cutting_an_unknown_cut_exits_2(plans: dict[str, Path], tmp_path: Path) -> None:
    data = json.loads(plans["no-delay"].read_text())
    data["commands"][0]["cut"] = 99
    path = tmp_path / "bad.json"
    path.write_text(json.dumps(data))
    result = runner.invoke(app, ["simulate", str(path)])
    assert result.exit_code == 2
    assert "cuts 99" in result.stderr

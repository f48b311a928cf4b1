"""``laserfold simulate`` on a plan built here from a small net and a fixed order."""

import json
import math
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from laserfold.controller.cli import register_commands
from laserfold.controller.cli_common import app
from laserfold.planner.netfile import Net
from laserfold.planner.planfile import (
    CutCommand,
    DelayCommand,
    FoldCommand,
    Plan,
    PlanSummary,
    save_plan,
)
from laserfold.planner.process import ProcessModel
from laserfold.planner.profiles import Machine, Material
from laserfold.planner.thermal import ThermalGrid, ThermalModel, simulate_commands

register_commands()
runner = CliRunner()


def two_square_net() -> Net:
    """A 20 mm base square with one flap folded 90° along x = 20."""
    base = [(0.0, 0.0), (20.0, 0.0), (20.0, 20.0), (0.0, 20.0)]
    flap = [(20.0, 0.0), (40.0, 0.0), (40.0, 20.0), (20.0, 20.0)]
    outline = [(0, 0), (20, 0), (40, 0), (40, 20), (20, 20), (0, 20)]
    cuts = []
    for i, (a, b) in enumerate(zip(outline, outline[1:] + outline[:1], strict=True)):
        face = 1 if a[0] >= 20 and b[0] >= 20 and not (a[0] == b[0] == 20) else 0
        cuts.append({"id": i, "segment": [a, b], "faces": [face]})
    vertices = [(0, 0, 0), (20, 0, 0), (20, 20, 0), (0, 20, 0), (20, 0, 20), (20, 20, 20)]
    return Net.model_validate(
        {
            "name": "two-squares",
            "faces": [
                {"id": 0, "polygon": base, "parent": None},
                {"id": 1, "polygon": flap, "parent": 0},
            ],
            "creases": [
                {
                    "id": 0,
                    "parent": 0,
                    "child": 1,
                    "segment": [(20, 0), (20, 20)],
                    "target_angle": math.pi / 2,
                },
            ],  # fmt: skip
            "cuts": cuts,
            "mesh": {
                "vertices": vertices,
                "faces": [(0, 1, 2), (0, 2, 3), (1, 4, 5), (1, 5, 2)],
                "net_face": [0, 0, 1, 1],
            },
        }
    )


def fixed_order_plan(delay_s: float) -> Plan:
    """Cut passes round-robin over the cuts, then every fold pass, ``delay_s`` after each."""
    net, material, machine = two_square_net(), Material(), Machine()
    process = ProcessModel(material, machine)
    grid = ThermalGrid.for_net(net, 40)
    commands: list = []
    t = 0.0

    def add(cmd_type: type, duration: float, **fields: object) -> None:
        nonlocal t
        commands.append(cmd_type(index=len(commands), start_s=t, duration_s=duration,
                                 predicted_max_c=0.0, **fields))  # fmt: skip
        t += duration

    for _ in range(process.cut_passes):
        for cut in net.cuts:
            add(CutCommand, process.cut_pass_seconds(cut.segment), cut=cut.id,
                segment=cut.segment, power_w=material.cut_power_w,
                speed_mm_s=material.cut_speed_mm_s)  # fmt: skip
            if delay_s:
                add(DelayCommand, delay_s, seconds=delay_s)
    crease = net.creases[0]
    for delta in process.fold_angle_deltas(crease.target_angle):
        add(FoldCommand, process.fold_pass_seconds(crease.segment), crease=0,
            segment=crease.segment, power_w=material.fold_power_w,
            speed_mm_s=material.fold_speed_mm_s, angle_delta=delta)  # fmt: skip
        if delay_s:
            add(DelayCommand, delay_s, seconds=delay_s)
    model = ThermalModel(grid, material, cuts={c.id: c.segment for c in net.cuts})
    history = simulate_commands(model, commands)
    for cmd, end_max in zip(commands, history.command_end_c, strict=True):
        cmd.predicted_max_c = float(end_max)
    summary = PlanSummary(
        fabrication_time_s=t, path_length_rad=0.0, peak_temp_c=history.peak_c,
        avg_max_temp_c=history.avg_max_c, planning_time_s=0.0,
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
        assert out["folds"] == 87 and out["cuts"] == 60
    # back to back the cut passes overheat the small part; 2 s after every pass does not
    assert fast["exceeds_t_upper"] and fast["seconds_above_t_upper"] > 0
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
    assert rec.predicted.fields.shape[1:] == tuple(out["grid"])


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

"""``laserfold plan`` and ``laserfold compare`` through the real console script."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest
from typer.testing import CliRunner

import laserfold.controller.cli_plan  # noqa: F401  (registers plan and compare)
from laserfold.controller.cli_common import app
from laserfold.planner.netfile import save_net
from laserfold.planner.plan_check import check_plan
from laserfold.planner.planfile import load_plan
from laserfold.planner.profiles import Machine
from laserfold.planner.unfold import net_for

T_UPPER = Machine().t_upper_c

LASERFOLD = Path(sys.executable).with_name("laserfold")
SMALL = ["--samples", "5", "--k", "3", "--grid", "20"]


def run(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run([str(LASERFOLD), *args], capture_output=True, text=True, timeout=300)


def test_plan_writes_a_checked_plan_and_reports_json(tmp_path):
    out = tmp_path / "plan.json"
    r = run("plan", "open-cube", "-o", str(out), *SMALL, "--seed", "3", "--json")
    assert r.returncode == 0, r.stderr
    report = json.loads(r.stdout)
    assert report["output"] == str(out) and report["strategy"] == "adaptive"
    assert report["search"] == "astar" and report["faces"] == 5
    assert report["peak_temp_c"] <= report["t_upper_c"] and not report["exceeds_t_upper"]
    plan = load_plan(out)
    assert check_plan(plan) == []
    assert plan.parameters["seed"] == 3 and plan.thermal.shape == (20, 20)
    assert report["commands"] == len(plan.commands)
    assert report["fabrication_time_s"] == pytest.approx(plan.summary.fabrication_time_s)


def invoke(*args: str):
    """The command in this process (fast); the exit status and the streams as the CLI has them."""
    return CliRunner().invoke(app, list(args))


def test_plan_takes_a_net_file_and_the_baselines(tmp_path):
    net = tmp_path / "net.json"
    save_net(net_for("tetrahedron", Machine()), net)
    out = tmp_path / "plan.json"
    r = invoke("plan", str(net), "-o", str(out), *SMALL, "--strategy", "no-delay", "--json")
    assert r.exit_code == 0, r.output
    assert json.loads(r.stdout)["delays"] == 0
    assert load_plan(out).strategy == "no-delay"


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["--strategy", "fastest"], "--strategy must be one of"),
        (["--search", "dijkstra"], "--search must be one of"),
        (["--grid", "2"], "--grid must be between"),
        (["--k", "0"], "--k must be between"),
    ],
)
def test_bad_options_exit_2_with_one_line(tmp_path, args, message):
    out = tmp_path / "plan.json"
    r = invoke("plan", "open-cube", "-o", str(out), *args)
    assert r.exit_code == 2
    assert message in r.stderr and len(r.stderr.strip().splitlines()) == 1
    assert not out.exists()


def test_a_flat_mesh_exits_2_with_one_line(tmp_path):
    # two coplanar triangles unfold into one face: a net with no creases, nothing to fold
    flat = tmp_path / "flat.obj"
    flat.write_text("v 0 0 0\nv 10 0 0\nv 10 10 0\nv 0 10 0\nf 1 2 3\nf 1 3 4\n")
    out = tmp_path / "plan.json"
    for command in ("plan", "compare"):
        r = invoke(command, str(flat), *(["-o", str(out)] if command == "plan" else []))
        assert r.exit_code == 2, r.output
        assert "no creases" in r.stderr and len(r.stderr.strip().splitlines()) == 1
    assert not out.exists()


def test_a_face_thinner_than_the_sheet_exits_2_naming_it(tmp_path):
    # a 30 x 20 x 0.01 mm box: its four sides are 0.01 mm strips of a 0.1 mm sheet, which no
    # laser cuts out and folds (and no grid resolves: the check would ask for 20,000 cells)
    thin = tmp_path / "thin.obj"
    corners = [(x, y, z) for z in (0, 0.01) for y in (0, 20) for x in (0, 30)]
    quads = [(1, 3, 4, 2), (5, 6, 8, 7), (1, 2, 6, 5), (3, 7, 8, 4), (1, 5, 7, 3), (2, 4, 8, 6)]
    thin.write_text(
        "".join(f"v {x} {y} {z}\n" for x, y, z in corners)
        + "".join(f"f {a} {b} {c}\nf {a} {c} {d}\n" for a, b, c, d in quads)
    )
    out = tmp_path / "plan.json"
    for command in ("plan", "compare"):
        r = invoke(command, str(thin), *(["-o", str(out)] if command == "plan" else []))
        assert r.exit_code == 2, r.output
        assert "0.01 mm wide" in r.stderr and "narrower than the sheet is thick (0.1 mm)" in (
            r.stderr
        )
        assert len(r.stderr.strip().splitlines()) == 1
    assert not out.exists()


def test_the_advice_for_unresolved_faces_names_only_a_grid_plan_accepts(tmp_path):
    from laserfold.controller.cli_plan import MAX_GRID_CELLS, _resolving_advice

    assert _resolving_advice(345) == "--grid 345 or more resolves it"
    advice = _resolving_advice(20009)
    assert "--grid 20009" not in advice and f"more than --grid accepts ({MAX_GRID_CELLS})" in advice
    out = tmp_path / "plan.json"
    r = invoke("plan", "open-cube", "-o", str(out), "--grid", str(MAX_GRID_CELLS + 1))
    assert r.exit_code == 2 and f"between 4 and {MAX_GRID_CELLS} cells" in r.stderr
    assert not out.exists()


def test_bad_inputs_exit_2(tmp_path):
    out = tmp_path / "plan.json"
    broken = tmp_path / "broken.json"
    broken.write_text("{")
    for source in ("no-such-model", str(tmp_path / "missing.stl")):
        r = invoke("plan", source, "-o", str(out))
        assert r.exit_code == 2, (source, r.output)
        assert len(r.stderr.strip().splitlines()) == 1
    bad_machine = tmp_path / "machine.toml"
    bad_machine.write_text("t_upper_c = 500.0\n")
    r = invoke("plan", "open-cube", "-o", str(out), "--machine", str(bad_machine))
    assert r.exit_code == 2 and "t_upper_c" in r.stderr
    # and through the real console script: one line, no traceback
    r = run("plan", str(broken), "-o", str(out))
    assert r.returncode == 2 and "not valid JSON" in r.stderr
    assert len(r.stderr.strip().splitlines()) == 1 and "Traceback" not in r.stderr
    assert not out.exists()


def test_compare_prints_the_table_as_json_and_writes_checked_plans(tmp_path):
    r = invoke("compare", "open-cube", *SMALL, "--plans", str(tmp_path), "--json")
    assert r.exit_code == 0, r.output
    table = json.loads(r.stdout)
    assert table["model"] == "open-cube" and table["t_upper_c"] == T_UPPER
    keys = {
        "strategy", "fabrication_time_s", "path_length_rad", "avg_max_temp_c",
        "peak_temp_c", "delays", "planning_time_s",
    }  # fmt: skip
    strategies = ["uniform", "uniform", "no-delay", "adaptive"]
    assert [row["strategy"] for row in table["rows"]] == strategies
    assert [row["uniform_delay_tuned"] for row in table["rows"]] == [True, False, False, False]
    assert table["rows"][1]["uniform_delay_s"] == 2.0
    assert all(keys <= set(row) for row in table["rows"])
    rows = {row["strategy"]: row for row in table["rows"]}
    assert rows["adaptive"]["peak_temp_c"] <= T_UPPER < rows["no-delay"]["peak_temp_c"]
    written = sorted(tmp_path.glob("*.json"))
    assert len(written) == 4
    assert all(check_plan(load_plan(p)) == [] for p in written)


def test_compare_human_table():
    r = invoke("compare", "tetrahedron", *SMALL)
    assert r.exit_code == 0, r.output
    lines = r.stdout.strip().splitlines()
    assert f"T_u = {T_UPPER:g}" in lines[0] and len(lines) == 6
    names = [line.split()[0] for line in lines[2:]]
    assert names == ["uniform", "uniform/2s", "no-delay", "adaptive/astar"]
    assert lines[2].split()[1:3] != ["2", "tuned"] and lines[2].split()[2] == "tuned"


def test_plan_records_the_search_weight_and_refuses_a_bad_one(tmp_path):
    out = tmp_path / "plan.json"
    r = invoke("plan", "open-cube", "-o", str(out), *SMALL, "--search-weight", "3", "--json")
    assert r.exit_code == 0, r.output
    assert load_plan(out).parameters["search_weight"] == 3.0
    for bad in ("0.5", "inf", "101", "nan"):
        out.unlink(missing_ok=True)
        r = invoke("plan", "open-cube", "-o", str(out), *SMALL, "--search-weight", bad)
        assert r.exit_code == 2, (bad, r.output)
        assert "--search-weight must be between 1 and 100" in r.output
        assert not out.exists()

"""The LMC board from the command line: frame, demo and bad profiles, as whole processes."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest
from test_plan_check import GOOD, make_plan

from laserfold.sim_hw.execution_log import DeviceEvent, MotionSegment, read_log

LASERFOLD = [str(Path(sys.executable).with_name("laserfold"))]
PLAN = make_plan(GOOD)


def _laserfold(*args: str, timeout: float = 120) -> subprocess.CompletedProcess[str]:
    return subprocess.run([*LASERFOLD, *args], capture_output=True, text=True, timeout=timeout)


@pytest.fixture
def plan_file(tmp_path: Path) -> Path:
    path = tmp_path / "plan.json"
    path.write_text(PLAN.model_dump_json())
    return path


def test_frame_traces_the_outline_with_the_aiming_light_and_never_the_beam(
    tmp_path: Path, plan_file: Path
) -> None:
    log = tmp_path / "frame.jsonl"
    out = _laserfold(
        "frame", str(plan_file), "--marker", f"sim-lmc://?time_scale=20&log={log}",
        "--seconds", "2", "--json",
    )  # fmt: skip
    assert out.returncode == 0, out.stderr
    result = json.loads(out.stdout)
    assert result["traced_with"] == "aiming light" and result["loops"] >= 1
    records = read_log(log)
    assert not [r for r in records if isinstance(r, MotionSegment) and r.power_w > 0]
    light = [r.detail for r in records if isinstance(r, DeviceEvent) and r.event == "aiming_light"]
    assert light[0] == "on" and light[-1] == "off"
    moved = [r for r in records if isinstance(r, MotionSegment)]
    xs = [v for r in moved for v in (r.x0, r.x1)]
    outline_x = [p[0] for p in result["outline_mm"]]
    assert min(xs) == pytest.approx(min(outline_x), abs=0.01)
    assert max(xs) == pytest.approx(max(outline_x), abs=0.01)
    assert moved[-1].t1 - moved[0].t0 >= 2.0 * 0.9


def test_frame_on_grbl_moves_with_the_beam_off(tmp_path: Path, plan_file: Path) -> None:
    log = tmp_path / "frame.jsonl"
    out = _laserfold(
        "frame", str(plan_file), "--marker", f"sim://?time_scale=20&log={log}",
        "--seconds", "1", "--box", "--json",
    )  # fmt: skip
    assert out.returncode == 0, out.stderr
    assert "S0" in json.loads(out.stdout)["traced_with"]
    moved = [r for r in read_log(log) if isinstance(r, MotionSegment)]
    assert moved and all(r.power_w == 0 for r in moved)


def test_a_malformed_correction_file_fails_the_run_before_any_byte(
    tmp_path: Path, plan_file: Path
) -> None:
    (tmp_path / "bad.cor").write_bytes(b"\x00" * 1000)
    (tmp_path / "machine.toml").write_text('[lmc]\ncorrection_file = "bad.cor"\n')
    log = tmp_path / "exec.jsonl"
    out = _laserfold(
        "run", str(plan_file), "--marker", f"sim-lmc://?log={log}", "--camera", "none",
        "--machine", str(tmp_path / "machine.toml"), "--state-dir", str(tmp_path / "state"),
    )  # fmt: skip
    assert out.returncode == 2, out.stderr
    assert "bad.cor: not an EZCAD correction file" in out.stderr
    assert len(out.stderr.strip().splitlines()) == 1
    assert not log.exists()


@pytest.mark.slow
def test_demo_on_the_simulated_lmc_board(tmp_path: Path) -> None:
    out = _laserfold(
        "demo", "-o", str(tmp_path / "demo"), "--model", "open-cube", "--samples", "4",
        "--check-refine", "0", "--time-scale", "50", "--marker-kind", "lmc", "--json", timeout=240,
    )  # fmt: skip
    assert out.returncode == 0, out.stderr
    result = json.loads(out.stdout)
    assert result["state"] == "completed" and result["marker_kind"] == "lmc"
    records = read_log(result["execution_log"])
    assert any(isinstance(r, DeviceEvent) and r.detail == "end of list" for r in records)
    assert result["measured_peak_c"] is not None

"""The firmware's $110/$111 and $120/$121 are read at connect and checked against the plan's timeline:
a run is refused (exit 2, the setting named, nothing sent) when they would not run it as planned."""

from __future__ import annotations

import json
import subprocess
import sys
import time
from pathlib import Path

import pytest

from laserfold.controller.encoders import check_connected
from laserfold.controller.firmware_motion import check_firmware_motion, plan_motion
from laserfold.hw.grbl import GrblMarker
from laserfold.hw.interfaces import MarkerInfo
from laserfold.hw.lmc import LmcMarker
from laserfold.planner.errors import InputError
from laserfold.planner.planfile import Plan
from laserfold.sim_hw import execution_log as xlog

LASERFOLD = str(Path(sys.executable).with_name("laserfold"))
HINGE = """v 0 0 0
v 20 0 0
v 10 15 0
v 10 -11.49 9.64
f 1 2 3
f 2 1 4
"""
STEPPER = """name = "grbl-gantry"
travel_speed_mm_s = 300.0
max_speed_mm_s = 300.0
[grbl]
max_rate_mm_s = [300.0, 300.0]
acceleration_mm_s2 = [1000.0, 1000.0]
junction_deviation_mm = 0.01
"""
MATCHING = {110: 18000.0, 111: 18000.0, 120: 1000.0, 121: 1000.0, 11: 0.01}


@pytest.fixture(scope="module")
def stepper_plan(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Path]:
    """A 2-triangle hinge planned for a GRBL gantry (cuts at 200 mm/s, under its 300 mm/s)."""
    tmp = tmp_path_factory.mktemp("stepper")
    (tmp / "hinge.obj").write_text(HINGE)
    (tmp / "machine.toml").write_text(STEPPER)
    (tmp / "material.toml").write_text("cut_speed_mm_s = 200.0\n")
    subprocess.run(
        [LASERFOLD, "plan", str(tmp / "hinge.obj"), "-o", str(tmp / "plan.json"),
         "--machine", str(tmp / "machine.toml"), "--material", str(tmp / "material.toml"),
         "--samples", "8", "--grid", "20"],
        check=True, capture_output=True, timeout=300,
    )  # fmt: skip
    return tmp / "plan.json", tmp / "machine.toml"


def _plan(path: Path) -> Plan:
    return Plan.model_validate(json.loads(path.read_text()))


def test_matching_settings_pass_and_the_plan_times_its_motion_like_the_firmware(stepper_plan):
    plan = _plan(stepper_plan[0])
    check_firmware_motion(plan, MATCHING)
    moves, planned = plan_motion(plan)
    passes = [c for c in plan.commands if c.op != "delay"]
    assert planned > 0 and len(moves) == 2 * len(passes) - 1


def test_slow_acceleration_is_refused_naming_the_setting(stepper_plan):
    plan = _plan(stepper_plan[0])
    with pytest.raises(InputError, match=r"\$120=10, \$121=10 .* slower"):
        check_firmware_motion(plan, {**MATCHING, 120: 10.0, 121: 10.0})
    with pytest.raises(InputError, match=r"\$120=5000, \$121=5000 .* faster"):
        check_firmware_motion(plan, {**MATCHING, 120: 5000.0, 121: 5000.0})


def test_a_feed_above_the_max_rate_is_refused_naming_the_axis(stepper_plan):
    plan = _plan(stepper_plan[0])
    with pytest.raises(InputError, match=r"\$11[01]=500 mm/min caps command 0"):
        check_firmware_motion(plan, {**MATCHING, 110: 500.0, 111: 500.0})


def test_the_connect_check_is_the_backend_s(stepper_plan):
    """The executor runs the check its marker's kind registered: GRBL's reads ``$$``."""
    plan = _plan(stepper_plan[0])
    slow = MarkerInfo("GRBL 1.1h", {"settings": {**MATCHING, 120: 10.0, 121: 10.0}})
    assert GrblMarker.kind == "grbl" and LmcMarker.kind == "lmc"
    with pytest.raises(InputError, match=r"\$120=10, \$121=10 .* slower"):
        check_connected(GrblMarker.kind, plan, slow)
    check_connected(GrblMarker.kind, plan, MarkerInfo("GRBL 1.1h", {"settings": MATCHING}))
    # an LMC board has no firmware motion settings: nothing to check at connect
    check_connected(LmcMarker.kind, plan, slow)


def test_a_controller_without_motion_settings_is_not_checked(stepper_plan):
    check_firmware_motion(_plan(stepper_plan[0]), {30: 1000.0, 32: 1.0})


def test_run_refuses_a_firmware_that_cannot_run_the_plan_before_any_motion(stepper_plan, tmp_path):
    # a controller left at GRBL's factory settings: 500 mm/min would cap the 200 mm/s cuts
    plan_path, machine = stepper_plan
    log = tmp_path / "exec.jsonl"
    out = subprocess.run(
        [LASERFOLD, "run", str(plan_path), "--machine", str(machine), "--marker",
         f"sim://?time_scale=20&factory=1&log={log}", "--camera", "none",
         "--state-dir", str(tmp_path / "state"), "--json"],
        capture_output=True, text=True, timeout=120,
    )  # fmt: skip
    assert out.returncode == 2, out.stderr
    assert "$110=500 mm/min caps command 0" in out.stderr or "$111=500" in out.stderr
    assert len(out.stderr.strip().splitlines()) == 1
    assert not [r for r in xlog.read_log(log) if isinstance(r, xlog.MotionSegment)]


def test_run_reports_planned_and_machine_time(stepper_plan, tmp_path):
    plan_path, machine = stepper_plan
    log = tmp_path / "exec.jsonl"
    out = subprocess.run(
        [LASERFOLD, "run", str(plan_path), "--machine", str(machine), "--marker",
         f"sim://?time_scale=5&log={log}", "--camera", "none",
         "--state-dir", str(tmp_path / "state"), "--json"],
        capture_output=True, text=True, timeout=300,
    )  # fmt: skip
    assert out.returncode == 0, out.stderr
    result = json.loads(out.stdout)
    assert "fabrication_time_s" not in result
    planned = _plan(plan_path).summary.fabrication_time_s
    assert result["planned_time_s"] == pytest.approx(planned)
    # the marker's clock: streaming can only add idle time to what the machine does
    assert result["machine_time_s"] >= 0.95 * planned
    # what the simulated gantry did, moving and dwelling (idle waits for the host left out),
    # is the plan's timeline within 5 %: it runs the gantry's kinematics
    records = xlog.read_log(log)
    moving = sum(r.t1 - r.t0 for r in records if isinstance(r, xlog.MotionSegment))
    dwelling = sum(float(e.detail) for e in xlog.events(records, "dwell"))
    assert moving + dwelling == pytest.approx(planned, rel=0.05)


SLOW = STEPPER.replace("[1000.0, 1000.0]", "[2.0, 2.0]")


def test_ctrl_c_waits_for_the_hold_to_brake_to_a_stop_before_the_reset(tmp_path):
    """At 2 mm/s² the travel to the first pass is still braking seconds after the hold: a reset
    then would leave the firmware in ALARM:3 with its position lost."""
    import threading

    from laserfold.controller.executor import Control, RunOptions, execute_job
    from laserfold.controller.jobs import JobState
    from laserfold.controller.journal import Journal
    from laserfold.controller.marker_urls import open_marker
    from laserfold.planner.profiles import load_machine

    (tmp_path / "hinge.obj").write_text(HINGE)
    (tmp_path / "machine.toml").write_text(SLOW)
    (tmp_path / "material.toml").write_text("cut_speed_mm_s = 200.0\n")
    plan_path = tmp_path / "plan.json"
    subprocess.run(
        [LASERFOLD, "plan", str(tmp_path / "hinge.obj"), "-o", str(plan_path),
         "--machine", str(tmp_path / "machine.toml"), "--material", str(tmp_path / "material.toml"),
         "--samples", "8", "--grid", "20"],
        check=True, capture_output=True, timeout=300,
    )  # fmt: skip
    machine = load_machine(tmp_path / "machine.toml")
    log = tmp_path / "exec.jsonl"
    machine = machine.model_copy(
        update={
            "marker": machine.marker.model_copy(update={"url": f"sim://?time_scale=1&log={log}"})
        }
    )
    journal = Journal(tmp_path / "journal.sqlite3")
    plan = _plan(plan_path)
    job = journal.create_job(
        "plan", plan_path.read_text(), len(plan.commands), dry_run=False, submitted_by=None
    )
    control = Control()
    running = threading.Event()
    options = RunOptions(open_marker=lambda m: open_marker(m.marker.url, m),
                         open_camera=lambda *a: None, watch_cooling_s=0,
                         on_tick=lambda snap: snap["state"] == "running" and running.set())  # fmt: skip
    result = []
    runner = threading.Thread(
        target=lambda: result.append(execute_job(journal, job.id, machine, control, options))
    )
    runner.start()
    assert running.wait(60)
    time.sleep(4.0)  # 4 s into the first travel (~85 mm) it runs at 8 mm/s: 4 s of braking
    control.request("stop", "interrupted (Ctrl-C)")
    runner.join(30)
    (final,) = result
    assert final.state is JobState.INTERRUPTED
    assert "held to a stop (Hold:0)" in final.reason, final.reason
    records = xlog.read_log(log)
    assert not xlog.events(records, "alarm")
    (hold,) = xlog.events(records, "hold")
    (reset,) = [e for e in xlog.events(records, "reset")][-1:]
    assert reset.t - hold.t > 2.5  # what the fixed 2 s wait cut short

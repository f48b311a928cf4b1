"""``laserfold simhw`` (standalone device in its own process) and ``laserfold export-gcode``."""

import json
import signal
import subprocess
import sys

from runlog_support import two_face_plan
from typer.testing import CliRunner

import laserfold.controller.cli_hw  # noqa: F401  (registers the commands)
from laserfold.controller.cli_common import app
from laserfold.hw.gcode import GrblEncoder, ModalState, interpret
from laserfold.hw.grbl import GrblMarker
from laserfold.hw.interfaces import Mark, MarkerEventKind, MotionBlock, Travel
from laserfold.planner.planfile import save_plan
from laserfold.sim_hw import execution_log as xlog

# the commands of this module only, so the test does not depend on every other cli_* importing
RUN_APP = (
    "from laserfold.controller.cli_common import app; import laserfold.controller.cli_hw; app()"
)


def test_simhw_serves_a_real_driver_from_another_process(tmp_path):
    log = tmp_path / "exec.jsonl"
    child = subprocess.Popen(
        [sys.executable, "-c", RUN_APP, "simhw", "--options", f"time_scale=20&log={log}", "--json"],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    try:
        started = json.loads(child.stdout.readline())
        assert started["port"].startswith("/dev/") and started["time_scale"] == 20
        marker = GrblMarker(started["port"], encoder=GrblEncoder(20.0, 1000.0))
        info = marker.connect()
        assert info.details["settings"][32] == 1
        marker.submit(MotionBlock(0, (Travel(5, 5), Mark(15, 5, 2.0, 30.0)), 10 / 30))
        events = []
        while not any(e.kind is MarkerEventKind.FINISHED for e in events):
            events += marker.events(0.1)
        marker.shutdown()
    finally:
        child.send_signal(signal.SIGTERM)
        child.wait(timeout=10)
    assert child.returncode == 0
    lit = xlog.lit_segments(xlog.read_log(log))
    assert sum(s.x1 - s.x0 for s in lit) == 10.0


def test_simhw_refuses_bad_options_with_exit_2():
    result = CliRunner().invoke(app, ["simhw", "--options", "drop_after=soon"])
    assert result.exit_code == 2 and "drop_after" in result.output


def test_export_gcode_writes_what_a_run_streams(tmp_path):
    plan_file, out = tmp_path / "plan.json", tmp_path / "job.gcode"
    save_plan(two_face_plan(fold_passes=2), plan_file)
    result = CliRunner().invoke(app, ["export-gcode", str(plan_file), "-o", str(out), "--json"])
    assert result.exit_code == 0, result.output
    summary = json.loads(result.output)
    text = out.read_bytes().decode("ascii")
    assert "\r" not in text and summary["lines"] == text.count("\n") and summary["commands"] == 10
    state = ModalState()
    for line in text.splitlines():
        _, state = interpret(line, state)  # every line is valid in our dialect
    assert summary["laser_on_s"] > 0
    dry = CliRunner().invoke(
        app, ["export-gcode", str(plan_file), "-o", str(out), "--dry-run", "--json"]
    )
    assert json.loads(dry.output)["laser_on_s"] == 0


def test_export_gcode_bad_plan_is_exit_2(tmp_path):
    bad = tmp_path / "plan.json"
    bad.write_text("{")
    result = CliRunner().invoke(app, ["export-gcode", str(bad), "-o", str(tmp_path / "x.gcode")])
    assert result.exit_code == 2 and "not valid JSON" in result.output

"""``export-job`` / ``export-gcode`` write the bytes a run sends: compared with what the
simulated GRBL device received while the executor ran the same plan."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
from runlog_support import two_face_plan
from typer.testing import CliRunner

import laserfold.controller.cli_hw  # noqa: F401  (registers the commands)
from laserfold.controller.cli_common import app
from laserfold.controller.encoders import encoder_for, marker_kinds
from laserfold.controller.executor import Control, RunOptions, execute_job
from laserfold.controller.jobs import JobState
from laserfold.controller.journal import Journal
from laserfold.controller.marker_urls import open_marker
from laserfold.planner.errors import InputError
from laserfold.planner.planfile import Plan, save_plan
from laserfold.planner.profiles import Machine


def _received(plan: Plan, tmp: Path, *, dry_run: bool = False) -> bytes:
    """Run ``plan`` through the executor on the simulated device; the G-code lines it received
    (the handshake's ``$`` commands left out), each with the ``\\n`` it arrived with."""
    machine = Machine()
    machine = machine.model_copy(
        update={"marker": machine.marker.model_copy(update={"url": "sim://?time_scale=50"})}
    )
    devices = []

    def opener(m: Machine):
        opened = open_marker(m.marker.url, m)
        devices.append(opened.marker.device)  # type: ignore[attr-defined]
        return opened

    journal = Journal(tmp / "journal.sqlite3")
    job = journal.create_job(
        "plan", plan.model_dump_json(), len(plan.commands), dry_run=dry_run, submitted_by=None
    )
    options = RunOptions(open_marker=opener, open_camera=lambda *a: None, watch_cooling_s=0)
    final = execute_job(journal, job.id, machine, Control(), options)
    assert final.state is JobState.COMPLETED, final.reason
    (device,) = devices
    lines = [text for _, kind, text in device.wire if kind == "line" and not text.startswith("$")]
    return "".join(f"{text}\n" for text in lines).encode("ascii")


@pytest.mark.parametrize("dry_run", [False, True])
def test_the_export_is_byte_for_byte_what_the_device_received(tmp_path, dry_run):
    plan = two_face_plan(fold_passes=2, delay_s=0.2)
    plan_file, out = tmp_path / "plan.json", tmp_path / "job.gcode"
    save_plan(plan, plan_file)
    args = ["export-job", str(plan_file), "--marker-kind", "grbl", "-o", str(out), "--json"]
    result = CliRunner().invoke(app, args + (["--dry-run"] if dry_run else []))
    assert result.exit_code == 0, result.output
    summary = json.loads(result.output)
    exported = out.read_bytes()
    assert summary["bytes"] == len(exported) and summary["commands"] == len(plan.commands)
    assert _received(plan, tmp_path, dry_run=dry_run) == exported
    # the listing sits beside it and decodes those same lines
    listing = Path(summary["listing"]).read_text()
    assert listing.count("; block ") == len(plan.commands)
    assert ("at 2 W, 30 mm/s" in listing) is not dry_run


def test_export_gcode_is_the_grbl_export_job(tmp_path):
    plan_file = tmp_path / "plan.json"
    save_plan(two_face_plan(fold_passes=1), plan_file)
    a, b = tmp_path / "a.gcode", tmp_path / "b.gcode"
    assert CliRunner().invoke(app, ["export-gcode", str(plan_file), "-o", str(a)]).exit_code == 0
    job = ["export-job", str(plan_file), "-o", str(b), "--listing", str(tmp_path / "b.txt")]
    assert CliRunner().invoke(app, job).exit_code == 0
    assert a.read_bytes() == b.read_bytes() and not (tmp_path / "a.gcode.listing.txt").exists()


def test_an_unknown_marker_kind_is_exit_2_and_writes_nothing(tmp_path):
    plan_file, out = tmp_path / "plan.json", tmp_path / "job.bin"
    save_plan(two_face_plan(fold_passes=1), plan_file)
    args = ["export-job", str(plan_file), "--marker-kind", "ezcad9", "-o", str(out)]
    result = CliRunner().invoke(app, args)
    assert result.exit_code == 2 and "ezcad9" in result.output and not out.exists()
    with pytest.raises(InputError, match="expected one of grbl"):
        encoder_for("ezcad9", Machine())
    assert "grbl" in marker_kinds()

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
from laserfold.controller.plan_motion import motion_blocks
from laserfold.planner.errors import InputError
from laserfold.planner.planfile import Plan, save_plan
from laserfold.planner.profiles import Machine

MACHINE = Machine().model_copy(
    update={"marker": Machine().marker.model_copy(update={"url": "sim://?time_scale=50"})}
)


class _Runs:
    """Runs of one journalled job through the executor on simulated devices, keeping each
    device so that what it received can be read back."""

    def __init__(self, plan: Plan, tmp: Path, *, dry_run: bool = False) -> None:
        self.journal = Journal(tmp / "journal.sqlite3")
        self.job = self.journal.create_job(
            "plan", plan.model_dump_json(), len(plan.commands), dry_run=dry_run, submitted_by=None
        )
        self.devices: list = []

    def _open(self, machine: Machine):
        opened = open_marker(machine.marker.url, machine)
        self.devices.append(opened.marker.device)  # type: ignore[attr-defined]
        return opened

    def run(self, control: Control, on_tick=None) -> JobState:
        options = RunOptions(
            open_marker=self._open,
            open_camera=lambda *a: None,
            watch_cooling_s=0,
            lookahead=0,
            on_tick=on_tick,
        )
        return execute_job(self.journal, self.job.id, MACHINE, control, options).state

    def received(self, run: int) -> bytes:
        """The G-code lines the device of run ``run`` received (the handshake's ``$``
        commands left out), each with the ``\\n`` it arrived with."""
        wire = self.devices[run].wire
        lines = [text for _, kind, text in wire if kind == "line" and not text.startswith("$")]
        return "".join(f"{text}\n" for text in lines).encode("ascii")


def _received(plan: Plan, tmp: Path, *, dry_run: bool = False) -> bytes:
    runs = _Runs(plan, tmp, dry_run=dry_run)
    assert runs.run(Control()) is JobState.COMPLETED
    return runs.received(0)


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


def test_a_resumed_run_sends_the_tail_of_the_export(tmp_path):
    """Stopped after a few commands and resumed: the second run sends exactly the export's
    blocks from the first command the journal does not hold executed."""
    # 5 s delays (0.1 s of wall time each at 50x): the stop, asked at the twin's 10 Hz tick,
    # lands well before the end
    plan = two_face_plan(fold_passes=4, delay_s=5.0)
    runs = _Runs(plan, tmp_path)
    control = Control()

    def stop_after_three(snap):
        if snap["done"] >= 3:
            control.request("stop", "test stop")

    assert runs.run(control, stop_after_three) is JobState.INTERRUPTED
    executed = {r.index for r in runs.journal.executed(runs.job.id)}
    assert 3 <= len(executed) < len(plan.commands)
    first = max(executed) + 1
    assert runs.run(Control()) is JobState.COMPLETED
    blocks = motion_blocks(plan.commands, MACHINE)
    encoder = encoder_for("grbl", MACHINE)
    assert runs.received(1) == encoder.encode(blocks[first:])


def _list_commands(transfers: list[bytes]) -> list[bytes]:
    """The list commands in list packets, without the framing a run may share between blocks
    (a list's ready mark and end of list, the padding after it)."""
    out = []
    for data in transfers:
        if len(data) != 0xC00:
            continue
        for k in range(0, 0xC00, 12):
            word = data[k : k + 12]
            if word[:2] == b"\x02\x80":  # listEndOfList: the rest is padding
                break
            if word[:2] != b"\x51\x80":  # listReadyMark
                out.append(word)
    return out


def test_the_lmc_export_is_the_list_commands_the_board_received(tmp_path):
    plan = two_face_plan(fold_passes=2, delay_s=0.2)
    plan_file, out = tmp_path / "plan.json", tmp_path / "job.bin"
    save_plan(plan, plan_file)
    args = ["export-job", str(plan_file), "--marker-kind", "lmc", "-o", str(out), "--json"]
    result = CliRunner().invoke(app, args)
    assert result.exit_code == 0, result.output
    exported = out.read_bytes()
    transfers, k = [], 0
    while k < len(exported):  # 12-byte single commands and 0xC00-byte packets, in order
        size = 0xC00 if exported[k + 1] & 0x80 else 12
        transfers.append(exported[k : k + size])
        k += size
    machine = Machine()
    machine = machine.model_copy(
        update={"marker": machine.marker.model_copy(update={"url": "sim-lmc://?time_scale=50"})}
    )
    boards = []

    def opener(m: Machine):
        opened = open_marker(m.marker.url, m)
        boards.append(opened.marker.device)  # type: ignore[attr-defined]
        return opened

    journal = Journal(tmp_path / "journal.sqlite3")
    job = journal.create_job(
        "plan", plan.model_dump_json(), len(plan.commands), dry_run=False, submitted_by=None
    )
    options = RunOptions(open_marker=opener, open_camera=lambda *a: None, watch_cooling_s=0)
    final = execute_job(journal, job.id, machine, Control(), options)
    assert final.state is JobState.COMPLETED, final.reason
    received = [data for _, data in boards[0].wire]
    assert _list_commands(received) == _list_commands(transfers)
    listing = Path(json.loads(result.output)["listing"]).read_text()
    assert listing.count("# block ") >= len(plan.commands) and "MARK_TO" in listing

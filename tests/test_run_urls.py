"""`laserfold run` refuses bad device URLs up front: exit 2, one line, no journal, no job."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest
from test_plan_check import GOOD, make_plan

from laserfold.planner.planfile import save_plan

LASERFOLD = str(Path(sys.executable).with_name("laserfold"))


@pytest.mark.parametrize(
    ("marker", "camera", "words"),
    [
        ("sim://?bogus=1", "none", "unknown sim option 'bogus'"),
        ("ftp://host", "none", "marker URL 'ftp://host'"),
        ("sim://", "sim://?nope=2", "unknown camera option 'nope'"),
        ("sim://", "v4l2:", "no device after v4l2:"),
    ],
)
def test_bad_device_url_is_bad_input(tmp_path: Path, marker: str, camera: str, words: str) -> None:
    plan = tmp_path / "plan.json"
    save_plan(make_plan(GOOD), plan)
    state = tmp_path / "state"
    out = subprocess.run(
        [
            LASERFOLD,
            "run",
            str(plan),
            "--marker",
            marker,
            "--camera",
            camera,
            "--state-dir",
            str(state),
        ],  # fmt: skip
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert out.returncode == 2, out.stderr
    assert words in out.stderr and len(out.stderr.strip().splitlines()) == 1, out.stderr
    assert not state.exists()


def _run(tmp_path: Path, plan: Path, *args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [LASERFOLD, "run", str(plan), "--camera", "none", "--state-dir", str(tmp_path / "state"),
         *args],
        capture_output=True,
        text=True,
        timeout=120,
    )  # fmt: skip


@pytest.mark.parametrize("as_json", [False, True])
def test_a_marker_that_does_not_open_fails_on_stderr_and_leaves_no_job(
    tmp_path: Path, as_json: bool
) -> None:
    from laserfold.controller.journal import Journal

    plan = tmp_path / "plan.json"
    save_plan(make_plan(GOOD), plan)
    out = _run(tmp_path, plan, "--marker", "/dev/ttyUSB9", *(["--json"] if as_json else []))
    assert out.returncode == 1, out.stderr
    assert out.stdout == ""
    assert "/dev/ttyUSB9" in out.stderr and "did not start" in out.stderr
    assert len(out.stderr.strip().splitlines()) == 1, out.stderr
    assert Journal(tmp_path / "state" / "journal.sqlite3").jobs() == []


@pytest.mark.parametrize("hostile", ["fifo", "long-int", "true-power"])
def test_hostile_plan_files_exit_2_in_one_line(tmp_path: Path, hostile: str) -> None:
    import os

    plan = tmp_path / "plan.json"
    text = make_plan(GOOD).model_dump_json()
    if hostile == "fifo":
        os.mkfifo(plan)
    elif hostile == "long-int":
        plan.write_text(text.replace('"index":0,', '"index":' + "7" * 5000 + ",", 1))
    else:
        plan.write_text(text.replace('"power_w":8.0', '"power_w":true', 1))
    out = _run(tmp_path, plan, "--marker", "sim://")
    assert out.returncode == 2, out.stderr
    assert len(out.stderr.strip().splitlines()) == 1 and "Traceback" not in out.stderr
    assert not (tmp_path / "state").exists()

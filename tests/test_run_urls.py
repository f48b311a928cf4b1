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
        ("sim://", "sim://?nope=2", "unknown option 'nope'"),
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

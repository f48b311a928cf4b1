"""``laserfold camera``: a camera checked and recorded from the command line."""

import json
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from laserfold.controller.cli import register_commands
from laserfold.controller.cli_common import app
from laserfold.hw.recording import FrameRecorder, read_recording

RUN = CliRunner()
register_commands()  # the whole command line, as ``laserfold`` has it


def test_sim_camera_check_and_record(tmp_path: Path) -> None:
    out = tmp_path / "frames.npy"
    result = RUN.invoke(
        app,
        [
            "camera",
            "sim://?noise=0.2&drop_every=4",
            "--seconds",
            "1",
            "--record",
            str(out),
            "--json",
        ],
    )
    assert result.exit_code == 0, result.output
    report = json.loads(result.stdout)
    assert report["size_px"] == report["profile_size_px"] == [160, 120]
    assert 3 <= report["frames"] <= 10 and report["dropped"] >= 1  # 8.7 Hz, every 4th lost
    assert 0 < report["measured_rate_hz"] <= 8.7 * 3 / 4 * 1.2  # the drops show in the rate
    assert 23.0 < report["min_c"] < report["max_c"] < 27.0  # the cold sheet and the room
    assert report["frozen_episodes"] == 0 and report["invalid_fraction"] == 0.0
    assert len(list(read_recording(out))) == report["frames"]


def test_replay_check_reports_the_recorded_frames(tmp_path: Path) -> None:
    path = tmp_path / "run.npy"
    with FrameRecorder(path, frame_rate_hz=20.0) as recorder:
        for i in range(4):
            raw = np.full((120, 160), 29815 + 100 * i, np.uint16)  # 25, 26, 27, 28 °C
            recorder.write_raw(raw, i, i * 0.05)
    result = RUN.invoke(app, ["camera", f"replay:{path}", "--seconds", "0.5", "--json"])
    assert result.exit_code == 0, result.output
    report = json.loads(result.stdout)
    assert report["frames"] == 4 and report["frozen_episodes"] == 0
    assert report["min_c"] == pytest.approx(25.0) and report["max_c"] == pytest.approx(28.0)
    assert report["measured_rate_hz"] == pytest.approx(20.0)


@pytest.mark.parametrize(
    "args, status, message",
    [
        (["none"], 2, "no camera to check"),
        (["webcam"], 2, "not one of"),
        (["sim://", "--seconds", "0"], 2, "--seconds must be"),
        (["sim://", "--record", "out.avi"], 2, "directory of PNGs"),
        (["sim://?stop_after=0", "--seconds", "0.3"], 1, "no frame from the camera"),
        (["v4l2:/dev/video-missing"], 1, "cannot open camera"),
    ],
)
def test_bad_input_and_dead_cameras(args: list[str], status: int, message: str) -> None:
    result = RUN.invoke(app, ["camera", *args, "--json"])
    assert result.exit_code == status
    assert message in result.stderr and result.stdout == ""

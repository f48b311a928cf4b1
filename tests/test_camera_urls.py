"""Camera URLs: every documented form opens the right camera; anything else is bad input."""

from pathlib import Path

import numpy as np
import pytest

from laserfold.controller.camera_urls import (
    check_camera_url,
    decoder_for,
    open_camera,
    registration_for,
)
from laserfold.hw.cameras import ReplayCamera, V4l2Camera
from laserfold.hw.recording import FrameRecorder
from laserfold.planner.errors import InputError
from laserfold.planner.profiles import CameraProfile, Machine

MACHINE = Machine()


def test_none_means_no_camera() -> None:
    assert open_camera("none", MACHINE) is None


def test_v4l2_device_and_index_take_the_profile() -> None:
    camera = open_camera("v4l2:/dev/video3", MACHINE)
    assert isinstance(camera, V4l2Camera)
    assert camera.source == "/dev/video3" and camera.frame_rate_hz == 8.7
    assert (camera.width, camera.height) == (160, 120)
    indexed = open_camera("1", MACHINE)
    assert isinstance(indexed, V4l2Camera) and indexed.source == 1


def test_flir_profile_gives_a_planck_decoder() -> None:
    profile = CameraProfile(encoding="flir_raw", emissivity=0.4)
    decoder = decoder_for(profile)
    assert decoder.encoding == "flir_raw" and decoder.planck is not None
    assert decoder.planck.emissivity == 0.4


def test_replay_url(tmp_path: Path) -> None:
    path = tmp_path / "frames.npy"
    with FrameRecorder(path, frame_rate_hz=8.7) as recorder:
        recorder.write_raw(np.full((120, 160), 30000, np.uint16), 0, 0.0)
    camera = open_camera(f"replay:{path}", MACHINE)
    assert isinstance(camera, ReplayCamera)


@pytest.mark.parametrize(
    "url, message",
    [
        ("webcam", "not one of"),
        ("v4l2:", "no device"),
        ("replay:/nonexistent/run.mkv", "no recording"),
        ("sim://host", r"sim:// or sim://\?options"),
        ("sim://?bogus=1", "unknown camera option 'bogus'"),
        ("sim://?noise=loud", "noise='loud' is not a number"),
        ("sim://?drop_every=2.5", "is not an integer"),
        ("sim://?noise=nan", "not a finite number"),
        ("sim://?noise=1&noise=2", "given twice"),
        ("sim://?noise", "malformed query"),
        ("sim://?noise=-1", "noise_c must be"),
        ("sim://?drop_every=1", "drop_every=1"),
        ("sim://?absorptivity_scale=5", "above 1"),
    ],
)
def test_bad_urls_are_input_errors(url: str, message: str) -> None:
    with pytest.raises(InputError, match=message):
        open_camera(url, MACHINE)


def test_replay_of_an_unknown_container_is_an_input_error(tmp_path: Path) -> None:
    (tmp_path / "frames.avi").write_bytes(b"")
    with pytest.raises(InputError, match="directory of PNGs"):
        open_camera(f"replay:{tmp_path / 'frames.avi'}", MACHINE)


def test_degenerate_registration_is_an_input_error() -> None:
    profile = CameraProfile(reference_px=((0, 0), (1, 1), (2, 2), (0, 5)))
    with pytest.raises(InputError, match="on one line"):
        registration_for(profile)
    assert registration_for(CameraProfile()).mm_to_px([[0.0, 0.0]])[0].tolist() == [10.0, 110.0]


@pytest.mark.parametrize(
    "url",
    ["sim://?nope=1", "sim://host", "sim://?noise=abc", "v4l2:", "replay:/no/such", "http://x"],
)
def test_check_camera_url_refuses_what_open_camera_refuses(url: str) -> None:
    with pytest.raises(InputError):
        check_camera_url(url)
    with pytest.raises(InputError):
        open_camera(url, Machine())


@pytest.mark.parametrize(
    "url", ["none", "0", "sim://", "sim://?noise=0.5&seed=2", "v4l2:/dev/video9"]
)
def test_check_camera_url_accepts_good_urls_without_opening(url: str) -> None:
    check_camera_url(url)

"""Cameras: raw decoding (centi-kelvin, FLIR Planck), recording and bit-exact replay, V4L2 path."""

from pathlib import Path

import cv2
import numpy as np
import pytest

from laserfold.hw.cameras import ReplayCamera, V4l2Camera, as_raw16
from laserfold.hw.interfaces import CameraError, Frame
from laserfold.hw.radiometry import KELVIN_OFFSET, PlanckCalibration, RawDecoder, centikelvin
from laserfold.hw.recording import FrameRecorder, read_recording, read_timestamps
from laserfold.planner.profiles import CameraProfile

PROFILE = CameraProfile()
PLANCK = PlanckCalibration(
    r1=PROFILE.planck_r1,
    r2=PROFILE.planck_r2,
    b=PROFILE.planck_b,
    f=PROFILE.planck_f,
    o=PROFILE.planck_o,
)


def raw_frames(n: int = 6, seed: int = 0) -> list[np.ndarray]:
    rng = np.random.default_rng(seed)
    frames = []
    for _ in range(n):
        raw = rng.integers(27315, 45000, (120, 160)).astype(np.uint16)
        raw[0, :5] = 0  # no reading
        raw[5, 5] = 65535  # saturated
        frames.append(raw)
    return frames


def test_centikelvin_decoding() -> None:
    raw = np.array([[27315, 29815, 42314, 42315, 0]], dtype=np.uint16)
    celsius, valid = RawDecoder("centikelvin", saturation_c=150.0).decode(raw)
    assert celsius.dtype == np.float32
    np.testing.assert_allclose(celsius[0, :4], [0.0, 25.0, 149.99, 150.0], atol=1e-4)
    assert np.isnan(celsius[0, 4])
    assert valid.tolist() == [[True, True, True, False, False]]


def test_centikelvin_encoding_inverts_decoding_for_every_code() -> None:
    raw = np.arange(65536, dtype=np.uint16).reshape(256, 256)
    celsius, valid = RawDecoder("centikelvin", saturation_c=150.0).decode(raw)
    assert np.array_equal(centikelvin(celsius, valid, 150.0), raw)


def test_planck_black_body_and_grey_body() -> None:
    decoder = RawDecoder("flir_raw", planck=PLANCK, saturation_c=150.0)
    kelvin = np.array([[273.15, 298.15, 373.15, 413.15, 424.15]])
    raw = np.rint(PLANCK.raw_of_kelvin(kelvin)).astype(np.uint16)
    # the standard FLIR conversion, written out independently of the module
    s = raw.astype(float)
    expected = PROFILE.planck_b / np.log(
        PROFILE.planck_r1 / (PROFILE.planck_r2 * (s + PROFILE.planck_o)) + PROFILE.planck_f
    )
    celsius, valid = decoder.decode(raw)
    np.testing.assert_allclose(celsius, expected - KELVIN_OFFSET, atol=1e-3)
    np.testing.assert_allclose(celsius, kelvin - KELVIN_OFFSET, atol=0.05)  # quantisation only
    assert valid.tolist() == [[True, True, True, True, False]]
    assert np.all(np.diff(celsius) > 0)


def test_planck_emissivity_recovers_a_grey_object() -> None:
    # a sheet of emissivity 0.4 at 120 °C in a 25 °C room: the camera sees its own radiance
    # plus the room's reflection, and reads far colder unless told the emissivity
    eps, t_obj, t_room = 0.4, 120.0 + KELVIN_OFFSET, 25.0 + KELVIN_OFFSET
    seen = eps * PLANCK.raw_of_kelvin(t_obj) + (1 - eps) * PLANCK.raw_of_kelvin(t_room)
    raw = np.full((2, 2), np.rint(seen), dtype=np.uint16)
    apparent, _ = RawDecoder("flir_raw", planck=PLANCK).decode(raw)
    grey = PlanckCalibration(**{**PLANCK.__dict__, "emissivity": eps, "reflected_c": 25.0})
    corrected, valid = RawDecoder("flir_raw", planck=grey).decode(raw)
    assert apparent[0, 0] < 90.0
    np.testing.assert_allclose(corrected, 120.0, atol=0.1)
    assert valid.all()


def test_planck_out_of_range_counts_are_invalid() -> None:
    raw = np.array([[0, 100, 7000]], dtype=np.uint16)  # below the offset O: no temperature
    celsius, valid = RawDecoder("flir_raw", planck=PLANCK).decode(raw)
    assert not valid.any() and np.isnan(celsius).all()


def test_decoder_configuration_errors() -> None:
    with pytest.raises(ValueError, match="Planck"):
        RawDecoder("flir_raw")
    with pytest.raises(ValueError, match="unknown camera encoding"):
        RawDecoder("rgb")  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="emissivity"):
        PlanckCalibration(1.0, 1.0, 1.0, 1.0, 0.0, emissivity=0.0)


def test_as_raw16_accepts_what_opencv_backends_return() -> None:
    raw = raw_frames(1)[0]
    assert as_raw16(raw, 160, 120) is raw
    packed = raw.astype("<u2").view(np.uint8).reshape(1, -1)  # one row of Y16 bytes
    assert np.array_equal(as_raw16(packed, 160, 120), raw)
    with pytest.raises(CameraError, match="not 16-bit radiometric"):
        as_raw16(np.zeros((120, 160, 3), np.uint8), 160, 120)
    with pytest.raises(CameraError, match="not 16-bit radiometric"):
        as_raw16(np.zeros((120, 160, 2), np.uint8), 160, 120)  # YUYV: as many bytes as Y16
    with pytest.raises(CameraError, match="profile says 80x60"):
        as_raw16(raw, 80, 60)
    with pytest.raises(CameraError, match="no image"):
        as_raw16(None, 160, 120)


@pytest.mark.parametrize("name", ["frames", "run.mkv", "run.npy"])
def test_recording_round_trip_is_bit_exact(tmp_path: Path, name: str) -> None:
    frames = raw_frames()
    indices = [0, 1, 3, 4, 5, 9]  # the camera dropped 2, 6, 7, 8
    path = tmp_path / name
    with FrameRecorder(path, frame_rate_hz=8.7) as recorder:
        for raw, index in zip(frames, indices, strict=True):
            recorder.write_raw(raw, index, 100.0 + index / 8.7)
    back = list(read_recording(path))
    assert len(back) == len(frames)
    assert all(
        np.array_equal(a, b) and b.dtype == np.uint16 for a, b in zip(frames, back, strict=True)
    )
    times = read_timestamps(path)
    assert times is not None and [i for i, _ in times] == indices

    decoder = RawDecoder("centikelvin", saturation_c=150.0)
    camera = ReplayCamera(path, realtime=False, clock=lambda: 5.0)
    camera.open()
    for raw, index in zip(frames, indices, strict=True):
        frame = camera.read(0.1)
        assert frame is not None and frame.index == index
        assert frame.timestamp_s == pytest.approx(5.0 + index / 8.7)
        celsius, valid = decoder.decode(raw)
        assert np.array_equal(frame.celsius, celsius, equal_nan=True)
        assert np.array_equal(frame.valid, valid)
    assert camera.read(0.01) is None  # the end: a camera that has stopped
    camera.close()


def test_recording_decoded_frames_keeps_saturation(tmp_path: Path) -> None:
    raw = raw_frames(1)[0]
    celsius, valid = RawDecoder("centikelvin", saturation_c=150.0).decode(raw)
    path = tmp_path / "one.npy"
    with FrameRecorder(path, frame_rate_hz=8.7) as recorder:
        recorder.write(Frame(0.0, celsius, valid, 0))
    assert np.array_equal(next(read_recording(path)), raw)


def test_npy_recording_loads_while_being_written(tmp_path: Path) -> None:
    path = tmp_path / "live.npy"
    recorder = FrameRecorder(path, frame_rate_hz=8.7)
    for i, raw in enumerate(raw_frames(3)):
        recorder.write_raw(raw, i, float(i))
        assert np.load(path).shape == (i + 1, 120, 160)  # a crash now still leaves a valid file
    recorder.close()


def test_replay_paces_frames_on_its_clock(tmp_path: Path) -> None:
    path = tmp_path / "paced.npy"
    with FrameRecorder(path, frame_rate_hz=20.0) as recorder:
        for i, raw in enumerate(raw_frames(3)):
            recorder.write_raw(raw, i, i * 0.05)
    camera = ReplayCamera(path)
    camera.open()
    first, second = camera.read(1.0), camera.read(1.0)
    assert first is not None and second is not None
    assert second.timestamp_s - first.timestamp_s == pytest.approx(0.05)
    assert camera.read(0.0) is None  # the third is not due yet


def test_replay_errors(tmp_path: Path) -> None:
    with pytest.raises(FileNotFoundError):
        ReplayCamera(tmp_path / "missing.mkv")
    with pytest.raises(ValueError, match="directory of PNGs"):
        ReplayCamera(tmp_path / "frames.avi")
    np.save(tmp_path / "float.npy", np.zeros((2, 4, 4), np.float32))
    camera = ReplayCamera(tmp_path / "float.npy", realtime=False)
    camera.open()
    with pytest.raises(CameraError, match="uint16 stack"):
        camera.read(0.1)


def test_v4l2_camera_grabs_decodes_and_reports_the_end(tmp_path: Path) -> None:
    # no device here: the same capture path on OpenCV's FFmpeg backend, reading FLIR raw counts
    kelvin = KELVIN_OFFSET + np.array([30.0, 45.0, 60.0, 75.0, 90.0])
    path = tmp_path / "flir.mkv"
    with FrameRecorder(path, frame_rate_hz=8.7) as recorder:
        for i, t in enumerate(kelvin):
            raw = np.full((120, 160), np.rint(PLANCK.raw_of_kelvin(t)), dtype=np.uint16)
            recorder.write_raw(raw, i, float(i))
    camera = V4l2Camera(
        str(path),
        decoder=RawDecoder("flir_raw", planck=PLANCK),
        clock=lambda: 42.0,
        api=cv2.CAP_FFMPEG,
    )
    camera.open()
    seen = []
    with pytest.raises(CameraError, match="stopped delivering"):
        for _ in range(50):
            frame = camera.read(2.0)
            if frame is not None:
                seen.append(frame)
    camera.close()
    assert seen and seen[-1].index == len(kelvin) - 1  # the newest frame is never dropped
    assert [f.index for f in seen] == sorted({f.index for f in seen})
    for frame in seen:
        assert frame.timestamp_s == 42.0 and frame.valid.all()
        np.testing.assert_allclose(frame.celsius, kelvin[frame.index] - KELVIN_OFFSET, atol=0.05)


def test_v4l2_camera_refuses_frames_of_another_size(tmp_path: Path) -> None:
    path = tmp_path / "small.mkv"
    with FrameRecorder(path, frame_rate_hz=8.7) as recorder:
        recorder.write_raw(raw_frames(1)[0], 0, 0.0)
    camera = V4l2Camera(str(path), decoder=RawDecoder(), resolution_px=(80, 60), api=cv2.CAP_FFMPEG)
    camera.open()
    with pytest.raises(CameraError, match="profile says 80x60"):
        for _ in range(10):
            camera.read(2.0)
    camera.close()


def test_v4l2_camera_that_cannot_open() -> None:
    camera = V4l2Camera("/dev/video-does-not-exist", decoder=RawDecoder())
    with pytest.raises(CameraError, match="cannot open"):
        camera.open()
    with pytest.raises(CameraError, match="not open"):
        camera.read(0.0)


def test_replay_continues_past_a_sidecar_cut_short(tmp_path: Path) -> None:
    path = tmp_path / "cut.npy"
    with FrameRecorder(path, frame_rate_hz=10.0) as recorder:
        for i, raw in enumerate(raw_frames(4)):
            recorder.write_raw(raw, 2 * i, i * 0.2)
    sidecar = tmp_path / "cut.npy.csv"
    sidecar.write_text("".join(sidecar.read_text().splitlines(keepends=True)[:3]))  # 2 rows
    camera = ReplayCamera(path, frame_rate_hz=10.0, realtime=False, clock=lambda: 0.0)
    camera.open()
    frames = [camera.read(0.1) for _ in range(4)]
    assert [f.index for f in frames if f is not None] == [0, 2, 3, 4]
    stamps = [f.timestamp_s for f in frames if f is not None]
    assert stamps == pytest.approx([0.0, 0.2, 0.3, 0.4])

"""The simulated camera: what it renders registers back onto the world; timing; faults."""

import time

import numpy as np
import pytest

from laserfold.controller.camera_urls import open_camera, registration_for
from laserfold.hw.frame_checks import FrameMonitor
from laserfold.hw.interfaces import CameraError, Frame
from laserfold.planner.errors import InputError
from laserfold.planner.profiles import CameraProfile, Machine, Material
from laserfold.sim_hw.camera import SimCameraFaults, SimThermalCamera
from laserfold.sim_hw.clock import SimClock
from laserfold.sim_hw.execution_log import MotionSegment
from laserfold.sim_hw.world import SimWorld

PROFILE = CameraProfile()


class ManualClock:
    """Machine time set by the test: frames come exactly when the test says.

    A camera on this clock is made without the wall-rate cap (``max_wall_hz=None``): the cap
    widens the frame period by the clock's rate over the wall, which a hand-set clock does not
    have (jumps over a few wall milliseconds), so the frame schedule depended on how fast the
    host rendered (10 ms per frame was enough to shift every index).
    """

    def __init__(self, t: float = 0.0) -> None:
        self.t = t

    def __call__(self) -> float:
        return self.t


def heated_world() -> SimWorld:
    """The default work area with a few fold passes, left to smooth out for a while."""
    world = SimWorld((0, 0), (110, 110), Material(), cell_mm=1.0)
    t = 0.0
    for y in (30.0, 50.0, 70.0):
        length = 60.0
        for _ in range(4):
            world.on_record(MotionSegment(t, t + length / 30, 25, y, 85, y, 2.0, 1))
            t += length / 30 + 0.2
    return world


def block_mean(field: np.ndarray, k: int) -> np.ndarray:
    ny, nx = field.shape[0] // k, field.shape[1] // k
    return field[: ny * k, : nx * k].reshape(ny, k, nx, k).mean(axis=(1, 3))


# a camera looking at the sheet obliquely: the far edge appears shorter (a true perspective)
OBLIQUE = CameraProfile(reference_px=((20.0, 112.0), (140.0, 112.0), (122.0, 14.0), (38.0, 14.0)))


@pytest.mark.parametrize("profile", [PROFILE, OBLIQUE], ids=["default", "oblique"])
def test_rendered_frame_registers_back_onto_the_world_within_noise(
    profile: CameraProfile,
) -> None:
    world = heated_world()
    clock = ManualClock(30.0)
    camera = SimThermalCamera(world, profile, clock, noise_c=0.3, seed=4)
    celsius, valid = camera.render(30.0)
    assert celsius.shape == (120, 160) and celsius.dtype == np.float32 and valid.all()
    # outside the sheet the camera sees the table at ambient
    assert abs(float(np.mean(celsius[:5, :5])) - 25.0) < 0.5

    registration = registration_for(profile)
    field, mask = registration.sample_to_grid(Frame(30.0, celsius, valid, 0), (0, 0), 2.0, (55, 55))
    truth = block_mean(world.field_at(30.0), 2)
    assert mask.all()
    rise = truth.max() - 25.0
    assert rise > 5.0
    error = field - truth
    assert abs(float(np.mean(error))) < 0.1  # no bias
    assert float(np.sqrt(np.mean(error**2))) < 0.3 + 0.05 * rise  # noise plus the optics' blur
    # the hottest reading lies on the hottest line, where the truth is within noise of its
    # maximum (along the line the field is nearly flat: the noise picks the cell)
    hottest = np.unravel_index(np.argmax(truth), truth.shape)
    seen = np.unravel_index(np.argmax(field), field.shape)
    assert abs(int(seen[0]) - int(hottest[0])) <= 1
    assert truth[seen] >= truth.max() - 0.5


def test_saturated_pixels_read_the_limit_and_are_invalid() -> None:
    world = SimWorld((0, 0), (110, 110), Material(), cell_mm=1.0)
    world.on_record(MotionSegment(0.0, 2.0, 45, 55, 65, 55, 20.0, 1))  # a slow pass at cut power
    camera = SimThermalCamera(world, PROFILE, ManualClock(), noise_c=0.0)
    celsius, valid = camera.render(2.0)
    assert world.peak_c > 150.0
    assert (~valid).any()
    assert np.all(celsius[~valid] == pytest.approx(150.0, abs=0.006))
    assert np.all(celsius[valid] < 150.0)


def test_frames_are_due_at_the_frame_rate_of_machine_time() -> None:
    clock = SimClock(time_scale=5.0)
    SimThermalCamera(heated_world(), PROFILE, clock).render(0.2)  # load compiled kernels
    camera = SimThermalCamera(heated_world(), PROFILE, clock, max_wall_hz=None)
    camera.open()
    frames = []
    for _ in range(9):
        frame = camera.read(1.0)
        assert frame is not None and frame.timestamp_s <= clock()  # never from the future
        frames.append(frame)
    camera.close()
    # every frame sits on the 8.7 Hz schedule; a frame missed under load is an index gap
    first = frames[0]
    for frame in frames[1:]:
        assert frame.index > first.index
        assert frame.timestamp_s - first.timestamp_s == pytest.approx(
            (frame.index - first.index) / 8.7
        )
    span = frames[-1].timestamp_s - first.timestamp_s
    assert span >= 8 / 8.7 - 1e-9


def test_wall_rate_cap_spaces_frames_out_in_machine_time() -> None:
    clock = SimClock(time_scale=200.0)
    camera = SimThermalCamera(heated_world(), PROFILE, clock, max_wall_hz=40.0)
    camera.open()
    start = time.monotonic()
    frames = [camera.read(1.0) for _ in range(8)]
    wall = time.monotonic() - start
    camera.close()
    assert all(f is not None for f in frames)
    stamps = np.array([f.timestamp_s for f in frames if f is not None])
    indices = np.array([f.index for f in frames if f is not None])
    # 40 frames per wall second at 200x: one frame per 5 machine seconds, not per 0.115 s
    np.testing.assert_allclose(np.diff(stamps) / np.diff(indices), 200.0 / 40.0)
    assert wall >= 6 / 40.0  # no faster than the cap


def test_a_reader_that_falls_behind_loses_frames() -> None:
    clock = ManualClock(0.0)
    camera = SimThermalCamera(heated_world(), PROFILE, clock, max_wall_hz=None)
    camera.open()
    first = camera.read(0.1)
    clock.t = 1.0  # the reader comes back a second later
    later = camera.read(0.1)
    assert first is not None and later is not None
    assert first.index == 0 and later.index == int(1.0 * 8.7)
    assert later.timestamp_s == pytest.approx(later.index / 8.7)
    assert camera.read(0.0) is None  # the next one is not due yet


def test_faults_drop_freeze_and_stop() -> None:
    faults = SimCameraFaults(drop_every=4, freeze_at=5, freeze_frames=3, stop_after=9)
    clock = ManualClock(0.0)
    camera = SimThermalCamera(
        heated_world(), PROFILE, clock, faults=faults, noise_c=0.3, max_wall_hz=None
    )
    camera.open()
    monitor = FrameMonitor(frozen_after=2)
    frames, checks = [], []
    for k in range(14):
        clock.t = k / 8.7 + 1e-9
        frame = camera.read(0.0)
        if frame is not None:
            frames.append(frame)
            checks.append(monitor.check(frame))
    # every 4th frame lost: 3, 7, 11; delivery stops after 9 frames
    assert [f.index for f in frames] == [0, 1, 2, 4, 5, 6, 8, 9, 10]
    assert [c.dropped for c in checks] == [0, 0, 0, 1, 0, 0, 1, 0, 0]
    # frames 5, 6 repeat frame 4's image (7 is dropped); 8 is fresh again
    assert [c.repeats for c in checks] == [0, 0, 0, 0, 1, 2, 0, 0, 0]
    assert monitor.frozen_episodes == 1
    start = time.monotonic()
    assert camera.read(0.05) is None  # stopped: it waits, then nothing
    assert time.monotonic() - start >= 0.04


def test_sim_url_builds_the_world_and_the_camera() -> None:
    machine = Machine()
    clock = ManualClock(0.0)
    camera = open_camera(
        "sim://?noise=0.1&seed=3&drop_every=5&absorptivity_scale=1.1&convection_scale=0.9"
        "&max_wall_hz=0",
        machine,
        clock=clock,
        material=Material(),
    )
    assert isinstance(camera, SimThermalCamera)
    assert camera.noise_c == 0.1 and camera.faults.drop_every == 5 and camera.seed == 3
    assert camera.world.material.absorptivity == pytest.approx(0.385)
    assert camera.world.material.convection_w_m2k == pytest.approx(9.0)
    assert camera.world.shape == (256, 256)  # the default work area in the cell budget
    camera.open()
    frame = camera.read(0.0)
    assert frame is not None and frame.celsius.shape == (120, 160)


def test_sim_url_with_a_world_made_elsewhere() -> None:
    world = SimWorld((10, 10), (50, 40), Material())
    camera = open_camera("sim://", Machine(), world=world)
    assert isinstance(camera, SimThermalCamera) and camera.world is world
    with pytest.raises(InputError, match="made elsewhere"):
        open_camera("sim://?convection_scale=2", Machine(), world=world)


def test_camera_must_be_open() -> None:
    camera = SimThermalCamera(heated_world(), PROFILE, ManualClock())
    with pytest.raises(CameraError, match="not open"):
        camera.read(0.0)


def test_flir_raw_camera_reads_true_only_with_the_right_emissivity() -> None:
    world = heated_world()  # stainless steel: emissivity 0.4 in the default material
    lepton = SimThermalCamera(world, PROFILE, ManualClock(), noise_c=0.0)
    truth, _ = lepton.render(30.0)

    def flir(emissivity: float) -> np.ndarray:
        profile = CameraProfile(encoding="flir_raw", emissivity=emissivity)
        camera = open_camera("sim://?noise=0", Machine(camera=profile), world=world)
        assert isinstance(camera, SimThermalCamera)
        celsius, valid = camera.render(30.0)
        assert valid.all()
        return celsius

    hot = truth > 25.0 + 0.5 * (truth.max() - 25.0)
    np.testing.assert_allclose(flir(0.4), truth, atol=0.05)  # set right: the true temperature
    apparent = flir(1.0)  # left at 1: a grey sheet looks colder than it is
    excess = (apparent[hot] - 25.0) / (truth[hot] - 25.0)
    assert np.all((0.3 < excess) & (excess < 0.5))  # about the emissivity, 0.4
    assert np.allclose(apparent[:5, :5], 25.0, atol=0.01)  # at ambient, nothing to correct


def test_flir_raw_camera_saturates_at_its_reading() -> None:
    world = SimWorld((0, 0), (110, 110), Material(), cell_mm=1.0)
    world.on_record(MotionSegment(0.0, 2.0, 45, 55, 65, 55, 20.0, 1))
    profile = CameraProfile(encoding="flir_raw", emissivity=0.4)
    camera = open_camera("sim://?noise=0", Machine(camera=profile), world=world)
    assert isinstance(camera, SimThermalCamera)
    celsius, valid = camera.render(2.0)
    assert (~valid).any() and np.all(celsius[~valid] >= 150.0)
    assert np.all(celsius[~valid] < 150.1) and np.all(celsius[valid] < 150.0)


def test_latency_delays_delivery_not_the_capture_time() -> None:
    clock = ManualClock(0.0)
    camera = open_camera(
        "sim://?latency=0.3&max_wall_hz=0", Machine(), world=heated_world(), clock=clock
    )
    assert isinstance(camera, SimThermalCamera)
    camera.open()
    clock.t = 0.2
    assert camera.read(0.0) is None  # frame 0 was captured at 0 but is still in the pipeline
    clock.t = 0.31
    frame = camera.read(0.0)
    assert frame is not None and frame.index == 0 and frame.timestamp_s == 0.0
    clock.t = 0.3 + 1 / 8.7 + 1e-6
    frame = camera.read(0.0)
    assert frame is not None and frame.index == 1
    assert frame.timestamp_s == pytest.approx(1 / 8.7)

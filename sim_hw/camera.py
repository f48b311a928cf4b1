"""The simulated thermal camera: the true sheet of a :class:`SimWorld`, seen as a camera sees it.

Each frame is the world's field at the frame's machine time, drawn through the camera's optics
(:class:`~laserfold.hw.optics.CameraOptics`: each pixel the mean over its footprint on the
sheet, through the perspective view of the profile's reference points, the homography
registration inverts; then the lens blur), with sensor noise, turned into the raw frame the
profile's camera would send (Lepton centi-kelvin, or FLIR counts of a grey sheet) and decoded
by the real
:class:`~laserfold.hw.radiometry.RawDecoder`, so it saturates (at ``saturation_c``, ``valid=False``)
exactly as a real frame would. Outside the sheet the camera sees the table at ambient.

Timing: frames are due every ``1 / frame_rate_hz`` seconds of machine time on ``clock``. A
time-scaled simulation would deliver them ``time_scale`` times faster in wall time, so
``max_wall_hz`` caps the wall rate by spacing frames further apart in machine time (their
indices stay consecutive: nothing is lost). A reader that falls more than a frame behind loses
the frames it missed, as with a real camera, and sees the gap in ``Frame.index``.

Faults on request, deterministic: ``drop_every=N`` loses every N-th frame, ``freeze_at=N`` with
``freeze_frames=M`` repeats frame N-1's image M times (a hung bridge, a Lepton's flat-field
correction), ``stop_after=N`` stops delivering after N frames (``read`` then times out).
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from laserfold.hw.cameras import ClockPacer
from laserfold.hw.interfaces import CameraError, Frame, ThermalCamera
from laserfold.hw.optics import CameraOptics
from laserfold.hw.radiometry import KELVIN_OFFSET, RawDecoder, centikelvin
from laserfold.hw.registration import Registration
from laserfold.planner.profiles import CameraProfile

from .world import SimWorld


@dataclass(frozen=True)
class SimCameraFaults:
    """Deterministic faults of the simulated camera (0 / None: off)."""

    drop_every: int = 0
    stop_after: int | None = None
    freeze_at: int | None = None
    freeze_frames: int = 0

    def __post_init__(self) -> None:
        if self.drop_every < 0 or self.freeze_frames < 0:
            raise ValueError("drop_every and freeze_frames must not be negative")
        if self.drop_every == 1:
            raise ValueError("drop_every=1 would drop every frame; use stop_after=0")
        if self.stop_after is not None and self.stop_after < 0:
            raise ValueError("stop_after must not be negative")
        if self.freeze_at is not None and self.freeze_at < 1:
            raise ValueError("freeze_at must be at least 1 (frame 0 has nothing to repeat)")


class SimThermalCamera(ThermalCamera):
    """A radiometric camera looking at a :class:`SimWorld`.

    Parameters
    ----------
    world : the true sheet
    profile : frame rate, resolution, reference points, saturation
    clock : machine seconds (the simulated marker's clock)
    noise_c : standard deviation of the sensor noise (°C); a Lepton's NETD is about 0.05 °C,
        its radiometric accuracy a few °C; the default lies between
    psf_px : standard deviation of the optical blur (pixels); default the profile's ``psf_px``
    max_wall_hz : cap on frames per wall-clock second (None: no cap)
    decoder : how the camera's raw frames are read (default: Lepton centi-kelvin). With a
        ``flir_raw`` decoder the camera produces raw counts of a FLIR sensor looking at a grey
        sheet of the world's emissivity reflecting the room at ambient, and the decoder's
        emissivity setting (the profile's) decides how true the reading is, as at a real
        machine; a Lepton in radiometric mode is taken as set to the right emissivity.
    latency_s : machine seconds from capture to delivery (a Lepton pipeline takes a few
        frames); frames keep their capture time, so a guard sees how late they come
    """

    def __init__(
        self,
        world: SimWorld,
        profile: CameraProfile,
        clock: Callable[[], float] = time.monotonic,
        *,
        noise_c: float = 0.3,
        psf_px: float | None = None,
        faults: SimCameraFaults | None = None,
        seed: int = 0,
        max_wall_hz: float | None = 30.0,
        decoder: RawDecoder | None = None,
        latency_s: float = 0.0,
    ) -> None:
        if not (noise_c >= 0 and math.isfinite(noise_c)):
            raise ValueError(f"noise_c must be a non-negative number, got {noise_c}")
        psf_px = profile.psf_px if psf_px is None else psf_px
        if not (latency_s >= 0 and math.isfinite(latency_s)):
            raise ValueError(f"latency_s must be a non-negative number, got {latency_s}")
        if max_wall_hz is not None and not (max_wall_hz > 0 and math.isfinite(max_wall_hz)):
            raise ValueError(f"max_wall_hz must be positive, got {max_wall_hz}")
        self.world = world
        self.profile = profile
        self.clock = clock
        self.frame_rate_hz = profile.frame_rate_hz
        self.noise_c = noise_c
        self.psf_px = psf_px
        self.faults = faults or SimCameraFaults()
        self.seed = seed
        self.max_wall_hz = max_wall_hz
        self.latency_s = latency_s
        self.width, self.height = profile.resolution_px
        self.registration = Registration(profile.reference_mm, profile.reference_px)
        self.decoder = decoder or RawDecoder("centikelvin", saturation_c=profile.saturation_c)
        self.optics = CameraOptics(self.registration, (self.height, self.width), psf_px)
        self.optics.footprint(world.origin_mm, world.cell_mm, world.shape)  # built once, now
        self._rng = np.random.default_rng(seed)
        self._pacer = ClockPacer(clock)
        self._open = False
        self._index = 0
        self._due = 0.0
        self._delivered = 0
        self._last: Frame | None = None

    def open(self) -> None:
        self._rng = np.random.default_rng(self.seed)
        self._pacer = ClockPacer(self.clock)
        self._index, self._delivered, self._last = 0, 0, None
        self._due = self.clock()
        self._open = True

    def close(self) -> None:
        self._open = False

    def read(self, timeout_s: float) -> Frame | None:
        if not self._open:
            raise CameraError("simulated camera not open")
        deadline = time.monotonic() + max(0.0, timeout_s)
        stop_after = self.faults.stop_after
        while True:
            if stop_after is not None and self._delivered >= stop_after:
                time.sleep(max(0.0, deadline - time.monotonic()))
                return None
            if not self._pacer.wait_until(self._due + self.latency_s, deadline - time.monotonic()):
                return None
            period = self._period()
            behind = self.clock() - self.latency_s - self._due
            if behind > period:
                missed = math.floor(behind / period)
                self._index += missed
                self._due += missed * period
            index, stamp = self._index, self._due
            self._index += 1
            self._due += period
            if self.faults.drop_every and (index + 1) % self.faults.drop_every == 0:
                continue
            frame = self._frame(index, stamp)
            self._delivered += 1
            self._last = frame
            return frame

    def render(self, t: float) -> tuple[np.ndarray, np.ndarray]:
        """The (h, w) image (°C, valid) the camera makes of the world at machine time ``t``."""
        world = self.world
        image = self.optics.image(
            world.field_at(t), world.origin_mm, world.cell_mm, world.ambient_c
        )
        if self.noise_c > 0:
            # fresh white noise every frame: windows of one shared noise field (cheaper) made
            # frames' noise correlated, which a calibration's error bars then had to absorb
            noise = self._rng.standard_normal(image.shape, dtype=np.float32)
            image = image + noise * np.float32(self.noise_c)
        planck = self.decoder.planck
        saturation = self.decoder.saturation_c
        if planck is None:
            # the sensor clips at its range: a saturated pixel reads the limit, never more
            clipped = np.minimum(image, saturation)
            raw = centikelvin(clipped, np.ones(clipped.shape, bool), saturation)
        else:
            eps = self.world.material.emissivity
            counts = eps * planck.raw_of_kelvin(image + KELVIN_OFFSET) + (
                1 - eps
            ) * planck.raw_of_kelvin(self.world.ambient_c + KELVIN_OFFSET)
            # the range ends where the camera's own reading reaches the saturation level
            own = planck.emissivity
            limit = own * planck.raw_of_kelvin(saturation + KELVIN_OFFSET) + (
                1 - own
            ) * planck.raw_of_kelvin(planck.reflected_c + KELVIN_OFFSET)
            raw = np.clip(np.rint(counts), 0, min(math.ceil(limit), 65535)).astype(np.uint16)
        return self.decoder.decode(raw)

    def _frame(self, index: int, stamp: float) -> Frame:
        freeze_at = self.faults.freeze_at
        if (
            freeze_at is not None
            and freeze_at <= index < freeze_at + self.faults.freeze_frames
            and self._last is not None
        ):
            return Frame(stamp, self._last.celsius.copy(), self._last.valid.copy(), index)
        celsius, valid = self.render(stamp)
        return Frame(stamp, celsius, valid, index)

    def _period(self) -> float:
        """Machine seconds between frames: the frame rate, or wider under the wall-rate cap."""
        period = 1.0 / self.frame_rate_hz
        if self.max_wall_hz is not None:
            period = max(period, (self._pacer.rate() or 1.0) / self.max_wall_hz)
        return period

"""Choosing the thermal camera by URL (DESIGN.md), and the objects a profile implies.

- ``sim://?…`` the simulated camera looking at a simulated world; options in the query:
  camera ``noise`` (°C), ``psf`` (px), ``seed``, ``max_wall_hz`` (0: no cap), ``latency``
  (s from capture to delivery); faults ``drop_every``, ``stop_after``, ``freeze_at``,
  ``freeze_frames``; world (only when the world is built here) ``absorptivity_scale``,
  ``convection_scale``, ``conductivity_scale``, ``cell_mm``.
- ``v4l2:/dev/videoN`` or an OpenCV index (``0``) a radiometric camera through OpenCV's V4L2.
- ``replay:FILE`` recorded frames (a PNG directory, ``.mkv`` or ``.npy``).
- ``none`` no camera (the job runs on the model alone).

A malformed URL, an unknown option or a bad value is an :class:`InputError` naming it.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any
from urllib.parse import urlsplit

from laserfold.hw.cameras import ReplayCamera, V4l2Camera
from laserfold.hw.interfaces import ThermalCamera
from laserfold.hw.radiometry import PlanckCalibration, RawDecoder
from laserfold.hw.registration import Registration
from laserfold.hw.url_options import OptionKind, parse_options
from laserfold.planner.errors import InputError
from laserfold.planner.profiles import CameraProfile, Machine, Material

if TYPE_CHECKING:
    from laserfold.sim_hw.camera import SimThermalCamera
    from laserfold.sim_hw.world import SimWorld

Clock = Callable[[], float]

_CAMERA_OPTIONS: dict[str, OptionKind] = {
    "noise": float,
    "psf": float,
    "seed": int,
    "max_wall_hz": float,
    "drop_every": int,
    "stop_after": int,
    "freeze_at": int,
    "freeze_frames": int,
    "latency": float,
}
_WORLD_OPTIONS: dict[str, OptionKind] = {
    "absorptivity_scale": float,
    "convection_scale": float,
    "conductivity_scale": float,
    "cell_mm": float,
}
_FORMS = "sim://?…, v4l2:/dev/videoN, an OpenCV index, replay:FILE or none"


def open_camera(
    url: str,
    machine: Machine,
    *,
    world: SimWorld | None = None,
    clock: Clock | None = None,
    material: Material | None = None,
    sheet_mm: tuple[Sequence[float], Sequence[float]] | None = None,
) -> ThermalCamera | None:
    """The camera ``url`` names, configured from ``machine.camera``; None for ``none``.

    For ``sim://`` the camera looks at ``world`` when given (the caller has subscribed it to
    the simulated marker); otherwise a world is built here over ``sheet_mm`` (origin, size;
    default the machine's work area) from ``material`` (default profile) with the URL's world
    options, and the caller subscribes ``camera.world.on_record`` to the marker. ``clock`` is
    the machine clock frames are stamped with (``time.monotonic`` by default; pass the
    simulated marker's clock so frames and marker events share one time).
    """
    check_camera_url(url)
    text = url.strip()
    profile = machine.camera
    clock = clock or time.monotonic
    if text == "none":
        return None
    if text.startswith("sim:"):
        return _sim_camera(text, machine, world, clock, material, sheet_mm)
    if text.startswith("replay:"):
        path = Path(text[len("replay:") :])
        try:
            return ReplayCamera(
                path,
                frame_rate_hz=profile.frame_rate_hz,
                saturation_c=profile.saturation_c,
                clock=clock,
            )
        except ValueError as e:
            raise InputError(f"camera URL {url!r}: {e}") from None
    if text.startswith("v4l2:"):
        return _v4l2(text[len("v4l2:") :], profile, clock)
    return _v4l2(int(text), profile, clock)


def check_camera_url(url: str) -> None:
    """Raise :class:`InputError` unless ``url`` is a camera URL :func:`open_camera` accepts,
    opening nothing: a job refuses a bad URL before a byte goes to the marker."""
    text = url.strip()
    if text == "none" or text.isdigit():
        return
    if text.startswith("sim:"):
        _sim_options(text)
        return
    if text.startswith("replay:"):
        if not Path(text[len("replay:") :]).exists():
            raise InputError(f"camera URL {url!r}: no recording at {text[len('replay:') :]}")
        return
    if text.startswith("v4l2:"):
        if not text[len("v4l2:") :]:
            raise InputError(f"camera URL {url!r}: no device after v4l2: (e.g. v4l2:/dev/video0)")
        return
    raise InputError(f"camera URL {url!r} is not one of {_FORMS}")


def decoder_for(profile: CameraProfile) -> RawDecoder:
    """The raw decoder the profile's encoding and constants describe."""
    planck = None
    if profile.encoding == "flir_raw":
        planck = PlanckCalibration(
            r1=profile.planck_r1,
            r2=profile.planck_r2,
            b=profile.planck_b,
            f=profile.planck_f,
            o=profile.planck_o,
            emissivity=profile.emissivity,
            reflected_c=profile.reflected_c,
        )
    return RawDecoder(profile.encoding, saturation_c=profile.saturation_c, planck=planck)


def registration_for(profile: CameraProfile) -> Registration:
    """The homography of the profile's reference points; degenerate points are bad input."""
    try:
        return Registration(profile.reference_mm, profile.reference_px)
    except ValueError as e:
        raise InputError(f"camera profile: {e}") from None


def _v4l2(device: str | int, profile: CameraProfile, clock: Clock) -> V4l2Camera:
    return V4l2Camera(
        device,
        decoder=decoder_for(profile),
        frame_rate_hz=profile.frame_rate_hz,
        resolution_px=profile.resolution_px,
        clock=clock,
    )


def _sim_camera(
    url: str,
    machine: Machine,
    world: SimWorld | None,
    clock: Clock,
    material: Material | None,
    sheet_mm: tuple[Sequence[float], Sequence[float]] | None,
) -> SimThermalCamera:
    # imported here: a real camera needs none of the simulation (nor its numba start-up)
    from laserfold.sim_hw.camera import SimCameraFaults, SimThermalCamera
    from laserfold.sim_hw.clock import SimClock
    from laserfold.sim_hw.world import Perturbation, SimWorld, world_cell_mm

    options = _sim_options(url)
    world_options = {k: options.pop(k) for k in list(options) if k in _WORLD_OPTIONS}
    try:
        if world is None:
            origin, size = sheet_mm or (machine.work_area_origin_mm, machine.work_area_size_mm)
            perturb = Perturbation(**{k: v for k, v in world_options.items() if k != "cell_mm"})
            true_material = perturb.apply(material or Material())
            # a time-scaled simulation must keep up: the world's cell follows the clock's scale
            scale = clock.time_scale if isinstance(clock, SimClock) else 1.0
            cell = world_options.get("cell_mm")
            world = SimWorld(
                origin,
                size,
                material or Material(),
                cell_mm=world_cell_mm(size, true_material, scale) if cell is None else cell,
                perturb=perturb,
            )
        elif world_options:
            raise InputError(
                f"camera URL {url!r}: {', '.join(sorted(world_options))} configure the simulated "
                "world, which was made elsewhere (set them where the world is made)"
            )
        faults = SimCameraFaults(
            drop_every=options.get("drop_every", 0),
            stop_after=options.get("stop_after"),
            freeze_at=options.get("freeze_at"),
            freeze_frames=options.get("freeze_frames", 0),
        )
        wall = options.get("max_wall_hz", 30.0)
        return SimThermalCamera(
            world,
            machine.camera,
            clock,
            noise_c=options.get("noise", 0.3),
            psf_px=options.get("psf"),
            faults=faults,
            seed=options.get("seed", 0),
            max_wall_hz=wall if wall > 0 else None,
            decoder=decoder_for(machine.camera),
            latency_s=options.get("latency", 0.0),
        )
    except ValueError as e:
        raise InputError(f"camera URL {url!r}: {e}") from None


def _sim_options(url: str) -> dict[str, Any]:
    parts = urlsplit(url)
    if parts.scheme != "sim" or parts.netloc or parts.path not in ("", "/") or parts.fragment:
        raise InputError(f"camera URL {url!r}: a simulated camera is sim:// or sim://?options")
    return _options(url, parts.query)


def _options(url: str, query: str) -> dict[str, Any]:
    known = {**_CAMERA_OPTIONS, **_WORLD_OPTIONS}
    return parse_options(query, known, family="camera", context=f"camera URL {url!r}: ")

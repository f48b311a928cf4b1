"""Camera path benchmark: registration onto the model grid, the simulated camera, the world.

The controller registers every frame (8.7 Hz for a Lepton or FLIR ONE, up to 30 Hz for larger
cameras) and, in simulation, renders every frame from the simulated world; both must leave
most of a core to the twin and the marker. Measured here, per frame (median of repeated runs):

- ``register_ms_160``: a 160 x 120 frame onto a 50 x 50 grid (2.2 mm cells);
- ``register_ms_640``: a 640 x 480 frame onto a 200 x 200 grid (0.55 mm cells);
- ``render_ms_160`` / ``render_ms_640``: the simulated camera's frame of a 110 x 110 mm world
  at 1 mm cells, cooling on from the previous frame;
- ``world_speedup``: machine seconds of fold passes the world simulates per wall second
  (how far a time-scaled simulation can go before the world falls behind);
- ``cpu_fraction_8_7hz`` / ``cpu_fraction_30hz``: share of one core that registration plus
  rendering take at those rates (160 x 120 at 8.7 Hz, 640 x 480 at 30 Hz).

    .venv/bin/python bench/camera.py [--json]

Targets: register ≤ 1 ms at 160 x 120 and ≤ 5 ms at 640 x 480; simulated camera and
registration together ≤ 5 % of a core at 8.7 Hz.
"""

from __future__ import annotations

import statistics
import time
from collections.abc import Callable, Iterator

import numpy as np
from _common import bench_parser, report

from laserfold.hw.interfaces import Frame
from laserfold.hw.registration import Registration
from laserfold.planner.profiles import CameraProfile, Material
from laserfold.sim_hw.camera import SimThermalCamera
from laserfold.sim_hw.execution_log import MotionSegment
from laserfold.sim_hw.world import SimWorld


def median_ms(fn: Callable[[], object], repeats: int) -> float:
    fn()  # first call builds caches; not what a running job pays
    times = []
    for _ in range(repeats):
        started = time.perf_counter()
        fn()
        times.append(time.perf_counter() - started)
    return statistics.median(times) * 1e3


def profile_at(scale: int) -> CameraProfile:
    """The default view at ``scale`` times the Lepton's resolution."""
    base = CameraProfile()
    return base.model_copy(
        update={
            "resolution_px": (160 * scale, 120 * scale),
            "reference_px": tuple((x * scale, y * scale) for x, y in base.reference_px),
        }
    )


def heated_world() -> SimWorld:
    world = SimWorld((0, 0), (110, 110), Material(), cell_mm=1.0)
    t = 0.0
    for k in range(10):
        y = 20.0 + 7.0 * k
        world.on_record(MotionSegment(t, t + 2.0, 25, y, 85, y, 2.0, k))
        t += 2.1
    world.field_at(t)
    return world


def main() -> None:
    parser = bench_parser(__doc__)
    args = parser.parse_args()
    rng = np.random.default_rng(0)
    result: dict[str, float] = {}

    for scale, cells, cell_mm in ((1, 50, 2.2), (4, 200, 0.55)):
        profile = profile_at(scale)
        w, h = profile.resolution_px
        registration = Registration(profile.reference_mm, profile.reference_px)
        frame = Frame(
            0.0,
            (25 + 50 * rng.random((h, w))).astype(np.float32),
            rng.random((h, w)) > 0.01,
            0,
        )

        def register(
            reg: Registration = registration, f: Frame = frame, n: int = cells, c: float = cell_mm
        ) -> object:
            return reg.sample_to_grid(f, (0.0, 0.0), c, (n, n))

        result[f"register_ms_{160 * scale}"] = round(median_ms(register, 50), 3)

        world = heated_world()
        camera = SimThermalCamera(world, profile, lambda: 0.0)
        times = iter(21.0 + np.arange(10_000) / 8.7)

        def render(cam: SimThermalCamera = camera, t: Iterator[float] = times) -> object:
            return cam.render(next(t))

        result[f"render_ms_{160 * scale}"] = round(median_ms(render, 50), 3)

    world = SimWorld((0, 0), (110, 110), Material(), cell_mm=1.0)
    passes, t = 30, 0.0
    for k in range(passes):
        y = 10.0 + 3.0 * k
        world.on_record(MotionSegment(t, t + 2.0, 25, y, 85, y, 2.0, k))
        t += 2.05
    started = time.perf_counter()
    world.field_at(t)
    result["world_speedup"] = round(t / (time.perf_counter() - started), 1)
    result["cpu_fraction_8_7hz"] = round(
        8.7 * (result["register_ms_160"] + result["render_ms_160"]) / 1e3, 4
    )
    result["cpu_fraction_30hz"] = round(
        30 * (result["register_ms_640"] + result["render_ms_640"]) / 1e3, 4
    )

    report(result, args.json, "{:>20}: {}")


if __name__ == "__main__":
    main()

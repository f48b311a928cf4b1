"""End to end: the real GRBL driver runs a pass on the simulated marker (a real pty), the world
heats from what the device executed, and the simulated camera sees it where the pass was."""

import numpy as np

from laserfold.controller.camera_urls import open_camera, registration_for
from laserfold.controller.marker_urls import open_marker
from laserfold.hw import gcode
from laserfold.hw.interfaces import MarkerBlock, MarkerEventKind
from laserfold.planner.profiles import Machine, Material
from laserfold.sim_hw.camera import SimThermalCamera


def test_a_pass_on_the_simulated_marker_shows_up_in_the_camera() -> None:
    machine = Machine()
    opened = open_marker("sim://?time_scale=20", machine)
    marker, clock = opened.marker, opened.clock
    camera = open_camera("sim://?noise=0.2&seed=1", machine, clock=clock, material=Material())
    assert isinstance(camera, SimThermalCamera)
    marker.device.add_listener(camera.world.on_record)  # type: ignore[attr-defined]
    registration = registration_for(machine.camera)
    try:
        marker.connect()
        # three fold passes (2 W at 30 mm/s) along y = 40 from x = 30 to 80
        for tag in range(3):
            lines, laser_on = gcode.pass_lines(
                (30.0, 40.0), (80.0, 40.0), 100.0, 30.0, max_piece_s=0.5
            )
            marker.submit(MarkerBlock(tag, tuple(lines), laser_on))
        camera.open()
        finished: dict[int, float] = {}
        frames = []
        while len(finished) < 3:
            for event in marker.events(0.0):
                assert event.kind is not MarkerEventKind.FAULT, event.detail
                if event.kind is MarkerEventKind.FINISHED and event.tag is not None:
                    finished[event.tag] = event.time_s
            frame = camera.read(0.5)
            if frame is not None:
                frames.append(frame)
            assert clock() < 600.0, "the passes did not finish"  # 30 s of wall time
        after = camera.read(2.0)
        assert after is not None
    finally:
        marker.shutdown()
        camera.close()

    # frames are stamped in the marker's machine seconds, in order
    stamps = [f.timestamp_s for f in frames] + [after.timestamp_s]
    assert stamps == sorted(stamps) and after.timestamp_s >= max(finished.values()) - 1.0
    hottest_frame = max(frames + [after], key=lambda f: float(np.max(f.celsius[f.valid])))
    field, mask = registration.sample_to_grid(hottest_frame, (0.0, 0.0), 2.0, (55, 55))
    assert mask.all()
    j, i = np.unravel_index(np.nanargmax(field), field.shape)
    hottest = ((i + 0.5) * 2.0, (j + 0.5) * 2.0)
    assert 28.0 <= hottest[0] <= 82.0 and abs(hottest[1] - 40.0) <= 3.0
    assert float(np.nanmax(field)) > 30.0  # far above ambient and the 0.2 °C noise
    far = field[45:, :]  # y ≥ 90 mm, far from the passes
    assert abs(float(np.nanmean(far)) - 25.0) < 0.5

"""End to end: the real GRBL driver runs a pass on the simulated marker (a real pty), the world
heats from what the device executed, and the simulated camera sees it where the pass was."""

import numpy as np

from laserfold.controller.camera_urls import open_camera, registration_for
from laserfold.controller.marker_urls import open_marker
from laserfold.controller.plan_motion import mark_moves
from laserfold.hw.interfaces import MarkerEventKind, MotionBlock
from laserfold.planner.profiles import Machine, Material
from laserfold.sim_hw.camera import SimThermalCamera


def test_a_pass_on_the_simulated_marker_shows_up_in_the_camera() -> None:
    machine = Machine()
    opened = open_marker("sim://?time_scale=20", machine)
    marker, clock = opened.marker, opened.clock
    camera = open_camera(
        "sim://?noise=0.2&seed=1&cell_mm=0.5", machine, clock=clock, material=Material()
    )
    assert isinstance(camera, SimThermalCamera)
    marker.device.add_listener(camera.world.on_record)  # type: ignore[attr-defined]
    registration = registration_for(machine.camera)
    try:
        marker.connect()
        # three fold passes (2 W at 30 mm/s) along y = 40 from x = 30 to 80
        for index in range(3):
            moves, laser_on = mark_moves((30.0, 40.0), (80.0, 40.0), 2.0, 30.0, max_piece_s=0.5)
            marker.submit(MotionBlock(index, tuple(moves), laser_on))
        camera.open()
        finished: dict[int, float] = {}
        frames = []
        while len(finished) < 3:
            for event in marker.events(0.0):
                assert event.kind is not MarkerEventKind.FAULT, event.detail
                if event.kind is MarkerEventKind.FINISHED and event.index is not None:
                    finished[event.index] = event.time_s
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
    # the device's own records heated the world along the passes
    world = camera.world
    assert world.peak_c > 40.0 and world.late_records == 0
    truth = world.field_at(after.timestamp_s)  # the last frame's moment: nothing after it
    j, i = np.unravel_index(np.argmax(truth), truth.shape)
    cell = world.cell_mm
    assert 29.0 <= (i + 0.5) * cell <= 81.0 and abs((j + 0.5) * cell - 40.0) <= 2.0
    # and the camera's last frame, registered, shows that field (2 mm blocks of the world)
    field, mask = registration.sample_to_grid(after, (0.0, 0.0), 2.0, (55, 55))
    k = round(2.0 / cell)
    blocks = truth.reshape(55, k, 55, k).mean(axis=(1, 3))
    assert mask.all()
    rise = float(blocks.max()) - 25.0
    assert rise > 1.0
    assert float(np.sqrt(np.mean((field - blocks) ** 2))) < 0.2 + 0.05 * rise

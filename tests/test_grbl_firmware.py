"""The GRBL driver against another GRBL 1.1 device: a real controller or the firmware's own host
simulator (grbl/grbl-sim over gnea/grbl 1.1h), given by URL in ``LASERFOLD_TEST_MARKER_URL``
(any pyserial URL or device path); skipped without one.

The device is set up for a laser gantry first (``$32=1`` and the motion settings below, written
to its EEPROM). grbl-sim behind a pty, as in the note of issue #12::

    socat pty,raw,echo=0,link=/tmp/grbl-sim \\
        EXEC:'taskset -c 1 stdbuf -i0 -o0 ./grbl_sim.exe -n -s /dev/null -b /dev/null',pty,raw,echo=0
    LASERFOLD_TEST_MARKER_URL=/tmp/grbl-sim pytest tests/test_grbl_firmware.py

grbl-sim runs at about 0.6-0.8x real time on a loaded machine, so the jobs here are short.
"""

from __future__ import annotations

import os
import time

import pytest
import serial

from laserfold.controller.encoders import grbl_encoder
from laserfold.controller.firmware_motion import check_firmware_motion
from laserfold.controller.plan_motion import mark_moves
from laserfold.hw.grbl import GrblMarker
from laserfold.hw.interfaces import Dwell, MarkerEventKind, MotionBlock, Travel
from laserfold.planner.errors import InputError
from laserfold.planner.profiles import Machine

URL = os.environ.get("LASERFOLD_TEST_MARKER_URL")
pytestmark = pytest.mark.skipif(not URL, reason="LASERFOLD_TEST_MARKER_URL names no device")

#: a small gantry: 80 steps/mm, 300 mm/s, 1000 mm/s²
GANTRY = {32: 1, 30: 1000, 100: 80, 101: 80, 110: 18000, 111: 18000, 120: 1000, 121: 1000}


def _configure(settings: dict[int, float]) -> None:
    """Unlock, then write ``settings``, one line at a time, each answered ``ok``, before the
    driver."""
    assert URL is not None
    port = serial.serial_for_url(URL, baudrate=115200, timeout=0.05)
    try:
        port.write(b"\x18")
        time.sleep(1.5)
        port.reset_input_buffer()
        # the last test's reset (after its hold) leaves the device in ALARM, which GRBL keeps
        # across resets: unlock it as an operator would, or a second run finds it locked
        lines = [b"$X\n", *(f"${key}={value:g}\n".encode() for key, value in settings.items())]
        for line in lines:
            port.write(line)
            deadline, got = time.monotonic() + 5.0, b""
            while b"ok" not in got and b"error" not in got and time.monotonic() < deadline:
                got += port.read(64)
            assert b"ok" in got, (line, got)
    finally:
        port.close()


@pytest.fixture
def marker():
    _configure(GANTRY)
    written: list[tuple[bytes, float]] = []
    assert URL is not None
    driver = GrblMarker(
        URL,
        encoder=grbl_encoder(Machine()),
        connect_timeout_s=10.0,
        stall_timeout_s=5.0,
        wire_tap=lambda data, t: written.append((data, t)),
    )
    driver.written = written  # type: ignore[attr-defined]
    yield driver
    driver.shutdown()


def _pass(index: int, y: float, length: float = 15.0, speed: float = 30.0) -> MotionBlock:
    moves, laser_on = mark_moves((10.0, y), (10.0 + length, y), 2.0, speed, max_piece_s=0.5)
    return MotionBlock(index, tuple(moves), laser_on)


def _events(driver: GrblMarker, until, timeout: float = 180.0) -> list:
    events: list = []
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline and not until(events):
        events += driver.events(0.1)
    return events


def test_a_hinge_job_streams_to_completion_in_order(marker):
    info = marker.connect()
    assert str(info.details["banner"]).startswith("Grbl 1.1")
    blocks = [_pass(0, 10.0), _pass(1, 10.0), MotionBlock(2, (Dwell(0.2),)), _pass(3, 20.0)]
    for block in blocks:
        marker.submit(block)
    events = _events(
        marker, lambda evs: sum(e.kind is MarkerEventKind.FINISHED for e in evs) >= len(blocks)
    )
    assert [e.index for e in events if e.kind is MarkerEventKind.FINISHED] == [0, 1, 2, 3]
    assert not [e for e in events if e.kind is MarkerEventKind.FAULT]


def test_the_settings_read_at_connect_decide_whether_a_plan_runs(marker):
    from runlog_support import two_face_plan

    info = marker.connect()
    settings = info.details["settings"]
    assert settings[110] == 18000 and settings[120] == 1000
    # a galvo plan cuts at 400 mm/s: GRBL would cap it at the gantry's 300 mm/s
    with pytest.raises(InputError, match=r"\$110=18000 mm/min caps command 0's 400 mm/s"):
        check_firmware_motion(two_face_plan(fold_passes=4, delay_s=0.5), settings)


def test_nothing_is_written_after_a_hold_until_resume(marker):
    marker.connect()
    marker.submit(_pass(0, 10.0, length=30.0, speed=10.0))
    _events(marker, lambda evs: any(e.kind is MarkerEventKind.STARTED for e in evs))
    marker.hold()
    _events(marker, lambda evs: any(e.kind is MarkerEventKind.HOLD for e in evs), 30.0)
    marker.submit(MotionBlock(1, (Travel(40.0, 40.0),)))
    time.sleep(1.0)
    held = max(i for i, (data, _) in enumerate(marker.written) if data == b"!")
    assert all(len(data) == 1 for data, _ in marker.written[held:])  # realtime bytes only
    marker.resume()
    events = _events(marker, lambda evs: sum(e.kind is MarkerEventKind.FINISHED for e in evs) >= 2)
    assert [e.index for e in events if e.kind is MarkerEventKind.FINISHED] == [0, 1]

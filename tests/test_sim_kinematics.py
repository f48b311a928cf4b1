"""The simulated GRBL device moves as GRBL 1.1h does: trapezoids, corners, M4 power, holds, dwells.

Raw pyserial against the device (no driver), a stepper machine's settings from a [grbl] profile.
"""

from __future__ import annotations

import math
import time

import pytest
import serial

from laserfold.planner.machine_motion import MotionLimits, Move, move_seconds, plan_moves
from laserfold.planner.profiles import GrblKinematics
from laserfold.sim_hw import execution_log as xlog
from laserfold.sim_hw.faults import parse_query
from laserfold.sim_hw.grbl_device import GrblDevice

KINEMATICS = GrblKinematics(
    max_rate_mm_s=(200.0, 200.0), acceleration_mm_s2=(100.0, 100.0), junction_deviation_mm=0.02
)
LIMITS = MotionLimits((200.0, 200.0), (100.0, 100.0), 0.02)


@pytest.fixture
def device(tmp_path):
    made = GrblDevice(
        parse_query(f"time_scale=20&log={tmp_path / 'exec.jsonl'}"), kinematics=KINEMATICS
    )
    made.start()
    port = serial.serial_for_url(made.port, baudrate=115200, timeout=0.01)
    made.wire_port = port  # type: ignore[attr-defined]
    yield made
    port.close()
    made.close(drain_timeout_s=2.0)


def run(device: GrblDevice, program: bytes, timeout_s: float = 5.0) -> list[xlog.MotionSegment]:
    device.wire_port.write(program)  # type: ignore[attr-defined]
    time.sleep(0.05)
    assert device.wait_idle(timeout_s)
    records = xlog.read_log(device.options.log)
    return [r for r in records if isinstance(r, xlog.MotionSegment)]


def test_a_line_is_a_trapezoid_at_the_profile_acceleration(device):
    segments = run(device, b"G21 G90 G94 M4\nG1 X15 F1800 S100\n")
    took = segments[-1].t1 - segments[0].t0
    assert took == pytest.approx(move_seconds(15.0, 30.0, 100.0), rel=1e-6)  # 0.8 s, not 0.5


def test_a_corner_is_taken_at_the_junction_speed(device):
    segments = run(device, b"G21 G90 G94 M4\nG1 X20 F1800 S100\nG1 X20 Y20\n")
    took = segments[-1].t1 - segments[0].t0
    planned = plan_moves(
        [Move((0.0, 0.0), (20.0, 0.0), 30.0), Move((20.0, 0.0), (20.0, 20.0), 30.0)], LIMITS
    )
    assert took == pytest.approx(sum(p.duration_s for p in planned), rel=1e-6)
    assert took < 2 * move_seconds(20.0, 30.0, 100.0)


def test_m4_power_follows_the_speed_and_keeps_the_energy_per_millimetre(device):
    segments = run(device, b"G21 G90 G94 M4\nG1 X15 F1800 S100\n")
    lit = [s for s in segments if s.power_w > 0]
    assert lit[0].power_w < 0.5 * 2.0  # the first 20 ms: at most 2 mm/s of 30
    assert max(s.power_w for s in lit) == pytest.approx(2.0)  # S100 of 1000 at 20 W, cruising
    energy = sum(s.power_w * (s.t1 - s.t0) for s in lit)
    assert energy == pytest.approx(2.0 * 15.0 / 30.0, rel=1e-6)


def test_a_hold_brakes_before_it_stops(device):
    port = device.wire_port  # type: ignore[attr-defined]
    port.write(b"G21 G90 G94 M4\nG1 X100 F1800 S100\n")
    time.sleep(0.1)  # 2 s of machine time: cruising at 30 mm/s
    port.write(b"!?")
    time.sleep(0.1)
    port.write(b"?")
    time.sleep(0.05)
    reports = port.read(port.in_waiting).decode()
    assert "Hold:1" in reports and "Hold:0" in reports
    stopped = device.snapshot()["position"][0]
    records = xlog.read_log(device.options.log)
    (hold,) = xlog.events(records, "hold")
    segments = [r for r in records if isinstance(r, xlog.MotionSegment)]
    held_at = max(s.x1 for s in segments if s.t1 <= hold.t + 1e-9)
    # braking from 30 mm/s at 100 mm/s² takes 4.5 mm and 0.3 s, the beam fading with it
    assert stopped - held_at == pytest.approx(30.0**2 / 200.0, rel=1e-6)
    braking = [s for s in segments if s.t0 >= hold.t - 1e-9]
    assert braking[-1].t1 - hold.t == pytest.approx(0.3, rel=1e-6)
    assert braking[-1].power_w < braking[0].power_w
    port.write(b"\x18")


def test_a_dwell_rounds_as_the_avr_does(device):
    port = device.wire_port  # type: ignore[attr-defined]
    port.write(b"G4 P1.3\n")
    time.sleep(0.05)
    assert device.wait_idle(2.0)
    records = xlog.read_log(device.options.log)
    (dwell,) = xlog.events(records, "dwell")
    assert math.isclose(float(dwell.detail), 1.35)

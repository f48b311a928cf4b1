"""GRBL kinematics: trapezoids, junction speeds, lookahead and dwell rounding (gnea/grbl 1.1h)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from laserfold.planner.machine_motion import (
    MotionLimits,
    Move,
    dwell_seconds,
    dwell_steps,
    grbl_read_float,
    junction_speed_sqr,
    move_seconds,
    plan_moves,
    trapezoid,
)

LIMITS = MotionLimits((100.0, 100.0), (500.0, 500.0), 0.01)


def test_rest_to_rest_cruise_and_triangle() -> None:
    # 30 mm at 30 mm/s, 500 mm/s²: 0.06 s ramps cover 1.8 mm; cruise 28.2 mm
    assert move_seconds(30.0, 30.0, 500.0) == pytest.approx(30 / 30 + 30 / 500)
    # 1 mm never reaches 30 mm/s (needs 1.8 mm): a triangle, 2·sqrt(L/a)
    assert move_seconds(1.0, 30.0, 500.0) == pytest.approx(2 * math.sqrt(1 / 500))
    t = trapezoid(1.0, 0.0, 30.0, 0.0, 500.0)
    assert t.duration_s == pytest.approx(move_seconds(1.0, 30.0, 500.0))
    assert t.peak_mm_s == pytest.approx(math.sqrt(500.0))


def test_profile_integrates_to_its_length() -> None:
    t = trapezoid(12.0, 5.0, 40.0, 10.0, 300.0)
    times = np.linspace(0.0, t.duration_s, 20001)
    speeds = np.array([t.speed_at(x) for x in times])
    assert np.trapezoid(speeds, times) == pytest.approx(12.0, rel=1e-6)
    assert t.distance_at(t.duration_s) == pytest.approx(12.0)
    assert t.distance_at(t.duration_s / 2) == pytest.approx(
        np.trapezoid(speeds[:10001], times[:10001]), rel=1e-6
    )
    assert t.speed_at(0.0) == 5.0 and t.speed_at(t.duration_s) == pytest.approx(10.0)


def test_junction_speeds_follow_the_firmware_formula() -> None:
    # 90°: cos θ = 0, sin(θ/2) = √½; the junction vector is along the diagonal, where the
    # acceleration limit is a / (1/√2)
    a_j = 500.0 * math.sqrt(2)
    s = math.sqrt(0.5)
    assert junction_speed_sqr((1.0, 0.0), (0.0, 1.0), LIMITS) == pytest.approx(
        a_j * 0.01 * s / (1 - s)
    )
    assert junction_speed_sqr((1.0, 0.0), (-1.0, 0.0), LIMITS) == 0.0
    assert junction_speed_sqr((1.0, 0.0), (1.0, 0.0), LIMITS) == math.inf


def test_collinear_pieces_run_as_one_line() -> None:
    pieces = [Move((0.0, 0.0), (10.0, 0.0), 30.0), Move((10.0, 0.0), (20.0, 0.0), 30.0)]
    whole = plan_moves([Move((0.0, 0.0), (20.0, 0.0), 30.0)], LIMITS)[0].duration_s
    assert sum(p.duration_s for p in plan_moves(pieces, LIMITS)) == pytest.approx(whole)


def test_repeated_passes_stop_at_every_reversal() -> None:
    there, back = Move((0.0, 0.0), (15.0, 0.0), 30.0), Move((15.0, 0.0), (0.0, 0.0))
    planned = plan_moves([there, back, there], LIMITS)
    expected = 2 * move_seconds(15.0, 30.0, 500.0) + move_seconds(15.0, 100.0, 500.0)
    assert sum(p.duration_s for p in planned) == pytest.approx(expected)
    assert all(p.entry_mm_s == 0 and p.exit_mm_s == 0 for p in planned)


def test_a_corner_is_taken_at_speed_unless_the_planner_emptied() -> None:
    moves = [Move((0.0, 0.0), (20.0, 0.0), 30.0), Move((20.0, 0.0), (20.0, 20.0), 30.0)]
    planned = plan_moves(moves, LIMITS)
    corner = math.sqrt(junction_speed_sqr((1.0, 0.0), (0.0, 1.0), LIMITS))
    assert planned[0].exit_mm_s == pytest.approx(corner) == planned[1].entry_mm_s
    stopped = plan_moves([moves[0], Move(moves[1].start, moves[1].end, 30.0, True)], LIMITS)
    assert stopped[1].entry_mm_s == 0.0
    assert sum(p.duration_s for p in stopped) > sum(p.duration_s for p in planned)


def test_rates_and_accelerations_are_limited_per_axis() -> None:
    limits = MotionLimits((100.0, 50.0), (500.0, 100.0), 0.01)
    # along y only $111 counts; a 45° rapid is capped by y's 50 mm/s at |u_y| = √½
    assert limits.rate_along((0.0, 1.0)) == 50.0
    assert limits.rate_along((math.sqrt(0.5), math.sqrt(0.5))) == pytest.approx(50 * math.sqrt(2))
    (diagonal,) = plan_moves([Move((0.0, 0.0), (50.0, 50.0))], limits)
    assert diagonal.nominal_mm_s == pytest.approx(50 * math.sqrt(2))
    assert diagonal.accel_mm_s2 == pytest.approx(100 * math.sqrt(2))
    (slow_feed,) = plan_moves([Move((0.0, 0.0), (0.0, 50.0), 80.0)], limits)
    assert slow_feed.nominal_mm_s == 50.0


def test_zero_length_moves_do_not_break_a_line() -> None:
    moves = [
        Move((0.0, 0.0), (10.0, 0.0), 30.0),
        Move((10.0, 0.0), (10.0, 0.0), 30.0),
        Move((10.0, 0.0), (20.0, 0.0), 30.0),
    ]
    planned = plan_moves(moves, LIMITS)
    assert planned[1].duration_s == 0.0
    assert planned[0].exit_mm_s == pytest.approx(30.0)


def test_read_float_is_the_avr_parser() -> None:
    assert grbl_read_float("1.3") == float(np.float32(13) * np.float32(0.1))
    assert grbl_read_float("1.3") > 1.3
    assert grbl_read_float("123456789") == float(np.float32(123456780))
    assert grbl_read_float("-0.5") == -0.5


def test_dwell_rounds_up_to_50_ms_steps_in_32_bit_floats() -> None:
    assert dwell_steps("1.299") == 26
    # 20 · 1.3000001 is just over 26 on the chip: one step more than the decimal says
    assert dwell_steps("1.3") == 27
    assert dwell_seconds("1.25") == pytest.approx(1.25)
    assert dwell_seconds("0.001") == pytest.approx(0.05)
    assert dwell_steps("0") == 0
    with pytest.raises(ValueError, match="16 bits"):
        dwell_steps("3300")


def test_a_grbl_machine_times_passes_and_travel_as_trapezoids() -> None:
    from laserfold.planner.process import ProcessModel
    from laserfold.planner.profiles import GrblKinematics, Machine, Material

    material = Material()
    galvo = ProcessModel(material, Machine())
    stepper = ProcessModel(
        material,
        Machine(
            grbl=GrblKinematics(max_rate_mm_s=(300.0, 200.0), acceleration_mm_s2=(800.0, 400.0))
        ),
    )
    segment = ((0.0, 0.0), (15.0, 0.0))
    # a pass keeps its beam time; its ramps are laser-off time of the approach to it
    assert galvo.fold_pass_seconds(segment) == stepper.fold_pass_seconds(segment) == 0.5
    assert galvo.ramp_seconds(segment, 30.0) == 0.0
    assert stepper.ramp_seconds(segment, 30.0) == pytest.approx(
        move_seconds(15.0, 30.0, 800.0) - 0.5
    )
    # the cut's 400 mm/s is above $110: the firmware runs it at 300 mm/s
    assert stepper.ramp_seconds(segment, 400.0) == pytest.approx(
        move_seconds(15.0, 300.0, 800.0) - 15.0 / 400.0
    )
    # travel along y: $111 and $121
    assert stepper.travel_seconds((0.0, 0.0), (0.0, 40.0)) == pytest.approx(
        move_seconds(40.0, 200.0, 400.0)
    )
    assert stepper.approach_seconds((0.0, 40.0), segment, 30.0) == pytest.approx(
        stepper.travel_seconds((0.0, 40.0), (0.0, 0.0)) + stepper.ramp_seconds(segment, 30.0)
    )
    assert galvo.travel_seconds((0.0, 0.0), (0.0, 40.0)) == pytest.approx(40.0 / 1000.0)

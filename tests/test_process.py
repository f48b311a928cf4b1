"""Process model: passes per crease from the calibration, durations, the planner's metric."""

import math

import pytest
from hypothesis import given
from hypothesis import strategies as st
from thermal_support import two_square_net

from laserfold.planner.process import ProcessModel, fixed_order_commands
from laserfold.planner.profiles import FoldCalibration, Machine, Material


def model(**material) -> ProcessModel:
    return ProcessModel(Material(**material), Machine())


def test_paper_calibration_80_passes_give_82_9_degrees() -> None:
    pm = model()
    assert pm.fold_passes(math.radians(82.9)) == 80
    assert math.degrees(pm.angle_after(math.radians(90), 80)) == pytest.approx(82.9)
    # 90° is an extrapolation at the last slope: 82.9/80 degrees per pass
    assert pm.fold_passes(math.radians(90)) == math.ceil(90 / (82.9 / 80))


@given(st.floats(min_value=-math.pi, max_value=math.pi).filter(lambda a: abs(a) > 1e-5))
def test_deltas_add_up_to_target_exactly_and_keep_its_sign(target: float) -> None:
    pm = model()
    deltas = pm.fold_angle_deltas(target)
    assert sum(deltas) == target
    assert len(deltas) == pm.fold_passes(target)
    assert all(math.copysign(1, d) == math.copysign(1, target) for d in deltas)
    assert all(abs(d) <= math.radians(82.9 / 80) + 1e-12 for d in deltas)


def test_flat_joint_has_no_passes() -> None:
    assert model().fold_angle_deltas(0.0) == []


def test_nonlinear_calibration_is_followed_pass_by_pass() -> None:
    cal = FoldCalibration(passes=[0, 10, 40, 80], angle_deg=[0, 20, 60, 82.9])
    pm = model(fold_calibration=cal)
    deltas = pm.fold_angle_deltas(math.radians(60))
    assert len(deltas) == 40
    # early passes fold more than late ones on this curve, and the curve is monotone
    assert deltas[0] > deltas[30] > 0
    assert math.degrees(sum(deltas[:10])) == pytest.approx(20, abs=1e-9)


def test_intermediate_angle_pass_count() -> None:
    pm = model()
    target = math.radians(90)
    half = pm.angle_after(target, 40)
    assert pm.passes_to_reach(target, half) == 40
    assert pm.passes_to_reach(target, half + 1e-6) == 41


def test_durations_and_metric() -> None:
    pm = model()
    seg = ((0.0, 0.0), (30.0, 0.0))
    assert pm.fold_pass_seconds(seg) == pytest.approx(1.0)  # 30 mm at 30 mm/s
    assert pm.cut_pass_seconds(seg) == pytest.approx(30 / 400)
    assert pm.travel_seconds((0, 0), (3, 4)) == pytest.approx(5 / 1000)
    assert pm.cut_passes == 12
    beam = 3 * 1.0 + 12 * 0.075
    back = (3 + 12) * 30 / 1000
    assert pm.metric_seconds([(seg, 3)], [seg], travel=False) == pytest.approx(beam)
    assert pm.metric_seconds([(seg, 3)], [seg]) == pytest.approx(beam + back)
    assert pm.fold_seconds(seg, 3) == pytest.approx(3 * 1.0 + 2 * 0.03)
    assert pm.cut_seconds(seg) == pytest.approx(12 * 0.075 + 11 * 0.03)


def test_fixed_order_commands_follow_the_workplane_rule() -> None:
    net = two_square_net()
    pm = model()
    cmds = fixed_order_commands(net, pm, delay_s=1.5)
    passes = [c for c in cmds if c.op != "delay"]
    assert all(c.op == "delay" and c.seconds == 1.5 for c in cmds[1::2])
    assert [c.op for c in passes] == ["cut"] * 72 + ["fold"] * 87
    folds = [c for c in passes if c.op == "fold"]
    assert sum(c.angle_delta for c in folds) == net.creases[0].target_angle
    for a, b in zip(cmds, cmds[1:], strict=False):
        assert b.start_s >= a.start_s + a.duration_s - 1e-12
    assert [c.index for c in cmds] == list(range(len(cmds)))

"""Dropped, frozen and out-of-order frames are told apart from a healthy stream."""

import numpy as np
import pytest

from laserfold.hw.frame_checks import FrameMonitor
from laserfold.hw.interfaces import Frame

RNG = np.random.default_rng(7)


def fresh(index: int, rate_hz: float = 8.7) -> Frame:
    celsius = (25.0 + RNG.normal(0.0, 0.05, (12, 16))).astype(np.float32)
    return Frame(index / rate_hz, celsius, np.ones((12, 16), bool), index)


def repeat(frame: Frame, index: int, rate_hz: float = 8.7) -> Frame:
    return Frame(index / rate_hz, frame.celsius.copy(), frame.valid.copy(), index)


def test_healthy_stream_has_nothing_to_report() -> None:
    monitor = FrameMonitor()
    checks = [monitor.check(fresh(i)) for i in range(20)]
    assert not any(c.dropped or c.repeats or c.frozen or c.out_of_order for c in checks)
    assert checks[5].gap_s == pytest.approx(1 / 8.7)
    assert monitor.summary() == {"frames": 20, "dropped": 0, "repeated": 0, "frozen_episodes": 0}


def test_index_gaps_count_dropped_frames() -> None:
    monitor = FrameMonitor()
    checks = [monitor.check(fresh(i)) for i in (0, 1, 2, 5, 6, 10)]
    assert [c.dropped for c in checks] == [0, 0, 0, 2, 0, 3]
    assert monitor.summary()["dropped"] == 5


def test_repeated_data_is_frozen_after_the_threshold() -> None:
    monitor = FrameMonitor(frozen_after=3)
    first = fresh(0)
    checks = [monitor.check(first)]
    checks += [monitor.check(repeat(first, i)) for i in range(1, 6)]
    checks.append(monitor.check(fresh(6)))
    assert [c.repeats for c in checks] == [0, 1, 2, 3, 4, 5, 0]
    assert [c.frozen for c in checks] == [False, False, False, True, True, True, False]
    assert monitor.summary()["frozen_episodes"] == 1
    assert monitor.summary()["repeated"] == 5


def test_a_changed_validity_mask_is_fresh_data() -> None:
    monitor = FrameMonitor(frozen_after=1)
    first = fresh(0)
    monitor.check(first)
    valid = first.valid.copy()
    valid[0, 0] = False
    assert not monitor.check(Frame(0.2, first.celsius, valid, 1)).frozen


def test_out_of_order_frames_are_flagged_not_counted_as_drops() -> None:
    monitor = FrameMonitor()
    monitor.check(fresh(10))
    back = monitor.check(fresh(3))
    assert back.out_of_order and back.dropped == 0
    assert monitor.check(fresh(4)).dropped == 0


def test_threshold_must_be_positive() -> None:
    with pytest.raises(ValueError, match="frozen_after"):
        FrameMonitor(frozen_after=0)

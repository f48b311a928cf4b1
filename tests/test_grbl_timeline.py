"""Dating execution from oks and status reports (pure, no port): hw.grbl_timeline."""

import pytest

from laserfold.hw.grbl_timeline import LineKind, Timeline
from laserfold.hw.interfaces import MarkerEventKind as K

ORIGIN = (0.0, 0.0, 0.0)


def move(x0, x1, seconds):
    return LineKind("motion", seconds, (x0, 0.0, 0.0), (x1, 0.0, 0.0))


def stream(timeline, refs, t_sent, t_ack):
    for ref in refs:
        timeline.sent(ref, t_sent)
    for ref in refs:
        timeline.acked(ref, t_ack)


def dates(timeline):
    return {(kind, tag): round(t, 6) for kind, t, tag in timeline.events()}


def test_the_nominal_chain_is_exact_when_reports_agree():
    tl = Timeline(15)
    a = tl.add_block(0, [LineKind("other"), move(0, 10, 1.0), move(10, 20, 1.0)])
    b = tl.add_block(1, [move(20, 30, 2.0)])
    stream(tl, a + b, 0.0, 0.01)
    tl.status(0.5, "Run", 3, (5.0, 0, 0))
    assert dates(tl) == {(K.STARTED, 0): 0.0}
    tl.status(2.6, "Run", 1, (26.0, 0, 0))  # late report: block 0 done, block 1 running
    assert dates(tl) == {(K.FINISHED, 0): 2.0, (K.STARTED, 1): 2.0}
    tl.status(4.3, "Idle", 0, (30.0, 0, 0))
    assert dates(tl) == {(K.FINISHED, 1): 4.0}
    assert tl.pending_blocks == 0 and tl.motions_done == 3


def test_a_starved_planner_starts_the_next_motion_when_it_was_sent():
    tl = Timeline(15)
    (a,) = tl.add_block(0, [move(0, 10, 1.0)])
    (b,) = tl.add_block(1, [move(10, 20, 1.0)])
    stream(tl, [a], 0.0, 0.0)
    tl.status(1.5, "Idle", 0, (10.0, 0, 0))
    stream(tl, [b], 3.0, 3.01)
    tl.status(3.5, "Run", 1, (15.0, 0, 0))
    tl.status(4.5, "Idle", 0, (20.0, 0, 0))
    assert dates(tl) == {
        (K.STARTED, 0): 0.0,
        (K.FINISHED, 0): 1.0,
        (K.STARTED, 1): 3.0,
        (K.FINISHED, 1): 4.0,
    }


def test_a_report_showing_a_motion_not_started_bounds_its_start():
    tl = Timeline(15)
    refs = tl.add_block(0, [move(0, 10, 1.0)]) + tl.add_block(1, [move(10, 20, 1.0)])
    stream(tl, refs, 0.0, 0.0)
    tl.status(2.0, "Run", 2, (0.0, 0, 0))  # something delayed the first move (2 s in, at 0)
    tl.status(5.0, "Idle", 0, (20.0, 0, 0))
    d = dates(tl)
    # the position re-anchored the first move at 2.0 (it had just begun); the chain follows
    assert d[(K.STARTED, 0)] == pytest.approx(2.0) and d[(K.FINISHED, 1)] == pytest.approx(4.0)


def test_small_disagreements_keep_the_chain_large_ones_follow_the_position():
    tl = Timeline(15, slack_s=0.25)
    refs = tl.add_block(0, [move(0, 10, 1.0)])
    stream(tl, refs, 0.0, 0.0)
    tl.status(0.6, "Run", 1, (5.0, 0, 0))  # anchor 0.1: within slack, chain (0.0) kept
    assert dates(tl) == {(K.STARTED, 0): 0.0}
    tl2 = Timeline(15, slack_s=0.25)
    refs = tl2.add_block(0, [move(0, 10, 1.0)])
    stream(tl2, refs, 0.0, 0.0)
    tl2.status(0.9, "Run", 1, (2.0, 0, 0))  # anchor 0.7: the machine started late
    assert dates(tl2) == {(K.STARTED, 0): 0.7}


def test_a_hold_lengthens_what_was_running():
    tl = Timeline(15)
    refs = tl.add_block(0, [move(0, 10, 1.0)])
    stream(tl, refs, 0.0, 0.0)
    tl.status(0.5, "Run", 1, (5.0, 0, 0))
    tl.status(0.6, "Hold", 1, (6.0, 0, 0))
    tl.status(2.6, "Run", 1, (6.0, 0, 0))
    tl.status(4.0, "Idle", 0, (10.0, 0, 0))
    assert dates(tl)[(K.FINISHED, 0)] == pytest.approx(3.0)


def test_a_dwell_follows_the_motions_and_ends_by_its_ok():
    tl = Timeline(15)
    motion = tl.add_block(0, [move(0, 10, 1.0)])
    dwell = tl.add_block(1, [LineKind("other"), LineKind("dwell", 2.0)])
    stream(tl, motion, 0.0, 0.0)
    for ref in dwell:
        tl.sent(ref, 0.0)
    tl.acked(dwell[0], 1.0)  # M5 waits for the planner
    tl.status(1.2, "Idle", 0, (10.0, 0, 0))
    assert dates(tl) == {(K.STARTED, 0): 0.0, (K.FINISHED, 0): 1.0, (K.STARTED, 1): 1.0}
    tl.acked(dwell[1], 3.05)  # the ok arrives a little after the dwell
    assert dates(tl) == {(K.FINISHED, 1): 3.0}


def test_a_late_ok_cannot_make_a_dwell_end_before_it_was_answered_early():
    tl = Timeline(15)
    dwell = tl.add_block(0, [LineKind("dwell", 2.0)])
    tl.sent(dwell[0], 0.0)
    tl.acked(dwell[0], 1.5)  # answered early: it was shorter than nominal (or the chain is off)
    assert dates(tl) == {(K.STARTED, 0): 0.0, (K.FINISHED, 0): 1.5}


def test_blocks_without_motion_are_dated_by_their_answers_in_order():
    tl = Timeline(15)
    first = tl.add_block(0, [move(0, 10, 1.0)])
    modal = tl.add_block(1, [LineKind("other")])
    stream(tl, first + modal, 0.0, 0.1)
    assert dates(tl) == {}  # an ok says nothing about execution
    tl.status(0.5, "Run", 1, (5.0, 0, 0))
    assert dates(tl) == {(K.STARTED, 0): 0.0}
    tl.status(1.5, "Idle", 0, (10.0, 0, 0))
    assert dates(tl) == {(K.FINISHED, 0): 1.0, (K.STARTED, 1): 1.0, (K.FINISHED, 1): 1.0}


def test_motion_ordinals_for_the_laser_bound():
    tl = Timeline(15)
    refs = tl.add_block(
        0, [LineKind("other"), move(0, 1, 0.1), LineKind("dwell", 1.0), move(1, 2, 0.1)]
    )
    assert [tl.motion_ordinal(r) for r in refs] == [None, 0, None, 1]


def test_a_report_read_late_does_not_push_dates_later():
    for asked_at, expected in ((0.5, 1.0), (None, 3.1)):  # without the question time: late
        tl = Timeline(15)
        refs = tl.add_block(0, [move(0, 10, 1.0)])
        stream(tl, refs, 0.0, 0.0)
        # asked at 0.5, made then (half way), read only at 3.0 by a host that was busy
        tl.status(3.0, "Run", 1, (5.0, 0, 0), asked_at=asked_at)
        tl.status(3.1, "Idle", 0, (10.0, 0, 0), asked_at=3.05)
        assert dates(tl)[(K.FINISHED, 0)] == pytest.approx(expected)


def test_expected_end_follows_the_chain_of_what_was_sent():
    tl = Timeline(15)
    first = tl.add_block(0, [move(0, 10, 1.0), LineKind("dwell", 0.5)])
    assert tl.expected_end() is None  # nothing sent yet
    stream(tl, first, 2.0, 2.0)
    assert tl.expected_end() == pytest.approx(3.5)
    later = tl.add_block(1, [move(10, 0, 1.0)])
    assert tl.expected_end() is None  # a block is still to be sent: no idle soon
    stream(tl, later, 2.1, 2.1)
    assert tl.expected_end() == pytest.approx(4.5)

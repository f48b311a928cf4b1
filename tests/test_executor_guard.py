"""The guard's rules, one by one (pure logic, no devices)."""

from __future__ import annotations

from laserfold.controller.guard import Guard
from laserfold.planner.profiles import GuardProfile


def _guard(**kw: object) -> Guard:
    return Guard(145.0, GuardProfile(**kw))  # type: ignore[arg-type]


def test_measured_over_the_hard_limit_trips_at_once() -> None:
    g = _guard(action="abort")
    assert g.frame(140.0, 139.0, 1.0) is None
    trip = g.frame(146.0, 140.0, 1.1)
    assert trip is not None and trip.action == "abort" and trip.at_s == 1.1
    assert "measured sheet maximum 146.0 °C over the hard limit 145.0 °C" == trip.reason
    # latched: a cooler frame does not clear it
    assert g.frame(30.0, 30.0, 1.2) is trip
    g.reset(2.0)
    assert g.trip is None and g.frame(30.0, 30.0, 2.1) is None


def test_predicted_over_the_hard_limit_trips() -> None:
    g = _guard()
    assert g.predicted(144.9, 0.5) is None
    trip = g.predicted(150.0, 0.6)
    assert trip is not None and trip.action == "pause" and "predicted" in trip.reason


def test_disagreement_needs_consecutive_frames() -> None:
    g = _guard(margin_c=10.0, frames=3)
    assert g.frame(60.0, 45.0, 0.1) is None
    assert g.frame(60.0, 45.0, 0.2) is None
    assert g.frame(50.0, 45.0, 0.3) is None  # back within the margin: the count restarts
    assert g.frame(60.0, 45.0, 0.4) is None
    assert g.frame(60.0, 45.0, 0.5) is None
    trip = g.frame(60.0, 45.0, 0.6)
    assert trip is not None
    assert trip.reason == "measured 60.0 °C above predicted 45.0 °C by more than 10 °C for 3 frames"
    # measured below predicted is never a trip (the model is conservative there)
    assert _guard(margin_c=10.0, frames=1).frame(20.0, 100.0, 0.1) is None


def test_frames_without_valid_cells_count_as_alive_but_judge_nothing() -> None:
    g = _guard(camera_timeout_s=1.0)
    assert g.frame(None, 50.0, 0.0) is None
    assert g.camera_alive(0.9) is None


def test_camera_that_stops_trips() -> None:
    g = _guard(camera_timeout_s=1.0)
    assert g.camera_alive(10.0) is None  # first call starts the clock
    assert g.frame(40.0, 40.0, 10.5) is None
    assert g.camera_alive(11.4) is None
    trip = g.camera_alive(11.6)
    assert trip is not None and trip.reason == "camera stopped: no frame for 1.1 s"

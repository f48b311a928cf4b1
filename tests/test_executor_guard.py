"""The guard's rules, one by one (pure logic, no devices)."""

from __future__ import annotations

import numpy as np
from thermal_support import cut_all, freed_square_model

from laserfold.controller.guard import Guard, Trip, watched_maximum
from laserfold.planner.profiles import GuardProfile


def _guard(**kw: object) -> Guard:
    return Guard(145.0, GuardProfile(**kw))  # type: ignore[arg-type]


def _frame(g: Guard, measured: float | None, predicted: float, at_s: float) -> Trip | None:
    """A frame as the executor hands it over: on arrival, then against the twin."""
    g.measured(measured, at_s)
    return g.compare(measured, predicted, at_s)


def test_measured_over_the_hard_limit_trips_at_once() -> None:
    g = _guard(action="abort")
    assert _frame(g, 140.0, 139.0, 1.0) is None
    trip = _frame(g, 146.0, 140.0, 1.1)
    assert trip is not None and trip.action == "abort" and trip.at_s == 1.1
    assert "measured sheet maximum 146.0 °C over the hard limit 145.0 °C" == trip.reason
    # latched: a cooler frame does not clear it
    assert _frame(g, 30.0, 30.0, 1.2) is trip
    g.reset(2.0)
    assert g.trip is None and _frame(g, 30.0, 30.0, 2.1) is None


def test_predicted_over_the_hard_limit_trips() -> None:
    g = _guard()
    assert g.predicted(144.9, 0.5) is None
    trip = g.predicted(150.0, 0.6)
    assert trip is not None and trip.action == "pause" and "predicted" in trip.reason


def test_disagreement_needs_consecutive_frames() -> None:
    g = _guard(margin_c=10.0, frames=3)
    assert _frame(g, 60.0, 45.0, 0.1) is None
    assert _frame(g, 60.0, 45.0, 0.2) is None
    assert _frame(g, 50.0, 45.0, 0.3) is None  # back within the margin: the count restarts
    assert _frame(g, 60.0, 45.0, 0.4) is None
    assert _frame(g, 60.0, 45.0, 0.5) is None
    trip = _frame(g, 60.0, 45.0, 0.6)
    assert trip is not None
    assert trip.reason == "measured 60.0 °C above predicted 45.0 °C by more than 10 °C for 3 frames"
    # measured below predicted is never a trip (the model is conservative there)
    assert _frame(_guard(margin_c=10.0, frames=1), 20.0, 100.0, 0.1) is None


def test_frames_without_valid_cells_count_as_alive_but_judge_nothing() -> None:
    g = _guard(camera_timeout_s=1.0)
    assert _frame(g, None, 50.0, 0.0) is None
    assert g.camera_alive(0.9) is None


def test_camera_that_stops_trips() -> None:
    g = _guard(camera_timeout_s=1.0)
    assert g.camera_alive(10.0) is None  # first call starts the clock
    assert _frame(g, 40.0, 40.0, 10.5) is None
    assert g.camera_alive(11.4) is None
    trip = g.camera_alive(11.6)
    assert trip is not None and trip.reason == "camera stopped: no frame for 1.1 s"


# --- where the guard looks: the part and the large scrap, not freed slivers ----------------
def _freed_square():  # noqa: ANN202
    """A 40 mm square cut free from an 80 mm sheet at 0.4 mm cells, with a 0.96 mm² sliver of
    scrap under one corner (the thermal mask tests' layout): the model, the state after
    every cut, and the masks of the part, the sliver and the guarded cells."""
    m = freed_square_model()
    state = cut_all(m)
    x, y = m.grid.cell_centers()[..., 0], m.grid.cell_centers()[..., 1]
    sliver = (y > 19.2) & (y < 20) & (x > 20) & (x < 21.2)
    return m, state, m.part_mask(state), sliver, m.guarded_mask(state)


def test_hot_isolated_scrap_does_not_trip_the_guard_and_the_part_does() -> None:
    _, _, part, sliver, guarded = _freed_square()
    assert not guarded[sliver].any() and guarded[part].all()
    measured = np.ones(part.shape, dtype=bool)
    hot_sliver = np.where(sliver, 200.0, 30.0)
    g = _guard()
    reading = watched_maximum(hot_sliver, measured, guarded)
    assert reading == 30.0 and _frame(g, reading, 30.0, 1.0) is None
    # the same 200 °C on one cell of the part trips it at once
    hot_part = hot_sliver.copy()
    hot_part[np.argwhere(part)[0][0], np.argwhere(part)[0][1]] = 200.0
    reading = watched_maximum(hot_part, measured, guarded)
    trip = _frame(g, reading, 30.0, 1.1)
    assert reading == 200.0 and trip is not None and "200.0 °C over the hard limit" in trip.reason


def test_saturated_pixels_count_unless_they_fall_only_on_ignored_scrap() -> None:
    _, _, part, sliver, guarded = _freed_square()
    field = np.full(part.shape, 30.0)
    measured = np.ones(part.shape, dtype=bool)
    assert watched_maximum(field, measured, guarded, sliver, False, 150.0) == 30.0
    corner = np.zeros_like(part)
    corner[np.argwhere(part)[0][0], np.argwhere(part)[0][1]] = True
    assert watched_maximum(field, measured, guarded, corner | sliver, False, 150.0) == 150.0
    # saturated pixels off the grid: nobody said to ignore them
    assert watched_maximum(field, measured, guarded, None, True, 150.0) == 150.0
    # nothing measured where the guard looks: no reading
    assert watched_maximum(field, sliver, guarded) is None


def test_the_twin_predicts_over_the_guarded_cells() -> None:
    """The model's guarded mask with a hot sliver: the part's maximum (T_u's) and the guarded
    maximum leave it out, the field still holds it."""
    m, state, part, sliver, guarded = _freed_square()
    state = m.with_field(state, np.where(sliver, 200.0, 40.0))
    assert state.max_c == 40.0
    assert float(np.max(state.field[guarded])) == 40.0
    assert float(state.field.max()) == 200.0

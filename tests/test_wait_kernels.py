"""The minimal-wait kernel against its reference, the Python search of ``min_wait``:
the same wait and the same state after it and the pass, to the bit."""

from __future__ import annotations

import math

import numpy as np
import pytest

from laserfold.planner import wait_kernels as wk
from laserfold.planner.profiles import Material
from laserfold.planner.thermal import WAIT_GUESS_RATE_C_S, ThermalGrid, ThermalModel

MAT = Material()


def cases(radiation: bool, cut: bool) -> tuple[ThermalModel, list]:
    """Warm sheets (cut and fold passes near one line, short cooling between), each with a
    pass and a T_u 0.5 to 12 °C below that pass's peak if run now: waits of a few ms to
    about a second, the planner's range. With ``cut``, a completed cut isolates scrap, so
    the kernels take maxima over the part mask."""
    size = 60.0
    faces = [[(10.0, 10.0), (50.0, 10.0), (50.0, 50.0), (10.0, 50.0)]]
    # across the whole sheet: the strip below it is scrap
    cuts = {0: ((0.0, 10.0), (size, 10.0))}
    model = ThermalModel(
        ThermalGrid.for_rect((0, 0), (size, size), size / 40),
        MAT,
        faces=faces if cut else None,
        cuts=cuts,
        radiation=radiation,
    )
    rng = np.random.default_rng(7)
    state = model.initial_state()
    if cut:
        state = model.complete_cut(state, 0)
        assert state.links.masked
    out = []
    for i in range(16):
        y = 30.0 + rng.uniform(-3.0, 3.0)
        seg = ((20.0 + rng.uniform(-2, 2), y), (40.0 + rng.uniform(-2, 2), y))
        power, speed = (20.0, 400.0) if i % 3 != 2 else (2.0, 30.0)
        new, peak = model.scan(state, seg, power, speed)
        if i >= 2:
            out.append((state, seg, power, speed, peak - 0.5 - 2.3 * (i % 6)))
        state = model.cool(new, 0.05)
    return model, out


@pytest.mark.parametrize(("radiation", "cut"), [(False, False), (True, False), (False, True)])
def test_the_kernel_finds_the_python_searchs_wait_and_state(radiation: bool, cut: bool) -> None:
    model, waits = cases(radiation, cut)
    found = []
    for state, seg, power, speed, t_u in waits:
        results = []
        for kernel in (True, False):
            wait = model.min_wait(state, seg, power, speed, t_u, kernel=kernel)
            # the pass after the wait, as the search remembered it
            results.append((wait, model.travel_scan(state, wait, seg, power, speed)))
        (w_k, (s_k, p_k)), (w_p, (s_p, p_p)) = results
        assert w_k == w_p
        assert p_k == p_p and p_k <= t_u
        assert np.array_equal(s_k.padded, s_p.padded)
        assert (s_k.time_s, s_k.deposited_j, s_k.lost_j, s_k.max_c) == (
            s_p.time_s, s_p.deposited_j, s_p.lost_j, s_p.max_c,
        )  # fmt: skip
        assert s_k.links is s_p.links and s_k.cut == s_p.cut
        found.append(w_k)
    assert min(found) > 0 and max(found) > 0.3


def test_a_candidate_on_a_whole_number_of_steps_is_left_to_python() -> None:
    model, waits = cases(False, False)
    state, seg, power, speed, t_u = waits[0]
    p = model._pass(seg, power, speed)
    links = state.links
    status, wait, *_ = wk.min_wait_steps(
        state.padded, model._scratch, links.wx, links.wy, links.watch, links.masked,
        model._ta, state.time_s, state.deposited_j, state.lost_j, model.cell_capacity_j_k,
        model.dt_max, *model._full_coef, model._r0, model.beta, model._kappa, 120.0, False,
        *p.args, p.duration, t_u, 1.0, 2 * model.dt_max, math.inf, 1e-3, math.inf, 0.0,
    )  # fmt: skip
    assert status == wk.FALLBACK and wait == 2 * model.dt_max


@pytest.mark.parametrize("kernel", [True, False])
def test_a_search_that_cannot_beat_the_caller_gives_up(kernel: bool) -> None:
    """With ``beaten_s``, a wait that would lose to the caller's best (travel ``offset_s``
    included) comes back as inf, a wait that wins as the unbounded search's, and the kernel
    and the Python search agree on which."""
    model, waits = cases(False, False)
    gave_up = 0
    for state, seg, power, speed, t_u in waits:
        wait = model.min_wait(state, seg, power, speed, t_u)
        for beaten in (0.0, wait / 4, wait / 2, wait + 0.05, wait + 0.3, 2 * wait + 0.3):
            got = model.min_wait(
                state, seg, power, speed, t_u, kernel=kernel, beaten_s=beaten, offset_s=0.05
            )
            ref = model.min_wait(
                state, seg, power, speed, t_u, kernel=False, beaten_s=beaten, offset_s=0.05
            )
            assert got == ref
            if wait + 0.05 < beaten:
                assert got == wait
            else:
                assert got in (wait, math.inf)
                gave_up += got == math.inf
    assert gave_up >= len(waits)


def test_a_lane_that_cannot_win_is_given_up_without_cooling_for_its_guess(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    """When the first candidate (the guessed wait) lies beyond the shortest losing wait and
    the pass is still too hot after that one, the search gives up there: it cools the sheet
    for the losing wait only, never for the guess (the Python search, whose steps can be
    counted; the kernel agrees with it, above)."""
    model, waits = cases(False, False)
    stepped: list[int] = []
    whole_steps = model._whole_steps

    def counting(state, n):  # noqa: ANN001, ANN202
        stepped.append(n)
        return whole_steps(state, n)

    monkeypatch.setattr(model, "_whole_steps", counting)
    saved = 0
    for state, seg, power, speed, t_u in waits:
        wait = model.min_wait(state, seg, power, speed, t_u, kernel=False)
        guess = (model.scan(state, seg, power, speed)[1] - t_u) / WAIT_GUESS_RATE_C_S
        offset = 0.05
        losing = min(wait, guess) / 2  # the pass is still too hot after it
        stepped.clear()
        got = model.min_wait(
            state, seg, power, speed, t_u, kernel=False, beaten_s=losing + offset, offset_s=offset
        )
        assert got == math.inf
        assert sum(stepped) <= math.floor(losing / model.dt_max)
        saved += math.floor(guess / model.dt_max) - sum(stepped)
    assert saved >= len(waits)  # steps the guesses would have cooled for

"""A planner's try (``ThermalModel.travel_try``) against ``travel_scan``: the same result to
the bit when the pass keeps to the limit, None when it does not, and the kernel's stop at the
first pass step above the limit."""

from __future__ import annotations

import math

import numpy as np
import pytest

from laserfold.planner import thermal_kernels as k
from laserfold.planner.profiles import Material
from laserfold.planner.thermal import ThermalGrid, ThermalModel, ThermalState

MAT = Material()
SIZE = 60.0


def model() -> ThermalModel:
    """A fresh model (no cache shared with another)."""
    return ThermalModel(ThermalGrid.for_rect((0, 0), (SIZE, SIZE), SIZE / 40), MAT)


def warm(m: ThermalModel) -> list[tuple[ThermalState, tuple, float, float, float]]:
    """Warm sheets, each with a pass near the last ones and a travel before it."""
    rng = np.random.default_rng(3)
    state = m.initial_state()
    out = []
    for i in range(10):
        y = 30.0 + rng.uniform(-3.0, 3.0)
        seg = ((20.0 + rng.uniform(-2, 2), y), (40.0 + rng.uniform(-2, 2), y))
        power, speed = (20.0, 400.0) if i % 3 != 2 else (2.0, 30.0)
        out.append((state, seg, power, speed, (0.0, 0.004, 0.031)[i % 3]))
        state = m.scan(state, seg, power, speed)[0]
    return out


def test_a_try_is_the_scan_when_it_keeps_to_the_limit_and_none_otherwise() -> None:
    tried, scanned = model(), model()
    kept = dropped = 0
    for (state, seg, power, speed, travel), (same, *_) in zip(
        warm(tried), warm(scanned), strict=True
    ):
        full, peak = scanned.travel_scan(same, travel, seg, power, speed)
        for limit in (peak - 3.0, peak - 0.01, peak, peak + 1.0):
            got = tried.travel_try(state, travel, seg, power, speed, limit)
            if peak > limit:
                assert got is None
                dropped += 1
                continue
            assert got is not None
            new, got_peak = got
            assert got_peak == peak
            assert np.array_equal(new.padded, full.padded)
            assert (new.time_s, new.deposited_j, new.lost_j, new.max_c) == (
                full.time_s, full.deposited_j, full.lost_j, full.max_c,
            )  # fmt: skip
            kept += 1
    assert kept and dropped


@pytest.mark.parametrize("n_full", [0, 3])
def test_the_kernel_stops_at_the_first_pass_step_above_the_limit(n_full: int) -> None:
    m = model()
    state, seg, power, speed, _ = warm(m)[-1]
    p = m._pass(seg, power, speed)
    assert p is not None and p.n > 3
    cooling = m._steps(n_full, m.dt_max, 0.0).args
    links = state.links
    fixed = (links.wx, links.wy, links.watch, links.masked, np.zeros((0, 1, 1)), np.zeros((0, 0)))

    def run(stop: float, step_max: np.ndarray) -> tuple:
        out = np.empty_like(state.padded)
        return k.run_pass(
            state.padded, out, np.zeros_like(state.padded), step_max, *fixed, m._ta,
            *cooling, *p.args, stop,
        ), out  # fmt: skip

    record = np.empty(n_full + p.n)
    (full, full_out) = run(math.inf, record)
    passes = record[n_full:]
    # a limit the pass breaks at its middle step
    stop = float(np.sort(passes)[len(passes) // 2]) - 1e-9
    first = int(np.argmax(passes > stop))
    assert 0 < first < p.n - 1
    (stopped, _) = run(stop, np.empty(0))
    assert stopped[4] == stopped[5] == passes[first] > stop
    # a limit at the peak: the whole pass, to the bit
    (same, same_out) = run(full[5], np.empty(0))
    assert same == full and np.array_equal(same_out, full_out)

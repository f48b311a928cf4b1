"""Thermal model: kernels against the numpy reference, and the model against physics."""

import math

import numpy as np
import pytest
from scipy.special import erfc
from thermal_support import exact_pass_rise

from laserfold.planner import thermal_kernels as k
from laserfold.planner.planfile import CutCommand, DelayCommand, FoldCommand
from laserfold.planner.profiles import Material
from laserfold.planner.thermal import (
    FAST_COOL_FROM_S,
    WAIT_RESOLUTION_S,
    ThermalGrid,
    ThermalModel,
    simulate_commands,
)

MAT = Material()
BETA = 2 * MAT.convection_w_m2k / (MAT.density_kg_m3 * MAT.specific_heat_j_kgk * 1e-4)
ALPHA = MAT.conductivity_w_mk / (MAT.density_kg_m3 * MAT.specific_heat_j_kgk) * 1e6  # mm²/s


#: the validation tests hold in float32 too (half the memory traffic: about twice the cell
#: rate at 200²), so a planner may switch
DTYPES = [np.float64, np.float32]


def square_model(n: int = 40, size: float = 80.0, **kw) -> ThermalModel:
    return ThermalModel(ThermalGrid.for_rect((0, 0), (size, size), size / n), MAT, **kw)


# --- kernels -------------------------------------------------------------------------------
def _watch(mask: np.ndarray) -> np.ndarray:
    """A bool (ny, nx) mask in the kernels' padded 0 / -inf form."""
    watch = np.full((mask.shape[0] + 2, mask.shape[1] + 2), -np.inf)
    watch[1:-1, 1:-1] = np.where(mask, 0.0, -np.inf)
    return watch


@pytest.mark.parametrize("watched", [False, True])
@pytest.mark.parametrize(
    ("rad", "n_full", "n_rem"),
    [(0.0, 0, 0), (2e-12, 0, 0), (0.0, 3, 1), (2e-12, 4, 0), (0.0, 0, 1)],
)
def test_pass_kernel_equals_numpy_reference(
    rad: float, n_full: int, n_rem: int, watched: bool
) -> None:
    """The kernel against the reference, its maxima over all cells or over a mask (the part
    mask), and the replay's further masks (here the same mask and all cells)."""
    rng = np.random.default_rng(1)
    ny, nx = 23, 31
    sheet = rng.random((ny, nx)) > 0.1
    field = np.zeros((ny + 2, nx + 2))
    field[1:-1, 1:-1] = np.where(sheet, 25 + 80 * rng.random((ny, nx)), 25.0)
    wx = np.zeros((ny, nx + 1))
    wy = np.zeros((ny + 1, nx))
    wx[:, 1:-1] = (sheet[:, 1:] & sheet[:, :-1]) * (rng.random((ny, nx - 1)) > 0.2)
    wy[1:-1, :] = (sheet[1:, :] & sheet[:-1, :]) * (rng.random((ny - 1, nx)) > 0.2)
    geometry = (-3.0, 2.0, 1.3, 0.9)  # origin x, y, cell, sigma
    ox, oy, cell, sigma = geometry
    seg = (2.0, 5.0, 33.0, 21.0)  # runs off the grid at its end: energy is lost there
    n = 7
    ptr, index, weight = k.deposit_pattern(sheet, ox, oy, cell, sigma, *seg, n, 0.45)
    full = (0.17, 0.998, rad / 2)  # the travel's whole steps and its remainder
    rem = (0.05, 0.9993, rad / 7)
    waits = (n_full, *full, n_rem, *rem)
    n_cool = n_full + n_rem
    args = (0.21, 0.995, rad)
    out = np.full_like(field, np.nan)  # the kernel zeroes its halo
    scratch = np.zeros_like(field)
    scratch[1:-1, 1:-1] = np.nan  # any contents: never read before it is written
    mask = rng.random((ny, nx)) > 0.5 if watched else np.ones((ny, nx), dtype=bool)
    if watched:  # the hottest cells outside the mask, so that the masked maxima differ
        mask &= field[1:-1, 1:-1] < 90.0
    watch, extra = _watch(mask), np.stack([_watch(mask), _watch(np.ones((ny, nx), bool))])
    step_max, step_extra = np.empty(n_cool + n), np.empty((n_cool + n, 2))
    cool_loss, cool_max, deposited, loss, last, peak = k.run_pass(
        field, out, scratch, step_max, wx, wy, watch, watched, extra, step_extra, 25.0,
        *waits, n,
        *args, ptr, index, weight, 3.5,
    )  # fmt: skip
    ref = k.run_pass_ref(
        field, sheet, wx, wy, 25.0, [(n_full, full), (n_rem, rem)], *args, n, *seg, 3.5,
        ox, oy, cell, sigma, 0.45, watch=mask,
    )  # fmt: skip
    everywhere = k.run_pass_ref(
        field, sheet, wx, wy, 25.0, [(n_full, full), (n_rem, rem)], *args, n, *seg, 3.5,
        ox, oy, cell, sigma, 0.45,
    )  # fmt: skip
    np.testing.assert_allclose(out, ref[0], rtol=0, atol=1e-12)
    np.testing.assert_allclose(step_max, ref[1], rtol=0, atol=1e-12)
    assert np.array_equal(step_extra[:, 0], step_max)
    np.testing.assert_allclose(step_extra[:, 1], everywhere[1], rtol=0, atol=1e-12)
    assert watched == bool(np.any(everywhere[1] > ref[1]))
    assert cool_loss == pytest.approx(ref[2], abs=1e-10)
    assert deposited == pytest.approx(ref[3], abs=1e-12)
    assert loss == pytest.approx(ref[4], abs=1e-10)
    assert peak == pytest.approx(ref[5], abs=1e-12)
    assert last == step_max[-1]
    assert cool_max == (step_max[n_cool - 1] if n_cool else -math.inf)
    assert 0 < deposited < 3.5 * n  # some of the footprint fell off the grid or on void
    # without a history array the results are the same
    again = k.run_pass(
        field, np.empty_like(field), scratch, np.empty(0), wx, wy, watch, watched,
        np.zeros((0, 1, 1)), np.zeros((0, 0)), 25.0, *waits, n, *args, ptr, index, weight, 3.5,
    )  # fmt: skip
    assert again == (cool_loss, cool_max, deposited, loss, last, peak)


@pytest.mark.parametrize("radiation", [False, True])
@pytest.mark.parametrize("travel", [0.0, 0.013, 0.37, 1.1 * FAST_COOL_FROM_S])
def test_travel_scan_is_the_cool_then_the_scan(travel: float, radiation: bool) -> None:
    """One kernel call for the travel and the pass: the same steps as the two calls (the long
    travel takes the fast path, or explicit steps with radiation)."""
    model = square_model(30, 60.0, cuts=square_cuts(), radiation=radiation)
    state = model.complete_cut(hot_state(model), 0)
    seg, power, speed = ((22.0, 33.0), (41.0, 29.0)), 20.0, 200.0
    fused, fused_peak = model.travel_scan(state, travel, seg, power, speed)
    model = square_model(30, 60.0, cuts=square_cuts(), radiation=radiation)  # no shared cache
    state = model.complete_cut(hot_state(model), 0)
    two, two_peak = model.scan(model.cool(state, travel), seg, power, speed)
    np.testing.assert_allclose(fused.field, two.field, rtol=0, atol=1e-12)
    assert fused_peak == pytest.approx(two_peak, abs=1e-12)
    assert fused.max_c == pytest.approx(two.max_c, abs=1e-12)
    assert fused.time_s == pytest.approx(two.time_s, abs=1e-12)
    assert fused.deposited_j == pytest.approx(two.deposited_j, abs=1e-12)
    assert fused.lost_j == pytest.approx(two.lost_j, abs=1e-12)
    assert fused.cut == two.cut and np.array_equal(fused.links.wx, two.links.wx)
    assert fused_peak > fused.max_c > 25.0
    assert np.all(state.field == model.complete_cut(hot_state(model), 0).field)  # untouched


def test_step_condition_is_enforced() -> None:
    model = square_model()
    r = ALPHA * model.dt_max / model.grid.cell_mm**2
    assert 4 * r <= 0.8 + 1e-12
    hot = square_model(radiation=True)
    assert hot.dt_max < model.dt_max


# --- validation against physics -----------------------------------------------------------
@pytest.mark.parametrize("seconds", [30.0, 2.5 * FAST_COOL_FROM_S])
@pytest.mark.parametrize("dtype", DTYPES)
def test_lumped_cooling_of_a_uniform_sheet(seconds: float, dtype: type) -> None:
    """exp(-2h·t/(ρ c δ)) within 1 %, on the explicit steps and on the fast path."""
    model = square_model(20, dtype=dtype)
    state = model.with_field(model.initial_state(), np.full(model.grid.shape, 125.0))
    cooled = model.cool(state, seconds)
    expected = 25 + 100 * math.exp(-BETA * seconds)
    assert np.abs(cooled.field - expected).max() <= 0.01 * (expected - 25)


@pytest.mark.parametrize("seconds", [20.0, 1.25 * FAST_COOL_FROM_S])
@pytest.mark.parametrize("dtype", DTYPES)
def test_conduction_from_a_step_matches_erf(seconds: float, dtype: type) -> None:
    """A long strip, hot on its left half: the analytic erfc profile within 2 % of the step."""
    grid = ThermalGrid.for_rect((0, 0), (300.0, 4.0), 1.0)
    model = ThermalModel(grid, MAT, dtype=dtype)
    x = grid.cell_centers()[..., 0]
    state = model.with_field(model.initial_state(), np.where(x < 150.0, 125.0, 25.0))
    cooled = model.cool(state, seconds)
    amplitude = 100 * math.exp(-BETA * seconds)
    analytic = 25 + amplitude / 2 * erfc((x - 150.0) / (2 * math.sqrt(ALPHA * seconds)))
    assert np.abs(cooled.field - analytic).max() <= 0.02 * amplitude


@pytest.mark.parametrize("dtype", DTYPES)
def test_energy_balance_over_a_pass_and_cool_down(dtype: type) -> None:
    model = square_model(50, 100.0, dtype=dtype)
    seg = ((30.0, 40.0), (70.0, 60.0))
    length = math.hypot(40, 20)
    state, _ = model.scan(model.initial_state(), seg, 20.0, 200.0)
    deposited = MAT.absorptivity * 20.0 * length / 200.0
    assert state.deposited_j == pytest.approx(deposited, rel=1e-9)
    stored_after_pass = model.stored_j(state)
    # what the field can hold at all: half an ulp of 25 °C in every cell (float32: 1e-6 K)
    resolution_j = model.grid.sheet.sum() * model.cell_capacity_j_k * np.spacing(dtype(25.0)) / 2
    for wait in (40.0, 2 * FAST_COOL_FROM_S):
        state = model.cool(state, wait)
        balance = state.deposited_j - state.lost_j
        stored = model.stored_j(state)
        assert balance == pytest.approx(stored, rel=0.005, abs=resolution_j)
    # convection is uniform, so the stored energy decays exactly as the lumped mode
    expected = stored_after_pass * math.exp(-BETA * (40.0 + 2 * FAST_COOL_FROM_S))
    assert stored == pytest.approx(expected, rel=0.005, abs=resolution_j)


def test_deposit_is_the_same_on_every_grid() -> None:
    seg = ((20.0, 31.0), (61.0, 47.0))
    energies = [
        square_model(n).scan(square_model(n).initial_state(), seg, 2.0, 30.0)[0].deposited_j
        for n in (25, 50, 200)
    ]
    assert energies == pytest.approx([MAT.absorptivity * 2.0 * math.hypot(41, 16) / 30] * 3)


def square_cuts() -> dict[int, tuple[tuple[float, float], tuple[float, float]]]:
    corners = [(20.0, 20.0), (60.0, 20.0), (60.0, 60.0), (20.0, 60.0)]
    return {i: (corners[i], corners[(i + 1) % 4]) for i in range(4)}


@pytest.mark.parametrize("dtype", DTYPES)
def test_a_completed_cut_blocks_conduction(dtype: type) -> None:
    model = square_model(40, 80.0, cuts=square_cuts(), dtype=dtype)
    open_state = model.initial_state()
    cut_state = open_state
    for cid in range(4):
        cut_state = model.complete_cut(cut_state, cid)
    assert cut_state.cut == frozenset(range(4))
    centers = model.grid.cell_centers()
    outside = (
        (centers[..., 0] < 20)
        | (centers[..., 0] > 60)
        | (centers[..., 1] < 20)
        | (centers[..., 1] > 60)
    )
    for state, blocked in ((cut_state, True), (open_state, False)):
        for _ in range(5):
            state, _ = model.scan(state, ((30.0, 40.0), (50.0, 40.0)), 20.0, 200.0)
        stepped = model.cool(state, 60.0)  # explicit steps
        fast = model.cool(stepped, FAST_COOL_FROM_S)  # the fast path
        for cooled, warm in ((stepped, 25.05), (fast, 25 + 1e-6)):
            far_side = cooled.field[outside]
            if blocked:
                assert np.all(far_side == 25.0)
            else:
                assert far_side.max() > warm


def test_a_cut_along_a_row_of_cell_centres_still_separates() -> None:
    model = square_model(10, 10.0)  # centres at 0.5, 1.5, …
    state = model.disconnect(model.initial_state(), ((0.0, 4.5), (10.0, 4.5)))
    assert np.count_nonzero(state.links.wy[1:-1, :] == 0) == 10
    assert np.all(state.links.wx == model.initial_state().links.wx)


@pytest.mark.parametrize("dtype", DTYPES)
def test_peak_of_a_fold_pass_converges_with_the_grid(dtype: type) -> None:
    seg = ((20.0, 27.3), (40.0, 33.1))
    peaks = []
    for n in (50, 100, 200):
        model = square_model(n, 60.0, dtype=dtype)
        peaks.append(model.scan(model.initial_state(), seg, 2.0, 30.0)[1])
    d1, d2 = abs(peaks[1] - peaks[0]), abs(peaks[2] - peaks[1])
    order = math.log2(d1 / d2)
    print(f"fold pass peak at 50/100/200²: {peaks}, observed order {order:.2f}")
    assert d2 < d1
    assert d2 < 0.02 * (peaks[2] - 25)
    assert order > 1


#: the exact solutions' sheet (mm) and beam: far enough from the sheet's edges (the diffusion
#: length of a second is ~3 mm) for the infinite plate, off the cell centres of every grid
EXACT_SHEET = 40.0
EXACT_BEAM = ((10.0, 20.3), (30.0, 20.3))


def _against_exact(
    cell: float, power: float, speed: float, region: np.ndarray, edge: float | None = None,
    later_s: float = 0.0,
) -> tuple[float, float, float]:  # fmt: skip
    """The model's pass along :data:`EXACT_BEAM` (beside a completed cut along ``y = edge``
    across the sheet, when given; then ``later_s`` of cooling) against
    :func:`thermal_support.exact_pass_rise` on the cells of ``region`` (a (ny, nx) mask):
    ``(max |model - exact| there, the exact maximum there, the model's pass peak rise)``."""
    grid = ThermalGrid.for_rect((0, 0), (EXACT_SHEET, EXACT_SHEET), cell)
    cuts = None if edge is None else {0: ((0.0, edge), (EXACT_SHEET, edge))}
    model = ThermalModel(grid, MAT, cuts=cuts)
    state = model.initial_state()
    if cuts:
        state = model.complete_cut(state, 0)
    state, peak = model.scan(state, EXACT_BEAM, power, speed)
    if later_s:
        state = model.cool(state, later_s)
    t = math.dist(*EXACT_BEAM) / speed + later_s
    centres = grid.cell_centers()
    exact = exact_pass_rise(centres[region], t, EXACT_BEAM, power, speed, MAT, edge)
    error = np.abs(state.field[region] - MAT.ambient_c - exact).max()
    return float(error), float(exact.max()), peak - MAT.ambient_c


def _near_the_beam(cell: float, below: float = math.inf) -> np.ndarray:
    """The cells within 4 mm of the beam's line (and below ``below``), along its second half."""
    grid = ThermalGrid.for_rect((0, 0), (EXACT_SHEET, EXACT_SHEET), cell)
    x, y = np.moveaxis(grid.cell_centers(), -1, 0)
    return (abs(y - 20.3) < 4) & (y < below) & (x > 18) & (x < 33)


@pytest.mark.parametrize(
    ("kind", "power", "speed"),
    [("fold", MAT.fold_power_w, MAT.fold_speed_mm_s), ("cut", MAT.cut_power_w, MAT.cut_speed_mm_s)],
)
def test_a_pass_on_an_open_sheet_is_the_exact_moving_source_solution(
    kind: str, power: float, speed: float
) -> None:
    """The heat equation's own solution for a moving Gaussian source on a plate (the
    Green's-function integral of ``exact_pass_rise``, nothing of the model in it): on 0.2 mm
    cells within 0.6 % of the peak rise everywhere near the beam, at the end of the pass and
    0.5 s later, and the pass's peak too (measured 0.23 % fold, 0.27 % cut; on 0.4 mm cells
    0.89 % / 0.53 %, on 0.1 mm 0.06 % for the fold)."""
    region = _near_the_beam(0.2)
    error, top, peak = _against_exact(0.2, power, speed, region)
    print(f"{kind} pass, 0.2 mm cells: max |model - exact| {error:.4f} K of {top:.3f} K")
    assert error <= 0.006 * top
    assert peak == pytest.approx(top, rel=0.006)
    error, _, _ = _against_exact(0.2, power, speed, region, later_s=0.5)
    assert error <= 0.006 * top


@pytest.mark.parametrize(("cell", "bound"), [(0.4, 0.012), (0.2, 0.005)])
def test_a_pass_beside_a_cut_is_the_exact_half_plane_solution(cell: float, bound: float) -> None:
    """A fold pass 0.9 mm from a straight completed cut, which the model treats as an
    adiabatic edge: the exact solution is the half-plane's (the mirror image, and the
    source's tail beyond the cut heating the far side). The cut lies on a cell face of both
    grids, so this is the model's treatment of an edge, not where it puts one: within 1.2 %
    of the peak rise on 0.4 mm cells (the resolution rule's, measured 0.7 %) and 0.5 % on
    0.2 mm (0.2 %). A cut across the middle of cells is taken at a cell face, up to half a
    cell from where it is; the README gives what that costs."""
    edge = 21.2
    region = _near_the_beam(cell, below=edge)
    error, top, peak = _against_exact(cell, MAT.fold_power_w, MAT.fold_speed_mm_s, region, edge)
    print(
        f"fold pass 0.9 mm from a cut, {cell} mm cells: |model - exact| {error:.4f} K of {top:.3f}"
    )
    assert error <= bound * top
    assert peak == pytest.approx(top, rel=bound)
    open_error, open_top, _ = _against_exact(cell, MAT.fold_power_w, MAT.fold_speed_mm_s, region)
    assert top > 1.05 * open_top  # the edge holds the heat in: the comparison sees it


@pytest.mark.parametrize("dtype", DTYPES)
def test_order_preservation(dtype: type) -> None:
    """A cooler start never ends hotter, through passes, cuts and both kinds of wait."""
    rng = np.random.default_rng(7)
    model = square_model(30, 60.0, cuts=square_cuts(), dtype=dtype)
    base = model.initial_state()
    cool_field = 25 + 60 * rng.random(model.grid.shape)
    hot_field = cool_field + 10 * rng.random(model.grid.shape)
    a, b = model.with_field(base, cool_field), model.with_field(base, hot_field)
    for step in range(4):
        seg = ((10.0 + 5 * step, 12.0), (40.0, 50.0 - 3 * step))
        a, _ = model.scan(a, seg, 20.0, 200.0)
        b, _ = model.scan(b, seg, 20.0, 200.0)
        a, b = model.complete_cut(a, step), model.complete_cut(b, step)
        a, b = model.cool(a, 3.0), model.cool(b, 3.0)
        assert np.all(a.field <= b.field)
    a, b = model.cool(a, 1.5 * FAST_COOL_FROM_S), model.cool(b, 1.5 * FAST_COOL_FROM_S)
    assert np.all(a.field <= b.field + 1e-7)


@pytest.mark.parametrize("dtype", DTYPES)
def test_fast_path_agrees_with_explicit_steps(dtype: type) -> None:
    model = square_model(30, 60.0, cuts=square_cuts(), dtype=dtype)
    state = model.complete_cut(model.initial_state(), 0)
    for _ in range(6):
        state, _ = model.scan(state, ((15.0, 25.0), (45.0, 18.0)), 20.0, 200.0)
    seconds = 1.2 * FAST_COOL_FROM_S
    fast = model.cool(state, seconds)
    n = 4 * math.ceil(seconds / model.dt_max)
    stepped = model._cool_explicit(state, seconds, n)[0]
    assert np.abs(fast.field - stepped.field).max() < 1e-3


def test_float32_follows_float64() -> None:
    seg = ((10.0, 10.0), (50.0, 40.0))
    results = []
    for dtype in (np.float64, np.float32):
        model = square_model(40, 60.0, dtype=dtype)
        state = model.initial_state()
        for _ in range(5):
            state, _ = model.scan(state, seg, 20.0, 200.0)
        state = model.cool(state, 10.0)
        assert state.field.dtype == dtype
        results.append(state.field.astype(np.float64))
    assert np.abs(results[0] - results[1]).max() < 1e-3


# --- waits ---------------------------------------------------------------------------------
def hot_state(model: ThermalModel):  # noqa: ANN201
    state = model.initial_state()
    for _ in range(4):
        state, _ = model.scan(state, ((20.0, 30.0), (40.0, 30.0)), 20.0, 200.0)
    return state


@pytest.mark.parametrize("dtype", DTYPES)
def test_min_wait_is_minimal_and_sufficient(dtype: type) -> None:
    model = square_model(40, 60.0, dtype=dtype)
    state = hot_state(model)
    seg, t_u = ((20.0, 32.0), (40.0, 32.0)), 100.0
    assert model.scan(state, seg, 20.0, 200.0)[1] > t_u
    wait = model.min_wait(state, seg, 20.0, 200.0, t_u)
    assert 0 < wait < math.inf
    assert model.scan(model.cool(state, wait), seg, 20.0, 200.0)[1] <= t_u
    earlier = max(wait - 0.05, 0.0)
    assert model.scan(model.cool(state, earlier), seg, 20.0, 200.0)[1] > t_u


def first_feasible_wait(model: ThermalModel, state, seg, power: float, speed: float, t_u: float):  # noqa: ANN001
    """Reference for min_wait: the first feasible wait on a grid of one explicit step, refined
    by bisection (slow: a pass per step of the wait, and twenty more)."""

    def excess(wait: float) -> float:
        return model.scan(model.cool(state, wait), seg, power, speed)[1] - t_u

    if excess(0.0) <= 0:
        return 0.0
    steps = 1
    while excess(steps * model.dt_max * (1 - 1e-12)) > 0:
        steps += 1
        assert steps < 1000
    lo, hi = (steps - 1) * model.dt_max, steps * model.dt_max * (1 - 1e-12)
    while hi - lo > 1e-5:
        mid = (lo + hi) / 2
        lo, hi = (lo, mid) if excess(mid) <= 0 else (mid, hi)
    return hi


def waiting_cases() -> list:
    """Realistic waits: cut and fold passes on and near hot lines, at a 40² grid with cells
    like the antenna's at 50², each with T_u 1 to 9 °C below the pass's peak if run now (as
    in the antenna's plans)."""
    model = square_model(40, 60.0)
    cases, state = [], model.initial_state()
    rng = np.random.default_rng(3)
    for i in range(14):
        y = 30.0 + rng.uniform(-3.0, 3.0)
        seg = ((20.0 + rng.uniform(-2, 2), y), (40.0 + rng.uniform(-2, 2), y))
        power, speed = (20.0, 400.0) if i % 3 != 2 else (2.0, 30.0)
        new, peak = model.scan(state, seg, power, speed)
        if i >= 2:  # the sheet is warm: every wait is finite
            cases.append((state, seg, power, speed, peak - 1 - 2 * (i % 5)))
        state = model.cool(new, 0.05)
    return [model, *cases]


def test_min_wait_is_the_first_feasible_wait() -> None:
    model, *cases = waiting_cases()
    waits = []
    for state, seg, power, speed, t_u in cases:
        wait = model.min_wait(state, seg, power, speed, t_u)
        reference = first_feasible_wait(model, state, seg, power, speed, t_u)
        assert wait == pytest.approx(reference, abs=WAIT_RESOLUTION_S)
        assert model.travel_scan(state, wait, seg, power, speed)[1] <= t_u
        waits.append(wait)
    assert min(waits) > 0.01 and max(waits) > 0.3


def test_min_wait_runs_few_passes_and_cools_once(monkeypatch: pytest.MonkeyPatch) -> None:
    """About six passes per wait where bisecting from the exponential bound took twelve, and
    the wait cooled once along all of them (each candidate continues the longest cooled state
    before it) where every candidate cooled from the start; the pass after it is then free."""
    model, *cases = waiting_cases()
    count = {"passes": 0, "cooling_steps": 0}
    run_pass = k.run_pass

    def counting(*args):  # noqa: ANN002, ANN202
        n_full, n_rem, n = args[11], args[15], args[19]
        count["passes"] += n > 0
        count["cooling_steps"] += n_full + n_rem
        return run_pass(*args)

    monkeypatch.setattr(k, "run_pass", counting)
    passes = []
    for state, seg, power, speed, t_u in cases:
        model.scan(state, seg, power, speed)  # the planner's try-scan, just before
        count.update(passes=0, cooling_steps=0)
        # the Python search, which counts its passes here (the kernel mirrors it)
        wait = model.min_wait(state, seg, power, speed, t_u, kernel=False)
        model.travel_scan(state, wait, seg, power, speed)
        passes.append(count["passes"])
        assert count["cooling_steps"] <= 1.5 * wait / model.dt_max + 4
    assert sum(passes) / len(passes) <= 7 and max(passes) <= 10


def test_min_wait_zero_when_feasible_and_inf_when_impossible() -> None:
    model = square_model(40, 60.0)
    seg = ((10.0, 10.0), (30.0, 10.0))
    assert model.min_wait(model.initial_state(), seg, 2.0, 30.0, 100.0) == 0.0
    # one cut pass from ambient rises ~30 °C: a 40 °C ceiling can never be met
    assert model.min_wait(hot_state(model), seg, 20.0, 200.0, 40.0) == math.inf


def test_paper_rule_waits_for_the_lower_threshold() -> None:
    model = square_model(40, 60.0)
    state = hot_state(model)
    seg = ((20.0, 32.0), (40.0, 32.0))
    paper = model.paper_wait(state, seg, 20.0, 200.0, 100.0, 70.0)
    assert model.cool(state, paper).max_c <= 70.0
    assert model.cool(state, paper - 0.05).max_c > 70.0
    assert paper >= model.min_wait(state, seg, 20.0, 200.0, 100.0)
    assert model.paper_wait(model.initial_state(), seg, 20.0, 200.0, 100.0, 70.0) == 0.0


# --- replay --------------------------------------------------------------------------------
def commands() -> list:
    seg = ((20.0, 30.0), (40.0, 30.0))
    out, t = [], 0.0
    for _ in range(MAT.cut_passes):
        out.append(CutCommand(index=len(out), start_s=t, duration_s=0.1, predicted_max_c=0,
                              cut=0, segment=seg, power_w=20.0, speed_mm_s=200.0))  # fmt: skip
        t += 0.1
    out.append(
        DelayCommand(index=len(out), start_s=t, duration_s=5.0, predicted_max_c=0, seconds=5.0)
    )
    t += 5.0
    crease = ((20.0, 20.0), (20.0, 40.0))
    for _ in range(3):
        out.append(FoldCommand(index=len(out), start_s=t, duration_s=20 / 30, predicted_max_c=0,
                               crease=0, segment=crease, power_w=2.0, speed_mm_s=30.0,
                               angle_delta=0.01))  # fmt: skip
        t += 20 / 30
    return out


def test_replay_of_commands() -> None:
    model = square_model(40, 60.0, cuts={0: ((20.0, 30.0), (40.0, 30.0))})
    cmds = commands()
    hist = simulate_commands(model, cmds)
    assert hist.final.cut == frozenset({0})
    assert np.all(np.diff(hist.times) >= 0)
    assert hist.duration_s == pytest.approx(0.1 * MAT.cut_passes + 5.0 + 2.0)
    np.testing.assert_allclose(hist.command_start_s, [c.start_s for c in cmds], atol=1e-9)
    assert hist.peak_c == pytest.approx(hist.command_peak_c.max())
    assert 25 < hist.avg_max_c < hist.peak_c
    assert hist.seconds_above(hist.peak_c) == 0.0
    # the same commands executed later (streaming only adds delay) never end hotter
    late = simulate_commands(model, cmds, [c.start_s + 0.2 * i for i, c in enumerate(cmds)])
    assert np.all(late.command_peak_c <= hist.command_peak_c + 1e-9)
    assert late.duration_s == pytest.approx(hist.duration_s + 0.2 * (len(cmds) - 1))


def test_grid_for_spec_round_trip() -> None:
    grid = ThermalGrid.for_rect((1.0, 2.0), (30.0, 20.0), 2.0)
    assert grid.shape == (10, 15)
    again = ThermalGrid.from_spec(grid.spec())
    assert again.shape == grid.shape and again.origin_mm == grid.origin_mm
    centers = grid.cell_centers()
    assert centers.shape == (10, 15, 2)
    assert tuple(centers[0, 0]) == (2.0, 3.0)


def test_radiation_only_removes_heat() -> None:
    seg = ((10.0, 20.0), (50.0, 40.0))
    fields = []
    for radiation in (False, True):
        model = square_model(30, 60.0, radiation=radiation)
        state = model.initial_state()
        for _ in range(8):
            state, _ = model.scan(state, seg, 20.0, 200.0)
        state = model.cool(state, 1.2 * FAST_COOL_FROM_S)  # radiation steps explicitly
        balance = state.deposited_j - state.lost_j
        assert balance == pytest.approx(model.stored_j(state), rel=1e-6)
        fields.append(state.field)
    assert np.all(fields[1] <= fields[0] + 1e-12)
    assert fields[1].max() < fields[0].max()


def test_grid_for_a_net_covers_it_with_a_margin() -> None:
    from thermal_support import two_square_net

    grid = ThermalGrid.for_net(two_square_net(), cells=50, margin_mm=5.0)
    ny, nx = grid.shape
    assert nx == 50 and grid.cell_mm == pytest.approx(50 / 50)
    assert ny == 30  # 20 mm + 2 x 5 mm at 1 mm cells
    (x0, y0), c = grid.origin_mm, grid.cell_mm
    assert x0 <= -5 + 1e-9 and y0 <= -5 + 1e-9
    assert x0 + nx * c >= 45 - 1e-9 and y0 + ny * c >= 25 - 1e-9


def test_replay_splits_a_delay_from_the_travel_after_it() -> None:
    """A delay then a gap (travel) replays as two waits, as a planner computes them."""
    model = square_model(40, 60.0)
    seg = ((20.0, 30.0), (40.0, 30.0))
    cut = CutCommand(index=0, start_s=0.0, duration_s=0.05, predicted_max_c=0, cut=0,
                     segment=seg, power_w=20.0, speed_mm_s=400.0)  # fmt: skip
    delay = DelayCommand(index=1, start_s=0.05, duration_s=0.07, predicted_max_c=0, seconds=0.07)
    again = cut.model_copy(update={"index": 2, "start_s": 0.05 + 0.07 + 0.03})
    hist = simulate_commands(model, [cut, delay, again])
    state, _ = model.scan(model.initial_state(), seg, 20.0, 400.0)
    state = model.cool(model.cool(state, 0.07), 0.03)
    _, peak = model.scan(state, seg, 20.0, 400.0)
    assert hist.command_peak_c[2] == peak
    assert hist.command_end_s[1] == pytest.approx(0.12)


def test_the_pass_cache_is_bounded_by_bytes_and_gives_the_same_sheet(monkeypatch) -> None:
    import laserfold.planner.thermal as th

    segments = [((10.0, 10.0 + 5 * i), (70.0, 10.0 + 5 * i)) for i in range(6)]
    kept = square_model()
    a = kept.initial_state()
    for seg in segments * 2:
        a, _ = kept.scan(a, seg, 2.0, 30.0)
    size = sum(x.nbytes for x in kept._pass(segments[0], 2.0, 30.0).args[4:7])
    monkeypatch.setattr(th, "PASS_CACHE_BYTES", 2 * size + 1)
    bounded = square_model()
    b = bounded.initial_state()
    for seg in segments * 2:
        b, _ = bounded.scan(b, seg, 2.0, 30.0)
        assert bounded._pass_bytes <= 2 * size + 1
    assert len(bounded._passes) <= 2 < len(kept._passes) == len(segments)
    np.testing.assert_array_equal(a.field, b.field)

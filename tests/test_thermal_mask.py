"""The part mask: what T_u protects (the faces and what still conducts into them), the scrap
the cuts isolate, and where the hard limit holds."""

import numpy as np
import pytest
from thermal_support import cut_all
from thermal_support import freed_square_model as model

from laserfold.planner import thermal_kernels as k
from laserfold.planner import thermal_mask as tm
from laserfold.planner.planfile import CutCommand, DelayCommand
from laserfold.planner.profiles import Material
from laserfold.planner.thermal import simulate_commands

MAT = Material()


def test_the_part_is_the_whole_sheet_until_the_cuts_isolate_scrap() -> None:
    m = model()
    g = m.grid
    centres = g.cell_centers()
    inside = (centres[..., 0] > 20) & (centres[..., 0] < 60)
    inside &= (centres[..., 1] > 20) & (centres[..., 1] < 60)
    assert np.array_equal(m.face_cells, inside)
    assert m.part_mask(m.initial_state()).all()
    # three sides cut: the frame still conducts into the square through the fourth
    assert m.part_mask(cut_all(m, [0, 1, 2])).all()
    state = cut_all(m)
    assert np.array_equal(m.part_mask(state), inside)
    # the frame is large scrap, covered by the hard limit; the sliver is not
    x, y = centres[..., 0], centres[..., 1]
    sliver = (y > 19.2) & (y < 20) & (x > 20) & (x < 21.2)
    guarded = m.guarded_mask(state)
    assert guarded[inside].all() and guarded[~inside & ~sliver].all()
    assert not guarded[sliver].any() and sliver.sum() == 6


def test_pieces_follow_the_links() -> None:
    wx = np.zeros((2, 4))
    wy = np.zeros((3, 3))
    wx[:, 1:3] = 1.0  # rows joined left to right
    wy[1, 0] = 1.0  # the two rows joined at the left column only
    sheet = np.ones((2, 3), dtype=bool)
    count, labels = k.label_pieces(wx, wy, sheet)
    assert count == 1 and (labels == 0).all()
    wy[1, 0] = 0.0
    count, labels = k.label_pieces(wx, wy, sheet)
    assert count == 2 and np.array_equal(labels, [[0, 0, 0], [1, 1, 1]])
    faces = np.zeros((2, 3), dtype=bool)
    faces[1, 2] = True
    assert np.array_equal(tm.part_mask(wx, wy, sheet, faces), [[False] * 3, [True] * 3])
    # without faces the whole sheet is the part
    assert tm.part_mask(wx, wy, sheet, np.zeros_like(faces)).all()


def test_hot_isolated_scrap_is_not_the_part_maximum() -> None:
    m = model()
    state = cut_all(m)
    part = m.part_mask(state)
    hot = np.where(part, 60.0, 25.0)
    hot[~part] = 300.0  # the isolated scrap, frame and sliver, is far hotter
    hot[m.face_cells] = 60.0
    state = m.with_field(state, hot)
    assert state.max_c == pytest.approx(60.0)
    # cooling: the part's maximum only falls, the scrap does not flow into it
    cooled = m.cool(state, 5.0)
    assert cooled.max_c < 60.0
    assert cooled.field[~part].max() > 200.0


def test_completing_a_cut_drops_what_it_isolates_from_the_maximum() -> None:
    m = model()
    state = cut_all(m, [1, 2, 3])
    field = np.full(m.grid.shape, 25.0)
    field[0, 0] = 250.0  # the frame corner, still attached along the bottom edge (cut 0)
    state = m.with_field(state, field)
    assert state.max_c == 250.0
    assert m.complete_cut(state, 0).max_c == 25.0


def test_replay_reports_the_part_and_the_scrap_apart() -> None:
    """Cut passes along the sliver once the square is free: the sliver (isolated scrap)
    heats far more than the part, the replay reports both, and the hard-limit peak leaves the
    sliver out."""
    m = model()
    seg, speed, n = ((20.3, 19.6), (20.9, 19.6)), 30.0, 3
    d = 0.6 / speed
    cmds: list = [
        CutCommand(
            index=i, op="cut", segment=seg, power_w=MAT.cut_power_w, speed_mm_s=speed, cut=4,
            start_s=i * d, duration_s=d, predicted_max_c=0.0,
        )
        for i in range(n)
    ]  # fmt: skip
    cmds.append(
        DelayCommand(
            index=n, op="delay", seconds=2.0, start_s=n * d, duration_s=2.0, predicted_max_c=0.0
        )
    )
    history = simulate_commands(m, cmds, state=cut_all(m))
    assert history.peak_scrap_c > history.peak_c + 30
    assert history.peak_sheet_c == history.peak_scrap_c
    assert history.peak_c <= history.peak_guarded_c < history.peak_scrap_c


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_label_kernel_equals_the_graph_reference(seed: int) -> None:
    """The flood fill against scipy's connected components on random link patterns with
    void cells: the same partition of the sheet."""
    rng = np.random.default_rng(seed)
    ny, nx = 37, 29
    sheet = rng.random((ny, nx)) > 0.15
    wx = np.zeros((ny, nx + 1))
    wy = np.zeros((ny + 1, nx))
    wx[:, 1:-1] = (sheet[:, 1:] & sheet[:, :-1]) * (rng.random((ny, nx - 1)) > 0.45)
    wy[1:-1, :] = (sheet[1:, :] & sheet[:-1, :]) * (rng.random((ny - 1, nx)) > 0.45)
    count, labels = k.label_pieces(wx, wy, sheet)
    ref_count, ref = k.label_pieces_ref(wx, wy, sheet)
    assert count == ref_count > 10
    assert np.array_equal(labels < 0, ~sheet)
    # the same partition: each kernel piece is exactly one reference piece
    pairs = {(int(a), int(b)) for a, b in zip(labels[sheet], ref[sheet], strict=True)}
    assert len(pairs) == count

"""The part-mask kernel (``thermal_kernels.part_watch``) against its reference,
``thermal_mask.part_mask``: the same mask, as the kernels' ``watch`` array, and the same
``masked`` flag."""

from __future__ import annotations

import numpy as np
import pytest

from laserfold.planner import thermal_kernels as k
from laserfold.planner import thermal_mask as tm


def reference(wx: np.ndarray, wy: np.ndarray, sheet: np.ndarray, faces: np.ndarray):  # noqa: ANN201
    part = tm.part_mask(wx, wy, sheet, faces)
    ny, nx = sheet.shape
    watch = np.full((ny + 2, nx + 2), -np.inf)
    watch[1:-1, 1:-1] = np.where(part, 0.0, -np.inf)
    return watch, bool((sheet & ~part).any())


@pytest.mark.parametrize("dtype", [np.float64, np.float32])
def test_the_kernel_marks_the_pieces_that_hold_a_face(dtype: type) -> None:
    rng = np.random.default_rng(11)
    masked_seen = {False: 0, True: 0}
    for case in range(200):
        ny, nx = int(rng.integers(1, 14)), int(rng.integers(1, 14))
        sheet = rng.random((ny, nx)) > (0.0 if case % 4 == 0 else 0.15)
        wx = np.zeros((ny, nx + 1))
        wy = np.zeros((ny + 1, nx))
        # links between sheet cells, some cut (more of them cut in some cases: many pieces)
        cut = 0.1 if case % 3 else 0.5
        wx[:, 1:-1] = (sheet[:, 1:] & sheet[:, :-1]) * (rng.random((ny, nx - 1)) > cut)
        wy[1:-1, :] = (sheet[1:, :] & sheet[:-1, :]) * (rng.random((ny - 1, nx)) > cut)
        faces = rng.random((ny, nx)) > (1.0 if case % 5 == 0 else 0.9)  # none every 5th
        watch = np.full((ny + 2, nx + 2), 7.0, dtype=dtype)  # every entry is written
        masked = k.part_watch(wx, wy, sheet, faces, watch)
        want, want_masked = reference(wx, wy, sheet, faces)
        assert np.array_equal(watch, want.astype(dtype))
        assert masked == want_masked
        masked_seen[masked] += 1
    assert min(masked_seen.values()) > 20

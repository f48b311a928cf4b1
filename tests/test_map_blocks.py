"""The run log's maps on blocks of plan cells about the camera's pixel (controller.map_blocks)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
from runlog_support import two_face_plan

from laserfold.controller.calibrate import seen_by_camera
from laserfold.controller.map_blocks import (
    block_factor,
    block_grid,
    block_max,
    block_mean,
    block_mean_matrix,
)
from laserfold.controller.rrd_read import read_recording
from laserfold.controller.runlog import RunLog
from laserfold.planner.planfile import ThermalGridSpec


def _reference(field: np.ndarray, b: int, how: str) -> np.ndarray:
    """Block by block with plain loops: max over cells with data; mean only when complete."""
    ny, nx = field.shape
    my, mx = -(-ny // b), -(-nx // b)
    out = np.full((my, mx), np.nan)
    for j in range(my):
        for i in range(mx):
            cells = field[j * b : (j + 1) * b, i * b : (i + 1) * b]
            if how == "max" and np.isfinite(cells).any():
                out[j, i] = np.nanmax(cells)
            if how == "mean" and np.isfinite(cells).all():
                out[j, i] = cells.mean()
    return out


def _field(shape: tuple[int, int], seed: int = 0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    f = 25.0 + 60.0 * rng.random(shape)
    f[rng.random(shape) < 0.1] = np.nan
    return f


def test_pooling_matches_a_loop_over_blocks_with_partial_edges() -> None:
    f = _field((7, 10))
    for b in (1, 2, 3):
        np.testing.assert_allclose(block_max(f, b), _reference(f, b, "max"), rtol=1e-6)
        np.testing.assert_allclose(block_mean(f, b), _reference(f, b, "mean"), rtol=1e-6)


def test_a_hot_line_one_cell_wide_keeps_its_temperature_in_the_predicted_map() -> None:
    f = np.full((8, 8), 25.0)
    f[:, 3] = 140.0
    assert block_max(f, 2).max() == 140.0
    assert block_mean(f, 2).max() == 82.5  # what averaging would have shown


def test_the_mean_matrix_is_the_mean_where_the_map_is_defined() -> None:
    f = _field((9, 11), seed=1)
    m = block_mean_matrix((9, 11), 2) @ np.nan_to_num(f.ravel(), nan=0.0)
    pooled = block_mean(f, 2).ravel()
    defined = np.isfinite(pooled)
    assert defined.sum() > 10
    np.testing.assert_allclose(m[defined], pooled[defined], rtol=1e-6)


def test_blocks_come_from_the_camera_pitch_and_leave_coarse_grids_alone() -> None:
    plan = two_face_plan()  # 1 mm cells, the default camera's pixel is 0.79 mm on the sheet
    assert block_factor(plan) == 1
    fine = ThermalGridSpec(origin_mm=(5.0, 5.0), cell_mm=0.4, shape=(75, 125))
    assert block_factor(plan, fine) == 2
    finest = ThermalGridSpec(origin_mm=(5.0, 5.0), cell_mm=0.1, shape=(300, 500))
    assert block_factor(plan, finest) == 8
    coarse = block_grid(fine, 2)
    assert coarse.cell_mm == 0.8 and list(coarse.shape) == [38, 63]
    assert list(coarse.origin_mm) == [5.0, 5.0]


def test_a_fine_plan_is_recorded_on_blocks_and_read_back_with_their_grid(tmp_path: Path) -> None:
    spec = ThermalGridSpec(origin_mm=(5.0, 5.0), cell_mm=0.4, shape=(75, 125))
    plan = two_face_plan().model_copy(update={"thermal": spec})
    predicted = _field((75, 125), seed=2)
    measured = predicted - 3.0
    with RunLog(tmp_path / "run.rrd", job_id="blocks", plan=plan) as log:
        log.set_time(1.0, 0)
        log.predicted(predicted, float(np.nanmax(predicted)))
        log.measured(measured, float(np.nanmax(measured)))
    rec = read_recording(tmp_path / "run.rrd")
    assert rec.grid.cell_mm == 0.8 and list(rec.grid.shape) == [38, 63]
    np.testing.assert_allclose(rec.predicted.fields[0], block_max(predicted, 2), atol=0.13)
    np.testing.assert_allclose(rec.measured.fields[0], block_mean(measured, 2), atol=0.13)
    assert abs(np.nanmax(rec.predicted.fields[0]) - np.nanmax(predicted)) < 0.13


def test_calibration_sees_the_model_through_the_same_block_means() -> None:
    spec = ThermalGridSpec(origin_mm=(5.0, 5.0), cell_mm=0.4, shape=(75, 125))
    plan = two_face_plan().model_copy(update={"thermal": spec})
    model_grid = ThermalGridSpec(origin_mm=(5.0, 5.0), cell_mm=0.4, shape=(75, 125))
    on_plan = seen_by_camera(plan, model_grid)
    on_blocks = seen_by_camera(plan, model_grid, block_grid(spec, 2))
    excess = np.random.default_rng(3).random(75 * 125)
    np.testing.assert_allclose(
        on_blocks @ excess, block_mean_matrix((75, 125), 2) @ (on_plan @ excess), rtol=1e-9
    )

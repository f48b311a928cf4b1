"""Camera pixels ↔ sheet millimetres, and frames sampled onto a thermal grid.

The camera looks at the work plane from an angle, so the map between sheet millimetres and image
pixels is a homography, fixed by four reference points (``CameraProfile.reference_mm`` /
``reference_px``) through ``cv2.getPerspectiveTransform``.

Sampling a frame onto the thermal model's grid is a fixed linear operator per (frame size,
grid): every grid cell is covered by a few sub-points, each mapped into the image and
interpolated bilinearly between the four nearest pixel centres. The operator is built once as a
sparse matrix and cached, so a frame costs one sparse product (well under a millisecond at
160 × 120), and it is right both when a cell spans many pixels (an average, not an aliased
point sample that would miss a hot crease) and when it is smaller than a pixel.

Pixel coordinates follow OpenCV: ``(x, y)`` with x to the right, y down, pixel centres at
integers. Grids follow DESIGN.md: ``field[j, i]`` is the cell whose lower-left corner is
``origin_mm + (i, j) * cell_mm``, with j growing with sheet y. This module imports nothing of the
planner; grids are given as plain numbers.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import cv2
import numpy as np
import scipy.sparse as sp

from .interfaces import Frame

#: sub-points per cell side are chosen so that they are at most this far apart (pixels)
_SUBSAMPLE_PX = 0.5
_MAX_SUBSAMPLES = 8


@dataclass(frozen=True)
class GridSampler:
    """The cached operator of one (image size, grid) pair: frame pixels → grid cells.

    ``matrix`` is (ny·nx, h·w): row k holds the weights with which the pixels make up cell k,
    summing to the fraction of the cell that lies inside the image.
    """

    matrix: sp.csr_matrix
    shape: tuple[int, int]
    image_shape: tuple[int, int]
    #: (ny, nx) fraction of each cell's footprint inside the image
    coverage: np.ndarray


class Registration:
    """The homography between sheet millimetres and camera pixels.

    Parameters
    ----------
    reference_mm : (4, 2) float
        Four points on the sheet (mm), no three on a line.
    reference_px : (4, 2) float
        Where they appear in the image (pixels, OpenCV convention).
    """

    def __init__(
        self, reference_mm: Sequence[Sequence[float]], reference_px: Sequence[Sequence[float]]
    ) -> None:
        mm = _four_points(reference_mm, "reference_mm")
        px = _four_points(reference_px, "reference_px")
        self.mm_to_px_matrix: np.ndarray = cv2.getPerspectiveTransform(mm, px).astype(np.float64)
        self.px_to_mm_matrix: np.ndarray = np.linalg.inv(self.mm_to_px_matrix)
        self._samplers: dict[tuple[object, ...], GridSampler] = {}

    def mm_to_px(self, points_mm: np.ndarray | Sequence[Sequence[float]]) -> np.ndarray:
        """(n, 2) sheet points (mm) → (n, 2) pixel coordinates."""
        return _apply(self.mm_to_px_matrix, points_mm)

    def px_to_mm(self, points_px: np.ndarray | Sequence[Sequence[float]]) -> np.ndarray:
        """(n, 2) pixel coordinates → (n, 2) sheet points (mm)."""
        return _apply(self.px_to_mm_matrix, points_px)

    def mm_per_px(self, point_mm: Sequence[float]) -> float:
        """The size of one pixel on the sheet near ``point_mm`` (mm, the larger of x and y)."""
        p = self.mm_to_px([point_mm])[0]
        q = self.px_to_mm([p, p + (1.0, 0.0), p + (0.0, 1.0)])
        return float(max(np.hypot(*(q[1] - q[0])), np.hypot(*(q[2] - q[0]))))

    def sampler(
        self,
        image_shape: tuple[int, int],
        origin_mm: Sequence[float],
        cell_mm: float,
        shape: Sequence[int],
    ) -> GridSampler:
        """The (cached) operator taking an (h, w) image onto the grid ``(origin, cell, shape)``."""
        ny, nx = int(shape[0]), int(shape[1])
        if ny < 1 or nx < 1 or not (cell_mm > 0 and math.isfinite(cell_mm)):
            raise ValueError(f"grid must have positive shape and cell size, got {shape}, {cell_mm}")
        key = (tuple(image_shape), float(origin_mm[0]), float(origin_mm[1]), float(cell_mm), ny, nx)
        sampler = self._samplers.get(key)
        if sampler is None:
            sampler = self._build_sampler(image_shape, origin_mm, cell_mm, (ny, nx))
            self._samplers[key] = sampler
        return sampler

    def sample_to_grid(
        self,
        frame: Frame,
        origin_mm: Sequence[float],
        cell_mm: float,
        shape: Sequence[int],
        *,
        min_coverage: float = 0.25,
    ) -> tuple[np.ndarray, np.ndarray]:
        """The frame's temperatures on the grid, averaged over each cell's footprint.

        Invalid pixels (saturated, dead) take no part. A cell is measured when valid pixels
        cover at least ``min_coverage`` of its footprint; elsewhere the field is NaN, because a
        value drawn from a sliver of a cell (or from none) would be a guess, not a measurement.

        Returns ``field`` (ny, nx) float32 °C with NaN where unmeasured, and ``mask`` (ny, nx)
        bool, True where measured.
        """
        image_shape = frame.celsius.shape
        sampler = self.sampler((image_shape[0], image_shape[1]), origin_mm, cell_mm, shape)
        valid = frame.valid & np.isfinite(frame.celsius)
        weight = valid.ravel().astype(np.float32)
        values = np.where(valid, frame.celsius, 0.0).ravel().astype(np.float32)
        seen = sampler.matrix @ weight
        total = sampler.matrix @ (values * weight)
        mask = seen >= min_coverage
        field = np.full(seen.shape, np.nan, dtype=np.float32)
        field[mask] = total[mask] / seen[mask]
        return field.reshape(sampler.shape), mask.reshape(sampler.shape)

    def _build_sampler(
        self,
        image_shape: tuple[int, int],
        origin_mm: Sequence[float],
        cell_mm: float,
        shape: tuple[int, int],
    ) -> GridSampler:
        h, w = image_shape
        ny, nx = shape
        k = _subsamples_per_side(self, origin_mm, cell_mm, shape)
        # sub-point centres inside a unit cell, then every cell's sub-points in mm
        offsets = (np.arange(k) + 0.5) / k
        jj, ii = np.meshgrid(np.arange(ny), np.arange(nx), indexing="ij")
        sub_y, sub_x = np.meshgrid(offsets, offsets, indexing="ij")
        x_mm = origin_mm[0] + (ii[:, :, None] + sub_x.ravel()[None, None, :]) * cell_mm
        y_mm = origin_mm[1] + (jj[:, :, None] + sub_y.ravel()[None, None, :]) * cell_mm
        px = self.mm_to_px(np.column_stack([x_mm.ravel(), y_mm.ravel()]))
        cell = np.repeat(np.arange(ny * nx), k * k)
        rows, cols, weights = bilinear_weights(px, cell, w, h)
        matrix = sp.csr_matrix(
            (weights / (k * k), (rows, cols)), shape=(ny * nx, h * w), dtype=np.float32
        )
        coverage = np.asarray(matrix.sum(axis=1)).reshape(ny, nx)
        return GridSampler(matrix=matrix, shape=shape, image_shape=image_shape, coverage=coverage)


def _four_points(points: Sequence[Sequence[float]], name: str) -> np.ndarray:
    array = np.asarray(points, dtype=np.float64)
    if array.shape != (4, 2) or not np.all(np.isfinite(array)):
        raise ValueError(f"{name} must be four finite (x, y) points, got shape {array.shape}")
    for a in range(4):
        for b in range(a + 1, 4):
            for c in range(b + 1, 4):
                u, v = array[b] - array[a], array[c] - array[a]
                scale = max(float(np.hypot(*u) * np.hypot(*v)), 1e-300)
                if abs(u[0] * v[1] - u[1] * v[0]) / scale < 1e-6:
                    raise ValueError(f"{name}: points {a}, {b}, {c} lie on one line")
    return array.astype(np.float32)


def _apply(matrix: np.ndarray, points: np.ndarray | Sequence[Sequence[float]]) -> np.ndarray:
    p = np.asarray(points, dtype=np.float64).reshape(-1, 2)
    homogeneous = np.column_stack([p, np.ones(len(p))]) @ matrix.T
    return homogeneous[:, :2] / homogeneous[:, 2:3]


def _subsamples_per_side(
    registration: Registration, origin_mm: Sequence[float], cell_mm: float, shape: tuple[int, int]
) -> int:
    """Enough sub-points that neighbours are ≤ half a pixel apart over the whole grid."""
    ny, nx = shape
    corners = np.array(
        [
            [origin_mm[0] + i * cell_mm, origin_mm[1] + j * cell_mm]
            for i in (0, nx - 1)
            for j in (0, ny - 1)
        ]
    )
    steps = [(cell_mm, 0.0), (0.0, cell_mm)]
    largest = 0.0
    for step in steps:
        a = registration.mm_to_px(corners)
        b = registration.mm_to_px(corners + np.asarray(step))
        largest = max(largest, float(np.max(np.hypot(*(b - a).T))))
    return int(min(_MAX_SUBSAMPLES, max(1, math.ceil(largest / _SUBSAMPLE_PX))))


def bilinear_weights(
    px: np.ndarray, owner: np.ndarray, width: int, height: int
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(rows, columns, weights) of bilinear interpolation at ``px`` for a (height, width) image.

    Points beyond the outermost pixel centres by more than half a pixel fall outside the image
    and contribute nothing; within that half-pixel border the nearest edge pixel is used.
    """
    x, y = px[:, 0], px[:, 1]
    inside = (x >= -0.5) & (x <= width - 0.5) & (y >= -0.5) & (y <= height - 0.5)
    x = np.clip(x[inside], 0.0, width - 1.0)
    y = np.clip(y[inside], 0.0, height - 1.0)
    owner = owner[inside]
    x0 = np.minimum(np.floor(x).astype(np.int64), max(width - 2, 0))
    y0 = np.minimum(np.floor(y).astype(np.int64), max(height - 2, 0))
    fx, fy = x - x0, y - y0
    x1 = np.minimum(x0 + 1, width - 1)
    y1 = np.minimum(y0 + 1, height - 1)
    rows, cols, weights = [], [], []
    for yy, xx, wgt in (
        (y0, x0, (1 - fx) * (1 - fy)),
        (y0, x1, fx * (1 - fy)),
        (y1, x0, (1 - fx) * fy),
        (y1, x1, fx * fy),
    ):
        rows.append(owner)
        cols.append(yy * width + xx)
        weights.append(wgt)
    return np.concatenate(rows), np.concatenate(cols), np.concatenate(weights)

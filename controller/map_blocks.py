"""The recorded temperature maps: the plan's grid pooled in square blocks to the camera's pitch.

The twin and the guard work on the plan's grid (cells of ``heat_source_sigma_mm / 2.5``, 0.40
mm by default), which is about twice as fine as the camera's pixels on the sheet (0.79 mm for
the default 160 x 120 camera over 110 mm). Recording every map at the plan's cells made runs
4-5x larger (7.7 MB per machine minute on the antenna) without a measurement that could tell
the extra detail apart. So the run log keeps its maps on blocks of ``b x b`` plan cells, ``b``
the camera's pitch over the plan's cell rounded (never below 1: a coarse plan is kept as it is):

- predicted maps: the block's **maximum**, so a hot line narrower than a block keeps its
  temperature on the map (and a map's maximum stays the twin's);
- measured maps: the block's **mean**, defined only when every cell of the block inside the
  grid is measured. The camera already averaged over its pixels, so the mean loses nothing it
  resolved, and it keeps the map a linear function of the sheet: calibration models it exactly
  (:func:`block_mean_matrix` after :meth:`CameraOptics.as_measured`).

Blocks start at the grid's origin; the last row and column of blocks may be partial (they hold
the cells that are there). Nothing here decides what the guard sees: it keeps the plan's grid.
"""

from __future__ import annotations

import numpy as np
import scipy.sparse as sp

from laserfold.hw.registration import Registration
from laserfold.planner.planfile import Plan, ThermalGridSpec


def block_factor(plan: Plan, spec: ThermalGridSpec | None = None) -> int:
    """Plan cells per block side for maps on ``spec`` (default: the plan's grid): the plan's
    camera pitch on the sheet at the grid's centre, along the pixel's finer side (the default
    camera: 0.79 mm along x, 1.1 mm along y), over the cell, rounded, at least 1."""
    spec = spec or plan.thermal
    camera = plan.machine.camera
    registration = Registration(camera.reference_mm, camera.reference_px)
    ny, nx = spec.shape
    centre = (spec.origin_mm[0] + nx * spec.cell_mm / 2, spec.origin_mm[1] + ny * spec.cell_mm / 2)
    p = registration.mm_to_px([centre])[0]
    q = registration.px_to_mm([p, p + (1.0, 0.0), p + (0.0, 1.0)])
    pitch_mm = min(np.hypot(*(q[1] - q[0])), np.hypot(*(q[2] - q[0])))
    return max(1, round(float(pitch_mm) / spec.cell_mm))


def block_grid(spec: ThermalGridSpec, b: int) -> ThermalGridSpec:
    """The grid of ``b x b`` blocks of ``spec``'s cells (same origin; partial blocks count)."""
    if b == 1:
        return spec
    ny, nx = spec.shape
    return ThermalGridSpec(
        origin_mm=spec.origin_mm, cell_mm=spec.cell_mm * b, shape=[-(-ny // b), -(-nx // b)]
    )


def _padded(field: np.ndarray, b: int, fill: float) -> np.ndarray:
    """(my, b, mx, b) float32 view of ``field`` padded with ``fill`` to whole blocks."""
    ny, nx = field.shape
    my, mx = -(-ny // b), -(-nx // b)
    padded = np.full((my * b, mx * b), fill, dtype=np.float32)
    padded[:ny, :nx] = field
    return padded.reshape(my, b, mx, b)


def block_max(field: np.ndarray, b: int) -> np.ndarray:
    """(my, mx) float32: each block's maximum over its cells with data (NaN when none)."""
    field = np.asarray(field, dtype=np.float32)
    if b == 1:
        return field
    top = _padded(np.where(np.isfinite(field), field, -np.inf), b, -np.inf).max(axis=(1, 3))
    return np.where(top > -np.inf, top, np.float32(np.nan))


def block_mean(field: np.ndarray, b: int) -> np.ndarray:
    """(my, mx) float32: each block's mean, NaN unless every cell of it inside the grid has
    data (so the map is :func:`block_mean_matrix` applied to the field, where it is defined)."""
    field = np.asarray(field, dtype=np.float32)
    if b == 1:
        return field
    # a NaN anywhere in the block makes its sum NaN; the padding adds zeros and no count
    sums = _padded(field, b, 0.0).sum(axis=(1, 3))
    counts = _padded(np.ones(field.shape, dtype=np.float32), b, 0.0).sum(axis=(1, 3))
    return (sums / counts).astype(np.float32)


def block_mean_matrix(shape: tuple[int, int] | list[int], b: int) -> sp.csr_matrix:
    """(my·mx, ny·nx): the block mean as a sparse matrix on flattened fields of ``shape``."""
    ny, nx = int(shape[0]), int(shape[1])
    if b == 1:
        return sp.identity(ny * nx, format="csr")
    j, i = np.divmod(np.arange(ny * nx), nx)
    mx = -(-nx // b)
    rows = (j // b) * mx + i // b
    counts = np.bincount(rows, minlength=-(-ny // b) * mx)
    return sp.csr_matrix(
        (1.0 / counts[rows], (rows, np.arange(ny * nx))), shape=(len(counts), ny * nx)
    )

"""What a thermal camera's pixels see of a temperature field on the sheet, as linear operators.

A microbolometer pixel reports the mean radiance over its footprint on the sheet (not the
temperature at its centre), and the lens blurs that image further. A hot line narrower than a
pixel (a fold line, a sliver of scrap the cuts isolated) is therefore seen lower and wider than
it is. Anything that compares a model with a measurement has to see the model through the same
optics, or it reads the camera's averaging as physics: a fit of the absorptivity to point
values came out 2 % low on the simulator, with an error bar 30 times too small.

:class:`CameraOptics` holds that view for one camera (its homography, image size and blur):

- :meth:`CameraOptics.footprint` — the (h·w, ny·nx) matrix taking a grid's excess temperature
  over ambient to each pixel's footprint mean (sub-points of the pixel mapped onto the sheet
  through the inverse homography, interpolated bilinearly between cell centres; outside the
  grid the sheet is at ambient, excess zero);
- :meth:`CameraOptics.blur` — the lens: a separable Gaussian of ``psf_px`` pixels with the
  image edge replicated, the same numbers as :meth:`blur_matrix`;
- :meth:`CameraOptics.image` — a field drawn as the camera sees it (°C);
- :meth:`CameraOptics.as_measured` — a field on one grid drawn through the camera and sampled
  back onto another grid the way :meth:`Registration.sample_to_grid` samples a frame: one
  sparse matrix, so a calibration renders hundreds of model fields at the cost of products.

The simulated camera renders its world with :meth:`image`, and calibration sees the model with
:meth:`as_measured`: the two differ only in what they look at. Camera noise, saturation and the
raw encoding are not linear and stay with the camera. Grids follow DESIGN.md
(``field[j, i]``: lower-left corner ``origin_mm + (i, j) * cell_mm``); pixels OpenCV (centres at
integers). Nothing of the planner is imported.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import cv2
import numpy as np
import scipy.sparse as sp

from .registration import Registration, bilinear_weights

#: sub-points per pixel side are spaced at most this fraction of a grid cell apart
_SUBSAMPLE_CELLS = 1.0
_MIN_SUBSAMPLES, _MAX_SUBSAMPLES = 2, 12
#: the blur kernel reaches this many standard deviations from its centre
_PSF_RADIUS_SIGMAS = 4.0

GridKey = tuple[float, float, float, int, int]


class CameraOptics:
    """One camera's view of the sheet: homography, image size (h, w) and lens blur (px).

    Parameters
    ----------
    registration : the homography between sheet millimetres and pixels
    image_shape : (h, w) of the frames
    psf_px : standard deviation of the lens blur (pixels); 0 for none
    """

    def __init__(
        self, registration: Registration, image_shape: tuple[int, int], psf_px: float
    ) -> None:
        if not (psf_px >= 0 and math.isfinite(psf_px)):
            raise ValueError(f"psf_px must be a non-negative number, got {psf_px}")
        self.registration = registration
        self.image_shape = (int(image_shape[0]), int(image_shape[1]))
        self.psf_px = float(psf_px)
        self._kernel = _gaussian_kernel(self.psf_px)
        self._footprints: dict[GridKey, sp.csr_matrix] = {}
        self._measured: dict[tuple[GridKey, GridKey], tuple[sp.csr_matrix, np.ndarray]] = {}

    # --- the operators ----------------------------------------------------------------------
    def footprint(
        self, origin_mm: Sequence[float], cell_mm: float, shape: Sequence[int]
    ) -> sp.csr_matrix:
        """(h·w, ny·nx) weights: row p averages the grid's cells over pixel p's footprint.

        A row sums to the fraction of the footprint that falls on the grid, so applied to the
        excess over ambient it leaves the table beyond the grid at ambient. Cached per grid.
        """
        key = _grid_key(origin_mm, cell_mm, shape)
        matrix = self._footprints.get(key)
        if matrix is None:
            matrix = self._build_footprint(key)
            self._footprints[key] = matrix
        return matrix

    def blur(self, image: np.ndarray) -> np.ndarray:
        """The lens's blur of an (h, w) image (float32), edges replicated."""
        if self._kernel is None:
            return image
        return cv2.sepFilter2D(
            image, cv2.CV_32F, self._kernel, self._kernel, borderType=cv2.BORDER_REPLICATE
        )

    def blur_matrix(self) -> sp.csr_matrix:
        """(h·w, h·w) sparse form of :meth:`blur` (identity without blur)."""
        h, w = self.image_shape
        if self._kernel is None:
            return sp.identity(h * w, format="csr", dtype=np.float64)
        k = self._kernel.astype(np.float64).ravel()
        return sp.kron(_replicate_conv(h, k), _replicate_conv(w, k), format="csr")

    def image(
        self,
        field: np.ndarray,
        origin_mm: Sequence[float],
        cell_mm: float,
        ambient_c: float,
    ) -> np.ndarray:
        """The (h, w) float32 image (°C) the camera makes of ``field`` (ny, nx) on the grid
        ``(origin_mm, cell_mm)``, before noise and encoding."""
        matrix = self.footprint(origin_mm, cell_mm, field.shape)
        excess = np.asarray(field, dtype=np.float32).ravel() - np.float32(ambient_c)
        image = (matrix @ excess).reshape(self.image_shape).astype(np.float32)
        return self.blur(image) + np.float32(ambient_c)

    def as_measured(
        self,
        source: tuple[Sequence[float], float, Sequence[int]],
        target: tuple[Sequence[float], float, Sequence[int]],
    ) -> tuple[sp.csr_matrix, np.ndarray]:
        """A field on the ``source`` grid as the camera measures it on the ``target`` grid.

        Grids are ``(origin_mm, cell_mm, shape)``. Returns ``(matrix, coverage)``: the
        (Nt, Ns) operator that takes the source's excess over ambient to the target's
        (footprint, blur, then :meth:`Registration.sample_to_grid`'s cell average with every
        pixel valid), and the (ny, nx) fraction of each target cell the image covers (a cell
        under ``min_coverage`` of it is not measured). Cached per grid pair.
        """
        key = (_grid_key(*source), _grid_key(*target))
        cached = self._measured.get(key)
        if cached is None:
            to, tc, ts = target
            sampler = self.registration.sampler(self.image_shape, to, tc, ts)
            seen = sampler.coverage.ravel()
            scale = sp.diags(np.where(seen > 0, 1.0 / np.maximum(seen, 1e-12), 0.0))
            chain = sampler.matrix.astype(np.float64) @ self.blur_matrix()
            matrix = (scale @ chain @ self.footprint(*source).astype(np.float64)).tocsr()
            cached = (matrix, sampler.coverage)
            self._measured[key] = cached
        return cached

    # --- building ---------------------------------------------------------------------------
    def _build_footprint(self, key: GridKey) -> sp.csr_matrix:
        ox, oy, cell, ny, nx = key
        h, w = self.image_shape
        k = self._subsamples(cell)
        offsets = (np.arange(k) - (k - 1) / 2) / k  # sub-pixel centres in [-0.5, 0.5]
        v, u = np.mgrid[0:h, 0:w]
        sub_v, sub_u = np.meshgrid(offsets, offsets, indexing="ij")
        px_u = (u.ravel()[:, None] + sub_u.ravel()[None, :]).ravel()
        px_v = (v.ravel()[:, None] + sub_v.ravel()[None, :]).ravel()
        mm = self.registration.px_to_mm(np.column_stack([px_u, px_v]))
        at = np.column_stack([(mm[:, 0] - ox) / cell - 0.5, (mm[:, 1] - oy) / cell - 0.5])
        owner = np.repeat(np.arange(h * w), k * k)
        rows, cols, weights = bilinear_weights(at, owner, nx, ny)
        return sp.csr_matrix(
            (weights / (k * k), (rows, cols)), shape=(h * w, ny * nx), dtype=np.float32
        )

    def _subsamples(self, cell_mm: float) -> int:
        """Sub-points per pixel side: at most ``_SUBSAMPLE_CELLS`` cells apart, so a line one
        cell wide is integrated rather than hit or missed."""
        h, w = self.image_shape
        centre = self.registration.px_to_mm([[(w - 1) / 2, (h - 1) / 2]])[0]
        pixel_mm = self.registration.mm_per_px(centre)
        k = math.ceil(pixel_mm / (_SUBSAMPLE_CELLS * cell_mm))
        return int(min(_MAX_SUBSAMPLES, max(_MIN_SUBSAMPLES, k)))


def _grid_key(origin_mm: Sequence[float], cell_mm: float, shape: Sequence[int]) -> GridKey:
    ny, nx = int(shape[0]), int(shape[1])
    if ny < 1 or nx < 1 or not (cell_mm > 0 and math.isfinite(cell_mm)):
        raise ValueError(f"grid must have positive shape and cell size, got {shape}, {cell_mm}")
    return (float(origin_mm[0]), float(origin_mm[1]), float(cell_mm), ny, nx)


def _gaussian_kernel(sigma_px: float) -> np.ndarray | None:
    """The normalised (n, 1) float32 Gaussian of ``sigma_px``; None for no blur."""
    if sigma_px <= 0:
        return None
    radius = max(1, math.ceil(_PSF_RADIUS_SIGMAS * sigma_px))
    x = np.arange(-radius, radius + 1, dtype=np.float64)
    g = np.exp(-0.5 * (x / sigma_px) ** 2)
    return (g / g.sum()).astype(np.float32).reshape(-1, 1)


def _replicate_conv(n: int, kernel: np.ndarray) -> sp.csr_matrix:
    """(n, n) convolution with the odd-length ``kernel``, edge samples replicated."""
    radius = len(kernel) // 2
    rows = np.repeat(np.arange(n), len(kernel))
    cols = np.clip(rows + np.tile(np.arange(-radius, radius + 1), n), 0, n - 1)
    return sp.csr_matrix((np.tile(kernel, n), (rows, cols)), shape=(n, n))

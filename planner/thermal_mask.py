"""What the thermal thresholds protect: the part mask, one definition for every reader.

The part is the net's faces *and the sheet still attached to them*: while a cut is not through,
the scrap frame beyond it conducts heat into the faces, so its temperature is the part's
business. Once the cuts isolate a piece of sheet that holds no face, what happens in it cannot
reach the part any more: it is scrap. On the grid that is one rule:

    part mask = the sheet cells of every connected piece (through the links that still
                conduct) that holds at least one *face cell* (a cell whose centre lies
                inside a face polygon).

T_u and T_l apply to the part mask (``peak_part_c``); the planner's waits, the twin's
cool-downs, the guard and the review all read this one definition (the thermal model keeps it
with each cut pattern, :attr:`thermal.Links.part`, computed by the compiled
:func:`thermal_kernels.part_watch`, which is tested against :func:`part_mask`). Because the mask is a union of
whole pieces, no heat flows across its border: the part's maximum obeys the same maximum
principle as the sheet's (it never rises without the laser), which the planner's wait bounds
rely on.

The hard limit ``t_limit_c`` applies to the part and to every isolated scrap piece that can
do harm: one large enough to warp up into the beam path or to hold a hot spot the size of a
camera pixel (:data:`HARD_LIMIT_SCRAP_MM2`). Slivers smaller than that (the material a cut
leaves between two cuts meeting at an acute corner, or a row of cells between the kerf and
the outline) are ignored: steel does not ignite at these temperatures, they cannot rise
into the beam, and no camera resolves them. :func:`guarded_mask` is that region.

The masks depend only on the grid, the net's faces and which links still conduct, so they are
computed once per cut pattern.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from .thermal_kernels import label_pieces

Point = Sequence[float]

#: isolated scrap pieces of at least this area (mm²) count for the hard limit: about a
#: camera pixel (FLIR ONE Pro ~0.7 mm, Lepton on a 110 mm field ~0.7 mm) squared, twice over
#: so that a piece the camera can see at all is covered
HARD_LIMIT_SCRAP_MM2 = 1.0


def face_cells(
    faces: Sequence[Sequence[Point]],
    origin_mm: Point,
    cell_mm: float,
    shape: tuple[int, int],
) -> np.ndarray:
    """(ny, nx) bool: cells whose centre lies inside (or on the border of) a face polygon."""
    import shapely

    ny, nx = shape
    xs = origin_mm[0] + (np.arange(nx) + 0.5) * cell_mm
    ys = origin_mm[1] + (np.arange(ny) + 0.5) * cell_mm
    gx, gy = np.meshgrid(xs, ys)
    inside = np.zeros(shape, dtype=bool)
    for polygon in faces:
        pts = np.asarray(polygon, dtype=float)
        lo, hi = pts.min(axis=0), pts.max(axis=0)
        j0 = max(int(np.floor((lo[0] - origin_mm[0]) / cell_mm)), 0)
        j1 = min(int(np.ceil((hi[0] - origin_mm[0]) / cell_mm)) + 1, nx)
        i0 = max(int(np.floor((lo[1] - origin_mm[1]) / cell_mm)), 0)
        i1 = min(int(np.ceil((hi[1] - origin_mm[1]) / cell_mm)) + 1, ny)
        if j0 >= j1 or i0 >= i1:
            continue
        window = shapely.intersects_xy(shapely.Polygon(pts), gx[i0:i1, j0:j1], gy[i0:i1, j0:j1])
        inside[i0:i1, j0:j1] |= window
    return inside


def part_mask(wx: np.ndarray, wy: np.ndarray, sheet: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """(ny, nx) bool: the sheet cells in a piece that holds a face cell (module docstring).

    ``faces`` is :func:`face_cells`; without any face cell (a model of a bare sheet) the
    whole sheet is the part.
    """
    if not faces.any():
        return sheet.copy()
    count, labels = label_pieces(wx, wy, sheet)
    # per piece whether it holds a face cell (a table, not np.unique and np.isin, which
    # cost ~20x more: a planner asks this once per completed cut, thousands of times);
    # the last entry, which void's label -1 reads, stays false
    holds = np.zeros(count + 1, dtype=bool)
    holds[labels[faces & sheet]] = True
    return holds[labels]


def guarded_mask(
    wx: np.ndarray,
    wy: np.ndarray,
    sheet: np.ndarray,
    part: np.ndarray,
    cell_mm: float,
    min_scrap_mm2: float = HARD_LIMIT_SCRAP_MM2,
) -> np.ndarray:
    """(ny, nx) bool: where the hard limit holds: the part and every isolated scrap piece of
    at least ``min_scrap_mm2`` (module docstring)."""
    _, labels = label_pieces(wx, wy, sheet)
    scrap = sheet & ~part
    if not scrap.any():
        return part.copy()
    ids, counts = np.unique(labels[scrap], return_counts=True)
    big = ids[counts * cell_mm * cell_mm >= min_scrap_mm2]
    return part | (scrap & np.isin(labels, big))

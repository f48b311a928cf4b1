"""Built-in models, generated in code with their parameters stated (no downloaded files).

Every model is a triangle mesh whose winding is counter-clockwise around the *outward* normal
(for the open models, outward is away from their interior), in millimetres. Coplanar triangles
(a square drawn as two triangles) become one polygonal face when the mesh is unfolded.

- ``open-cube``: a 20 mm cube without its top, five squares.
- ``closed-cube``: the same cube with its lid, six squares.
- ``tetrahedron``: regular, 30 mm edges.
- ``pyramid``: square base 30 mm, apex 15 mm above the base centre, base included.
- ``cross``: a plus-shaped box (a prism over a plus sign): a 10 mm square centre with four
  10 mm arms, 30 mm across, 10 mm high. Its four re-entrant vertical edges are concave, so it
  exercises the unfolder's overlap avoidance and its preference for positive (toward the laser)
  folds.
- ``antenna``: a shallow spherical cap, 50 mm across and 8 mm high, triangulated in six rings
  around the apex (ring k has 5k+1 points), 191 nearly equilateral triangles whose creases
  fold by 0.1-6.3° (median 4.2°): our stand-in for the paper's 190-triangle sinuous antenna,
  with a job of minutes at the paper's process settings.
"""

from __future__ import annotations

import math
from collections.abc import Callable

import numpy as np
import shapely
import trimesh
from numpy.typing import ArrayLike

from .catalogue import CATALOGUE, ModelInfo, model_names
from .errors import InputError

__all__ = ["ModelInfo", "build_model", "builtin_models", "model_names", "planar_faces"]


def _mesh(vertices: ArrayLike, faces: ArrayLike) -> trimesh.Trimesh:
    return trimesh.Trimesh(np.asarray(vertices, float), np.asarray(faces, np.int64), process=False)


def _box_faces(with_lid: bool) -> trimesh.Trimesh:
    """A 20 mm cube, optionally without its top (+z) square."""
    box = trimesh.creation.box(extents=(20.0, 20.0, 20.0))
    box.apply_translation((10.0, 10.0, 10.0))
    keep = np.ones(len(box.faces), bool) if with_lid else box.face_normals[:, 2] < 0.5
    return _mesh(box.vertices, box.faces[keep])


def open_cube() -> trimesh.Trimesh:
    return _box_faces(with_lid=False)


def closed_cube() -> trimesh.Trimesh:
    return _box_faces(with_lid=True)


def tetrahedron(edge_mm: float = 30.0) -> trimesh.Trimesh:
    """Regular tetrahedron with the given edge length, base on z = 0."""
    r = edge_mm / math.sqrt(3.0)
    base = [
        [r * math.cos(a), r * math.sin(a), 0.0] for a in (0.0, 2 * math.pi / 3, 4 * math.pi / 3)
    ]
    apex = [0.0, 0.0, edge_mm * math.sqrt(2.0 / 3.0)]
    return _mesh([*base, apex], [[0, 2, 1], [0, 1, 3], [1, 2, 3], [2, 0, 3]])


def pyramid(base_mm: float = 30.0, height_mm: float = 15.0) -> trimesh.Trimesh:
    """Square pyramid, base included."""
    b = base_mm
    vertices = [
        [0.0, 0.0, 0.0],
        [b, 0.0, 0.0],
        [b, b, 0.0],
        [0.0, b, 0.0],
        [b / 2, b / 2, height_mm],
    ]
    faces = [[0, 2, 1], [0, 3, 2], [0, 1, 4], [1, 2, 4], [2, 3, 4], [3, 0, 4]]
    return _mesh(vertices, faces)


def prism(outline: shapely.Polygon, height_mm: float) -> trimesh.Trimesh:
    """A closed prism over a polygon (holes allowed): both caps triangulated, one rectangle
    per side of every ring."""
    outline = shapely.geometry.polygon.orient(outline, 1.0)  # exterior ccw, holes cw
    rings = [np.asarray(r.coords)[:-1] for r in (outline.exterior, *outline.interiors)]
    points = np.vstack(rings)
    n = len(points)
    index = {tuple(p): i for i, p in enumerate(points)}
    caps: list[list[int]] = []
    for tri in shapely.constrained_delaunay_triangles(outline).geoms:
        t = [index[tuple(p)] for p in np.asarray(tri.exterior.coords)[:3]]
        (x0, y0), (x1, y1), (x2, y2) = points[t]
        if (x1 - x0) * (y2 - y0) - (x2 - x0) * (y1 - y0) < 0:
            t = t[::-1]
        caps.append([t[0], t[2], t[1]])  # bottom: outward is -z, so clockwise seen from above
        caps.append([t[0] + n, t[1] + n, t[2] + n])  # top
    sides = []
    start = 0
    for ring in rings:  # walking a ring in its orientation keeps the material on the left
        m = len(ring)
        for k in range(m):
            i, j = start + k, start + (k + 1) % m
            sides += [[i, j, j + n], [i, j + n, i + n]]
        start += m
    vertices = np.vstack([np.c_[points, np.zeros(n)], np.c_[points, np.full(n, height_mm)]])
    return _mesh(vertices, caps + sides)


def cross(arm_mm: float = 10.0, height_mm: float = 10.0) -> trimesh.Trimesh:
    """A plus-shaped box: a square centre with four square arms, ``3 * arm_mm`` across."""
    a = arm_mm
    plus = shapely.Polygon(
        [(a, 0), (2 * a, 0), (2 * a, a), (3 * a, a), (3 * a, 2 * a), (2 * a, 2 * a),
         (2 * a, 3 * a), (a, 3 * a), (a, 2 * a), (0, 2 * a), (0, a), (a, a)]
    )  # fmt: skip
    return prism(plus, height_mm)


def dome(
    diameter_mm: float = 50.0, height_mm: float = 8.0, rings: int = 6, step: int = 5
) -> trimesh.Trimesh:
    """A spherical cap triangulated through rings of points around its apex, open at the rim.

    Ring k (1-based) sits at polar angle k/rings of the cap's and has ``step * k + 1`` points,
    which keeps the triangles close to equilateral from apex to rim; alternate rings are
    turned by half a spacing. The triangles are the cap's part of the points' convex hull, so
    every crease is convex (a positive fold).
    """
    radius = diameter_mm / 2
    sphere = (radius**2 + height_mm**2) / (2 * height_mm)
    cap = math.asin(radius / sphere)
    centre_z = height_mm - sphere
    points = [[0.0, 0.0, height_mm]]
    for k in range(1, rings + 1):
        count = step * k + 1
        phi = cap * k / rings
        for a in 2 * math.pi * (np.arange(count) + 0.5 * (k % 2) + 0.25) / count:
            points.append(
                [sphere * math.sin(phi) * math.cos(a), sphere * math.sin(phi) * math.sin(a),
                 centre_z + sphere * math.cos(phi)]
            )  # fmt: skip
    hull = trimesh.convex.convex_hull(np.asarray(points))
    rim = hull.face_normals[:, 2] < -1.0 + 1e-9  # the flat disc closing the hull at z = 0
    return _mesh(hull.vertices, hull.faces[~rim])


_BUILDERS: dict[str, Callable[[], trimesh.Trimesh]] = {
    "open-cube": open_cube,
    "closed-cube": closed_cube,
    "tetrahedron": tetrahedron,
    "pyramid": pyramid,
    "cross": cross,
    "antenna": dome,
}


def build_model(name: str) -> trimesh.Trimesh:
    """The built-in model ``name`` as a fresh mesh; :class:`InputError` for unknown names."""
    try:
        builder = _BUILDERS[name]
    except KeyError:
        raise InputError(
            f"unknown built-in model {name!r} (built-ins: {', '.join(_BUILDERS)})"
        ) from None
    return builder()


def builtin_models() -> list[ModelInfo]:
    """The catalogue (:mod:`.catalogue`): names, descriptions and planar face counts."""
    return list(CATALOGUE)


def planar_faces(mesh: trimesh.Trimesh) -> int:
    """The planar faces of ``mesh``, coplanar neighbouring triangles counted once."""
    # mesh_io imports this module for the built-in names, so import it here, not at the top
    from .mesh_io import coplanar_labels

    return int(coplanar_labels(mesh).max()) + 1

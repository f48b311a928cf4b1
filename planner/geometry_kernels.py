"""Numba kernels of the folding geometry: face poses and the visibility ray test.

The planner asks these questions thousands of times per plan (every fold pass checks the
visibility of the creases it may scan next, every roadmap edge poses the net at many
instants), and each question is small (a few hundred faces): numpy's per-call overhead
dominated the vectorised versions, so the loops are compiled. Each kernel is tested against a
plain numpy reference in ``tests/test_kinematics.py`` and ``tests/test_constraints.py``.

Layout shared by the kernels:

- ``axes``, ``points`` (n_creases, 3): the unit direction of each crease line and a point on
  it, in net coordinates (z = 0); a positive angle turns the child about the axis by the
  right-hand rule.
- ``parent``, ``crease_of`` (n_faces,): each face's parent face and the crease joining them
  (-1 for the root); ``order`` (n_faces,): the faces, every parent before its children.
- A pose is a 4 × 4 rigid transform of a face's net coordinates into the folded position.
"""

from __future__ import annotations

import math

import numba
import numpy as np


@numba.njit(cache=True)
def _crease_pose(axis, point, angle, out):  # noqa: ANN001, ANN202
    """Write into ``out`` (4, 4) the rotation by ``angle`` about the line through ``point``
    along the unit ``axis`` (Rodrigues: c·I + s·[axis]× + (1 - c)·axis axisᵀ)."""
    c, s = math.cos(angle), math.sin(angle)
    k = 1.0 - c
    x, y, z = axis[0], axis[1], axis[2]
    out[0, 0] = c + k * x * x
    out[0, 1] = k * x * y - s * z
    out[0, 2] = k * x * z + s * y
    out[1, 0] = k * y * x + s * z
    out[1, 1] = c + k * y * y
    out[1, 2] = k * y * z - s * x
    out[2, 0] = k * z * x - s * y
    out[2, 1] = k * z * y + s * x
    out[2, 2] = c + k * z * z
    for i in range(3):
        out[i, 3] = point[i] - (out[i, 0] * point[0] + out[i, 1] * point[1] + out[i, 2] * point[2])
        out[3, i] = 0.0
    out[3, 3] = 1.0


@numba.njit(cache=True)
def face_poses(axes, points, parent, crease_of, order, angles):  # noqa: ANN001, ANN201
    """``(m, n_faces, 4, 4)``: the face poses at each of the ``m`` configurations
    ``angles`` (m, n_creases). A face's pose is its parent's composed with its crease's
    rotation, so walking ``order`` poses each face from an already posed parent."""
    m, n = angles.shape[0], len(parent)
    out = np.empty((m, n, 4, 4))
    local = np.empty((4, 4))
    for c in range(m):
        poses = out[c]
        for f in order:
            pose = poses[f]
            p = parent[f]
            if p < 0:
                pose[:] = 0.0
                for i in range(4):
                    pose[i, i] = 1.0
                continue
            k = crease_of[f]
            _crease_pose(axes[k], points[k], angles[c, k], local)
            up = poses[p]
            for i in range(3):
                for j in range(4):
                    pose[i, j] = (
                        up[i, 0] * local[0, j] + up[i, 1] * local[1, j] + up[i, 2] * local[2, j]
                    )
                pose[i, 3] += up[i, 3]
            pose[3, :3] = 0.0
            pose[3, 3] = 1.0
    return out


@numba.njit(cache=True)
def _segment_hits(origin, target, a, b, c, clearance):  # noqa: ANN001, ANN202
    """Whether the segment origin → target crosses triangle (a, b, c), Möller–Trumbore.

    A crossing within ``clearance`` of the target does not count: the face then touches the
    crease rather than hiding it. A triangle parallel to the segment never hides it.
    """
    d0, d1, d2 = target[0] - origin[0], target[1] - origin[1], target[2] - origin[2]
    e10, e11, e12 = b[0] - a[0], b[1] - a[1], b[2] - a[2]
    e20, e21, e22 = c[0] - a[0], c[1] - a[1], c[2] - a[2]
    p0, p1, p2 = d1 * e22 - d2 * e21, d2 * e20 - d0 * e22, d0 * e21 - d1 * e20
    det = e10 * p0 + e11 * p1 + e12 * p2
    if abs(det) <= 1e-12:
        return False
    inv = 1.0 / det
    s0, s1, s2 = origin[0] - a[0], origin[1] - a[1], origin[2] - a[2]
    u = (s0 * p0 + s1 * p1 + s2 * p2) * inv
    if u < 0.0 or u > 1.0:
        return False
    q0, q1, q2 = s1 * e12 - s2 * e11, s2 * e10 - s0 * e12, s0 * e11 - s1 * e10
    v = (d0 * q0 + d1 * q1 + d2 * q2) * inv
    if v < 0.0 or u + v > 1.0:
        return False
    t = (e20 * q0 + e21 * q1 + e22 * q2) * inv
    near_end = 1.0 - clearance / math.sqrt(d0 * d0 + d1 * d1 + d2 * d2)
    return t > 0.0 and t < near_end


@numba.njit(cache=True)
def hiding_faces(poses, triangles, owner, origin, targets, skip0, skip1, clearance):  # noqa: ANN001, ANN201
    """``(n_faces,)`` bool: the faces with a triangle that crosses a segment from ``origin``
    to one of ``targets`` (k, 3).

    ``triangles`` (T, 3, 2) are in net coordinates, ``owner`` (T,) their faces, posed by
    ``poses`` (n_faces, 4, 4); faces ``skip0`` and ``skip1`` (the crease's own) are ignored.
    Two exact shortcuts skip a triangle before the ray test: every segment lies in the box of
    its end points, so a triangle outside that box cannot cross one; and the targets lie in
    z = 0 with the origin above, so a triangle nowhere above z = 0 can only meet a segment
    at its target, which does not count.
    """
    n = poses.shape[0]
    out = np.zeros(n, np.bool_)
    lo, hi = origin.copy(), origin.copy()
    for m in range(len(targets)):
        for i in range(3):
            lo[i] = min(lo[i], targets[m, i])
            hi[i] = max(hi[i], targets[m, i])
    corner = np.empty((3, 3))
    for t in range(len(triangles)):
        f = owner[t]
        if f == skip0 or f == skip1 or out[f]:
            continue
        pose = poses[f]
        for v in range(3):
            x, y = triangles[t, v, 0], triangles[t, v, 1]
            for i in range(3):
                corner[v, i] = pose[i, 0] * x + pose[i, 1] * y + pose[i, 3]
        if max(corner[0, 2], corner[1, 2], corner[2, 2]) <= 0.0:
            continue
        outside = False
        for i in range(3):
            if min(corner[0, i], corner[1, i], corner[2, i]) > hi[i]:
                outside = True
            if max(corner[0, i], corner[1, i], corner[2, i]) < lo[i]:
                outside = True
        if outside:
            continue
        for m in range(len(targets)):
            if _segment_hits(origin, targets[m], corner[0], corner[1], corner[2], clearance):
                out[f] = True
                break
    return out

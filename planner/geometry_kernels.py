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


@numba.njit(cache=True, inline="always")
def _turned(pose, axes, points, k, angle):  # noqa: ANN001, ANN202
    """``pose`` composed with the rotation by ``angle`` about crease ``k``'s line (through
    ``points[k]`` along the unit ``axes[k]``; Rodrigues: c·I + s·[axis]× + (1 - c)·axis
    axisᵀ). Poses are 12 scalars, the rotation's rows then the translation: the kernels
    compose them for every face or pair at every step, where array views and temporaries
    would cost more than the arithmetic."""
    r00, r01, r02, r10, r11, r12, r20, r21, r22, u0, u1, u2 = pose
    px, py, pz = points[k, 0], points[k, 1], points[k, 2]
    x, y, z = axes[k, 0], axes[k, 1], axes[k, 2]
    c, s = math.cos(angle), math.sin(angle)
    q = 1.0 - c
    l00, l01, l02 = c + q * x * x, q * x * y - s * z, q * x * z + s * y
    l10, l11, l12 = q * y * x + s * z, c + q * y * y, q * y * z - s * x
    l20, l21, l22 = q * z * x - s * y, q * z * y + s * x, c + q * z * z
    w0 = px - (l00 * px + l01 * py + l02 * pz)
    w1 = py - (l10 * px + l11 * py + l12 * pz)
    w2 = pz - (l20 * px + l21 * py + l22 * pz)
    return (
        r00 * l00 + r01 * l10 + r02 * l20,
        r00 * l01 + r01 * l11 + r02 * l21,
        r00 * l02 + r01 * l12 + r02 * l22,
        r10 * l00 + r11 * l10 + r12 * l20,
        r10 * l01 + r11 * l11 + r12 * l21,
        r10 * l02 + r11 * l12 + r12 * l22,
        r20 * l00 + r21 * l10 + r22 * l20,
        r20 * l01 + r21 * l11 + r22 * l21,
        r20 * l02 + r21 * l12 + r22 * l22,
        r00 * w0 + r01 * w1 + r02 * w2 + u0,
        r10 * w0 + r11 * w1 + r12 * w2 + u1,
        r20 * w0 + r21 * w1 + r22 * w2 + u2,
    )


@numba.njit(cache=True, inline="always")
def _store(pose, out):  # noqa: ANN001, ANN202
    """Write a 12-scalar pose into ``out`` (4, 4)."""
    out[0, 0], out[0, 1], out[0, 2], out[0, 3] = pose[0], pose[1], pose[2], pose[9]
    out[1, 0], out[1, 1], out[1, 2], out[1, 3] = pose[3], pose[4], pose[5], pose[10]
    out[2, 0], out[2, 1], out[2, 2], out[2, 3] = pose[6], pose[7], pose[8], pose[11]
    out[3, 0], out[3, 1], out[3, 2], out[3, 3] = 0.0, 0.0, 0.0, 1.0


#: the identity pose, as the 12 scalars of :func:`_turned`
_IDENTITY = (1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0)


@numba.njit(cache=True)
def face_poses(axes, points, parent, crease_of, order, angles):  # noqa: ANN001, ANN201
    """``(m, n_faces, 4, 4)``: the face poses at each of the ``m`` configurations
    ``angles`` (m, n_creases). A face's pose is its parent's composed with its crease's
    rotation, so walking ``order`` poses each face from an already posed parent."""
    m, n = angles.shape[0], len(parent)
    out = np.empty((m, n, 4, 4))
    for c in range(m):
        poses = out[c]
        for f in order:
            p = parent[f]
            if p < 0:
                _store(_IDENTITY, poses[f])
                continue
            up = poses[p]
            pose = (
                up[0, 0], up[0, 1], up[0, 2], up[1, 0], up[1, 1], up[1, 2],
                up[2, 0], up[2, 1], up[2, 2], up[0, 3], up[1, 3], up[2, 3],
            )  # fmt: skip
            k = crease_of[f]
            _store(_turned(pose, axes, points, k, angles[c, k]), poses[f])
    return out


@numba.njit(cache=True)
def repose(axes, points, parent, crease_of, order, angles, known_angles, poses):  # noqa: ANN001, ANN201
    """Turn ``poses``, :func:`face_poses` at ``known_angles`` (n_creases,), into its poses
    at ``angles``, in place (``known_angles`` becomes ``angles``): a face is composed again
    only when its crease's angle or its parent's pose changed. The planner asks visibility
    at configurations one fold pass apart, where a pass turns one crease and moves only that
    crease's subtree; a full walk (1007 faces: ~30 us) and a fresh 128 kB array per
    configuration were most of each question. A recomposed face runs the same composition
    from the same parent pose, so the poses are ``face_poses``'s to the bit."""
    changed = np.zeros(len(parent), np.bool_)
    for f in order:
        p = parent[f]
        if p < 0:
            continue
        k = crease_of[f]
        if not changed[p] and angles[k] == known_angles[k]:
            continue
        changed[f] = True
        up = poses[p]
        pose = (
            up[0, 0], up[0, 1], up[0, 2], up[1, 0], up[1, 1], up[1, 2],
            up[2, 0], up[2, 1], up[2, 2], up[0, 3], up[1, 3], up[2, 3],
        )  # fmt: skip
        _store(_turned(pose, axes, points, k, angles[k]), poses[f])
    known_angles[:] = angles


@numba.njit(cache=True)
def common_ancestor_depth(parent, depth, first, second):  # noqa: ANN001, ANN201
    """``(n_pairs,)``: the depth of the deepest common ancestor of faces ``first[p]`` and
    ``second[p]`` (a face is its own ancestor; the root is at depth 0), by walking both up.
    The collision checker needs it for every pair of faces, some two million on a
    2000-face net, where comparing the two root paths as arrays took seconds and gigabytes."""
    out = np.empty(len(first), np.int64)
    for p in range(len(first)):
        a, b = first[p], second[p]
        while depth[a] > depth[b]:
            a = parent[a]
        while depth[b] > depth[a]:
            b = parent[b]
        while a != b:
            a, b = parent[a], parent[b]
        out[p] = depth[a]
    return out


@numba.njit(cache=True)
def meeting_pairs(first, second, contact, label, lo, hi):  # noqa: ANN001, ANN201
    """Indices of the pairs (``first[p]``, ``second[p]``) whose faces carry different
    ``label`` s and whose boxes meet on every axis. ``lo``, ``hi`` (3, 2n): per axis, the
    boxes of the n faces as free ones, then as shrunk ones (used for a pair in ``contact``).
    One pass over the pairs (two million on a 2000-face net), where the array version
    gathered every pair's boxes per axis: 0.1 s per configuration there."""
    n = lo.shape[1] // 2
    out = np.empty(len(first), np.int64)
    count = 0
    for p in range(len(first)):
        a, b = first[p], second[p]
        if label[a] == label[b]:
            continue
        if contact[p]:
            a, b = a + n, b + n
        if (
            lo[0, a] <= hi[0, b] and lo[0, b] <= hi[0, a]
            and lo[1, a] <= hi[1, b] and lo[1, b] <= hi[1, a]
            and lo[2, a] <= hi[2, b] and lo[2, b] <= hi[2, a]
        ):  # fmt: skip
            out[count] = p
            count += 1
    return out[:count]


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
    at its target, which does not count (a face whose pose keeps z = 0, every face of the
    flat part of the net, is skipped before its corners are posed).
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
        if pose[2, 0] == 0.0 and pose[2, 1] == 0.0 and pose[2, 3] == 0.0:
            continue  # a face in z = 0 (a flat one): its corners below would all be at 0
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


# --- distances between posed faces (conservative advancement) -------------------------------------
# Points are tuples (x, y, z): numba keeps them in registers, where small arrays would be
# allocated on every call of these innermost functions.
@numba.njit(cache=True, inline="always")
def _sub(a, b):  # noqa: ANN001, ANN202
    return (a[0] - b[0], a[1] - b[1], a[2] - b[2])


@numba.njit(cache=True, inline="always")
def _dot(a, b):  # noqa: ANN001, ANN202
    return a[0] * b[0] + a[1] * b[1] + a[2] * b[2]


@numba.njit(cache=True, inline="always")
def _cross(a, b):  # noqa: ANN001, ANN202
    return (a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0])


@numba.njit(cache=True)
def _segment_distance(p1, q1, p2, q2):  # noqa: ANN001, ANN202
    """Distance between segments p1q1 and p2q2: minimise |p1 + s·d1 - p2 - t·d2| over the
    unit square, clamping s then t (the minimiser of a convex quadratic on a box lies where
    the clamped one-dimensional minimisers meet)."""
    d1, d2, r = _sub(q1, p1), _sub(q2, p2), _sub(p1, p2)
    a, e, f = _dot(d1, d1), _dot(d2, d2), _dot(d2, r)
    tiny = 1e-24
    if a <= tiny and e <= tiny:
        return math.sqrt(_dot(r, r))
    if a <= tiny:
        s, t = 0.0, min(max(f / e, 0.0), 1.0)
    else:
        c = _dot(d1, r)
        if e <= tiny:
            s, t = min(max(-c / a, 0.0), 1.0), 0.0
        else:
            b = _dot(d1, d2)
            denom = a * e - b * b
            s = min(max((b * f - c * e) / denom, 0.0), 1.0) if denom > tiny * a * e else 0.0
            t = (b * s + f) / e
            if t < 0.0:
                s, t = min(max(-c / a, 0.0), 1.0), 0.0
            elif t > 1.0:
                s, t = min(max((b - c) / a, 0.0), 1.0), 1.0
    w0 = r[0] + d1[0] * s - d2[0] * t
    w1 = r[1] + d1[1] * s - d2[1] * t
    w2 = r[2] + d1[2] * s - d2[2] * t
    return math.sqrt(w0 * w0 + w1 * w1 + w2 * w2)


@numba.njit(cache=True)
def _point_triangle_distance(p, a, b, c):  # noqa: ANN001, ANN202
    """Distance from ``p`` to triangle abc: to its plane when the foot falls inside,
    otherwise to the nearest edge (the closest point is then on the boundary)."""
    ab, ac, ap = _sub(b, a), _sub(c, a), _sub(p, a)
    n = _cross(ab, ac)
    nn = _dot(n, n)
    if nn > 1e-24:
        h = _dot(ap, n) / nn
        foot = (ap[0] - n[0] * h, ap[1] - n[1] * h, ap[2] - n[2] * h)  # relative to a
        # barycentric coordinates of the foot, from the signed areas of the sub-triangles
        v = _dot(_cross(foot, ac), n) / nn
        w = _dot(_cross(ab, foot), n) / nn
        if v >= 0.0 and w >= 0.0 and v + w <= 1.0:
            return abs(h) * math.sqrt(nn)
    return min(
        _segment_distance(p, p, a, b), _segment_distance(p, p, b, c), _segment_distance(p, p, c, a)
    )


@numba.njit(cache=True)
def _segment_crosses(p, q, a, b, c):  # noqa: ANN001, ANN202
    """Whether segment pq meets triangle abc at one point (Möller–Trumbore on [0, 1]);
    a segment in the triangle's plane is left to the edge and vertex distances."""
    d, e1, e2 = _sub(q, p), _sub(b, a), _sub(c, a)
    h = _cross(d, e2)
    det = _dot(e1, h)
    if abs(det) <= 1e-18:
        return False
    s = _sub(p, a)
    u = _dot(s, h) / det
    if u < 0.0 or u > 1.0:
        return False
    k = _cross(s, e1)
    v = _dot(d, k) / det
    if v < 0.0 or u + v > 1.0:
        return False
    t = _dot(e2, k) / det
    return 0.0 <= t <= 1.0


@numba.njit(cache=True)
def triangle_distance(x, y):  # noqa: ANN001, ANN201
    """Distance between triangles ``x`` and ``y`` (3, 3): zero when an edge of one crosses
    the other (two triangles that meet always have such an edge), else the least of the
    vertex–triangle and edge–edge distances (the closest points of two disjoint triangles
    are a vertex and a triangle, or two edges)."""
    p = ((x[0, 0], x[0, 1], x[0, 2]), (x[1, 0], x[1, 1], x[1, 2]), (x[2, 0], x[2, 1], x[2, 2]))
    q = ((y[0, 0], y[0, 1], y[0, 2]), (y[1, 0], y[1, 1], y[1, 2]), (y[2, 0], y[2, 1], y[2, 2]))
    for m in range(3):
        if _segment_crosses(p[m], p[(m + 1) % 3], q[0], q[1], q[2]):
            return 0.0
        if _segment_crosses(q[m], q[(m + 1) % 3], p[0], p[1], p[2]):
            return 0.0
    best = np.inf
    for m in range(3):
        best = min(best, _point_triangle_distance(p[m], q[0], q[1], q[2]))
        best = min(best, _point_triangle_distance(q[m], p[0], p[1], p[2]))
        for k in range(3):
            best = min(best, _segment_distance(p[m], p[(m + 1) % 3], q[k], q[(k + 1) % 3]))
    return best


@numba.njit(cache=True)
def _pose_below(f, below, path, axes, points, start, delta, t, corners, out, scratch):  # noqa: ANN001, ANN202
    """Write into ``out`` the pose of face ``f`` at ``start + t·delta`` relative to its
    ancestor ``below`` creases up its ``path`` (nearest first) -- that ancestor's frame
    moves both faces of a pair alike, so their distance needs only the creases below it --
    and return how fast the face's points move in that frame now: the sum over those
    creases of their angular speed ``|delta|`` times the farthest of the face's
    ``corners`` (k, 2) from their axis. ``scratch`` (depth, 6) is working memory."""
    lines = scratch  # each crease's axis point and direction in the ancestor's frame
    pose = _IDENTITY
    for m in range(below - 1, -1, -1):
        k = path[f, m]
        r00, r01, r02, r10, r11, r12, r20, r21, r22, u0, u1, u2 = pose
        px, py, pz = points[k, 0], points[k, 1], points[k, 2]
        x, y, z = axes[k, 0], axes[k, 1], axes[k, 2]
        lines[m, 0] = r00 * px + r01 * py + r02 * pz + u0
        lines[m, 1] = r10 * px + r11 * py + r12 * pz + u1
        lines[m, 2] = r20 * px + r21 * py + r22 * pz + u2
        lines[m, 3] = r00 * x + r01 * y + r02 * z
        lines[m, 4] = r10 * x + r11 * y + r12 * z
        lines[m, 5] = r20 * x + r21 * y + r22 * z
        pose = _turned(pose, axes, points, k, start[k] + t * delta[k])
    _store(pose, out)
    total = 0.0
    for m in range(below):
        far = 0.0
        for c in range(len(corners)):
            x, y = corners[c, 0], corners[c, 1]
            r0 = out[0, 0] * x + out[0, 1] * y + out[0, 3] - lines[m, 0]
            r1 = out[1, 0] * x + out[1, 1] * y + out[1, 3] - lines[m, 1]
            r2 = out[2, 0] * x + out[2, 1] * y + out[2, 3] - lines[m, 2]
            along = r0 * lines[m, 3] + r1 * lines[m, 4] + r2 * lines[m, 5]
            far = max(far, r0 * r0 + r1 * r1 + r2 * r2 - along * along)
        total += abs(delta[path[f, m]]) * math.sqrt(max(far, 0.0))
    return total


@numba.njit(cache=True, inline="always")
def _span(slack, rate, speed, growth):  # noqa: ANN001, ANN202
    """The longest time over which two faces surely move less than ``slack`` relative to
    each other: less than ``rate·h`` (a bound valid everywhere), and less than
    ``speed·h + growth·h²/2`` (the speed now, and how fast it can grow)."""
    h = slack / rate
    root = speed + math.sqrt(speed * speed + 2.0 * growth * slack)
    if root > 0.0:
        h = max(h, 2.0 * slack / root)
    return h


@numba.njit(cache=True)
def _pose_triangles(pose, triangles, out):  # noqa: ANN001, ANN202
    for t in range(len(triangles)):
        for v in range(3):
            x, y = triangles[t, v, 0], triangles[t, v, 1]
            for i in range(3):
                out[t, v, i] = pose[i, 0] * x + pose[i, 1] * y + pose[i, 3]


@numba.njit(cache=True)
def face_distance(pose_a, triangles_a, pose_b, triangles_b, x, y):  # noqa: ANN001, ANN201
    """Distance between two faces given as triangles (T, 3, 2) in net coordinates, posed;
    ``x`` and ``y`` (at least T, 3, 3) receive the posed triangles."""
    _pose_triangles(pose_a, triangles_a, x)
    _pose_triangles(pose_b, triangles_b, y)
    best = np.inf
    for s in range(len(triangles_a)):
        for t in range(len(triangles_b)):
            best = min(best, triangle_distance(x[s], y[t]))
    return best


@numba.njit(cache=True)
def advance(  # noqa: ANN201
    pairs, t_from, screen, speed_mid, rate, growth, margin, step, first, second,
    below_first, below_second, path, axes, points, corners, start, delta, triangles, ptr,
    lo, hi, horizon,
):  # fmt: skip  # noqa: ANN001
    """Conservative advancement of each pair along ``angles(t) = start + t·delta``.

    From ``t_from`` (per entry), the exact distance ``d`` of the two faces at ``t`` proves
    them apart for as long as they surely move less than ``d - margin`` relative to each
    other (:func:`_span`, with the speed of both faces at ``t`` from :func:`_pose_below`,
    ``rate`` and ``growth`` per pair). The next check is there, or where they may have
    moved ``step`` (mm) relative to each other when that is later (faces grazing each
    other). Returns per entry the first checked ``t`` with ``d <= margin`` (a collision to
    confirm), or 2.0 when the pair is apart up to t = 1; the instant up to which the pair
    is proven apart before that ``t``; and where it stopped without either, or 2.0: only
    the earliest collision matters, so no pair advances past ``horizon`` nor past a
    collision found for an earlier pair.

    Per pair ``p``: faces ``first[p]``, ``second[p]`` and the creases of each below their
    common ancestor; ``triangles`` (T, 3, 2) with ``ptr[f]:ptr[f + 1]`` those of face ``f``
    (the index space holds the full faces and, shifted by ``n_faces``, the shrunk ones:
    ``first``/``second`` already point at the right copy); ``corners`` (n_faces, k, 2) the
    polygons' corners. ``screen[e]``: first try the gap between the face boxes
    ``lo``/``hi`` (2 n_faces, 3) at t = 1/2, with the pairs' speeds there ``speed_mid``,
    which settles the whole motion for most pairs at once.
    """
    n = len(path)
    out, safe, pause = np.full(len(pairs), 2.0), t_from.copy(), np.full(len(pairs), 2.0)
    pose_a, pose_b = np.empty((4, 4)), np.empty((4, 4))
    scratch = np.zeros((path.shape[1], 6))
    most = np.max(ptr[1:] - ptr[:-1])
    x, y = np.empty((most, 3, 3)), np.empty((most, 3, 3))
    for e in range(len(pairs)):
        p = pairs[e]
        a, b = first[p], second[p]
        fa, fb = a % n, b % n
        if screen[e]:
            gap = 0.0
            for i in range(3):
                g = max(lo[b, i] - hi[a, i], lo[a, i] - hi[b, i], 0.0)
                gap += g * g
            if _span(math.sqrt(gap) - margin[p], rate[p], speed_mid[p], growth[p]) > 0.5:
                continue
        t = t_from[e]
        while True:
            if t >= horizon:
                pause[e] = t
                break
            now = _pose_below(
                fa, below_first[p], path, axes, points, start, delta, t, corners[fa], pose_a,
                scratch,
            ) + _pose_below(
                fb, below_second[p], path, axes, points, start, delta, t, corners[fb], pose_b,
                scratch,
            )  # fmt: skip
            d = face_distance(
                pose_a, triangles[ptr[a] : ptr[a + 1]], pose_b, triangles[ptr[b] : ptr[b + 1]], x, y
            )
            if d <= margin[p]:
                out[e] = t
                horizon = min(horizon, t)
                break
            ahead = _span(d - margin[p], rate[p], now, growth[p])
            if t + ahead >= 1.0 or t >= 1.0:
                break
            safe[e] = t + ahead
            t = min(t + max(ahead, _span(step, rate[p], now, growth[p])), 1.0)
    return out, safe, pause

"""Forward kinematics of a net: fold angles → the rigid pose of every face.

Convention (DESIGN.md): the net lies in z = 0 with the root face fixed (identity pose). A
crease turns its child about the crease line; a positive angle lifts the child toward the
laser (+z). Angles are an array of shape ``(len(net.creases),)`` in ``net.creases`` order
(rad). Folding to the target angles reproduces the source mesh by a rigid motion.

:class:`Chain` holds what depends on the net alone (order, axes), so callers that evaluate
many configurations of one net build it once; the module functions build it per call. The
poses themselves are computed by a compiled walk of the tree
(:func:`geometry_kernels.face_poses`).
"""

from __future__ import annotations

import numpy as np

from .geometry_kernels import face_poses, repose
from .netfile import Net
from .tolerances import tol


class Chain:
    """The kinematic tree of a net: faces by depth and one hinge axis per crease."""

    def __init__(self, net: Net) -> None:
        self.net = net
        self.index = {f.id: i for i, f in enumerate(net.faces)}
        n = len(net.faces)
        self.parent = np.full(n, -1)
        #: the crease (index in net.creases) joining each face to its parent, -1 for the root
        self.crease_of = np.full(n, -1)
        self.points = np.zeros((len(net.creases), 3))
        self.axes = np.zeros((len(net.creases), 3))
        for k, c in enumerate(net.creases):
            child = self.index[c.child]
            self.parent[child] = self.index[c.parent]
            self.crease_of[child] = k
            s0, s1 = np.asarray(c.segment[0], float), np.asarray(c.segment[1], float)
            if not _child_left_of(np.asarray(net.faces[child].polygon, float), s0, s1):
                s0, s1 = s1, s0
            d = s1 - s0
            self.points[k, :2] = s0
            self.axes[k, :2] = d / np.linalg.norm(d)
        depth = np.zeros(n, int)
        order = [self.index[net.root]]
        children: list[list[int]] = [[] for _ in range(n)]
        for i, p in enumerate(self.parent):
            if p >= 0:
                children[p].append(i)
        for f in order:
            for g in children[f]:
                depth[g] = depth[f] + 1
                order.append(g)
        self.order = np.array(order)
        self.depth = depth
        #: faces at depth 1, 2, …: each level's parents are posed before it
        self.levels = [np.flatnonzero(depth == d) for d in range(1, int(depth.max(initial=0)) + 1)]
        self.polygons = [np.asarray(f.polygon, float) for f in net.faces]
        #: per face, the faces from it up to the root (itself first, the root last)
        self.lineage: list[list[int]] = []
        for f in range(n):
            up = [f]
            while self.parent[up[-1]] >= 0:
                up.append(int(self.parent[up[-1]]))
            self.lineage.append(up)
        #: per face, the creases (indices) on its path to the root, nearest first
        self.path = [[int(self.crease_of[g]) for g in up[:-1]] for up in self.lineage]

    def transforms(self, angles: np.ndarray) -> np.ndarray:
        """``(n_faces, 4, 4)`` poses in net.faces order; the root is the identity."""
        angles = np.asarray(angles, float)
        if angles.shape != (len(self.axes),):
            raise ValueError(f"angles must have shape ({len(self.axes)},), got {angles.shape}")
        return self.transforms_many(angles[None])[0]

    def transforms_many(self, angles: np.ndarray) -> np.ndarray:
        """``(m, n_faces, 4, 4)``: the poses at each of ``m`` configurations ``(m, n_creases)``
        at once (the instants of a motion), one compiled call rather than ``m``."""
        angles = np.ascontiguousarray(angles, float)
        if angles.ndim != 2 or angles.shape[1] != len(self.axes):
            raise ValueError(f"angles must have shape (m, {len(self.axes)}), got {angles.shape}")
        return face_poses(self.axes, self.points, self.parent, self.crease_of, self.order, angles)

    def repose(self, angles: np.ndarray, known_angles: np.ndarray, poses: np.ndarray) -> None:
        """Update ``poses`` = ``transforms(known_angles)`` to ``transforms(angles)`` in place,
        posing again only the subtrees of the creases whose angle differs; ``known_angles``
        becomes ``angles`` (:func:`geometry_kernels.repose`: the same poses to the bit)."""
        angles = np.ascontiguousarray(angles, float)
        n = len(self.axes)
        if angles.shape != (n,) or known_angles.shape != (n,):
            raise ValueError(f"angles must have shape ({n},), got {angles.shape}")
        if poses.shape != (len(self.parent), 4, 4):
            raise ValueError(f"poses must have shape ({len(self.parent)}, 4, 4)")
        repose(
            self.axes, self.points, self.parent, self.crease_of, self.order,
            angles, known_angles, poses,
        )  # fmt: skip


def _apply(transform: np.ndarray, xy: np.ndarray) -> np.ndarray:
    """Points of the z = 0 plane, ``(k, 2)``, under a pose: ``(k, 3)``."""
    return xy @ transform[:3, :2].T + transform[:3, 3]


def _child_left_of(polygon: np.ndarray, s0: np.ndarray, s1: np.ndarray) -> bool:
    """Whether the child polygon (counter-clockwise) lies to the left of s0 → s1.

    Counter-clockwise order keeps the interior on the left of every edge, so the polygon
    edge that carries the crease decides: the child is on the left when that edge runs the
    same way as s0 → s1. (Should no edge carry the crease's midpoint, the polygon's
    centroid decides.)
    """
    d = s1 - s0
    mid = (s0 + s1) / 2
    edges = np.roll(polygon, -1, axis=0) - polygon
    rel = mid - polygon
    length2 = np.einsum("ij,ij->i", edges, edges)
    along = np.einsum("ij,ij->i", rel, edges) / length2
    off = np.abs(edges[:, 0] * rel[:, 1] - edges[:, 1] * rel[:, 0]) / np.sqrt(length2)
    carrying = np.flatnonzero((along > 0) & (along < 1) & (off <= tol.merge_mm))
    if len(carrying):
        return float(edges[carrying[0]] @ d) > 0
    c = polygon.mean(axis=0) - s0
    return float(d[0] * c[1] - d[1] * c[0]) > 0


def face_transforms(net: Net, angles: np.ndarray) -> np.ndarray:
    """``(n_faces, 4, 4)`` rigid poses of the faces, in net.faces order; root = identity."""
    return Chain(net).transforms(angles)


def folded_polygons(net: Net, angles: np.ndarray) -> list[np.ndarray]:
    """The face polygons posed in 3D, ``(k_i, 3)`` each, in net.faces order."""
    chain = Chain(net)
    return [_apply(t, p) for p, t in zip(chain.polygons, chain.transforms(angles), strict=True)]


def target_angles(net: Net) -> np.ndarray:
    """The crease targets, ``(n_creases,)`` rad, in net.creases order."""
    return np.array([c.target_angle for c in net.creases], float)


def rigid_fit(source: np.ndarray, target: np.ndarray) -> tuple[np.ndarray, float]:
    """The proper rigid motion (4, 4) best taking ``source`` (k, 3) onto ``target`` (k, 3),
    and the largest remaining distance (mm). Kabsch, with the reflection excluded, so a
    mirror image never fits."""
    fits, residuals = rigid_fits(np.asarray(source, float)[None], np.asarray(target, float)[None])
    return fits[0], float(residuals[0])


def rigid_fits(source: np.ndarray, target: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """:func:`rigid_fit` of ``g`` point sets at once: ``(g, k, 3)`` each → ``(g, 4, 4)``
    motions and ``(g,)`` residuals (one batched SVD: a net has hundreds of faces)."""
    a, b = np.asarray(source, float), np.asarray(target, float)
    ca, cb = a.mean(axis=1), b.mean(axis=1)
    u, _, vt = np.linalg.svd((a - ca[:, None]).transpose(0, 2, 1) @ (b - cb[:, None]))
    v, ut = vt.transpose(0, 2, 1), u.transpose(0, 2, 1)
    flip = np.tile(np.eye(3), (len(a), 1, 1))
    flip[:, 2, 2] = np.where(np.linalg.det(v @ ut) < 0, -1.0, 1.0)
    rot = v @ flip @ ut
    out = np.tile(np.eye(4), (len(a), 1, 1))
    out[:, :3, :3] = rot
    out[:, :3, 3] = cb - np.einsum("gij,gj->gi", rot, ca)
    moved = a @ rot.transpose(0, 2, 1) + out[:, None, :3, 3]
    return out, np.linalg.norm(moved - b, axis=2).max(axis=1)


def mesh_to_net(net: Net) -> tuple[np.ndarray, np.ndarray]:
    """Per net face, the rigid motion ``(n_faces, 4, 4)`` taking its mesh triangles onto its
    polygon in the flat net, and the worst fit (mm) per face ``(n_faces,)``.

    Read from the net file alone. A face's polygon is the boundary loop of its mesh
    triangles, walked in their winding from the lowest vertex id and then reversed (the
    outside faces down, so the winding turns clockwise seen from the laser); that fixes which
    polygon vertex is which mesh vertex even for symmetric faces. A net laid out otherwise
    is matched over the loop's cyclic shifts, with the outward normal pinned to -z. A small
    fit error means the face keeps the mesh's edge lengths.
    """
    vertices = np.asarray(net.mesh.vertices, float)
    triangles = np.asarray(net.mesh.faces, int)
    owner = np.asarray(net.mesh.net_face, int)
    maps = np.tile(np.eye(4), (len(net.faces), 1, 1))
    worst = np.full(len(net.faces), np.inf)
    polygons, loops = [], {}
    for i, face in enumerate(net.faces):
        polygon = np.zeros((len(face.polygon), 3))
        polygon[:, :2] = face.polygon
        polygons.append(polygon)
        found = boundary_loop(triangles[owner == face.id])
        if found is not None and len(found) == len(polygon):
            loops[i] = found[::-1]
    by_size: dict[int, list[int]] = {}
    for i, loop in loops.items():
        by_size.setdefault(len(loop), []).append(i)
    for faces in by_size.values():
        maps[faces], worst[faces] = rigid_fits(
            vertices[[loops[i] for i in faces]], np.array([polygons[i] for i in faces])
        )
    for i, loop in loops.items():
        if worst[i] <= tol.fold_back_mm:
            continue
        polygon = polygons[i]
        corners = vertices[triangles[owner == net.faces[i].id]]
        normal = np.cross(corners[:, 1] - corners[:, 0], corners[:, 2] - corners[:, 0]).sum(axis=0)
        size = float(np.ptp(polygon, axis=0).max())
        outward = vertices[loop].mean(axis=0) + normal / np.linalg.norm(normal) * size
        down = polygon.mean(axis=0) - (0.0, 0.0, size)
        for shift in range(1, len(loop)):
            fit = rigid_fit(
                np.vstack([vertices[np.roll(loop, shift)], outward]), np.vstack([polygon, down])
            )
            if fit[1] < worst[i]:
                maps[i], worst[i] = fit
    return maps, worst


def boundary_loop(triangles: np.ndarray) -> np.ndarray | None:
    """Vertex ids around the boundary of a disc of triangles ``(t, 3)``, in their winding,
    starting at the lowest id; None when the boundary is not one simple loop (a hole, or the
    region touching itself at a vertex)."""
    directed = {
        (int(u), int(v)) for t in triangles for u, v in ((t[0], t[1]), (t[1], t[2]), (t[2], t[0]))
    }
    edges = [(u, v) for u, v in directed if (v, u) not in directed]
    nxt = dict(edges)
    if not nxt or len(nxt) != len(edges):
        return None
    loop = [min(nxt)]
    while nxt[loop[-1]] != loop[0] and len(loop) <= len(nxt):
        loop.append(nxt[loop[-1]])
    return np.array(loop) if len(loop) == len(nxt) else None


class FoldedMesh:
    """The source mesh posed by the folded net, with the per-face maps computed once: for
    drawing the folded shape at many configurations (a run log, a preview)."""

    def __init__(self, net: Net) -> None:
        self.chain = Chain(net)
        maps, _ = mesh_to_net(net)
        self.owner = np.array([self.chain.index[f] for f in net.mesh.net_face], dtype=np.intp)
        self.maps = maps[self.owner]  # mesh → flat net, per triangle
        self.corners = np.asarray(net.mesh.vertices, float)[np.asarray(net.mesh.faces, int)]
        #: triangle indices into ``triangles(angles).reshape(-1, 3)``, as mesh viewers want
        self.faces = np.arange(3 * len(self.owner)).reshape(-1, 3)

    def triangles(self, angles: np.ndarray) -> np.ndarray:
        """``(n_triangles, 3, 3)``: every mesh triangle where the folded net puts it."""
        whole = self.chain.transforms(angles)[self.owner] @ self.maps
        return self.corners @ whole[:, :3, :3].transpose(0, 2, 1) + whole[:, None, :3, 3]


def folded_triangles(net: Net, angles: np.ndarray) -> np.ndarray:
    """The source mesh's triangles posed by the folded net, ``(n_triangles, 3, 3)``.

    At the target angles this is the mesh itself up to one rigid motion; at any other
    configuration it is the folded shape to draw. :class:`FoldedMesh` does the same for
    many configurations of one net.
    """
    return FoldedMesh(net).triangles(angles)

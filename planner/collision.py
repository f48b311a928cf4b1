"""Self-collision of a folding net with python-fcl: BVHs built once, poses updated per check.

Every face is a thin plate: one fcl ``BVHModel`` of its triangles in net coordinates, posed by
the kinematics. Pairs of faces fall in three classes, decided once per net:

- **hinged** (a parent and its child): they share the crease and cannot cross it within
  ±π, so they are never tested;
- **in contact** (they share a mesh vertex, or touch in the flat net): they touch by design
  at a point or along a seam, so distance is meaningless; each is tested as a copy shrunk by
  ``tol.contact_inset_mm`` and only a true interpenetration counts;
- **free** (all others): they collide when closer than ``tol.collision_clearance_mm``, which
  accounts for the thickness of the sheet.

A check skips what cannot have changed: pairs whose tree path has only flat creases keep the
non-overlapping layout of the net. Then, vectorised over all pairs, a broad phase on
axis-aligned boxes and an exact separating-plane test (the plane of one face leaves the other
wholly on one side) leave fcl only the few pairs that may really touch.
"""

from __future__ import annotations

import fcl
import numpy as np
import shapely

from .kinematics import Chain, mesh_to_net
from .netfile import Net
from .tolerances import tol


def _bvh(triangles: np.ndarray) -> fcl.BVHModel:
    """One fcl BVH of planar triangles ``(t, 3, 2)`` lying in z = 0."""
    corners = np.c_[triangles.reshape(-1, 2), np.zeros(len(triangles) * 3)]
    model = fcl.BVHModel()
    model.beginModel(len(corners), len(triangles))
    model.addSubModel(corners, np.arange(len(corners), dtype=np.int32).reshape(-1, 3))
    model.endModel()
    return model


def face_triangles(net: Net) -> list[np.ndarray]:
    """Per face, its mesh triangles laid onto the flat net, ``(t, 3, 2)`` each.

    A face whose polygon does not fit its mesh triangles (a hand-made net) is triangulated
    from its polygon instead, so the checker still works on it.
    """
    maps, worst = mesh_to_net(net)
    corners = np.asarray(net.mesh.vertices, float)[np.asarray(net.mesh.faces, int)]
    owner = np.asarray(net.mesh.net_face, int)
    out = []
    for i, face in enumerate(net.faces):
        if worst[i] <= tol.fold_back_mm:
            mine = corners[owner == face.id]
            out.append((mine @ maps[i][:3, :3].T + maps[i][:3, 3])[..., :2])
        else:
            out.append(_triangulate(shapely.Polygon(face.polygon)))
    return out


def _triangulate(polygon: shapely.Polygon) -> np.ndarray:
    triangles = shapely.constrained_delaunay_triangles(polygon).geoms
    return np.array([np.asarray(t.exterior.coords)[:3] for t in triangles])


def _inset(polygon: shapely.Polygon) -> np.ndarray:
    """Triangles of the polygon shrunk by the contact inset (less for a small face)."""
    amount = tol.contact_inset_mm
    while amount > tol.merge_mm:
        shrunk = polygon.buffer(-amount, join_style="mitre")
        if isinstance(shrunk, shapely.Polygon) and not shrunk.is_empty:
            return _triangulate(shrunk)
        amount /= 2
    return _triangulate(polygon)


def _padded(polygons: list[np.ndarray], k: int) -> np.ndarray:
    """Polygon corners ``(n, k, 2)``, short ones padded with their last corner."""
    return np.stack([np.vstack([p, np.repeat(p[-1:], k - len(p), 0)]) for p in polygons])


class SelfCollision:
    """Pairwise self-collision of one net's faces at any configuration."""

    def __init__(self, chain: Chain) -> None:
        net = chain.net
        self.chain = chain
        n = len(net.faces)
        polygons = [shapely.Polygon(f.polygon) for f in net.faces]
        shrunk = [_inset(p) for p in polygons]
        self.full = [fcl.CollisionObject(_bvh(t)) for t in face_triangles(net)]
        self.shrunk = [fcl.CollisionObject(_bvh(t)) for t in shrunk]
        small = [t.reshape(-1, 2) for t in shrunk]
        k = max(len(p) for p in [*chain.polygons, *small])
        self.corners = _padded(chain.polygons, k)
        self.shrunk_corners = _padded(small, k)
        i, j = np.triu_indices(n, 1)
        hinged = chain.parent[j] == i
        hinged |= chain.parent[i] == j
        self.i, self.j = i[~hinged], j[~hinged]
        self.contact = self._contact_pairs(net, polygons)

    def _contact_pairs(self, net: Net, polygons: list[shapely.Polygon]) -> np.ndarray:
        """Whether each candidate pair shares a mesh vertex or touches in the flat net."""
        index = {f.id: k for k, f in enumerate(net.faces)}
        n = len(net.faces)
        owner = np.array([index[f] for f in net.mesh.net_face])
        incidence = np.zeros((n, len(net.mesh.vertices)), bool)
        for face, tri in zip(owner, np.asarray(net.mesh.faces, int), strict=True):
            incidence[face, tri] = True
        share = (incidence.astype(np.int32) @ incidence.T.astype(np.int32)) > 0
        tree = shapely.STRtree(polygons)
        a, b = tree.query(polygons, predicate="dwithin", distance=tol.collision_clearance_mm)
        share[a, b] = True
        return share[self.i, self.j]

    def components(self, split: np.ndarray) -> np.ndarray:
        """Face labels ``(n,)`` of the tree split at the creases marked in ``split``: faces
        with one label keep their relative pose from the flat net (or from each other)."""
        chain = self.chain
        label = np.arange(len(chain.parent))
        for level in chain.levels:
            label[level] = np.where(
                split[chain.crease_of[level]], level, label[chain.parent[level]]
            )
        return label

    def boxes(self, poses: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Axis-aligned boxes of the posed faces, low and high, ``(3, 2n)`` each: per axis,
        every face as a free one (first n, inflated by half the clearance, so boxes that do
        not meet are farther apart than the clearance) and shrunk as in contact (next n)."""
        rot, shift = poses[:, :3, :2].transpose(0, 2, 1), poses[:, None, :3, 3]
        full = self.corners @ rot + shift
        small = self.shrunk_corners @ rot + shift
        pad = tol.collision_clearance_mm / 2
        lo = np.concatenate([full.min(axis=1) - pad, small.min(axis=1)]).T.copy()
        hi = np.concatenate([full.max(axis=1) + pad, small.max(axis=1)]).T.copy()
        return lo, hi

    def meeting(self, lo: np.ndarray, hi: np.ndarray, idx: np.ndarray) -> np.ndarray:
        """The pairs among ``idx`` whose boxes meet (one axis at a time from flat arrays,
        which is much faster than gathering rows)."""
        offset = self.contact[idx] * (lo.shape[1] // 2)
        a, b = self.i[idx] + offset, self.j[idx] + offset
        meet = np.ones(len(idx), bool)
        for axis in range(3):
            low, high = lo[axis], hi[axis]
            meet &= (low[a] <= high[b]) & (low[b] <= high[a])
        return idx[meet]

    def candidates(
        self, angles: np.ndarray, poses: np.ndarray, pairs: np.ndarray | None = None
    ) -> np.ndarray:
        """Indices into the pair list worth a narrow-phase test at these poses.

        Only ``pairs`` (indices into the pair list; all when None) are considered: a motion
        passes the pairs whose relative pose changes and whose swept boxes meet. Pairs joined
        by flat creases only are skipped (the net does not overlap); then the boxes decide.
        """
        idx = np.arange(len(self.i)) if pairs is None else pairs
        label = self.components(np.abs(np.asarray(angles, float)) > tol.angle_rad)
        idx = idx[label[self.i[idx]] != label[self.j[idx]]]
        if len(idx) == 0:
            return idx
        idx = self.meeting(*self.boxes(poses), idx)
        return idx[~self.separated(poses, idx)]

    def separated(self, poses: np.ndarray, idx: np.ndarray) -> np.ndarray:
        """Pairs among ``idx`` that the plane of one of their faces separates: every corner of
        the other face (shrunk, for pairs in contact) lies strictly on one side of it, farther
        than the clearance for free pairs. An exact, vectorised reason to skip fcl, which
        settles most neighbours on a smooth surface (they bend away from each other's plane)."""
        a, b = self.i[idx], self.j[idx]
        contact = self.contact[idx]
        margin = np.where(contact, 0.0, tol.collision_clearance_mm)[:, None]
        normal = poses[:, :3, 2]  # faces lie in their local z = 0
        offset = np.einsum("nj,nj->n", normal, poses[:, :3, 3])
        out = np.zeros(len(idx), bool)
        for face, other in ((a, b), (b, a)):
            corners = np.where(
                contact[:, None, None], self.shrunk_corners[other], self.corners[other]
            )
            pose = poses[other]
            posed = corners @ pose[:, :3, :2].transpose(0, 2, 1) + pose[:, None, :3, 3]
            dist = np.einsum("mkj,mj->mk", posed, normal[face]) - offset[face][:, None]
            out |= (dist > margin).all(axis=1) | (dist < -margin).all(axis=1)
        return out

    def first_collision(
        self, angles: np.ndarray, poses: np.ndarray, pairs: np.ndarray | None = None
    ) -> tuple[int, int] | None:
        """The first colliding pair of face indices at ``angles`` (posed as ``poses``), or None."""
        tested = self.candidates(angles, poses, pairs)
        posed: set[int] = set()
        request, dist_request = fcl.CollisionRequest(), fcl.DistanceRequest()
        for p in tested:
            a, b = int(self.i[p]), int(self.j[p])
            for f in (a, b):
                if f not in posed:
                    transform = fcl.Transform(poses[f, :3, :3], poses[f, :3, 3])
                    self.full[f].setTransform(transform)
                    self.shrunk[f].setTransform(transform)
                    posed.add(f)
            if self.contact[p]:
                if fcl.collide(self.shrunk[a], self.shrunk[b], request, fcl.CollisionResult()) > 0:
                    return a, b
            elif (
                fcl.distance(self.full[a], self.full[b], dist_request, fcl.DistanceResult())
                <= tol.collision_clearance_mm
            ):
                return a, b
        return None

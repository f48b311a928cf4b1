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
non-overlapping layout of the net, and a broad phase on axis-aligned boxes (vectorised over
all pairs) leaves fcl only the pairs whose inflated boxes meet.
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


class SelfCollision:
    """Pairwise self-collision of one net's faces at any configuration."""

    def __init__(self, chain: Chain) -> None:
        net = chain.net
        self.chain = chain
        n = len(net.faces)
        triangles = face_triangles(net)
        polygons = [shapely.Polygon(f.polygon) for f in net.faces]
        self.full = [fcl.CollisionObject(_bvh(t)) for t in triangles]
        self.shrunk = [fcl.CollisionObject(_bvh(_inset(p))) for p in polygons]
        # polygon corners padded to one length, for vectorised boxes
        k = max(len(p) for p in chain.polygons)
        self.corners = np.stack(
            [np.vstack([p, np.repeat(p[-1:], k - len(p), 0)]) for p in chain.polygons]
        )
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

    def boxes(self, poses: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Axis-aligned boxes ``(n, 3)`` low and high of the posed faces, inflated by half the
        clearance so that boxes that do not meet are farther apart than the clearance."""
        pts = np.einsum("nij,nkj->nki", poses[:, :3, :2], self.corners) + poses[:, None, :3, 3]
        pad = tol.collision_clearance_mm / 2
        return pts.min(axis=1) - pad, pts.max(axis=1) + pad

    def components(self, split: np.ndarray) -> np.ndarray:
        """Face labels ``(n,)`` of the tree split at the creases marked in ``split``: faces
        with one label keep their relative pose from the flat net (or from each other)."""
        chain = self.chain
        label = np.arange(len(chain.parent))
        for f in chain.order[1:]:
            if not split[chain.crease_of[f]]:
                label[f] = label[chain.parent[f]]
        return label

    def candidates(
        self, angles: np.ndarray, poses: np.ndarray, moving: np.ndarray | None = None
    ) -> np.ndarray:
        """Indices into the pair list worth a narrow-phase test at these poses.

        Pairs joined by flat creases only are skipped (the net does not overlap), and so are
        the pairs not marked in ``moving`` when it is given: their relative pose is the one of
        a configuration already checked.
        """
        lo, hi = self.boxes(poses)
        i, j = self.i, self.j
        label = self.components(np.abs(np.asarray(angles, float)) > tol.angle_rad)
        keep = label[i] != label[j]
        if moving is not None:
            keep &= moving
        idx = np.flatnonzero(keep)
        a, b = i[idx], j[idx]
        meet = ((lo[a] <= hi[b]) & (lo[b] <= hi[a])).all(axis=1)
        return idx[meet]

    def first_collision(
        self, angles: np.ndarray, poses: np.ndarray, moving: np.ndarray | None = None
    ) -> tuple[int, int] | None:
        """The first colliding pair of face indices at ``angles`` (posed as ``poses``), or None."""
        pairs = self.candidates(angles, poses, moving)
        if len(pairs) == 0:
            return None
        posed: set[int] = set()
        request, dist_request = fcl.CollisionRequest(), fcl.DistanceRequest()
        for p in pairs:
            a, b = int(self.i[p]), int(self.j[p])
            objects = self.shrunk if self.contact[p] else self.full
            for f in (a, b):
                if f not in posed:
                    transform = fcl.Transform(poses[f, :3, :3], poses[f, :3, 3])
                    self.full[f].setTransform(transform)
                    self.shrunk[f].setTransform(transform)
                    posed.add(f)
            if self.contact[p]:
                if fcl.collide(objects[a], objects[b], request, fcl.CollisionResult()) > 0:
                    return a, b
            elif (
                fcl.distance(objects[a], objects[b], dist_request, fcl.DistanceResult())
                <= tol.collision_clearance_mm
            ):
                return a, b
        return None

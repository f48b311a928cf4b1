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

A check at a configuration skips what cannot have changed: pairs whose tree path has only
flat creases keep the non-overlapping layout of the net. Then, vectorised over all pairs, a
broad phase on axis-aligned boxes and an exact separating-plane test (the plane of one face
leaves the other wholly on one side) leave fcl only the few pairs that may really touch.

Along a straight motion (:meth:`SelfCollision.first_contact`) the check is continuous, by
conservative advancement: bounds on how fast each pair's distance can change
(:meth:`SelfCollision.rates`, :meth:`SelfCollision.speeds`) turn one exact distance into a
stretch of the motion proven free; the compiled distances and steps are in
:mod:`geometry_kernels`, and fcl confirms every collision found.
"""

from __future__ import annotations

import math

import fcl
import numpy as np
import shapely

from .geometry_kernels import advance, common_ancestor_depth, meeting_pairs
from .kinematics import Chain, mesh_to_net
from .netfile import Net
from .tolerances import tol

_DISTANCE = fcl.DistanceRequest()
#: halvings that locate where a collision found along a motion begins
ONSET_STEPS = 10


def _bvh(triangles: np.ndarray) -> fcl.BVHModel:
    """One fcl BVH of planar triangles ``(t, 3, 2)`` lying in z = 0."""
    corners = np.zeros((len(triangles) * 3, 3))
    corners[:, :2] = triangles.reshape(-1, 2)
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
        #: per face, its triangles ``(t, 3, 2)`` in net coordinates, whole and shrunk
        self.full_triangles, self.shrunk_triangles = face_triangles(net), shrunk
        self.full = [fcl.CollisionObject(_bvh(t)) for t in self.full_triangles]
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
        self._motion_bounds()

    def _contact_pairs(self, net: Net, polygons: list[shapely.Polygon]) -> np.ndarray:
        """Whether each candidate pair shares a mesh vertex or touches in the flat net."""
        index = {f.id: k for k, f in enumerate(net.faces)}
        n = len(net.faces)
        owner = np.array([index[f] for f in net.mesh.net_face])
        incidence = np.zeros((n, len(net.mesh.vertices)), np.float32)
        for face, tri in zip(owner, np.asarray(net.mesh.faces, int), strict=True):
            incidence[face, tri] = 1.0
        # shared-vertex counts as a float32 product (BLAS; exact for counts this small): the
        # integer product has no BLAS and took seconds on a 2000-face net
        share = (incidence @ incidence.T) > 0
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

    def candidates(self, angles: np.ndarray, poses: np.ndarray) -> np.ndarray:
        """Indices into the pair list worth a narrow-phase test at these poses.

        Pairs joined by flat creases only are skipped (the net does not overlap); then the
        boxes (:func:`geometry_kernels.meeting_pairs`) and the separating planes decide.
        """
        label = self.components(np.abs(np.asarray(angles, float)) > tol.angle_rad)
        idx = meeting_pairs(self.i, self.j, self.contact, label, *self.boxes(poses))
        if len(idx) == 0:
            return idx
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

    def first_collision(self, angles: np.ndarray, poses: np.ndarray) -> tuple[int, int] | None:
        """The first colliding pair of face indices at ``angles`` (posed as ``poses``), or None."""
        for p in self.candidates(angles, poses):
            a, b = int(self.i[p]), int(self.j[p])
            if self._narrow(p, poses[a], poses[b])[0]:
                return a, b
        return None

    def _narrow(self, p: int, pose_a: np.ndarray, pose_b: np.ndarray) -> tuple[bool, float]:
        """fcl on pair ``p`` at these poses of its faces: whether it collides, and otherwise
        the distance that counts for it (between the shrunk copies for a pair in contact)."""
        a, b = int(self.i[p]), int(self.j[p])
        objects = self.shrunk if self.contact[p] else self.full
        objects[a].setTransform(fcl.Transform(pose_a[:3, :3], pose_a[:3, 3]))
        objects[b].setTransform(fcl.Transform(pose_b[:3, :3], pose_b[:3, 3]))
        if self.contact[p]:
            if fcl.collide(objects[a], objects[b], fcl.CollisionRequest(), fcl.CollisionResult()):
                return True, 0.0
            return False, fcl.distance(objects[a], objects[b], _DISTANCE, fcl.DistanceResult())
        d = fcl.distance(objects[a], objects[b], _DISTANCE, fcl.DistanceResult())
        return d <= tol.collision_clearance_mm, d

    # --- along a motion ---------------------------------------------------------------------------
    def _motion_bounds(self) -> None:
        """What the motion check needs from the net alone: per face, padded to the tree's
        depth, the creases on its path (the pad is a crease that never turns) and the
        :meth:`_reach` bounds; per pair, how many creases of each face's path lie below the
        two faces' common ancestor (only those change the pair's relative pose)."""
        chain = self.chain
        n, depth = len(chain.parent), max(len(p) for p in chain.path)
        self.path_pad = np.full((n, depth), len(chain.axes))
        self.reach_pad = np.zeros((n, depth))
        for f, (path, reach) in enumerate(zip(chain.path, self._reach(), strict=True)):
            self.path_pad[f, : len(path)] = path
            self.reach_pad[f, : len(path)] = reach
        common = common_ancestor_depth(chain.parent, chain.depth, self.i, self.j)
        self.below_i = chain.depth[self.i] - common
        self.below_j = chain.depth[self.j] - common
        # triangles of the full faces then of the shrunk ones, and per pair the copies tested
        triangles = [*self.full_triangles, *self.shrunk_triangles]
        self._triangles = np.concatenate(triangles)
        self._ptr = np.r_[0, np.cumsum([len(t) for t in triangles])]
        self._first = self.i + self.contact * n
        self._second = self.j + self.contact * n
        self._margin = np.where(self.contact, 0.0, tol.collision_clearance_mm)
        # each crease's axis in net coordinates and the face that carries it (its parent),
        # one more for the path padding
        self._axis_points = np.r_[chain.points, np.zeros((1, 3))]
        self._axis_directions = np.r_[chain.axes, np.zeros((1, 3))]
        self._axis_face = np.r_[[chain.index[c.parent] for c in chain.net.creases], 0]

    def _reach(self) -> list[np.ndarray]:
        """Per face, for each crease on its path (nearest first), a bound on how far the
        face's points can be from that crease's axis in any configuration: how fast a turn
        of that crease can move the face (mm/rad). For its own crease it is exact (the face
        turns rigidly about it); beyond, the path can be folded, so the bound adds the
        diameters of the faces between (each joins the previous crease to the next)."""
        chain = self.chain
        polygons = chain.polygons
        diameter = np.array([np.linalg.norm(p[:, None] - p[None], axis=2).max() for p in polygons])
        out = []
        for f, path in enumerate(chain.path):
            if not path:
                out.append(np.zeros(0))
                continue
            faces = chain.lineage[f][:-1]  # each with the crease of path at its index
            rel = np.zeros((len(polygons[f]), 3))
            rel[:, :2] = polygons[f]
            rel -= chain.points[path[0]]
            along = rel @ chain.axes[path[0]]
            own = float(np.linalg.norm(rel - along[:, None] * chain.axes[path[0]], axis=1).max())
            reach = np.cumsum(diameter[faces])
            reach[0] = own
            out.append(reach)
        return out

    def rates(self, delta: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Bounds on how fast the two faces of each pair move relative to each other along
        the motion ``angles(t) = start + t·delta`` (mm per unit of t), ``(rate, growth)``
        of shape ``(n_pairs,)`` each.

        In the frame of the pair's common ancestor face only the creases below it move the
        faces; a crease turning at ``|delta_c|`` moves a point at ``r`` from its axis at
        ``|delta_c|·r``. ``rate`` bounds ``r`` by :meth:`_reach` and holds everywhere on the
        motion; it is zero exactly when the pair keeps its relative pose. ``growth`` bounds
        how fast that speed can change: ``r`` for crease ``c`` changes no faster than the
        face moves relative to ``c``'s own face, that is by the same sum over the creases
        between them, so the speed ``v(t0)`` measured at an instant (exact ``r``) satisfies
        ``v(t) <= v(t0) + growth·|t - t0|``.
        """
        turn = np.abs(np.r_[delta, 0.0])[self.path_pad]
        sweep = np.zeros((len(turn), turn.shape[1] + 1))
        np.cumsum(turn * self.reach_pad, axis=1, out=sweep[:, 1:])
        change = np.zeros_like(sweep)
        np.cumsum(turn * sweep[:, :-1], axis=1, out=change[:, 1:])
        rate = sweep[self.i, self.below_i] + sweep[self.j, self.below_j]
        growth = change[self.i, self.below_i] + change[self.j, self.below_j]
        return rate, growth

    def speeds(self, poses: np.ndarray, delta: np.ndarray) -> np.ndarray:
        """``(n_pairs,)``: how fast the two faces of each pair move relative to each other
        at the configuration posed by ``poses``, along the motion of direction ``delta``:
        :meth:`rates` with the exact distance of each face's corners from each axis."""
        path = self.path_pad
        carrier = poses[self._axis_face[path]]  # (n, depth, 4, 4)
        origin = np.einsum("ndij,ndj->ndi", carrier[..., :3, :3], self._axis_points[path])
        origin += carrier[..., :3, 3]
        direction = np.einsum("ndij,ndj->ndi", carrier[..., :3, :3], self._axis_directions[path])
        corners = self.corners @ poses[:, :3, :2].transpose(0, 2, 1) + poses[:, None, :3, 3]
        rel = corners[:, None] - origin[:, :, None]  # (n, depth, k, 3)
        along = np.einsum("ndkj,ndj->ndk", rel, direction)
        far = np.sqrt(np.maximum((rel**2).sum(axis=3) - along**2, 0.0).max(axis=2))
        speed = np.zeros((len(path), path.shape[1] + 1))
        np.cumsum(np.abs(np.r_[delta, 0.0])[path] * far, axis=1, out=speed[:, 1:])
        return speed[self.i, self.below_i] + speed[self.j, self.below_j]

    def first_contact(self, start: np.ndarray, end: np.ndarray) -> tuple[float, int, int] | None:
        """The earliest collision on the straight motion ``angles(t) = start + t·(end - start)``
        among the pairs whose relative pose changes, as ``(t, a, b)``, or None.

        Conservative advancement (:func:`geometry_kernels.advance`): from an instant where a
        pair's faces are ``d`` apart (exact triangle distance; shrunk copies for pairs in
        contact), they cannot come within their margin before they have moved ``d - margin``
        relative to each other, which :meth:`rates` and :meth:`speeds` bound, so each pair
        steps from 0 to 1 by what its distance allows and nothing is missed on the way.
        Only where that step is shorter than a relative motion of ``tol.motion_step_mm``
        (faces grazing each other) is the step that instead, so that the advance ends; a
        collision shallower than that can then hide between two checks. (The fixed steps
        this replaces let every face move 0.5 mm between checks, everywhere.) A pair found
        within its margin is confirmed by fcl, the test used at a configuration, and the
        earliest confirmed collision is located by bisection (:meth:`_onset`). The end
        points are not checked here (see :meth:`GeometryChecker.motion`).
        """
        start, end = np.asarray(start, float), np.asarray(end, float)
        delta = end - start
        rate, growth = self.rates(delta)
        moving = np.flatnonzero(rate > 0)
        mid = self.chain.transforms(start + 0.5 * delta)
        rot, shift = mid[:, :3, :2].transpose(0, 2, 1), mid[:, None, :3, 3]
        full, small = self.corners @ rot + shift, self.shrunk_corners @ rot + shift
        lo = np.concatenate([full.min(axis=1), small.min(axis=1)])
        hi = np.concatenate([full.max(axis=1), small.max(axis=1)])
        todo, t_from, screen = moving, np.zeros(len(moving)), np.ones(len(moving), bool)
        speed = self.speeds(mid, delta)
        best: tuple[float, int] = (math.inf, -1)
        while len(todo):
            stop, safe, pause = advance(
                todo, t_from, screen, speed, rate, growth, self._margin, tol.motion_step_mm,
                self._first, self._second, self.below_i, self.below_j, self.path_pad,
                self.chain.axes, self.chain.points, self.corners, start, delta,
                self._triangles, self._ptr, lo, hi, min(best[0], 2.0),
            )  # fmt: skip
            again: list[tuple[int, float]] = []
            near = np.flatnonzero(stop <= 1.0)
            for e in near[np.argsort(safe[near], kind="stable")]:
                p, t = int(todo[e]), float(stop[e])
                if safe[e] >= best[0]:
                    break
                if self._collides(p, start + t * delta):
                    best = min(best, (self._onset(p, start, delta, float(safe[e]), t), p))
                elif t < 1.0:  # the kernel's distance and fcl's differ at the margin
                    again.append((p, min(t + tol.motion_step_mm / rate[p], 1.0)))
            # pairs stopped at a collision that fcl then did not confirm go on from there
            stopped = np.flatnonzero((pause <= 1.0) & (pause < best[0]))
            again += [(int(todo[e]), float(pause[e])) for e in stopped]
            todo = np.array([p for p, _ in again], np.int64)
            t_from = np.array([t for _, t in again])
            screen = np.zeros(len(todo), bool)
        if best[1] < 0:
            return None
        return best[0], int(self.i[best[1]]), int(self.j[best[1]])

    def _collides(self, p: int, angles: np.ndarray) -> bool:
        poses = self.chain.transforms(angles)
        return self._narrow(p, poses[self.i[p]], poses[self.j[p]])[0]

    def _onset(
        self, p: int, start: np.ndarray, delta: np.ndarray, free: float, hit: float
    ) -> float:
        """Where between ``free`` (pair ``p`` proven apart up to there) and ``hit`` (colliding)
        the collision begins: bisection by fcl to ``ONSET_STEPS`` halvings, the colliding end
        of the last bracket."""
        for _ in range(ONSET_STEPS):
            mid = (free + hit) / 2
            if self._collides(p, start + mid * delta):
                hit = mid
            else:
                free = mid
        return hit

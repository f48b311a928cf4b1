"""The geometric constraints of laser forming, checked for the planner.

- **Workplane**: the lens focuses on z = 0 only, so a crease can be scanned only while it
  lies in the work plane, that is while every crease between it and the root is at angle 0.
  A crease must therefore be finished before any ancestor crease starts (outside-in).
- **Visibility**: the beam comes from the galvo mirror (``Machine.galvo``); a crease is
  visible when the segments from the mirror to ``VISIBILITY_SAMPLES`` points along it meet
  no face (its own two faces excepted, they contain it).
- **Self-collision** at a configuration and along a straight motion between two, by
  :mod:`collision`.

Each check returns ``None`` or a :class:`Violation` that says which rule failed, for which
faces, at which angle. :class:`GeometryChecker` precomputes everything that depends on the
net alone, and remembers the poses of the last configurations it saw, because the planner
asks about the same configuration many times in a row.
"""

from __future__ import annotations

import math
from collections import OrderedDict
from dataclasses import dataclass

import numpy as np

from .collision import SelfCollision, face_triangles
from .kinematics import Chain
from .netfile import Net
from .profiles import Machine
from .tolerances import tol

#: points sampled along a crease for visibility, at the centres of equal parts (ends excluded)
VISIBILITY_SAMPLES = 7
#: configurations whose poses are remembered
POSE_CACHE = 64


class _Posed:
    """One configuration's face poses, and the lifted faces (off the work plane, so able to
    hide a crease) with their boxes, shared by the checks at that configuration."""

    def __init__(self, poses: np.ndarray, corners: np.ndarray) -> None:
        self.poses = poses
        lifted = ~np.all(np.isclose(poses, np.eye(4), rtol=0.0, atol=tol.angle_rad), axis=(1, 2))
        self.lifted = np.flatnonzero(lifted)
        pose = poses[self.lifted]
        posed = corners[self.lifted] @ pose[:, :3, :2].transpose(0, 2, 1) + pose[:, None, :3, 3]
        self.lo, self.hi = posed.min(axis=1), posed.max(axis=1)


@dataclass(frozen=True)
class Violation:
    kind: str  # "workplane" | "visibility" | "collision"
    #: the crease id the check was about (for a collision along a motion: the crease that
    #: moved the most); None for a collision at a configuration
    crease: int | None
    #: the faces involved: the folded ancestor's two faces, the blocking faces, the colliding pair
    faces: tuple[int, ...]
    #: the angle of ``crease`` (rad) at the violation, when there is a crease
    angle: float | None
    message: str


class GeometryChecker:
    """Workplane, visibility and self-collision checks for one net on one machine."""

    def __init__(self, net: Net, machine: Machine) -> None:
        self.net = net
        self.chain = Chain(net)
        self.galvo = np.asarray(machine.galvo, float)
        self.crease_index = {c.id: k for k, c in enumerate(net.creases)}
        self.face_ids = np.array([f.id for f in net.faces])
        triangles = face_triangles(net)
        self.triangles = triangles  # per face (t, 3, 2) in net coordinates
        self.collision = SelfCollision(self.chain)
        # creases on the path from each face to the root, nearest first
        self.path: list[list[int]] = []
        for f in range(len(net.faces)):
            path, cur = [], f
            while self.chain.parent[cur] >= 0:
                path.append(int(self.chain.crease_of[cur]))
                cur = int(self.chain.parent[cur])
            self.path.append(path)
        self.reach = self._reach()
        self._cache: OrderedDict[bytes, _Posed] = OrderedDict()

    def poses(self, angles: np.ndarray) -> np.ndarray:
        """Face poses for ``angles`` (remembered for the last few configurations)."""
        return self._posed(angles).poses

    def _posed(self, angles: np.ndarray) -> _Posed:
        angles = np.asarray(angles, float)
        key = angles.tobytes()
        if key in self._cache:
            self._cache.move_to_end(key)
            return self._cache[key]
        posed = _Posed(self.chain.transforms(angles), self.collision.corners)
        self._cache[key] = posed
        if len(self._cache) > POSE_CACHE:
            self._cache.popitem(last=False)
        return posed

    # --- workplane and visibility ----------------------------------------------------------------
    def scannable(self, angles: np.ndarray, crease_id: int) -> Violation | None:
        """Whether the laser can scan ``crease_id`` now: workplane first, then visibility."""
        angles = np.asarray(angles, float)
        k = self.crease_index[crease_id]
        crease = self.net.creases[k]
        parent = self.chain.parent[self.chain.index[crease.child]]
        for a in self.path[parent]:
            if abs(angles[a]) > tol.angle_rad:
                up = self.net.creases[a]
                return Violation(
                    kind="workplane",
                    crease=crease_id,
                    faces=(up.parent, up.child),
                    angle=float(angles[k]),
                    message=(
                        f"crease {crease_id} is off the work plane: ancestor crease {up.id} is "
                        f"folded to {math.degrees(angles[a]):.2f}°"
                    ),
                )
        blocking = self._blocking(self._posed(angles), k)
        if blocking:
            return Violation(
                kind="visibility",
                crease=crease_id,
                faces=blocking,
                angle=float(angles[k]),
                message=f"crease {crease_id} is hidden from the laser by face(s) {list(blocking)}",
            )
        return None

    def _blocking(self, posed: _Posed, k: int) -> tuple[int, ...]:
        """Face ids that cut a segment from the galvo to a sample point of crease ``k``."""
        crease = self.net.creases[k]
        s0, s1 = (np.r_[np.asarray(p, float), 0.0] for p in crease.segment)
        # broad phase: lifted faces (not the crease's own two) whose boxes meet the fan of rays
        fan = np.vstack([self.galvo, s0, s1])
        near = (posed.lo <= fan.max(axis=0)).all(axis=1) & (posed.hi >= fan.min(axis=0)).all(axis=1)
        faces = posed.lifted[near]
        own = (self.chain.index[crease.parent], self.chain.index[crease.child])
        faces = faces[(faces != own[0]) & (faces != own[1])]
        if len(faces) == 0:
            return ()
        owner = np.concatenate([np.full(len(self.triangles[f]), f) for f in faces])
        flat = np.concatenate([self.triangles[f] for f in faces])
        pose = posed.poses[owner]
        triangles = flat @ pose[:, :3, :2].transpose(0, 2, 1) + pose[:, None, :3, 3]
        t = (np.arange(VISIBILITY_SAMPLES) + 0.5) / VISIBILITY_SAMPLES
        hit = segments_hit_triangles(self.galvo, s0 + t[:, None] * (s1 - s0), triangles)
        return tuple(int(self.face_ids[f]) for f in np.unique(owner[hit.any(axis=0)]))

    # --- self-collision ----------------------------------------------------------------------
    def configuration(self, angles: np.ndarray) -> Violation | None:
        """Whether the net is free of self-collision at ``angles``."""
        pair = self.collision.first_collision(angles, self.poses(angles))
        if pair is None:
            return None
        a, b = (int(self.face_ids[f]) for f in pair)
        return Violation(
            kind="collision",
            crease=None,
            faces=(a, b),
            angle=None,
            message=f"faces {a} and {b} collide at this configuration",
        )

    def motion(self, angles_from: np.ndarray, angles_to: np.ndarray) -> Violation | None:
        """Whether the straight motion from one configuration to another is collision-free.

        The start is checked in full; then, at steps small enough that no point of the sheet
        moves more than ``tol.motion_step_mm``, only the pairs whose relative pose changes
        along the motion (a changing crease on their tree path).
        """
        a0, a1 = np.asarray(angles_from, float), np.asarray(angles_to, float)
        start = self.configuration(a0)
        if start is not None:
            return start
        delta = a1 - a0
        changing = np.abs(delta) > tol.angle_rad
        if not changing.any():
            return None
        sweep = max(
            float(np.abs(delta[p]) @ r) if p else 0.0
            for p, r in zip(self.path, self.reach, strict=True)
        )
        steps = max(1, math.ceil(sweep / tol.motion_step_mm))
        collision = self.collision
        label = collision.components(changing)
        moving = np.flatnonzero(label[collision.i] != label[collision.j])
        configs = [a0 + delta * (s / steps) for s in range(1, steps + 1)]
        poses = [self.chain.transforms(a) for a in configs]
        # pairs whose boxes swept over the whole motion never meet cannot collide on it
        boxes = [collision.boxes(p) for p in poses]
        swept_lo = np.min([b[0] for b in boxes], axis=0)
        swept_hi = np.max([b[1] for b in boxes], axis=0)
        moving = collision.meeting(swept_lo, swept_hi, moving)
        lead = int(np.argmax(np.abs(delta)))
        for angles, pose in zip(configs, poses, strict=True):
            if len(moving) == 0:
                break
            pair = collision.first_collision(angles, pose, moving)
            if pair is not None:
                a, b = (int(self.face_ids[f]) for f in pair)
                crease = self.net.creases[lead]
                return Violation(
                    kind="collision",
                    crease=crease.id,
                    faces=(a, b),
                    angle=float(angles[lead]),
                    message=(
                        f"faces {a} and {b} collide during the motion, crease {crease.id} at "
                        f"{math.degrees(angles[lead]):.2f}°"
                    ),
                )
        return None

    def _reach(self) -> list[np.ndarray]:
        """Per face, for each crease on its path (nearest first), a bound on how far the
        face's corners can be from that crease's axis in any configuration: how far a unit
        turn of that crease can move the face. For its own crease it is exact (the face turns
        rigidly about it); beyond, the path can be folded, so the bound adds the diameters of
        the faces between (each joins the previous crease to the next)."""
        polygons = self.chain.polygons
        diameter = np.array([np.linalg.norm(p[:, None] - p[None], axis=2).max() for p in polygons])
        out = []
        for f, path in enumerate(self.path):
            if not path:
                out.append(np.zeros(0))
                continue
            faces = [f]
            for _ in path[1:]:
                faces.append(int(self.chain.parent[faces[-1]]))
            rel = np.c_[polygons[f], np.zeros(len(polygons[f]))] - self.chain.points[path[0]]
            along = rel @ self.chain.axes[path[0]]
            own = float(
                np.linalg.norm(rel - along[:, None] * self.chain.axes[path[0]], axis=1).max()
            )
            chain = np.cumsum(diameter[faces])
            out.append(np.r_[own, chain[1:]])
        return out


def segments_hit_triangles(
    origin: np.ndarray, targets: np.ndarray, triangles: np.ndarray
) -> np.ndarray:
    """``(m, T)`` bool: whether the segment origin → ``targets[m]`` crosses ``triangles[T]``.

    Möller–Trumbore, vectorised. A crossing within ``tol.collision_clearance_mm`` of the
    target does not count: the face then touches the crease rather than hiding it.
    """
    v0, e1, e2 = (
        triangles[:, 0],
        triangles[:, 1] - triangles[:, 0],
        triangles[:, 2] - triangles[:, 0],
    )
    d = targets - origin  # (m, 3)
    p = np.cross(d[:, None, :], e2[None])  # (m, T, 3)
    det = np.einsum("tj,mtj->mt", e1, p)
    ok = np.abs(det) > 1e-12
    inv = np.where(ok, 1.0 / np.where(ok, det, 1.0), 0.0)
    s = origin - v0  # (T, 3)
    u = np.einsum("tj,mtj->mt", s, p) * inv
    q = np.cross(s, e1)  # (T, 3)
    v = np.einsum("mj,tj->mt", d, q) * inv
    t = np.einsum("tj,tj->t", e2, q)[None] * inv
    length = np.linalg.norm(d, axis=1)[:, None]
    near_end = 1.0 - tol.collision_clearance_mm / length
    return ok & (u >= 0) & (v >= 0) & (u + v <= 1) & (t > 0) & (t < near_end)

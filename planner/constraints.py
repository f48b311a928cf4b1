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
from .geometry_kernels import hiding_faces
from .kinematics import Chain
from .netfile import Net
from .profiles import Machine
from .tolerances import tol

#: points sampled along a crease for visibility, at the centres of equal parts (ends excluded)
VISIBILITY_SAMPLES = 7
#: configurations whose poses are remembered
POSE_CACHE = 64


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
        #: every face's triangles in net coordinates (T, 3, 2), and the face of each (T,)
        self.triangles = np.concatenate(triangles)
        self.owner = np.repeat(np.arange(len(triangles)), [len(t) for t in triangles])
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
        # per crease: the faces it joins, the sample points the beam must reach (k, 3) and the
        # creases between it and the root (those that must be flat for it to be scanned)
        self.own = [(self.chain.index[c.parent], self.chain.index[c.child]) for c in net.creases]
        t = (np.arange(VISIBILITY_SAMPLES) + 0.5) / VISIBILITY_SAMPLES
        self.samples = []
        for c in net.creases:
            s0, s1 = (np.r_[np.asarray(p, float), 0.0] for p in c.segment)
            self.samples.append(s0 + t[:, None] * (s1 - s0))
        self.ancestors = [
            self.path[self.chain.parent[self.chain.index[c.child]]] for c in net.creases
        ]
        self._cache: OrderedDict[bytes, np.ndarray] = OrderedDict()

    def poses(self, angles: np.ndarray) -> np.ndarray:
        """Face poses for ``angles`` (remembered for the last few configurations: the planner
        asks about every crease it may scan next at one configuration)."""
        angles = np.asarray(angles, float)
        key = angles.tobytes()
        poses = self._cache.get(key)
        if poses is not None:
            self._cache.move_to_end(key)
            return poses
        poses = self._cache[key] = self.chain.transforms(angles)
        if len(self._cache) > POSE_CACHE:
            self._cache.popitem(last=False)
        return poses

    # --- workplane and visibility ----------------------------------------------------------------
    def scannable(self, angles: np.ndarray, crease_id: int) -> Violation | None:
        """Whether the laser can scan ``crease_id`` now: workplane first, then visibility."""
        angles = np.asarray(angles, float)
        k = self.crease_index[crease_id]
        for a in self.ancestors[k]:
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
        blocking = self.hiding(angles, k)
        if blocking:
            return Violation(
                kind="visibility",
                crease=crease_id,
                faces=blocking,
                angle=float(angles[k]),
                message=f"crease {crease_id} is hidden from the laser by face(s) {list(blocking)}",
            )
        return None

    def hiding(self, angles: np.ndarray, k: int) -> tuple[int, ...]:
        """Ids of the faces that cut a segment from the galvo to a sample point of crease
        ``k`` (index in net.creases), in net.faces order."""
        own = self.own[k]
        hidden = hiding_faces(
            self.poses(angles),
            self.triangles,
            self.owner,
            self.galvo,
            self.samples[k],
            own[0],
            own[1],
            tol.collision_clearance_mm,
        )
        return tuple(int(f) for f in self.face_ids[hidden])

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

"""The geometric constraints of laser forming, checked for the planner.

- **Workplane**: the lens focuses on z = 0 only, so a crease can be scanned only while it
  lies in the work plane, that is while every crease between it and the root is at angle 0.
  A crease must therefore be finished before any ancestor crease starts (outside-in).
- **Visibility**: the beam comes from the galvo mirror (``Machine.galvo``); a crease is
  visible when the segments from the mirror to ``VISIBILITY_SAMPLES`` points along it meet
  no face (its own two faces excepted, they contain it). The ray test is compiled
  (:func:`geometry_kernels.hiding_faces`): the planner asks it before every fold pass.
- **Self-collision** at a configuration and along a straight motion between two, by
  :mod:`collision`.

Each check returns ``None`` or a :class:`Violation` that says which rule failed, for which
faces, at which angle. :class:`GeometryChecker` precomputes everything that depends on the
net alone, and remembers the poses and collision verdicts of the last configurations it
saw, because the planner asks about the same configuration many times in a row; visibility
keeps one set of poses and updates it to each question's configuration, one fold pass from
the last as a rule.
"""

from __future__ import annotations

import math
from collections import OrderedDict
from dataclasses import dataclass

import numpy as np

from .collision import SelfCollision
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
        self.collision = SelfCollision(self.chain)
        triangles = self.collision.full_triangles
        #: every face's triangles in net coordinates (T, 3, 2), and the face of each (T,)
        self.triangles = np.concatenate(triangles)
        self.owner = np.repeat(np.arange(len(triangles)), [len(t) for t in triangles])
        # per crease: the faces it joins, the sample points the beam must reach (k, 3) and the
        # creases between it and the root (those that must be flat for it to be scanned)
        self.own = [(self.chain.index[c.parent], self.chain.index[c.child]) for c in net.creases]
        t = (np.arange(VISIBILITY_SAMPLES) + 0.5) / VISIBILITY_SAMPLES
        ends = np.zeros((len(net.creases), 2, 3))
        ends[:, :, :2] = [c.segment for c in net.creases]
        samples = ends[:, :1] + t[None, :, None] * (ends[:, 1:] - ends[:, :1])
        self.samples = list(samples)
        self.ancestors = [
            self.chain.path[self.chain.parent[self.chain.index[c.child]]] for c in net.creases
        ]
        self._cache: OrderedDict[bytes, np.ndarray] = OrderedDict()
        #: the poses visibility was last asked at, and their angles: updated in place to the
        #: next question's (:meth:`Chain.repose`), which is usually one fold pass away
        self._seen_angles = np.zeros(len(net.creases))
        self._seen_poses = self.chain.transforms(self._seen_angles)
        self._verdicts: OrderedDict[bytes, tuple[int, int] | None] = OrderedDict()

    def poses(self, angles: np.ndarray) -> np.ndarray:
        """Face poses for ``angles``, remembered for the last few configurations (the
        self-collision checks of a roadmap node and of the motions out of it and into it)."""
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
        self.chain.repose(angles, self._seen_angles, self._seen_poses)
        hidden = hiding_faces(
            self._seen_poses,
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
    def colliding_pair(self, angles: np.ndarray) -> tuple[int, int] | None:
        """The first colliding pair of face indices at ``angles``, or None (remembered for the
        last few configurations: a roadmap checks each node, then every motion out of it and
        into it starts or ends there)."""
        angles = np.asarray(angles, float)
        key = angles.tobytes()
        if key in self._verdicts:
            self._verdicts.move_to_end(key)
            return self._verdicts[key]
        pair = self._verdicts[key] = self.collision.first_collision(angles, self.poses(angles))
        if len(self._verdicts) > POSE_CACHE:
            self._verdicts.popitem(last=False)
        return pair

    def configuration(self, angles: np.ndarray) -> Violation | None:
        """Whether the net is free of self-collision at ``angles``."""
        pair = self.colliding_pair(angles)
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

        Both ends are checked in full; between them only the pairs whose relative pose
        changes, continuously by conservative advancement
        (:meth:`SelfCollision.first_contact`): an instant is proven free from a distance
        bound, except while two faces graze each other within ``tol.motion_step_mm``. The
        violation names the earliest collision found and the crease that moves the most.
        """
        a0, a1 = np.asarray(angles_from, float), np.asarray(angles_to, float)
        start = self.configuration(a0)
        if start is not None:
            return start
        delta = a1 - a0
        if not (np.abs(delta) > tol.angle_rad).any():
            return None
        found = self.collision.first_contact(a0, a1)
        if found is None:
            end = self.colliding_pair(a1)
            if end is None:
                return None
            found = (1.0, *end)
        t, *pair = found
        a, b = (int(self.face_ids[f]) for f in pair)
        lead = int(np.argmax(np.abs(delta)))
        crease = self.net.creases[lead]
        angle = float(a0[lead] + t * delta[lead])
        return Violation(
            kind="collision",
            crease=crease.id,
            faces=(a, b),
            angle=angle,
            message=(
                f"faces {a} and {b} collide during the motion, crease {crease.id} at "
                f"{math.degrees(angle):.2f}°"
            ),
        )

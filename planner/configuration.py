"""The folding configuration space: how far each scanned crease has been folded.

A configuration is a vector ``p`` of passes done, one entry per scanned crease (in the order of
``net.scanned_creases()``). Laser forming only adds angle, so motions go from ``p`` to ``q >= p``
componentwise. Two rules shape the space:

- **Workplane (outside-in)**: a crease can be scanned only while it lies in the work plane,
  that is while no crease between it and the root has started. So a configuration is valid when
  every crease that has started has all the scanned creases below it finished.
- **Cut as late as possible**: the cuts that free a crease's subtree (every cut touching a face
  below the crease) are made just before the crease's first pass, and the cuts no crease needs
  (the root face's outline) are made last, freeing the whole part. The completed cuts are thus a
  function of the configuration, which is what makes them part of the search state: they change
  the sheet's thermal topology.

The metric ``d(p, q)`` is the laser time from ``p`` to ``q`` without delays: the fold passes and
the cut passes that ``q`` needs and ``p`` has not done. Travel moves are left out because their
length depends on the pass order (alternating scan directions can make them zero), so ``d`` is a
lower bound of any schedule's time, which makes ``d`` to the goal an admissible A* heuristic.
``d`` is additive along monotone chains: ``d(p, r) = d(p, q) + d(q, r)`` for ``p <= q <= r``.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from typing import Protocol

import numpy as np

from .netfile import Net

#: passes done per scanned crease, shape (n,) int
Progress = np.ndarray


class PassTimes(Protocol):
    """What the configuration space needs from the process model."""

    cut_passes: int

    def fold_angle_deltas(self, target_angle: float) -> Sequence[float]: ...

    def fold_pass_seconds(self, segment: Sequence[Sequence[float]]) -> float: ...

    def cut_pass_seconds(self, segment: Sequence[Sequence[float]]) -> float: ...


class ConfigurationSpace:
    """Valid configurations, cut sets and the metric ``d`` of one net.

    ``deltas[crease_id]`` is the signed angle each pass adds (one entry per pass),
    ``fold_seconds[crease_id]`` the time of one fold pass, ``cut_seconds[cut_id]`` the time of
    all the passes of one cut.
    """

    def __init__(
        self,
        net: Net,
        deltas: Mapping[int, Sequence[float]],
        fold_seconds: Mapping[int, float],
        cut_seconds: Mapping[int, float],
    ) -> None:
        self.net = net
        self.creases = net.scanned_creases()
        self.n = len(self.creases)
        self.index = {c.id: i for i, c in enumerate(self.creases)}
        self.deltas = [np.asarray(deltas[c.id], dtype=np.float64) for c in self.creases]
        self.passes = np.array([len(d) for d in self.deltas], dtype=np.int64)
        if np.any(self.passes == 0):
            crease = self.creases[int(np.argmin(self.passes))].id
            raise ValueError(f"crease {crease} has a non-zero target but no fold pass")
        # angle after k passes: row i, column k (padded with the target past the last pass)
        width = int(self.passes.max(initial=0)) + 1
        self._angle_at = np.zeros((self.n, width))
        for i, d in enumerate(self.deltas):
            cum = np.concatenate(([0.0], np.cumsum(d)))
            self._angle_at[i, : len(cum)] = cum
            self._angle_at[i, len(cum) :] = cum[-1]
        position = {c.id: k for k, c in enumerate(net.creases)}
        self._net_position = np.array([position[c.id] for c in self.creases], dtype=np.int64)
        self.fold_seconds = np.array([fold_seconds[c.id] for c in self.creases], dtype=np.float64)
        self.cut_seconds = {c.id: float(cut_seconds[c.id]) for c in net.cuts}
        self.segments = np.array([c.segment for c in self.creases], dtype=np.float64)

        cuts_of_face: dict[int, set[int]] = {f.id: set() for f in net.faces}
        for cut in net.cuts:
            for fid in cut.faces:
                cuts_of_face[fid].add(cut.id)
        scanned_of_child = {c.child: i for i, c in enumerate(self.creases)}
        #: per crease index: the scanned creases (indices) strictly below it
        self.below: list[np.ndarray] = []
        #: per crease index: the scanned creases (indices) between it and the root
        self.above: list[np.ndarray] = []
        #: per crease index: the cuts that free its subtree
        self.frees: list[frozenset[int]] = []
        for c in self.creases:
            sub = net.subtree(c.child)
            self.below.append(
                np.array(
                    [scanned_of_child[f] for f in sub[1:] if f in scanned_of_child], dtype=np.int64
                )
            )
            self.above.append(
                np.array(
                    [scanned_of_child[f] for f in net.ancestors(c.child) if f in scanned_of_child],
                    dtype=np.int64,
                )
            )
            self.frees.append(frozenset().union(*(cuts_of_face[f] for f in sub)))
        self.all_cuts = frozenset(c.id for c in net.cuts)
        #: the cuts no crease needs: made last, they free the whole part
        self.final_cuts = self.all_cuts.difference(*self.frees)

    @classmethod
    def from_process(cls, net: Net, process: PassTimes) -> ConfigurationSpace:
        """The space of ``net`` with pass counts and times from the process model."""
        scanned = net.scanned_creases()
        return cls(
            net,
            {c.id: process.fold_angle_deltas(c.target_angle) for c in scanned},
            {c.id: process.fold_pass_seconds(c.segment) for c in scanned},
            {c.id: process.cut_passes * process.cut_pass_seconds(c.segment) for c in net.cuts},
        )

    # --- configurations ---------------------------------------------------------------------
    def start(self) -> Progress:
        return np.zeros(self.n, dtype=np.int64)

    def goal(self) -> Progress:
        return self.passes.copy()

    def is_goal(self, p: Progress) -> bool:
        return bool(np.array_equal(p, self.passes))

    def done(self, p: Progress, i: int) -> bool:
        return bool(p[i] == self.passes[i])

    def valid(self, p: Progress) -> bool:
        """In range, and every started crease has every scanned crease below it finished."""
        p = np.asarray(p)
        if p.shape != (self.n,) or np.any(p < 0) or np.any(p > self.passes):
            return False
        for i in np.flatnonzero(p):
            below = self.below[i]
            if np.any(p[below] != self.passes[below]):
                return False
        return True

    def eligible(self, p: Progress, i: int) -> bool:
        """Crease ``i`` may take its next pass in ``p`` (unfinished, in the work plane)."""
        below = self.below[i]
        return bool(
            p[i] < self.passes[i]
            and np.all(p[below] == self.passes[below])
            and not np.any(p[self.above[i]])
        )

    def angles(self, p: Progress) -> np.ndarray:
        """Fold angle of every crease of the net (``net.creases`` order; flat joints 0), rad."""
        out = np.zeros(len(self.net.creases))
        out[self._net_position] = self._angle_at[np.arange(self.n), p]
        return out

    # --- cuts -------------------------------------------------------------------------------
    def cuts_done(self, p: Progress) -> frozenset[int]:
        """The cuts completed in ``p``: those freeing every started crease; all at the goal."""
        if self.is_goal(p):
            return self.all_cuts
        return frozenset().union(*(self.frees[i] for i in np.flatnonzero(p)))

    # --- metric -----------------------------------------------------------------------------
    def leq(self, p: Progress, q: Progress) -> bool:
        """``q`` is reachable from ``p`` by folding only (componentwise ``p <= q``)."""
        return bool(np.all(p <= q))

    def distance(self, p: Progress, q: Progress) -> float:
        """``d(p, q)``: laser time of the passes from ``p`` to ``q``; inf when not ``p <= q``."""
        if not self.leq(p, q):
            return math.inf
        folds = float(np.dot(q - p, self.fold_seconds))
        new_cuts = self.cuts_done(q) - self.cuts_done(p)
        return folds + sum(self.cut_seconds[c] for c in new_cuts)

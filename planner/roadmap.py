"""The PRM roadmap on folding configurations: samples, start, goal, K nearest by ``d``.

Sampling. A configuration drawn uniformly per crease is almost never componentwise below or
above another one when there are tens of creases, and only comparable configurations can be
joined (folding is monotonic), so such a roadmap would be a star around start and goal. The
samples are instead taken along random outside-in schedules: each schedule repeatedly gives a
pass to a crease drawn uniformly among those that may be scanned (unfinished, every crease
below finished), and samples are read off at random instants. Every valid configuration can be
produced this way; samples of one schedule form a chain, and samples of different schedules
are comparable where the schedules agree, so the roadmap has paths that branch and merge --
which is where the thermal state depends on the path.

Edges. Each node is joined to its ``k`` nearest nodes by ``d`` in either direction, oriented in
the folding direction (``d(p, q)`` is finite only when ``p <= q``), and kept when the motion
along it is free of collisions. Start and goal are also joined directly, as a PRM query first
tries: the local planner orders an edge's passes itself, so the direct edge gives it the whole
job to interleave (on the antenna at 50² it is the best edge: 200.8 s of fabrication against
209.4 s through the roadmap's nearest nodes). A node whose nearest are all behind it also keeps its nearest
node ahead with a free motion (the goal is ahead of every node), so every node reaches the goal
unless the geometry forbids every motion out of it.

Lazy motion checks. A motion check is the roadmap's expensive part (the antenna: 122 edges,
~15 ms each, 90 % of building the roadmap, and none of them blocked), and a search uses a
handful of the edges. With ``lazy=True`` the roadmap is built from the configuration checks
alone and keeps the motion check for later (Lazy PRM, Bohlin and Kavraki 2000): the planner
searches as if every motion were free, checks the motions of the path it found
(:meth:`Roadmap.first_blocked`), and on a blocked one drops that edge (:meth:`Roadmap.drop`,
which also gives a node that lost its last edge its next nearest node ahead, as the eager
rule does) and searches again. Every motion of a path it returns is checked; when no motion
is blocked the roadmap is the eager one, edge for edge.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

import numpy as np

from .configuration import ConfigurationSpace, Progress

START, GOAL = 0, 1


@dataclass
class Roadmap:
    """Nodes (``START``, ``GOAL``, then the samples) and directed edges in folding direction."""

    space: ConfigurationSpace
    nodes: list[Progress]
    #: successors of every node
    edges: dict[int, list[int]] = field(default_factory=dict)
    #: a lazy roadmap's motion check (None: every edge was checked when it was built)
    free: Callable[[Progress, Progress], bool] | None = None
    #: motions checked so far, and whether each is free
    checked: dict[tuple[int, int], bool] = field(default_factory=dict)
    #: every node's nodes ahead of it, nearest by ``d`` first (a lazy roadmap's replacements)
    ahead: dict[int, list[int]] = field(default_factory=dict)

    def motion_free(self, u: int, v: int) -> bool:
        """Whether the motion along the edge ``u -> v`` is free (checked once)."""
        if self.free is None:
            return True
        if (u, v) not in self.checked:
            self.checked[u, v] = self.free(self.nodes[u], self.nodes[v])
        return self.checked[u, v]

    def first_blocked(self, path: Sequence[int]) -> tuple[int, int] | None:
        """The first edge of ``path`` whose motion collides, checking the path in order."""
        for u, v in zip(path, path[1:], strict=False):
            if not self.motion_free(u, v):
                return u, v
        return None

    def drop(self, u: int, v: int) -> None:
        """Remove the blocked edge ``u -> v``; a node left without successors gets its
        nearest node ahead not known to be blocked (to be checked when a path uses it)."""
        self.edges[u].remove(v)
        if not self.edges[u]:
            for w in self.ahead.get(u, ()):
                if self.checked.get((u, w), True) and w != v:
                    self.edges[u].append(w)
                    break

    def check_all(self) -> None:
        """Check every edge's motion and drop the blocked ones: the eager roadmap (for
        references that enumerate paths, such as brute force)."""
        while True:
            blocked = [
                (u, v) for u, vs in self.edges.items() for v in vs if not self.motion_free(u, v)
            ]
            if not blocked:
                return
            for u, v in blocked:
                self.drop(u, v)

    @property
    def blocked(self) -> list[tuple[int, int]]:
        """The motions checked and found blocked."""
        return [edge for edge, free in self.checked.items() if not free]

    def distance(self, u: int, v: int) -> float:
        return self.space.distance(self.nodes[u], self.nodes[v])

    def heuristic(self, u: int) -> float:
        """``d`` from node ``u`` to the goal: admissible for the thermal cost ``d*``."""
        return self.distance(u, GOAL)

    @property
    def edge_count(self) -> int:
        return sum(len(v) for v in self.edges.values())


def schedule_samples(
    space: ConfigurationSpace, rng: np.random.Generator, count: int
) -> list[Progress]:
    """``count`` configurations read off one random outside-in schedule, in schedule order."""
    total = int(space.passes.sum())
    if total <= 1 or count <= 0:
        return []
    instants = np.sort(rng.choice(np.arange(1, total), size=min(count, total - 1), replace=False))
    p = space.start()
    # creases still waiting for a crease below them to finish
    waiting = np.array([len(b) for b in space.below], dtype=np.int64)
    open_ = [i for i in range(space.n) if waiting[i] == 0]
    out: list[Progress] = []
    step = 0
    for instant in instants:
        while step < instant:
            i = open_[int(rng.integers(len(open_)))]
            p[i] += 1
            step += 1
            if p[i] == space.passes[i]:
                open_.remove(i)
                for a in space.above[i]:
                    waiting[a] -= 1
                # only the nearest crease above can have been waiting for this one alone
                if len(space.above[i]) and waiting[space.above[i][0]] == 0:
                    open_.append(int(space.above[i][0]))
        out.append(p.copy())
    return out


def build_roadmap(
    space: ConfigurationSpace,
    samples: int,
    k: int,
    seed: int,
    valid: Callable[[Progress], bool] | None = None,
    free: Callable[[Progress, Progress], bool] | None = None,
    lazy: bool = False,
) -> Roadmap:
    """A roadmap of ``samples`` sampled configurations plus start and goal (seeded).

    ``valid(p)`` rejects configurations the geometry forbids (self-collision, visibility) and
    ``free(p, q)`` motions that collide on the way, now or, with ``lazy``, when a path uses
    them (module docstring); samples are drawn along
    ``ceil(sqrt(samples))`` random schedules, with up to four times the requested number of
    candidates before giving up on reaching ``samples``.
    """
    rng = np.random.default_rng(seed)
    nodes = [space.start(), space.goal()]
    seen = {tuple(nodes[0]), tuple(nodes[1])}
    chains = max(1, math.ceil(math.sqrt(samples)))
    per_chain = math.ceil(samples / chains)
    for _ in range(4 * chains):
        if len(nodes) - 2 >= samples:
            break
        for p in schedule_samples(space, rng, per_chain):
            key = tuple(p)
            if key in seen or len(nodes) - 2 >= samples:
                continue
            seen.add(key)
            if valid is None or valid(p):
                nodes.append(p)
    roadmap = Roadmap(space, nodes)
    roadmap.edges, roadmap.ahead = _k_nearest_edges(space, nodes, k, None if lazy else free)
    # the query's direct connection, as a PRM query tries first: the local planner orders
    # the passes of an edge itself, so the longest edge leaves it the most freedom
    if GOAL not in roadmap.edges[START] and (lazy or free is None or free(nodes[0], nodes[1])):
        roadmap.edges[START].append(GOAL)
    if lazy:
        roadmap.free = free
    return roadmap


def _k_nearest_edges(
    space: ConfigurationSpace,
    nodes: list[Progress],
    k: int,
    free: Callable[[Progress, Progress], bool] | None,
) -> tuple[dict[int, list[int]], dict[int, list[int]]]:
    """The edges (successors by ``d``) and every node's nodes ahead of it, nearest first."""
    n = len(nodes)
    dist = np.array([[space.distance(nodes[u], nodes[v]) for v in range(n)] for u in range(n)])
    np.fill_diagonal(dist, math.inf)
    undirected = np.minimum(dist, dist.T)
    checked: dict[tuple[int, int], bool] = {}

    def ok(edge: tuple[int, int]) -> bool:
        if edge not in checked:
            checked[edge] = free is None or free(nodes[edge[0]], nodes[edge[1]])
        return checked[edge]

    edges: set[tuple[int, int]] = set()
    aheads: dict[int, list[int]] = {}
    for u in range(n):
        order = [
            int(v)
            for v in np.argsort(undirected[u], kind="stable")
            if math.isfinite(undirected[u, v])
        ]
        for v in order[:k]:
            edge = (u, v) if math.isfinite(dist[u, v]) else (v, u)
            if ok(edge):
                edges.add(edge)
        ahead = [v for v in order if math.isfinite(dist[u, v])]
        aheads[u] = ahead
        if not any((u, v) in edges for v in ahead):
            first_free = next((v for v in ahead if ok((u, v))), None)
            if first_free is not None:
                edges.add((u, first_free))
    out: dict[int, list[int]] = {u: [] for u in range(n)}
    for u, v in sorted(edges, key=lambda e: (e[0], dist[e])):
        out[u].append(v)
    return out, aheads

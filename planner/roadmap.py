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
along it is free of collisions. A node whose nearest are all behind it also keeps its nearest
node ahead with a free motion (the goal is ahead of every node), so every node reaches the goal
unless the geometry forbids every motion out of it.
"""

from __future__ import annotations

import math
from collections.abc import Callable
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
) -> Roadmap:
    """A roadmap of ``samples`` sampled configurations plus start and goal (seeded).

    ``valid(p)`` rejects configurations the geometry forbids (self-collision, visibility) and
    ``free(p, q)`` motions that collide on the way; samples are drawn along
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
    roadmap.edges = _k_nearest_edges(space, nodes, k, free)
    return roadmap


def _k_nearest_edges(
    space: ConfigurationSpace,
    nodes: list[Progress],
    k: int,
    free: Callable[[Progress, Progress], bool] | None,
) -> dict[int, list[int]]:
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
        if not any((u, v) in edges for v in ahead):
            first_free = next((v for v in ahead if ok((u, v))), None)
            if first_free is not None:
                edges.add((u, first_free))
    out: dict[int, list[int]] = {u: [] for u in range(n)}
    for u, v in sorted(edges, key=lambda e: (e[0], dist[e])):
        out[u].append(v)
    return out

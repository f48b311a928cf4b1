"""Shortest paths on a roadmap whose edge costs depend on how a node was reached.

The thermal planner's edge cost d* is not a property of the edge: it is what the local planner
needs from the temperature field the path arrived with. These searches therefore run over a
directed graph with an ``evaluate(u, v, state)`` callback that returns the edge's cost, the
state at ``v`` and a payload (the commands), and call it only when the search expands ``u``.

- :func:`astar` is the paper's Algorithm 1: one label (cost, state) per node, replaced when a
  cheaper one arrives; the heuristic must be admissible (the thermal planner's d to the goal).
  It is optimal when the cost of the rest of a path does not depend on the state, which is not
  the case here: a slower, cooler arrival can be cheaper later, and it is discarded. With a
  ``weight`` W > 1 it is weighted A* (Pohl): nodes are ordered by g + W·h, which favours
  labels nearer the goal; for path-independent costs the path found costs at most W times
  the optimum, and far fewer edges are evaluated.
- :func:`exact_search` keeps every non-dominated label per node (a label-setting search), so it
  returns the optimum whenever ``dominates(a, b)`` implies that every continuation of ``b`` is
  at least as expensive from ``a``.
- :func:`refine` re-evaluates a path chosen with a cheap proxy evaluation (the thermal planner's
  coarse search grid) with the real one, and searches again with the real one from the first
  edge the real evaluation finds infeasible.
- :func:`brute_force` evaluates every start-goal path of a DAG: the reference for tests.

The searches are generic (nodes are ints, states opaque) and know nothing about heat.
"""

from __future__ import annotations

import heapq
import itertools
import math
from collections.abc import Callable, Iterator, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any, Generic, TypeVar

S = TypeVar("S")

#: ``evaluate(u, v, state_at_u) -> (cost, state_at_v, payload)``, or None when the edge is
#: infeasible from that state (a collision, a pass that cannot stay below the limit)
Evaluate = Callable[[int, int, S], "tuple[float, S, Any] | None"]


@dataclass(eq=False)
class Label(Generic[S]):
    """A way of reaching ``node``: its cost, the state it arrives with, how it got there."""

    node: int
    cost: float
    state: S
    parent: Label[S] | None = None
    payload: Any = None
    alive: bool = True

    def chain(self) -> list[Label[S]]:
        """The labels from the start to this one."""
        out: list[Label[S]] = []
        cur: Label[S] | None = self
        while cur is not None:
            out.append(cur)
            cur = cur.parent
        return out[::-1]


@dataclass
class SearchResult(Generic[S]):
    """The best path found: its node sequence and the labels carrying each edge's payload."""

    cost: float
    labels: list[Label[S]]
    edges_evaluated: int = 0
    expansions: int = 0
    labels_kept: int = 0

    @property
    def path(self) -> list[int]:
        return [lab.node for lab in self.labels]

    @property
    def payloads(self) -> list[Any]:
        """One payload per edge of the path, in order."""
        return [lab.payload for lab in self.labels[1:]]


class NoPath(RuntimeError):
    """The goal cannot be reached: every path has an infeasible edge."""


class SearchLimit(RuntimeError):
    """The exact search stopped at its label limit, before proving a path optimal."""


#: relative slack on an upper bound, so that the known path itself survives rounding
_BOUND_SLACK = 1e-9


class _Open(Generic[S]):
    """Priority queue of labels by f = cost + h, ties to the deeper (costlier) label, then FIFO."""

    def __init__(self) -> None:
        self._heap: list[tuple[float, float, int, Label[S]]] = []
        self._order = itertools.count()

    def push(self, label: Label[S], h: float) -> None:
        heapq.heappush(self._heap, (label.cost + h, -label.cost, next(self._order), label))

    def pop(self) -> Iterator[Label[S]]:
        while self._heap:
            yield heapq.heappop(self._heap)[3]


class _Expander(Generic[S]):
    """Evaluates the edges out of a label and counts how many it evaluated."""

    def __init__(self, graph: Mapping[int, Sequence[int]], evaluate: Evaluate[S]) -> None:
        self.graph, self.evaluate, self.evaluated = graph, evaluate, 0

    def __call__(
        self, label: Label[S], worth: Callable[[Label[S], int], bool] | None = None
    ) -> Iterator[Label[S]]:
        """The labels of the feasible successors of ``label`` (those ``worth`` evaluating)."""
        for succ in self.graph.get(label.node, ()):
            if worth is not None and not worth(label, succ):
                continue
            self.evaluated += 1
            result = self.evaluate(label.node, succ, label.state)
            if result is not None:
                cost, state, payload = result
                yield Label(succ, label.cost + cost, state, label, payload)


def astar(
    graph: Mapping[int, Sequence[int]],
    start: int,
    goal: int,
    start_state: S,
    heuristic: Callable[[int], float],
    evaluate: Evaluate[S],
    lower_bound: Callable[[int, int], float] | None = None,
    weight: float = 1.0,
) -> SearchResult[S]:
    """Algorithm 1: A* keeping one (cost, state) per node, edges evaluated on expansion;
    ``weight`` > 1 orders the queue by cost + weight·heuristic (weighted A*, module docstring).

    With ``lower_bound(u, v)`` (a lower bound of the edge's cost, such as the thermal planner's
    ``d``), an edge is not evaluated when even its lower bound cannot beat the label its end
    already has: Algorithm 1 would discard the result anyway, so the path found is the same.

    On the thermal roadmap ``d`` is additive, so every node's f is the total pass time plus
    the travel and delays of the path so far, and A* evaluates nearly every edge (110 of 122
    on the antenna). A tighter admissible bound would need a lower bound on travel or delays:
    the travel one (per pass, the shortest move from any segment's end to its start) is 0 on
    our nets, where every pass starts where another segment ends, and delays have none short
    of simulating; so ``d`` stays, and the edges are made cheap instead (the proxy grid).
    """
    return _astar(
        graph, Label(start, 0.0, start_state), goal, heuristic, evaluate, lower_bound, weight
    )


def _astar(
    graph: Mapping[int, Sequence[int]],
    root: Label[S],
    goal: int,
    heuristic: Callable[[int], float],
    evaluate: Evaluate[S],
    lower_bound: Callable[[int, int], float] | None,
    weight: float = 1.0,
) -> SearchResult[S]:
    """:func:`astar` from ``root``, which may continue a path (its chain is kept)."""
    if not (math.isfinite(weight) and weight >= 1.0):
        raise ValueError(f"the search weight must be a finite number >= 1, not {weight}")
    if weight != 1.0:
        unweighted = heuristic

        def heuristic(node: int) -> float:
            return weight * unweighted(node)

    start = root.node
    best: dict[int, Label[S]] = {start: root}
    closed: set[int] = set()
    queue: _Open[S] = _Open()
    queue.push(root, heuristic(start))
    expand = _Expander(graph, evaluate)
    expansions = 0

    def worth(label: Label[S], succ: int) -> bool:
        if succ in closed:
            return False
        known = best.get(succ)
        bound = 0.0 if lower_bound is None else lower_bound(label.node, succ)
        return known is None or known.cost > label.cost + bound

    for label in queue.pop():
        if not label.alive or label.node in closed:
            continue
        if label.node == goal:
            return SearchResult(label.cost, label.chain(), expand.evaluated, expansions, len(best))
        closed.add(label.node)
        expansions += 1
        for new in expand(label, worth):
            known = best.get(new.node)
            if known is not None and known.cost <= new.cost:
                continue
            if known is not None:
                known.alive = False
            best[new.node] = new
            queue.push(new, heuristic(new.node))
    raise NoPath(f"no feasible path from node {start} to node {goal}")


def exact_search(
    graph: Mapping[int, Sequence[int]],
    start: int,
    goal: int,
    start_state: S,
    heuristic: Callable[[int], float],
    evaluate: Evaluate[S],
    dominates: Callable[[Label[S], Label[S]], bool],
    upper_bound: float = math.inf,
    max_labels: int | None = None,
) -> SearchResult[S]:
    """Label-setting A*: every non-dominated label per node survives until the goal is popped.

    Labels leave the queue in order of f = cost + h; with an admissible heuristic the first
    goal label popped is optimal, because any cheaper path's labels are either still queued
    (with a smaller f) or dominated by one that continues at least as cheaply.
    ``upper_bound`` is the cost of a known path (A*'s, say): labels whose f exceeds it cannot
    lead to a better path and are dropped. The number of labels can grow exponentially with
    the roadmap when few labels dominate each other; past ``max_labels`` kept labels the
    search gives up with :class:`SearchLimit` rather than return something not proven optimal.
    """
    root: Label[S] = Label(start, 0.0, start_state)
    labels: dict[int, list[Label[S]]] = {start: [root]}
    queue: _Open[S] = _Open()
    queue.push(root, heuristic(start))
    expand = _Expander(graph, evaluate)
    expansions = kept = 0
    for label in queue.pop():
        if not label.alive:
            continue
        if label.node == goal:
            return SearchResult(label.cost, label.chain(), expand.evaluated, expansions, kept + 1)
        expansions += 1
        for new in expand(label):
            if new.cost + heuristic(new.node) > upper_bound * (1 + _BOUND_SLACK):
                continue
            here = labels.setdefault(new.node, [])
            if any(dominates(old, new) for old in here):
                continue
            for old in here:
                if dominates(new, old):
                    old.alive = False
            here[:] = [old for old in here if old.alive]
            here.append(new)
            kept += 1
            if max_labels is not None and kept > max_labels:
                raise SearchLimit(f"the exact search kept more than {max_labels} labels")
            queue.push(new, heuristic(new.node))
    raise NoPath(f"no feasible path from node {start} to node {goal}")


@dataclass
class Refined(SearchResult[S]):
    """A path re-evaluated by :func:`refine`, and the nodes from which it searched again."""

    #: tails of the path's edges that the real evaluation found infeasible
    research_from: list[int] = field(default_factory=list)


def refine(
    graph: Mapping[int, Sequence[int]],
    path: Sequence[int],
    goal: int,
    start_state: S,
    heuristic: Callable[[int], float],
    evaluate: Evaluate[S],
    lower_bound: Callable[[int, int], float] | None = None,
    weight: float = 1.0,
) -> Refined[S]:
    """``path`` (chosen with a proxy of ``evaluate``) evaluated edge by edge with ``evaluate``.

    Every cost, state and payload of the result comes from ``evaluate``: the proxy only chose
    the nodes. When an edge of ``path`` is infeasible under ``evaluate`` (the proxy was too
    optimistic), :func:`astar` with ``evaluate`` searches the rest of the way from that edge's
    tail, with the state the real evaluation arrived there with; so the result is a feasible
    path under ``evaluate``, or :class:`NoPath` is raised when there is none from there
    (searching with ``weight``, as the proxy's search did).
    """
    if not path or path[-1] != goal:
        raise ValueError("refine needs a path that ends at the goal")
    label: Label[S] = Label(path[0], 0.0, start_state)
    evaluated = expansions = 0
    research_from: list[int] = []
    for v in path[1:]:
        evaluated += 1
        result = evaluate(label.node, v, label.state)
        if result is None:
            research_from.append(label.node)
            rest = _astar(graph, label, goal, heuristic, evaluate, lower_bound, weight)
            evaluated += rest.edges_evaluated
            expansions += rest.expansions
            label = rest.labels[-1]
            break
        cost, state, payload = result
        label = Label(v, label.cost + cost, state, label, payload)
    chain = label.chain()
    return Refined(label.cost, chain, evaluated, expansions, len(chain), research_from)


def brute_force(
    graph: Mapping[int, Sequence[int]],
    start: int,
    goal: int,
    start_state: S,
    evaluate: Evaluate[S],
) -> SearchResult[S]:
    """The cheapest start-goal path by evaluating every path of a DAG (small graphs only)."""
    best: Label[S] | None = None
    expand = _Expander(graph, evaluate)
    stack: list[Label[S]] = [Label(start, 0.0, start_state)]
    while stack:
        label = stack.pop()
        if label.node == goal:
            if best is None or label.cost < best.cost:
                best = label
            continue
        stack.extend(expand(label))
    if best is None:
        raise NoPath(f"no feasible path from node {start} to node {goal}")
    return SearchResult(best.cost, best.chain(), expand.evaluated, 0, 0)

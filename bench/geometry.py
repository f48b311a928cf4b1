"""Geometry benchmark: unfolding, self-collision and visibility on the 191-triangle antenna.

Measures, on the same machine in the same run:

- ``unfold_s``: mesh → net (faces merged, trees searched, layout checked, net built);
- ``checker_setup_s``: building the GeometryChecker (fcl BVHs, pair classes, motion bounds);
- ``collision_check_s``: one full self-collision check at half the target angles (every
  crease bent, so no pair is skipped for being flat) and ``collision_pairs_tested``, the pairs
  left to fcl by the broad phase, out of ``collision_pairs`` in all;
- ``motion_check_s``: the straight motion from the flat sheet to the folded antenna;
- ``roadmap_motions_s``: every edge of the planner's roadmap checked (``roadmap_edges`` of
  them, what an eager PRM checks; the planner checks only those its search uses), and
  ``roadmap_motion_ms``, the mean per edge;
- ``roadmap_setup_s``: ``Planner(antenna, 20 samples, K = 10, 50²).setup_seconds`` (the
  geometry checker, the roadmap's configuration checks, the thermal grids), after one
  untimed build so that numba's cached kernels are loaded;
- ``scannable_us``: one workplane + visibility check (µs), over the configurations of random
  outside-in schedules, each asked for every crease that may be scanned next, as the local
  planner asks (``scannable_calls`` calls); ``scannable_s``: the same check with the leaf
  flaps standing (the rays meet lifted faces), each call at a new configuration;
- ``unfold_ratio_cube``: unfold time of the antenna over that of the open cube (size scaling).

Before the compiled kernels and conservative advancement (same machine, antenna):
``scannable_us`` ≈ 450, ``roadmap_setup_s`` 2.2–2.3 (122 motion checks of ≈ 18 ms, eager
PRM), checker setup ≈ 0.1 s.

    .venv/bin/python bench/geometry.py [--json] [--model antenna] [--repeat 5]
"""

from __future__ import annotations

import time
from collections.abc import Callable
from typing import Any

import numpy as np
from _common import bench_parser, report

from laserfold.planner.configuration import ConfigurationSpace
from laserfold.planner.constraints import GeometryChecker
from laserfold.planner.kinematics import target_angles
from laserfold.planner.mesh_io import load_mesh
from laserfold.planner.netfile import Net
from laserfold.planner.profiles import Machine, Material
from laserfold.planner.roadmap import schedule_samples
from laserfold.planner.strategies import Planner
from laserfold.planner.unfold import unfold


def best_of(repeat: int, fn: Callable[[], Any]) -> tuple[float, Any]:
    """The fastest of ``repeat`` runs (s) and the last result: the least disturbed timing."""
    times, result = [], None
    for _ in range(repeat):
        started = time.perf_counter()
        result = fn()
        times.append(time.perf_counter() - started)
    return min(times), result


def measure(model: str, repeat: int) -> dict[str, Any]:
    machine = Machine()
    name, mesh = load_mesh(model)
    unfold_s, net = best_of(repeat, lambda: unfold(mesh, name, machine))
    _, cube = load_mesh("open-cube")
    cube_s, _ = best_of(repeat, lambda: unfold(cube, "open-cube", machine))
    setup_s, checker = best_of(repeat, lambda: GeometryChecker(net, machine))
    half = target_angles(net) / 2
    poses = checker.chain.transforms(half)
    collision_s, verdict = best_of(repeat, lambda: checker.collision.first_collision(half, poses))
    tested = len(checker.collision.candidates(half, poses))
    flat = np.zeros(len(net.creases))
    motion_s, motion = best_of(
        max(1, repeat // 2), lambda: checker.motion(flat, target_angles(net))
    )
    # visibility with flaps standing: leaf creases folded, every other crease checked, each
    # call at a configuration of its own (as the planner asks: no pose cache hit)
    leaves = np.array([not net.children(c.child) for c in net.creases])
    standing = np.where(leaves, target_angles(net), 0.0)
    ids = [c.id for c, leaf in zip(net.creases, leaves, strict=True) if not leaf]
    rng = np.random.default_rng(0)
    configs = [standing * rng.uniform(0.5, 1.0, len(standing)) for _ in ids]
    scan_s, _ = best_of(
        repeat, lambda: [checker.scannable(a, i) for a, i in zip(configs, ids, strict=True)]
    )
    planner_s, planner = best_of(
        repeat, lambda: Planner(net, Material(), machine, 20, 10, 50, 0)
    )  # the first build loads numba's kernels; the best of the rest is what a plan pays
    setup = min(planner_s, planner.setup_seconds)
    edges = [(u, v) for u, vs in planner.roadmap.edges.items() for v in vs]
    nodes = planner.roadmap.nodes
    space = planner.space
    fresh = GeometryChecker(net, machine)  # no verdicts remembered from the planner's checks
    motions_s, _ = best_of(
        1, lambda: [fresh.motion(space.angles(nodes[u]), space.angles(nodes[v])) for u, v in edges]
    )
    scan_calls = schedule_queries(net, space, rng)
    schedule_s, _ = best_of(repeat, lambda: [checker.scannable(a, i) for a, i in scan_calls])
    return {
        "model": model,
        "triangles": len(mesh.faces),
        "faces": len(net.faces),
        "creases": len(net.creases),
        "unfold_s": round(unfold_s, 4),
        "unfold_ratio_cube": round(unfold_s / cube_s, 1),
        "checker_setup_s": round(setup_s, 4),
        "collision_check_s": round(collision_s, 5),
        "collision_pairs": len(checker.collision.i),
        "collision_pairs_tested": tested,
        "collision_free_at_half": verdict is None,
        "motion_check_s": round(motion_s, 4),
        "motion_free": motion is None,
        "scannable_s": round(scan_s / len(ids), 6),
        "scannable_us": round(schedule_s / len(scan_calls) * 1e6, 2),
        "scannable_calls": len(scan_calls),
        "roadmap_setup_s": round(setup, 4),
        "roadmap_edges": len(edges),
        "roadmap_motions_s": round(motions_s, 4),
        "roadmap_motion_ms": round(motions_s / max(1, len(edges)) * 1e3, 3),
    }


def schedule_queries(
    net: Net, space: ConfigurationSpace, rng: np.random.Generator
) -> list[tuple[np.ndarray, int]]:
    """Visibility questions as the local planner asks them: configurations read off random
    outside-in schedules, each asked about every crease that may be scanned there."""
    out = []
    for _ in range(20):
        for p in schedule_samples(space, rng, 25):
            angles = space.angles(p)
            out += [(angles, c.id) for i, c in enumerate(space.creases) if space.eligible(p, i)]
    return out


def main() -> None:
    parser = bench_parser(__doc__)
    parser.add_argument("--model", default="antenna")
    parser.add_argument("--repeat", type=int, default=5)
    args = parser.parse_args()
    result = measure(args.model, max(1, args.repeat))
    report(result, args.json)


if __name__ == "__main__":
    main()

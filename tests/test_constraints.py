"""Workplane, visibility and self-collision on built-in nets, with configurations chosen so
that the answer is known from the geometry (opposite walls of an open box crossing, adjacent
walls interpenetrating, a standing wall between the galvo and a crease)."""

import math

import numpy as np
import pytest

from laserfold.planner.constraints import GeometryChecker, segments_hit_triangles
from laserfold.planner.kinematics import target_angles
from laserfold.planner.profiles import Machine
from laserfold.planner.unfold import net_for


@pytest.fixture(scope="module")
def box():
    """The open cube: base (root) with four walls, and a checker with the default galvo."""
    net = net_for("open-cube", Machine())
    return net, GeometryChecker(net, Machine())


def _walls(net):
    """Crease indices (k, opposite of k, a neighbour of k) of the open cube's four walls."""
    d = [np.subtract(*c.segment) for c in net.creases]
    parallel = [abs(d[0][0] * x[1] - d[0][1] * x[0]) < 1e-9 for x in d]
    opposite = next(k for k in range(1, 4) if parallel[k])
    neighbour = next(k for k in range(1, 4) if not parallel[k])
    return 0, opposite, neighbour


def _angles(net, **by_index):
    a = np.zeros(len(net.creases))
    for k, v in by_index.items():
        a[int(k[1:])] = v
    return a


def test_targets_and_flat_sheet_are_free(box):
    net, check = box
    assert check.configuration(np.zeros(len(net.creases))) is None
    assert check.configuration(target_angles(net)) is None
    assert check.motion(np.zeros(len(net.creases)), target_angles(net)) is None
    for name in ("closed-cube", "cross", "antenna"):
        other = net_for(name, Machine())
        assert GeometryChecker(other, Machine()).configuration(target_angles(other)) is None


def test_opposite_walls_leaning_in_collide(box):
    net, check = box
    k, opp, _ = _walls(net)
    angles = _angles(net, **{f"c{k}": math.radians(135), f"c{opp}": math.radians(135)})
    v = check.configuration(angles)
    assert v is not None and v.kind == "collision" and v.crease is None
    assert set(v.faces) == {net.creases[k].child, net.creases[opp].child}
    # one wall alone leaning in is free
    assert check.configuration(_angles(net, **{f"c{k}": math.radians(135)})) is None


def test_adjacent_walls_that_share_a_corner_interpenetrate(box):
    net, check = box
    k, _, nb = _walls(net)
    touching = _angles(net, **{f"c{k}": math.pi / 2, f"c{nb}": math.pi / 2})
    assert check.configuration(touching) is None  # they meet along the cube's edge: contact
    crossing = _angles(net, **{f"c{k}": math.radians(120), f"c{nb}": math.radians(120)})
    v = check.configuration(crossing)
    assert v is not None and set(v.faces) == {net.creases[k].child, net.creases[nb].child}


def test_motion_reports_where_the_collision_starts(box):
    net, check = box
    k, opp, _ = _walls(net)
    start = _angles(net, **{f"c{k}": math.radians(135)})
    end = _angles(net, **{f"c{k}": math.radians(135), f"c{opp}": math.radians(135)})
    v = check.motion(start, end)
    assert v is not None and v.kind == "collision" and v.crease == net.creases[opp].id
    # the moving wall's top edge reaches the other wall's plane near 110°: found on the way
    assert math.radians(95) < v.angle < math.radians(135)
    assert check.motion(start, _angles(net, **{f"c{k}": math.radians(135), f"c{opp}": 1.2})) is None


def test_workplane_rule_rejects_a_crease_whose_ancestor_is_folded():
    net = net_for("closed-cube", Machine())
    check = GeometryChecker(net, Machine())
    lid = next(c for c in net.creases if c.parent != net.root)
    wall = net.crease_to(lid.parent)
    angles = np.zeros(len(net.creases))
    assert check.scannable(angles, lid.id) is None
    angles[net.creases.index(wall)] = 0.05
    v = check.scannable(angles, lid.id)
    assert v is not None and v.kind == "workplane" and v.crease == lid.id
    assert v.faces == (wall.parent, wall.child) and "2.86°" in v.message
    # the other walls hang from the root, which never moves: still scannable
    others = [c for c in net.creases if c.parent == net.root and c.id != wall.id]
    assert all(check.scannable(angles, c.id) is None for c in others)


def test_standing_wall_hides_the_crease_behind_it(box):
    net, _ = box
    k, opp, _ = _walls(net)
    near, far = net.creases[k], net.creases[opp]
    # put the galvo low, 60 mm beyond the near wall's crease, on the line through both creases
    mid_near = np.mean(near.segment, axis=0)
    mid_far = np.mean(far.segment, axis=0)
    out = mid_near + (mid_near - mid_far) / np.linalg.norm(mid_near - mid_far) * 60.0
    check = GeometryChecker(net, Machine(galvo_position_mm=(*out, 30.0)))
    flat = np.zeros(len(net.creases))
    assert check.scannable(flat, far.id) is None
    standing = _angles(net, **{f"c{k}": math.pi / 2})
    v = check.scannable(standing, far.id)
    assert v is not None and v.kind == "visibility" and v.faces == (near.child,)
    # from the default galvo, 200 mm above the centre, the same standing wall hides nothing
    assert GeometryChecker(net, Machine()).scannable(standing, far.id) is None


def test_segment_triangle_test_matches_a_plain_reference():
    rng = np.random.default_rng(3)
    tri = rng.uniform(-10, 10, (40, 3, 3))
    origin = np.array([0.0, 0.0, 50.0])
    targets = rng.uniform(-10, 10, (9, 3)) * (1, 1, 0)
    hit = segments_hit_triangles(origin, targets, tri)
    for m, target in enumerate(targets):
        for t, (a, b, c) in enumerate(tri):
            # reference: solve origin + s (target - origin) = a + u (b - a) + v (c - a)
            lhs = np.c_[target - origin, a - b, a - c]
            s, u, v = np.linalg.solve(lhs, a - origin)
            near_end = 1 - 0.05 / np.linalg.norm(target - origin)
            assert hit[m, t] == (0 < s < near_end and u >= 0 and v >= 0 and u + v <= 1)


def test_checker_works_on_a_hand_made_net_whose_mesh_does_not_match():
    """A net written by hand (or by another tool) need not follow the unfolder's vertex
    order or even carry a matching mesh: the checker then triangulates the polygons."""
    from laserfold.planner.netfile import Crease, Cut, Face, Net, SourceMesh

    base = [(20.0, 0.0), (30.0, 0.0), (30.0, 10.0), (20.0, 10.0)]
    right = [(30.0, 0.0), (50.0, 0.0), (50.0, 10.0), (30.0, 10.0)]
    left = [(0.0, 0.0), (20.0, 0.0), (20.0, 10.0), (0.0, 10.0)]
    net = Net(
        name="hand",
        faces=[
            Face(id=0, polygon=base, parent=None),
            Face(id=1, polygon=right, parent=0),
            Face(id=2, polygon=left, parent=0),
        ],
        creases=[
            Crease(id=0, parent=0, child=1, segment=((30.0, 0.0), (30.0, 10.0)), target_angle=1.0),
            Crease(id=1, parent=0, child=2, segment=((20.0, 10.0), (20.0, 0.0)), target_angle=1.0),
        ],
        cuts=[Cut(id=0, segment=((0.0, 0.0), (50.0, 0.0)), faces=[0, 1, 2])],
        mesh=SourceMesh(
            vertices=[(0, 0, 0), (1, 0, 0), (0, 1, 0)], faces=[(0, 1, 2)], net_face=[0]
        ),
    )
    check = GeometryChecker(net, Machine())
    over = math.radians(170)  # each 20 mm flap folded back over the 10 mm base and beyond
    assert check.configuration(np.array([over, 0.0])) is None
    assert check.configuration(np.array([0.0, over])) is None
    v = check.configuration(np.array([over, over]))  # the two flaps cross above the base
    assert v is not None and set(v.faces) == {1, 2}


@pytest.mark.parametrize("name", ["cross", "closed-cube", "open-cube"])
def test_filters_before_fcl_agree_with_brute_force_fcl(name):
    """The flat-cluster skip, the boxes and the separating planes only ever drop pairs that
    fcl itself would find free: compare with fcl on every pair at random configurations."""
    import fcl

    from laserfold.planner.tolerances import tol

    net = net_for(name, Machine())
    check = GeometryChecker(net, Machine())
    col = check.collision
    rng = np.random.default_rng(7)
    outcomes = set()
    for _ in range(60):
        angles = rng.uniform(-math.pi, math.pi, len(net.creases)) * (
            rng.random(len(net.creases)) < 0.7
        )
        poses = check.chain.transforms(angles)
        brute = set()
        for p in range(len(col.i)):
            a, b = int(col.i[p]), int(col.j[p])
            for f in (a, b):
                t = fcl.Transform(poses[f, :3, :3], poses[f, :3, 3])
                col.full[f].setTransform(t)
                col.shrunk[f].setTransform(t)
            if col.contact[p]:
                hit = (
                    fcl.collide(
                        col.shrunk[a], col.shrunk[b], fcl.CollisionRequest(), fcl.CollisionResult()
                    )
                    > 0
                )
            else:
                d = fcl.distance(
                    col.full[a], col.full[b], fcl.DistanceRequest(), fcl.DistanceResult()
                )
                hit = d <= tol.collision_clearance_mm
            if hit:
                brute.add((a, b))
        found = col.first_collision(angles, poses)
        assert (found is None) == (not brute)
        assert found is None or found in brute
        outcomes.add(found is None)
    assert outcomes == {True, False}  # both free and colliding configurations were drawn

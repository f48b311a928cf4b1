"""Workplane, visibility and self-collision on built-in nets, with configurations chosen so
that the answer is known from the geometry (opposite walls of an open box crossing, adjacent
walls interpenetrating, a standing wall between the galvo and a crease)."""

import math

import numpy as np
import pytest

from laserfold.planner.collision import face_triangles
from laserfold.planner.constraints import VISIBILITY_SAMPLES, GeometryChecker
from laserfold.planner.geometry_kernels import hiding_faces
from laserfold.planner.kinematics import Chain, target_angles
from laserfold.planner.models import model_names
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


def _crossings(origin, targets, triangles, clearance=0.05):
    """Reference ray test ``(m, T)``: solve origin + s·(target - origin) = a + u·(b - a) +
    v·(c - a) for every pair; a crossing counts strictly between the origin and ``clearance``
    short of the target."""
    a, b, c = triangles[:, 0], triangles[:, 1], triangles[:, 2]
    d = targets[:, None] - origin  # (m, 1, 3)
    lhs = np.stack(np.broadcast_arrays(d, (a - b)[None], (a - c)[None]), axis=-1)
    rhs = np.broadcast_to((a - origin)[None], lhs.shape[:-1])
    regular = np.abs(np.linalg.det(lhs)) > 1e-9
    s, u, v = np.moveaxis(
        np.linalg.solve(np.where(regular[..., None, None], lhs, np.eye(3)), rhs[..., None])[..., 0],
        -1,
        0,
    )
    near_end = 1 - clearance / np.linalg.norm(d, axis=-1)
    return regular & (s > 0) & (s < near_end) & (u >= 0) & (v >= 0) & (u + v <= 1)


def test_ray_kernel_matches_a_plain_reference():
    rng = np.random.default_rng(3)
    tri = rng.uniform(-10, 10, (60, 3, 3))
    origin = np.array([0.0, 0.0, 50.0])
    targets = rng.uniform(-10, 10, (9, 3)) * (1, 1, 0)
    expected = _crossings(origin, targets, tri)
    assert 0 < expected.sum() < expected.size  # both outcomes occur
    # one face per triangle, posed by its own rigid motion: the kernel poses net triangles
    net_xy, poses = [], np.tile(np.eye(4), (len(tri), 1, 1))
    for t, (a, b, c) in enumerate(tri):
        x = (b - a) / np.linalg.norm(b - a)
        z = np.cross(b - a, c - a)
        z /= np.linalg.norm(z)
        poses[t, :3, :3] = np.c_[x, np.cross(z, x), z]
        poses[t, :3, 3] = a
        net_xy.append((tri[t] - a) @ poses[t, :3, :2])
    assert np.allclose(
        np.einsum("tij,tkj->tki", poses[:, :3, :2], np.array(net_xy)) + poses[:, None, :3, 3], tri
    )
    for m, target in enumerate(targets):
        hit = hiding_faces(
            poses, np.array(net_xy), np.arange(len(tri)), origin, target[None], -1, -1, 0.05
        )
        assert np.array_equal(hit, expected[m])


def _reference_hiding(net, galvo, angles, crease):
    """Brute force: every triangle of every other face, posed (the kinematics are checked
    against scipy in test_kinematics), against every sample ray."""
    poses = Chain(net).transforms(angles)
    own = {crease.parent, crease.child}
    hiding = set()
    s0, s1 = (np.r_[np.asarray(p, float), 0.0] for p in crease.segment)
    t = (np.arange(VISIBILITY_SAMPLES) + 0.5) / VISIBILITY_SAMPLES
    targets = s0 + t[:, None] * (s1 - s0)
    for face, tri, pose in zip(net.faces, face_triangles(net), poses, strict=True):
        if face.id in own:
            continue
        posed = tri @ pose[:3, :2].T + pose[:3, 3]
        if _crossings(np.asarray(galvo, float), targets, posed).any():
            hiding.add(face.id)
    return hiding


@pytest.mark.parametrize("name", model_names())
def test_visibility_equals_brute_force_on_random_configurations(name):
    """Random folds of every model, seen from galvos placed high and low over the sheet (low
    ones get hidden creases): the checker's blocking faces are exactly the brute force's."""
    net = net_for(name, Machine())
    rng = np.random.default_rng(11)
    hidden = 0
    for galvo_z in (200.0, 40.0, 12.0):
        galvo = (*rng.uniform(0, 60, 2), galvo_z)
        check = GeometryChecker(net, Machine(galvo_position_mm=galvo))
        for _ in range(12):
            crease = net.creases[rng.integers(len(net.creases))]
            angles = rng.uniform(-np.pi, np.pi, len(net.creases)) * (
                rng.random(len(net.creases)) < 0.6
            )
            angles[check.ancestors[check.crease_index[crease.id]]] = 0.0
            v = check.scannable(angles, crease.id)
            expected = _reference_hiding(net, galvo, angles, crease)
            assert (v is None) == (not expected)
            if v is not None:
                assert v.kind == "visibility" and set(v.faces) == expected
                assert list(v.faces) == sorted(v.faces, key=[f.id for f in net.faces].index)
                hidden += 1
    assert hidden > 0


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


def _fcl_distance(col, poses, p):
    """fcl's distance between pair ``p``'s faces (shrunk copies for a pair in contact)."""
    import fcl

    a, b = int(col.i[p]), int(col.j[p])
    objects = col.shrunk if col.contact[p] else col.full
    for f in (a, b):
        objects[f].setTransform(fcl.Transform(poses[f, :3, :3], poses[f, :3, 3]))
    return fcl.distance(objects[a], objects[b], fcl.DistanceRequest(), fcl.DistanceResult())


def test_triangle_distance_kernel_matches_fcl():
    import fcl

    from laserfold.planner.geometry_kernels import triangle_distance

    def model(tri):
        bvh = fcl.BVHModel()
        bvh.beginModel(3, 1)
        bvh.addSubModel(tri, np.array([[0, 1, 2]], np.int32))
        bvh.endModel()
        return fcl.CollisionObject(bvh)

    rng = np.random.default_rng(4)
    touching = 0
    for n in range(1500):
        x = rng.uniform(-5, 5, (3, 3))
        y = rng.uniform(-5, 5, (3, 3)) + rng.uniform(-8, 8, 3) * (n % 3 > 0)
        if n % 5 == 0:  # coplanar, and sharing a vertex
            x[:, 2] = y[:, 2] = 1.0
            y[0] = x[1]
        expected = fcl.distance(model(x), model(y), fcl.DistanceRequest(), fcl.DistanceResult())
        assert triangle_distance(x, y) == pytest.approx(expected, abs=1e-9)
        touching += expected == 0.0
    assert 100 < touching < 1400


def _random_motions(net, rng, count, most=1.6):
    """Straight motions from partly folded configurations, each moving about half the
    creases by up to ``most`` rad in their folding direction."""
    target = target_angles(net)
    for _ in range(count):
        a0 = target * rng.uniform(0, 1, len(target)) * (rng.random(len(target)) < 0.5)
        turn = rng.uniform(0, most, len(target)) * np.sign(target + 1e-12)
        yield a0, a0 + turn * (rng.random(len(target)) < 0.5)


@pytest.mark.parametrize("name", ["cross", "closed-cube", "pyramid"])
def test_motion_bounds_hold_for_the_exact_distance(name):
    """What conservative advancement rests on, against fcl's distance at dense instants:
    each pair's distance changes no faster than ``rate``, nor than the speed measured at an
    instant plus ``growth`` times the time since; and the compiled speed is the numpy one."""
    from laserfold.planner.geometry_kernels import _pose_below

    net = net_for(name, Machine())
    check = GeometryChecker(net, Machine())
    col = check.collision
    rng = np.random.default_rng(8)
    times = np.linspace(0, 1, 41)
    for a0, a1 in _random_motions(net, rng, 6):
        delta = a1 - a0
        rate, growth = col.rates(delta)
        poses = check.chain.transforms_many(a0 + times[:, None] * delta)
        speeds = np.array([col.speeds(p, delta) for p in poses])
        for p in np.flatnonzero(rate > 0)[:40]:
            d = np.array([_fcl_distance(col, poses[s], p) for s in range(len(times))])
            gap = np.abs(d[None] - d[:, None])
            dt = np.abs(times[None] - times[:, None])
            assert (gap <= rate[p] * dt + 1e-9).all()
            assert (gap <= speeds[:, p, None] * dt + growth[p] * dt**2 / 2 + 1e-9).all()
        pose, scratch = np.empty((4, 4)), np.zeros((col.path_pad.shape[1], 6))
        for p in np.flatnonzero(rate > 0)[:20]:
            now = sum(
                _pose_below(
                    f, below, col.path_pad, check.chain.axes, check.chain.points, a0, delta,
                    times[7], col.corners[f], pose, scratch,
                )
                for f, below in ((col.i[p], col.below_i[p]), (col.j[p], col.below_j[p]))
            )  # fmt: skip
            assert now == pytest.approx(speeds[7, p], rel=1e-9, abs=1e-12)


@pytest.mark.parametrize("name", ["cross", "closed-cube", "open-cube", "tetrahedron"])
def test_motion_finds_what_dense_sampling_finds(name):
    """Random motions, many of them colliding: a motion the continuous check calls free
    has no collision at any of 400 instants (every pair by fcl); one it rejects collides at
    the reported angle, no later than the first colliding instant of the dense sampling."""
    net = net_for(name, Machine())
    check = GeometryChecker(net, Machine())
    rng = np.random.default_rng(9)
    times = np.linspace(0, 1, 401)
    lead_of = {c.id: k for k, c in enumerate(net.creases)}
    outcomes = set()
    for a0, a1 in _random_motions(net, rng, 25, most=2.6):
        v = check.motion(a0, a1)
        outcomes.add(v is None)
        poses = check.chain.transforms_many(a0 + times[:, None] * (a1 - a0))
        dense = next(
            (s for s, pose in enumerate(poses) if check.collision.first_collision(a0, pose)), None
        )
        if v is None:
            assert dense is None
            continue
        assert v.kind == "collision"
        if v.crease is None:  # the start itself collides
            assert check.configuration(a0) is not None
            continue
        k = lead_of[v.crease]
        t = (v.angle - a0[k]) / (a1[k] - a0[k])
        if dense is not None:
            assert t <= times[dense] + 1e-9
        # the reported pair does collide there
        col = check.collision
        a, b = sorted(check.chain.index[f] for f in v.faces)
        p = int(np.flatnonzero((col.i == a) & (col.j == b))[0])
        pose = check.chain.transforms(a0 + t * (a1 - a0))
        assert col._narrow(p, pose[a], pose[b])[0]
    assert outcomes == {True, False}


@pytest.mark.parametrize("name", ["antenna", "cross", "closed-cube"])
def test_common_ancestor_depth_matches_the_shared_root_paths(name):
    """The pairs' common-ancestor depth equals the length of the common prefix of the two
    root-first lineages, minus one (the array comparison the kernel replaced)."""
    from laserfold.planner.geometry_kernels import common_ancestor_depth

    chain = Chain(net_for(name, Machine()))
    n = len(chain.parent)
    i, j = np.triu_indices(n, 1)
    depth = max(len(p) for p in chain.lineage)
    line = np.full((n, depth), -1)
    for f, up in enumerate(chain.lineage):
        line[f, : len(up)] = up[::-1]
    shared = np.cumprod(line[i] == line[j], axis=1).sum(axis=1)
    got = common_ancestor_depth(chain.parent, chain.depth, i, j)
    assert np.array_equal(got, shared - 1)
    assert got.max() > 0  # pairs below a common face other than the root
    faces = np.arange(n)  # a face is its own ancestor
    assert np.array_equal(
        common_ancestor_depth(chain.parent, chain.depth, faces, faces), chain.depth
    )


def test_box_filter_keeps_exactly_the_pairs_whose_boxes_meet():
    """meeting_pairs against a plain per-pair reference: labels differ and the boxes (free or
    shrunk, by the pair's contact) overlap on all three axes, in pair order."""
    from laserfold.planner.geometry_kernels import meeting_pairs

    net = net_for("antenna", Machine())
    col = GeometryChecker(net, Machine()).collision
    chain = col.chain
    rng = np.random.default_rng(3)
    kept = 0
    for _ in range(8):
        angles = rng.uniform(-1.0, 1.0, len(net.creases)) * (rng.random(len(net.creases)) < 0.4)
        label = col.components(np.abs(angles) > 1e-9)
        lo, hi = col.boxes(chain.transforms(angles))
        n = len(chain.parent)
        expected = [
            p
            for p in range(len(col.i))
            if label[col.i[p]] != label[col.j[p]]
            and all(
                lo[ax, col.i[p] + n * col.contact[p]] <= hi[ax, col.j[p] + n * col.contact[p]]
                and lo[ax, col.j[p] + n * col.contact[p]] <= hi[ax, col.i[p] + n * col.contact[p]]
                for ax in range(3)
            )
        ]
        got = meeting_pairs(col.i, col.j, col.contact, label, lo, hi)
        assert got.tolist() == expected
        kept += len(expected)
    assert kept > 0

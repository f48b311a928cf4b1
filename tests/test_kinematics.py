"""Forward kinematics: rigid poses, the sign convention, and the fold-back round trip."""

import numpy as np
import pytest
import shapely
import trimesh
from hypothesis import assume, given, settings
from hypothesis import strategies as st
from scipy.spatial import ConvexHull

from laserfold.planner.kinematics import (
    Chain,
    FoldedMesh,
    face_transforms,
    folded_polygons,
    folded_triangles,
    mesh_to_net,
    rigid_fit,
    target_angles,
)
from laserfold.planner.mesh_io import validate_mesh
from laserfold.planner.models import build_model, model_names, prism
from laserfold.planner.profiles import Machine
from laserfold.planner.tolerances import tol
from laserfold.planner.unfold import net_for, unfold


def _round_trip_error(net, mesh) -> tuple[float, float]:
    """Largest distance between the folded net and the mesh after the best proper rigid fit,
    and the determinant of that fit (1: not a mirror image)."""
    folded = folded_triangles(net, target_angles(net)).reshape(-1, 3)
    fit, residual = rigid_fit(folded, mesh.vertices[mesh.faces].reshape(-1, 3))
    return residual, float(np.linalg.det(fit[:3, :3]))


@pytest.fixture(scope="module")
def nets():
    return {name: net_for(name, Machine()) for name in model_names()}


@pytest.mark.parametrize("name", model_names())
def test_folding_to_targets_reproduces_every_builtin_model(nets, name):
    net = nets[name]
    _, face_fit = mesh_to_net(net)
    assert face_fit.max() < tol.fold_back_mm  # every face keeps the mesh's edge lengths
    residual, det = _round_trip_error(net, validate_mesh(build_model(name), name))
    assert residual < tol.fold_back_mm
    assert det == pytest.approx(1.0)


def test_poses_are_rigid_and_the_root_stays_put(nets):
    net = nets["antenna"]
    angles = np.random.default_rng(1).uniform(-1, 1, len(net.creases))
    poses = face_transforms(net, angles)
    assert poses.shape == (len(net.faces), 4, 4)
    rot = poses[:, :3, :3]
    assert np.allclose(rot @ rot.transpose(0, 2, 1), np.eye(3), atol=1e-12)
    assert np.allclose(np.linalg.det(rot), 1.0)
    root = [f.id for f in net.faces].index(net.root)
    assert np.array_equal(poses[root], np.eye(4))
    assert np.allclose(face_transforms(net, np.zeros(len(net.creases))), np.eye(4))


def test_positive_angle_lifts_the_child_toward_the_laser(nets):
    net = nets["open-cube"]
    for k, crease in enumerate(net.creases):
        angles = np.zeros(len(net.creases))
        angles[k] = 0.3
        polygons = folded_polygons(net, angles)
        child = [f.id for f in net.faces].index(crease.child)
        assert polygons[child][:, 2].min() > -1e-12 and polygons[child][:, 2].max() > 1.0
        for i, poly in enumerate(polygons):
            if i != child and net.faces[i].id not in net.subtree(crease.child):
                assert np.allclose(poly[:, 2], 0.0)
    # a convex shape closes above the work plane, its inside toward the laser
    closed = folded_polygons(nets["closed-cube"], target_angles(nets["closed-cube"]))
    z = np.vstack(closed)[:, 2]
    assert z.min() > -1e-9 and z.max() == pytest.approx(20.0)


def test_chain_rejects_angles_of_the_wrong_shape(nets):
    with pytest.raises(ValueError, match="shape"):
        Chain(nets["pyramid"]).transforms(np.zeros(2))


def test_rigid_fit_refuses_mirror_images():
    points = np.random.default_rng(0).normal(size=(8, 3))
    fit, residual = rigid_fit(points, points * (1, 1, -1))
    assert residual > 0.1 and np.linalg.det(fit[:3, :3]) == pytest.approx(1.0)


@settings(max_examples=25)
@given(st.lists(st.tuples(*[st.integers(0, 24)] * 3), min_size=5, max_size=14, unique=True))
def test_fold_back_of_random_convex_hulls(points):
    points = np.asarray(points, float)
    assume(np.linalg.matrix_rank(points - points.mean(axis=0)) == 3)
    assume(ConvexHull(points).volume > 50.0)
    hull = trimesh.convex.convex_hull(points)
    assume(hull.is_volume and hull.volume > 50.0 and (hull.area_faces > 0.5).all())
    mesh = validate_mesh(hull, "hull")
    net = unfold(mesh, "hull", Machine())
    residual, det = _round_trip_error(net, mesh)
    assert residual < tol.fold_back_mm
    assert det == pytest.approx(1.0)


@settings(max_examples=15)
@given(
    st.lists(st.tuples(st.integers(0, 359), st.integers(6, 18)), min_size=5, max_size=9),
    st.integers(3, 10),
)
def test_fold_back_of_random_star_shaped_prisms(corners, height):
    """Non-convex solids: concave walls meet at negative creases, caps are concave polygons."""
    corners = sorted(dict(corners).items())
    assume(len(corners) >= 5)
    a = np.radians([c[0] for c in corners])
    r = np.array([c[1] for c in corners], float)
    outline = shapely.Polygon(np.c_[r * np.cos(a), r * np.sin(a)])
    assume(outline.is_valid and outline.area > 50.0)
    mesh = validate_mesh(prism(outline, float(height)), "prism")
    net = unfold(mesh, "prism", Machine())
    residual, det = _round_trip_error(net, mesh)
    assert residual < tol.fold_back_mm
    assert det == pytest.approx(1.0)


def test_folded_mesh_lies_on_the_flat_net_at_zero(nets):
    net = nets["cross"]
    drawing = FoldedMesh(net)
    flat = drawing.triangles(np.zeros(len(net.creases)))
    assert np.allclose(flat[..., 2], 0.0, atol=1e-9)
    polygons = {f.id: shapely.Polygon(f.polygon).buffer(1e-6) for f in net.faces}
    for tri, face in zip(flat, net.mesh.net_face, strict=True):
        assert polygons[face].contains(shapely.Polygon(tri[:, :2]))
    vertices = drawing.triangles(target_angles(net)).reshape(-1, 3)
    assert vertices[drawing.faces].shape == (len(net.mesh.faces), 3, 3)


def _reference_poses(chain, angles):
    """Each face's pose as the product, root first, of the rotations (scipy, from rotation
    vectors) about the creases on its path: a per-face walk, nothing shared between faces."""
    from scipy.spatial.transform import Rotation

    poses = np.tile(np.eye(4), (len(chain.parent), 1, 1))
    for f in range(len(chain.parent)):
        cur = f
        while chain.parent[cur] >= 0:
            k = chain.crease_of[cur]
            turn = np.eye(4)
            turn[:3, :3] = Rotation.from_rotvec(chain.axes[k] * angles[k]).as_matrix()
            turn[:3, 3] = chain.points[k] - turn[:3, :3] @ chain.points[k]
            poses[f] = turn @ poses[f]
            cur = chain.parent[cur]
    return poses


@pytest.mark.parametrize("name", ["antenna", "closed-cube", "cross"])
def test_compiled_poses_match_a_per_face_scipy_walk(nets, name):
    chain = Chain(nets[name])
    rng = np.random.default_rng(5)
    angles = rng.uniform(-np.pi, np.pi, (4, len(chain.axes)))
    many = chain.transforms_many(angles)
    for a, poses in zip(angles, many, strict=True):
        assert np.allclose(poses, _reference_poses(chain, a), atol=1e-12)
        assert np.array_equal(chain.transforms(a), poses)
    # the axis points of a depth-1 face's crease stay put: a rotation about the crease line
    first = chain.levels[0]
    fixed = np.einsum("fij,fj->fi", many[0][first, :3, :3], chain.points[chain.crease_of[first]])
    assert np.allclose(fixed + many[0][first, :3, 3], chain.points[chain.crease_of[first]])
    with pytest.raises(ValueError, match="shape"):
        chain.transforms_many(angles[:, :-1])


@pytest.mark.parametrize("name", ["antenna", "closed-cube", "cross"])
def test_poses_updated_in_place_equal_the_full_walk_to_the_bit(nets, name):
    """The planner's walk, one pass at a time, with jumps and a crease returning to 0: poses
    updated in place from the previous configuration equal the full walk exactly."""
    chain = Chain(nets[name])
    n = len(chain.axes)
    rng = np.random.default_rng(8)
    angles = np.zeros(n)
    known, poses = angles.copy(), chain.transforms(angles)
    for step in range(60):
        angles = angles.copy()
        moved = rng.choice(n, 1 if step % 5 else min(n, 4), replace=False)
        angles[moved] += rng.uniform(-0.2, 0.2, len(moved))
        if step % 7 == 3:
            angles[moved[0]] = 0.0
        chain.repose(angles, known, poses)
        assert np.array_equal(poses, chain.transforms(angles))
        assert np.array_equal(known, angles)
    with pytest.raises(ValueError, match="shape"):
        chain.repose(angles[:-1], known, poses)
    with pytest.raises(ValueError, match="shape"):
        chain.repose(angles, known, poses[:-1])

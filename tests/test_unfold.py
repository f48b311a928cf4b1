"""Unfolding: every built-in model's net read back by an independent checker, the overlap
test on constructed layouts (touching is not overlapping), and the search's failure message."""

import math

import numpy as np
import pytest
import shapely
import shapely.affinity
from hypothesis import assume, given, settings
from hypothesis import strategies as st
from scipy.sparse import csr_matrix
from scipy.sparse.csgraph import shortest_path

from laserfold.planner import unfold as unfold_module
from laserfold.planner.errors import InputError
from laserfold.planner.kinematics import boundary_loop, folded_triangles, rigid_fit, target_angles
from laserfold.planner.mesh_io import coplanar_labels, load_mesh, validate_mesh
from laserfold.planner.models import model_names, prism
from laserfold.planner.netfile import Net, load_net, save_net
from laserfold.planner.profiles import Machine
from laserfold.planner.unfold import (
    net_for,
    net_summary,
    overlapping_pairs,
    simple_regions,
    unfold,
)

EPS = 1e-6


@pytest.fixture(scope="module")
def nets():
    return {name: net_for(name, Machine()) for name in model_names()}


def _on_segment(p, seg) -> bool:
    a, b = np.asarray(seg[0]), np.asarray(seg[1])
    ab, ap = b - a, np.asarray(p) - a
    t = float(ap @ ab) / float(ab @ ab)
    return -EPS <= t <= 1 + EPS and np.linalg.norm(ap - t * ab) < EPS


def _edges(polygon):
    return [(polygon[i], polygon[(i + 1) % len(polygon)]) for i in range(len(polygon))]


@pytest.mark.parametrize("name", model_names())
def test_net_file_survives_an_independent_reader(nets, name, tmp_path):
    save_net(nets[name], tmp_path / "net.json")
    net = load_net(tmp_path / "net.json")  # validates one root and the tree
    polys = [shapely.Polygon(f.polygon) for f in net.faces]
    assert all(p.is_valid and p.exterior.is_ccw for p in polys)
    # no two faces overlap (brute force, no broad phase)
    for i in range(len(polys)):
        for j in range(i + 1, len(polys)):
            assert polys[i].intersection(polys[j]).area < EPS
    # every face edge is a crease of that face or lies on a cut that names it, and back
    for face in net.faces:
        creases = [c.segment for c in net.creases if face.id in (c.parent, c.child)]
        cuts = [c.segment for c in net.cuts if face.id in c.faces]
        for a, b in _edges(face.polygon):
            mid = ((a[0] + b[0]) / 2, (a[1] + b[1]) / 2)
            on_crease = any(_on_segment(a, s) and _on_segment(b, s) for s in creases)
            on_cut = any(_on_segment(a, s) and _on_segment(b, s) for s in cuts)
            assert on_crease != on_cut, (face.id, a, b)
            assert on_crease or any(_on_segment(mid, s) for s in cuts)
        boundary = sum(math.dist(a, b) for a, b in _edges(face.polygon))
        assert boundary == pytest.approx(
            sum(math.dist(*s) for s in creases) + sum(math.dist(*s) for s in cuts)
        )
    # inside the work area
    pts = np.array([p for f in net.faces for p in f.polygon])
    assert pts.min() >= 0.0 and pts.max() <= 110.0


@pytest.mark.parametrize("name", model_names())
def test_crease_targets_are_the_signed_dihedral_angles(nets, name):
    net = nets[name]
    _, mesh = load_mesh(name)
    owner = np.asarray(net.mesh.net_face)
    adjacency = mesh.face_adjacency
    for c in net.creases:
        pairs = {(c.parent, c.child), (c.child, c.parent)}
        hits = [k for k, (t0, t1) in enumerate(adjacency) if (owner[t0], owner[t1]) in pairs]
        assert hits
        angle = mesh.face_adjacency_angles[hits[0]]
        signed = angle if mesh.face_adjacency_convex[hits[0]] else -angle
        assert c.target_angle == pytest.approx(signed, abs=1e-9)


def test_ranking_prefers_positive_shallow_trees(nets):
    assert all(c.target_angle > 0 for c in nets["cross"].creases)  # its concave edges are cut
    assert net_summary(nets["open-cube"])["tree_depth"] == 1  # the base carries four walls
    summary = net_summary(nets["antenna"])
    assert summary["faces"] == 191 and summary["creases"] == 190
    # as shallow as a tree can be: the radius of the triangle adjacency graph
    _, mesh = load_mesh("antenna")
    graph = csr_matrix((np.ones(len(mesh.face_adjacency)), mesh.face_adjacency.T), shape=(191, 191))
    radius = shortest_path(graph, directed=False, unweighted=True).max(axis=1).min()
    assert summary["tree_depth"] == radius
    assert max(summary["size_mm"]) < 106.0


def test_summary_reports_cut_length_and_box(nets):
    s = net_summary(nets["closed-cube"])
    assert s["faces"] == 6 and s["creases"] == 5 and s["tree_depth"] >= 1
    assert s["narrowest_face_mm"] == pytest.approx(20.0)  # every face a 20 mm square
    # a cube net of six 20 mm squares: 24 edges of the cube outline minus the 5 creases, x2
    assert s["cut_length_mm"] == pytest.approx((4 * 6 - 2 * 5) * 20.0)
    x0, y0, x1, y1 = s["bbox_mm"]
    assert [x1 - x0, y1 - y0] == pytest.approx(s["size_mm"])


def _square(x, y, size=1.0, turn=0.0):
    pts = np.array([(0, 0), (size, 0), (size, size), (0, size)], float)
    c, s = math.cos(turn), math.sin(turn)
    return shapely.Polygon(pts @ np.array([[c, s], [-s, c]]) + (x, y))


def test_overlap_test_separates_overlap_from_touching():
    turn = 0.3  # rotated layouts give coordinates with rounding noise at the shared edge
    base = _square(0, 0, turn=turn)
    c, s = math.cos(turn), math.sin(turn)
    right = _square(c, s, turn=turn)  # shares an edge exactly, up to rounding
    corner = _square(c - s, s + c, turn=turn)  # touches at one corner
    far = _square(5, 5)
    overlapping = _square(0.5 * c, 0.5 * s, turn=turn)  # half over the base
    polys = np.array([base, right, corner, far, overlapping], dtype=object)
    i, j, area = overlapping_pairs(polys)
    found = {(int(a), int(b)) for a, b in zip(i, j, strict=True)}
    assert found == {(0, 4), (1, 4)}
    assert area == pytest.approx([0.5, 0.5])
    sliver = np.array([base, _square(c - 1e-4 * c, s - 1e-4 * s, turn=turn)], dtype=object)
    assert len(overlapping_pairs(sliver)[0]) == 1  # 1e-4 mm² of true overlap is an overlap


def test_search_failure_says_what_was_tried(monkeypatch):
    _, mesh = load_mesh("pyramid")
    always = (np.array([0]), np.array([1]), np.array([1.0]))
    monkeypatch.setattr(unfold_module, "overlapping_pairs", lambda *a, **k: always)
    with pytest.raises(
        InputError, match=r"no single-piece non-overlapping net found \(tried 5 root"
    ):
        unfold(mesh, "pyramid", Machine())


def test_net_too_large_for_the_work_area_is_an_input_error():
    _, mesh = load_mesh("closed-cube")
    small = Machine(work_area_size_mm=(50.0, 50.0))
    with pytest.raises(InputError, match="larger than the work area 50 x 50 mm"):
        unfold(mesh, "closed-cube", small)
    huge = mesh.copy()
    huge.apply_scale(10.0)
    with pytest.raises(InputError, match="its net cannot fit"):
        unfold(huge, "big", Machine())


def test_unfold_is_deterministic(nets):
    again = net_for("cross", Machine())
    assert isinstance(again, Net)
    assert again.model_dump() == nets["cross"].model_dump()


@pytest.mark.parametrize("ext", ["stl", "obj", "ply", "off", "glb"])
def test_mesh_files_in_every_format_unfold_like_the_model(tmp_path, ext):
    _, pyramid = load_mesh("pyramid")
    path = tmp_path / f"pyramid.{ext}"
    pyramid.export(path)
    name, mesh = load_mesh(str(path))
    assert name == "pyramid" and len(mesh.faces) == 6 and mesh.volume == pytest.approx(4500.0)
    net = unfold(mesh, name, Machine())
    assert len(net.faces) == 5 and all(c.target_angle > 0 for c in net.creases)


def test_an_inside_out_closed_mesh_is_turned_outward(tmp_path):
    _, cube = load_mesh("closed-cube")
    inverted = cube.copy()
    inverted.invert()
    path = tmp_path / "inside_out.stl"
    inverted.export(path)
    _, mesh = load_mesh(str(path))
    assert mesh.volume > 0
    net = unfold(mesh, "inside_out", Machine())
    assert all(c.target_angle == pytest.approx(math.pi / 2) for c in net.creases)


@settings(max_examples=30)
@given(
    st.lists(
        st.tuples(st.integers(0, 20), st.integers(0, 20), st.integers(1, 6), st.integers(1, 6)),
        min_size=2,
        max_size=12,
    )
)
def test_overlap_pairs_match_brute_force_on_random_rectangles(rects):
    polys = np.array([shapely.box(x, y, x + w, y + h) for x, y, w, h in rects], dtype=object)
    i, j, area = overlapping_pairs(polys)
    found = {(int(a), int(b)): float(s) for a, b, s in zip(i, j, area, strict=True)}
    expected = {}
    for a in range(len(polys)):
        for b in range(a + 1, len(polys)):
            inter = polys[a].intersection(polys[b]).area
            if inter > 0:
                expected[a, b] = inter
    assert found.keys() == expected.keys()  # rectangles that only touch are never listed
    assert all(found[k] == pytest.approx(v) for k, v in expected.items())


def test_a_planar_face_with_a_hole_is_split_at_flat_joints():
    # a square frame: the top and bottom are planar faces with a hole, which a net face
    # cannot be; they are split into simple pieces joined by never-scanned flat creases
    outer = shapely.box(0, 0, 30, 30)
    mesh = validate_mesh(prism(outer.difference(shapely.box(10, 10, 20, 20)), 4.0), "frame")
    assert mesh.is_watertight and mesh.volume == pytest.approx(4.0 * 800)
    labels = simple_regions(mesh, coplanar_labels(mesh))
    for g in range(labels.max() + 1):
        assert boundary_loop(mesh.faces[labels == g]) is not None
    net = unfold(mesh, "frame", Machine())
    flat = [c for c in net.creases if c.target_angle == 0.0]
    assert flat and len(net.scanned_creases()) == len(net.creases) - len(flat)
    residual, _ = _fold_back(net, mesh)
    assert residual < 1e-6


def _fold_back(net, mesh):
    folded = folded_triangles(net, target_angles(net)).reshape(-1, 3)
    fit, residual = rigid_fit(folded, mesh.vertices[mesh.faces].reshape(-1, 3))
    return residual, fit


def _free_stretches_cut_once(net) -> None:
    """Every stretch of a face edge that is not a crease lies on exactly one cut, and that cut
    names the face; every cut lies on such a stretch (checked piecewise between the cuts' ends,
    without the unfolder's own merging)."""
    ends = [p for c in net.cuts for p in c.segment]
    covered = 0.0
    for face in net.faces:
        creases = [c.segment for c in net.creases if face.id in (c.parent, c.child)]
        for a, b in _edges(face.polygon):
            if any(_on_segment(a, s) and _on_segment(b, s) for s in creases):
                continue
            pa, pb = np.asarray(a), np.asarray(b)
            ts = sorted({0.0, 1.0, *(
                float((np.asarray(p) - pa) @ (pb - pa)) / float((pb - pa) @ (pb - pa))
                for p in ends if _on_segment(p, (a, b))
            )})  # fmt: skip
            for t0, t1 in zip(ts, ts[1:], strict=False):
                if (t1 - t0) * math.dist(a, b) < EPS:
                    continue
                mid = pa + (t0 + t1) / 2 * (pb - pa)
                on = [c for c in net.cuts if _on_segment(mid, c.segment)]
                assert len(on) == 1, (face.id, mid.tolist(), [c.id for c in on])
                assert face.id in on[0].faces
    for c in net.cuts:
        mid = np.mean(c.segment, axis=0)
        assert any(
            _on_segment(mid, e) for f in net.faces if f.id in c.faces for e in _edges(f.polygon)
        ), c.id
        covered += math.dist(*c.segment)
    faces_boundary = sum(math.dist(a, b) for f in net.faces for a, b in _edges(f.polygon))
    creases = sum(math.dist(*c.segment) for c in net.creases)
    shared = sum(math.dist(*c.segment) * (len(c.faces) - 1) for c in net.cuts)
    assert covered == pytest.approx(faces_boundary - 2 * creases - shared)


def test_a_slit_between_faces_of_different_lengths_is_cut_once():
    # an L-shaped prism 6 mm high: a 6 mm side face folds out along a 10 mm edge of a cap,
    # touching it over 6 mm of it (a slit); that stretch is one cut naming both faces
    outline = shapely.Polygon([(0, 0), (20, 0), (20, 10), (10, 10), (10, 20), (0, 20)])
    net = unfold(validate_mesh(prism(outline, 6.0), "L"), "L", Machine())
    _free_stretches_cut_once(net)
    assert any(len(c.faces) == 2 for c in net.cuts)
    assert sum(math.dist(*c.segment) for c in net.cuts) == pytest.approx(242.0)


@settings(max_examples=25, deadline=None)
@given(
    st.lists(
        st.tuples(st.integers(0, 3), st.integers(0, 3), st.integers(1, 3), st.integers(1, 3)),
        min_size=2,
        max_size=4,
    ),
    st.sampled_from([4.0, 5.0, 7.5]),
    st.sampled_from([3.0, 4.0, 6.0, 10.0]),
)
def test_random_non_convex_prisms_cut_every_free_edge_once(boxes, unit, height):
    outline = shapely.union_all([shapely.box(x, y, x + w, y + h) for x, y, w, h in boxes])
    assume(isinstance(outline, shapely.Polygon) and not outline.interiors)
    assume(outline.convex_hull.area > outline.area + 1e-9)  # non-convex
    outline = shapely.affinity.scale(outline.simplify(0), unit, unit, origin=(0, 0))
    try:
        net = unfold(validate_mesh(prism(outline, height), "prism"), "prism", Machine())
    except InputError:
        assume(False)  # no single-piece net (or too large): nothing to check
    _free_stretches_cut_once(net)


@pytest.mark.parametrize("name", ["antenna", "closed-cube", "cross"])
def test_tree_navigation_follows_the_parent_links(nets, name):
    """children and subtree read the faces' parent links (through an index built once)."""
    net = nets[name]
    for face in net.faces:
        assert net.children(face.id) == [f.id for f in net.faces if f.parent == face.id]
        below = net.subtree(face.id)
        assert below[0] == face.id and len(set(below)) == len(below)
        assert all(net.face(f).parent in below[:k] for k, f in enumerate(below) if k)
        # every face under this one, and no other
        assert set(below) == {f.id for f in net.faces if face.id in {f.id, *net.ancestors(f.id)}}
    net.children(net.root).append(-1)  # a caller's list: the index is not changed
    assert -1 not in net.children(net.root)
    # a copy with other faces (model_copy shares private attributes) reads its own faces
    root = net.face(net.root)
    alone = net.model_copy(update={"faces": [root.model_copy(update={"id": 999})]})
    assert alone.children(999) == [] and alone.face(999).id == 999
    assert net.face(net.root) is root and net.children(net.root)

"""Built-in models: the catalogue, their stated dimensions, and the antenna's fabrication scale."""

import numpy as np
import pytest
import trimesh

from laserfold.planner.errors import InputError
from laserfold.planner.models import build_model, builtin_models, model_names, planar_faces

REQUIRED = {"open-cube", "closed-cube", "tetrahedron", "pyramid", "cross", "antenna"}


def test_catalogue_lists_the_required_models_with_planar_face_counts():
    info = {m.name: m for m in builtin_models()}
    assert REQUIRED <= set(info)
    assert set(info) == set(model_names())
    assert info["open-cube"].faces == 5
    assert info["closed-cube"].faces == 6
    assert info["tetrahedron"].faces == 4
    assert info["pyramid"].faces == 5
    assert info["cross"].faces == 14  # two plus-shaped caps and twelve walls
    assert 180 <= info["antenna"].faces <= 200
    assert all(m.description for m in info.values())


@pytest.mark.parametrize("name", model_names())
def test_the_catalogue_states_the_face_counts_of_the_meshes(name):
    stated = {m.name: m.faces for m in builtin_models()}[name]
    assert planar_faces(build_model(name)) == stated


def _edge_lengths(mesh: trimesh.Trimesh) -> np.ndarray:
    return np.linalg.norm(np.diff(mesh.vertices[mesh.edges_unique], axis=1)[:, 0], axis=1)


@pytest.mark.parametrize("name", sorted(REQUIRED))
def test_models_wind_outward_and_are_clean(name):
    mesh = build_model(name)
    assert mesh.is_winding_consistent
    if mesh.is_watertight:
        assert mesh.volume > 0  # outward normals
    assert (mesh.area_faces > 1e-3).all()


def test_dimensions_are_the_documented_ones():
    cube = build_model("closed-cube")
    assert np.allclose(cube.extents, 20.0) and np.isclose(cube.area, 6 * 400.0)
    assert np.isclose(build_model("open-cube").area, 5 * 400.0)
    assert np.allclose(_edge_lengths(build_model("tetrahedron")), 30.0)
    pyramid = build_model("pyramid")
    assert np.allclose(pyramid.extents, (30.0, 30.0, 15.0))
    cross = build_model("cross")
    assert np.allclose(cross.extents, (30.0, 30.0, 10.0)) and np.isclose(cross.volume, 5 * 1000.0)


def test_cross_has_concave_edges_and_the_antenna_is_convex_with_small_folds():
    cross = build_model("cross")
    assert (~cross.face_adjacency_convex).sum() == 4  # the re-entrant vertical edges
    dome = build_model("antenna")
    assert dome.face_adjacency_convex.all()
    assert 30.0 <= dome.extents[:2].max() <= 80.0
    assert np.degrees(dome.face_adjacency_angles).max() < 10.0


def test_unknown_model_is_an_input_error_naming_the_built_ins():
    with pytest.raises(InputError, match="unknown built-in model 'sphere'.*open-cube"):
        build_model("sphere")

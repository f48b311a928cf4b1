"""Meshes in: a built-in model name or any file trimesh reads, validated for unfolding.

A mesh that cannot become a single laser-formable sheet is refused here with a one-line
:class:`InputError` that names the problem (the file, the face, the count), so that nothing
downstream has to guess: empty or unreadable files, unsupported formats, NaN coordinates,
degenerate or duplicate triangles, edges shared by more than two triangles, inconsistent
winding, and meshes in several pieces. Coordinates are taken as millimetres. Closed meshes are turned outward-facing; open meshes keep their
winding as the outside (the side that faces away from the laser once folded).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import trimesh

from .errors import InputError
from .models import build_model, model_names
from .tolerances import tol

#: formats accepted from files: trimesh's mesh loaders (its point-cloud and archive formats
#: are not meshes and are refused by name)
MESH_FORMATS = ("stl", "obj", "ply", "off", "glb", "gltf")


def load_mesh(spec: str) -> tuple[str, trimesh.Trimesh]:
    """``(name, mesh)`` for a built-in model name or a mesh file path, validated.

    The name is the model's name or the file's stem; it names the net and the plan.
    """
    if spec in model_names():
        return spec, validate_mesh(build_model(spec), spec)
    path = Path(spec)
    if not path.exists():
        raise InputError(
            f"{spec}: no such mesh file or built-in model (built-ins: {', '.join(model_names())})"
        )
    if path.is_dir():
        raise InputError(f"{spec}: is a directory, not a mesh file")
    ext = path.suffix.lower().lstrip(".")
    if ext not in MESH_FORMATS:
        raise InputError(
            f"{spec}: unsupported mesh format {path.suffix or '(none)'!r} "
            f"(supported: {', '.join(MESH_FORMATS)})"
        )
    try:
        size = path.stat().st_size
    except OSError as e:
        raise InputError(f"{spec}: cannot read mesh file ({e.strerror})") from e
    if size == 0:
        raise InputError(f"{spec}: empty file")
    return path.stem, validate_mesh(_read(path, ext), spec)


def _read(path: Path, ext: str) -> trimesh.Trimesh:
    """The triangles of a mesh file, unmerged, or an InputError for an unreadable one."""
    try:
        loaded = trimesh.load(str(path), file_type=ext, force="mesh", process=False)
    except Exception as e:  # trimesh's loaders raise anything from KeyError to struct.error
        reason = str(e).splitlines()[0] if str(e) else type(e).__name__
        raise InputError(f"{path}: cannot read mesh ({reason})") from None
    if not isinstance(loaded, trimesh.Trimesh):
        raise InputError(f"{path}: holds no triangle mesh")
    return loaded


def validate_mesh(mesh: trimesh.Trimesh, source: str) -> trimesh.Trimesh:
    """A clean copy of ``mesh`` (merged vertices, outward winding), or an InputError."""
    vertices = np.asarray(mesh.vertices, dtype=np.float64)
    faces = np.asarray(mesh.faces, dtype=np.int64)
    if len(faces) == 0 or len(vertices) == 0:
        raise InputError(f"{source}: the mesh has no faces")
    if not np.isfinite(vertices).all():
        bad = int(np.flatnonzero(~np.isfinite(vertices).all(axis=1))[0])
        raise InputError(f"{source}: vertex {bad} has a NaN or infinite coordinate")
    if faces.min() < 0 or faces.max() >= len(vertices):
        raise InputError(f"{source}: a face refers to a vertex that does not exist")
    clean = trimesh.Trimesh(vertices, faces, process=False)
    clean.merge_vertices(digits_vertex=_merge_digits())
    clean.remove_unreferenced_vertices()
    faces = np.asarray(clean.faces)
    repeated = (
        (faces[:, 0] == faces[:, 1]) | (faces[:, 1] == faces[:, 2]) | (faces[:, 0] == faces[:, 2])
    )
    area = clean.area_faces
    degenerate = np.flatnonzero(repeated | (area < tol.degenerate_area_mm2))
    if len(degenerate):
        raise InputError(
            f"{source}: {len(degenerate)} degenerate face(s) with zero area "
            f"(first: face {int(degenerate[0])})"
        )
    _, first = np.unique(np.sort(faces, axis=1), axis=0, return_index=True)
    if len(first) < len(faces):
        repeat = int(np.setdiff1d(np.arange(len(faces)), first)[0])
        raise InputError(
            f"{source}: {len(faces) - len(first)} duplicate face(s) (first: face {repeat})"
        )
    _check_manifold(clean, source)
    parts = trimesh.graph.connected_components(clean.face_adjacency, nodes=np.arange(len(faces)))
    if len(parts) > 1:
        raise InputError(f"{source}: the mesh is in {len(parts)} separate pieces, not one sheet")
    if clean.is_watertight and clean.volume < 0:
        clean.invert()
    return clean


def _merge_digits() -> int:
    """Vertices closer than ``tol.merge_mm`` are one vertex: round to that many decimals."""
    return max(0, int(round(-np.log10(tol.merge_mm))))


def _check_manifold(mesh: trimesh.Trimesh, source: str) -> None:
    """Every edge joins at most two faces, and two faces traverse it in opposite directions."""
    directed = mesh.edges  # (3 * n_faces, 2), in winding order
    undirected = np.sort(directed, axis=1)
    _, counts = np.unique(undirected, axis=0, return_counts=True)
    if (counts > 2).any():
        raise InputError(
            f"{source}: non-manifold: {int((counts > 2).sum())} edge(s) shared by more than two faces"
        )
    _, dcounts = np.unique(directed, axis=0, return_counts=True)
    if (dcounts > 1).any():
        raise InputError(
            f"{source}: faces are not consistently oriented ({int((dcounts > 1).sum())} edge(s) "
            "traversed twice in the same direction)"
        )


def coplanar_labels(mesh: trimesh.Trimesh) -> np.ndarray:
    """``(n_faces,) int``: the planar face each triangle belongs to, numbered from 0.

    Triangles that share an edge and whose normals differ by less than
    ``tol.coplanar_rad`` are one face: a flat joint is never scanned, so it is not a crease.
    """
    adjacency = np.asarray(mesh.face_adjacency)
    flat = adjacency[np.asarray(mesh.face_adjacency_angles) < tol.coplanar_rad]
    return trimesh.graph.connected_component_labels(flat, node_count=len(mesh.faces))

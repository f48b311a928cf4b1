"""The built-in models by name: what ``laserfold models`` lists, without building a mesh.

Kept apart from :mod:`.models` (numpy, trimesh, shapely) so that listing the catalogue costs
no import of the geometry stack. The face counts are stated here and checked against the
meshes :mod:`.models` builds (``tests/test_models.py``).
"""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class ModelInfo:
    name: str
    description: str
    #: planar faces of the model (coplanar triangles counted once): the faces of its net
    faces: int


CATALOGUE: tuple[ModelInfo, ...] = (
    ModelInfo("open-cube", "20 mm cube without its top: five squares", 5),
    ModelInfo("closed-cube", "20 mm cube with its lid: six squares", 6),
    ModelInfo("tetrahedron", "regular tetrahedron, 30 mm edges", 4),
    ModelInfo("pyramid", "square pyramid, base 30 mm, height 15 mm, base included", 5),
    ModelInfo("cross", "plus-shaped box, 30 mm across, 10 mm arms, 10 mm high (concave edges)", 14),
    ModelInfo(
        "antenna", "shallow dome, 50 mm across, 8 mm high, 191 triangles, folds below 7 deg", 191
    ),
)


def model_names() -> list[str]:
    return [m.name for m in CATALOGUE]

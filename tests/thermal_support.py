"""A small hand-made net for the process and thermal tests (independent of the unfolder)."""

import math

from laserfold.planner.netfile import Net


def two_square_net() -> Net:
    """A 20 mm base square with one flap folded 90° along x = 20."""
    base = [(0.0, 0.0), (20.0, 0.0), (20.0, 20.0), (0.0, 20.0)]
    flap = [(20.0, 0.0), (40.0, 0.0), (40.0, 20.0), (20.0, 20.0)]
    outline = [(0, 0), (20, 0), (40, 0), (40, 20), (20, 20), (0, 20)]
    cuts = []
    for i, (a, b) in enumerate(zip(outline, outline[1:] + outline[:1], strict=True)):
        face = 1 if a[0] >= 20 and b[0] >= 20 and not (a[0] == b[0] == 20) else 0
        cuts.append({"id": i, "segment": [a, b], "faces": [face]})
    vertices = [(0, 0, 0), (20, 0, 0), (20, 20, 0), (0, 20, 0), (20, 0, 20), (20, 20, 20)]
    return Net.model_validate(
        {
            "name": "two-squares",
            "faces": [
                {"id": 0, "polygon": base, "parent": None},
                {"id": 1, "polygon": flap, "parent": 0},
            ],
            "creases": [
                {
                    "id": 0,
                    "parent": 0,
                    "child": 1,
                    "segment": [(20, 0), (20, 20)],
                    "target_angle": math.pi / 2,
                },
            ],  # fmt: skip
            "cuts": cuts,
            "mesh": {
                "vertices": vertices,
                "faces": [(0, 1, 2), (0, 2, 3), (1, 4, 5), (1, 5, 2)],
                "net_face": [0, 0, 1, 1],
            },
        }
    )

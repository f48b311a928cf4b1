"""A small hand-made net for the process and thermal tests (independent of the unfolder)."""

import math

from laserfold.planner.netfile import Net
from laserfold.planner.profiles import Material
from laserfold.planner.thermal import ThermalGrid, ThermalModel, ThermalState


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


#: a 40 mm square face in an 80 mm sheet (the part mask tests')
SQUARE = [(20.0, 20.0), (60.0, 20.0), (60.0, 60.0), (20.0, 60.0)]


def square_cuts() -> dict[int, tuple[tuple[float, float], tuple[float, float]]]:
    """The square's four sides, then three cuts that leave a 1.2 x 0.8 mm sliver of scrap
    under its lower-left corner (0.96 mm²: below the hard limit's smallest scrap piece)."""
    cuts = {i: (SQUARE[i], SQUARE[(i + 1) % 4]) for i in range(4)}
    cuts[4] = ((20.0, 19.2), (21.2, 19.2))
    cuts[5] = ((20.0, 19.2), (20.0, 20.0))
    cuts[6] = ((21.2, 19.2), (21.2, 20.0))
    return cuts


def freed_square_model(cells: int = 200, size: float = 80.0) -> ThermalModel:
    """The square and its cuts on ``cells`` cells along the sheet (0.4 mm by default)."""
    grid = ThermalGrid.for_rect((0, 0), (size, size), size / cells)
    return ThermalModel(grid, Material(), cuts=square_cuts(), faces=[SQUARE])


def cut_all(m: ThermalModel, ids=range(7)) -> ThermalState:  # noqa: ANN001
    """The initial state with the cuts ``ids`` through."""
    state = m.initial_state()
    for cid in ids:
        state = m.complete_cut(state, cid)
    return state

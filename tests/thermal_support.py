"""A small hand-made net for the process and thermal tests (independent of the unfolder)."""

import math

import numpy as np
from scipy.special import ndtr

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


def exact_pass_rise(
    points_mm: np.ndarray,
    t_s: float,
    segment: tuple[tuple[float, float], tuple[float, float]],
    power_w: float,
    speed_mm_s: float,
    material: Material,
    edge_y_mm: float | None = None,
    nodes: int = 3000,
    chunk: int = 256,
) -> np.ndarray:
    """The rise above ambient (K) at ``points_mm`` ((m, 2)) ``t_s`` after a beam started along
    ``segment``: the heat equation's own solution, written from the physics, not the model.

    A thin plate, ``ρcδ ∂θ/∂t = kδ ∇²θ - 2h θ + η P N(x - p(τ), σ²)``, with the beam at
    ``p(τ)`` moving at ``speed_mm_s``: its Green's function is ``e^{-βs} N(x, 2αs)`` (``β =
    2h/(ρcδ)``, ``α = k/(ρc)``), so the Gaussian source spreads to ``N(x - p(τ), σ² + 2αs)``
    after ``s = t - τ``, and ``θ`` is the integral over ``τ`` (trapezoids on ``nodes``
    intervals, the integrand being smooth on the scale of σ; ``chunk`` points at a time).
    With ``edge_y_mm`` the plate is the half-plane ``y < edge_y_mm`` behind an adiabatic edge
    (a completed cut): the Neumann Green's function adds the mirror image, and only the
    source's part on this side heats it (the rest falls on the far side), which in ``y``
    integrates in closed form to
    ``N(y - p_y, S) Φ((c - m)/s)`` with ``S = σ² + v``, ``m = (p_y v + y σ²)/S``,
    ``s² = σ² v / S``, ``v = 2α(t - τ)``, for ``y`` and its image ``2c - y``.
    """
    m = material
    rcd = m.density_kg_m3 * m.specific_heat_j_kgk * m.thickness_mm * 1e-3
    alpha = m.conductivity_w_mk / (m.density_kg_m3 * m.specific_heat_j_kgk)
    beta = 2 * m.convection_w_m2k / rcd
    sigma2 = (m.heat_source_sigma_mm * 1e-3) ** 2
    (ax, ay), (bx, by) = segment
    duration = math.hypot(bx - ax, by - ay) / speed_mm_s
    tau = np.linspace(0.0, min(t_s, duration), nodes + 1)
    w = np.full(nodes + 1, tau[1] - tau[0])
    w[0] = w[-1] = w[0] / 2
    px = (ax + (bx - ax) * tau / duration) * 1e-3
    py = (ay + (by - ay) * tau / duration) * 1e-3
    v = np.maximum(2 * alpha * (t_s - tau), 1e-30)
    spread = sigma2 + v
    weight = w * m.absorptivity * power_w / rcd * np.exp(-beta * (t_s - tau))

    def normal(d: np.ndarray) -> np.ndarray:
        return np.exp(-(d * d) / (2 * spread)) / np.sqrt(2 * math.pi * spread)

    def rise(x: np.ndarray, y: np.ndarray) -> np.ndarray:
        across = normal(x - px)
        if edge_y_mm is None:
            return (weight * across * normal(y - py)).sum(axis=1)
        c = edge_y_mm * 1e-3
        s = np.sqrt(sigma2 * v / spread)
        along = sum(
            normal(yy - py) * ndtr((c - (py * v + yy * sigma2) / spread) / s)
            for yy in (y, 2 * c - y)
        )
        return (weight * across * along).sum(axis=1)

    points = np.asarray(points_mm, dtype=float) * 1e-3
    return np.concatenate(
        [rise(points[i : i + chunk, :1], points[i : i + chunk, 1:])
         for i in range(0, len(points), chunk)]
    )  # fmt: skip

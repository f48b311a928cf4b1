"""Heat on the sheet: a 2D finite-volume model whose topology changes as the net is cut.

The sheet (100 µm steel) is thin enough to be isothermal through its thickness, so the model
is a grid of square cells over the sheet plane with, per cell, the heat capacity
``ρ·c·δ·Δx²``, conduction to its four neighbours through per-link conductances ``k·δ`` (a
square cell's face is as long as its centres are apart), convection ``h`` to ambient from both
faces, and optionally radiation. A completed cut sets the links it crosses to zero, so a freed
part and the scrap around it stop exchanging heat; folding does not change conduction.

Laser passes are explicit steps (:mod:`thermal_kernels`) with the beam moving along the
segment at the scan speed and depositing the absorbed power ``η·P`` with a Gaussian footprint
(``Material.heat_source_sigma_mm``), integrated exactly over the cells so the energy does not
depend on the grid. The step obeys the order-preservation condition ``4·α·Δt/Δx² ≤ 0.8 < 1``
(plus the radiation derivative at ``RADIATION_CAP_C`` when radiation is on): every new
temperature is a non-negative combination of old ones, so a cooler start never ends hotter,
which the planner relies on (and which makes the sheet maximum a safe thing to bound).

Pure cooling (a delay) has a fast path: with equal capacity and convection on every sheet
cell, the operator splits exactly into ``exp(-β·t)`` (convection, ``β = 2h/(ρ c δ)``) times
``exp(-t·D)`` (conduction for the current cut pattern), and ``exp(-t·D)·u`` is evaluated in a
rational Krylov basis of ``(I + γ·D)⁻¹`` built from the field itself (one sparse
factorisation per cut pattern). Its work does not grow with the wait (long waits only need the
slow modes), where explicit steps would cost ``wait/Δt``. Waits shorter than
``FAST_COOL_FROM_S`` are stepped explicitly: exactly order-preserving and, at those lengths,
cheaper. So any wait costs at most the larger of the two bounds. An explicit wait is whole
steps of the largest step, then the remainder: a longer wait continues a shorter one step for
step, which :meth:`ThermalModel.min_wait` uses to cool once along all its candidates.

The planner's hot path is :meth:`ThermalModel.travel_scan` (the travel move before a pass and
the pass, one kernel call): the pass's steps, coefficients and deposit pattern, and each
wait's steps, are computed once and remembered, a call allocates only the new field, and the
last pass, wait and travel-and-pass are remembered with the state they started from.
"""

from __future__ import annotations

import math
import weakref
from collections import OrderedDict
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, replace
from typing import Any, NamedTuple

import numpy as np

from . import thermal_kernels as k
from . import wait_kernels as wk
from .netfile import Net
from .planfile import CutCommand, DelayCommand, FoldCommand, Plan, ThermalGridSpec
from .profiles import Material
from .thermal_mask import face_cells, guarded_mask
from .tolerances import tol

STEFAN_BOLTZMANN = 5.670374419e-8
#: the explicit step uses this fraction of the largest order-preserving step
STEP_FRACTION = 0.8
#: radiation's contribution to the step condition is bounded at this temperature (°C):
#: the resolved sheet temperature cannot exceed the melting range of steel
RADIATION_CAP_C = 1500.0
#: waits shorter than this (s) are stepped explicitly (exactly order-preserving, and cheaper
#: than a Krylov basis: 612 steps at 50²); longer ones take the fast path, whose work does
#: not grow with the wait. So no wait costs more than the larger of the two.
FAST_COOL_FROM_S = 120.0
#: the fast path's shift γ (s); with waits ≥ 4·γ it converges in about 8 to 16 solves
KRYLOV_SHIFT_S = 30.0
#: the fast path stops when its error estimate is below this (°C, 2-norm over the cells)
KRYLOV_TOL_C = 1e-6
#: the largest Krylov basis the fast path builds before falling back to explicit steps
KRYLOV_MAX_BASIS = 64
#: min_wait resolves the minimal wait to this (s)
WAIT_RESOLUTION_S = 1e-3
#: min_wait's first candidate assumes the pass's excess over T_u falls this fast (°C/s):
#: 3 to 70 °C/s in the antenna's plans at 50², 20 typical. It only sets where the search
#: starts, not what it finds.
WAIT_GUESS_RATE_C_S = 20.0
#: the resolution rule: cells per heat-source standard deviation (see :func:`resolved_cells`)
CELLS_PER_SIGMA = 2.5
#: the documented bound on a plan's discretisation error (°C): the peak on the part of a
#: replay at cells half as large may exceed T_u by at most this much
DISCRETISATION_BOUND_C = 2.0
#: ``laserfold plan`` replays a plan on finer cells only when its part comes within this much
#: of T_u (°C): five times the largest error measured at the rule's cells (README) on nets
#: they resolve (:data:`CELLS_ACROSS_FACE`); on the others a plan is always replayed
CHECK_MARGIN_C = 5.0
#: a replay can stand for finer cells only when its cells resolve the net's narrowest face
#: (:func:`narrowest_face_mm`) this many times across. Measured (README, "thermal
#: resolution"): shallow domes whose check grid had 9.7 and 16 cells across their narrowest
#: face moved by under 1 °C from that grid to cells half as large, and a cylinder's at 4.9
#: by 0.3 °C; domes with 4.8 and 3.4 cells across (2039 and 3975 triangles, 0.97 and 0.69 mm
#: faces) rose 16 and 15 °C more, and one with 6.9 fell 7 °C: a check on them proves nothing
CELLS_ACROSS_FACE = 8.0
#: passes (segment, power, speed with their deposit pattern) and waits kept per model
PASS_CACHE = 4096
#: and at most about this many bytes of deposit patterns: a pass's pattern grows with the cube
#: of the refinement (steps x footprint cells), ~60 MB for an antenna fold pass on 0.10 mm
#: cells, so a 4x replay kept by count alone grew past 9 GB
PASS_CACHE_BYTES = 1 << 30
#: fast-path factorisations kept per model (one per link pattern)
FACTOR_CACHE = 8
#: the link patterns completed cuts leave, kept per model up to about this many bytes
RELINK_BUDGET_BYTES = 32 * 2**20
_NO_PATTERN = (np.zeros(1, dtype=np.int64), np.zeros(0, dtype=np.int64), np.zeros(0))
_NO_HISTORY = np.zeros(0)
#: no further masks for the kernel to report maxima over (the planner's calls)
_NO_MASKS = np.zeros((0, 1, 1))
_NO_EXTRA = np.zeros((0, 0))

Point = Sequence[float]
Segment = Sequence[Point]

#: the scrap frame of sheet around a net's bounding box (mm)
MARGIN_MM = 5.0


def resolved_cells(net: Net, material: Material, margin_mm: float = MARGIN_MM) -> int:
    """The resolution rule: cells along the sheet's longer side such that a cell is at most
    ``heat_source_sigma_mm / CELLS_PER_SIGMA`` (0.4 mm for the default 1 mm source).

    Why that size. What the part's peak depends on at a finer scale than the beam's σ is
    where a cut line falls between cells: a completed cut is a line of removed links, so it
    sits up to half a cell from its true place, and the share of a pass's heat that lands on
    the part's side of it (where, the cut being through, it cannot flow away) is off by up to
    ``φ(0)·h/(2σ)`` of the pass; and the footprint's cell average under-reads its peak by
    ``h²/(24σ²)``. The kerf itself (~30 µm) is far below any affordable cell and is not
    modelled: a cut is a line. Measured on the antenna's plans (README, "thermal
    resolution"): 1.27 mm cells (the paper's 50²) under-read the part's peak by 4-6 °C,
    0.63 mm by 4 °C, 0.42-0.40 mm by 1-3 °C against a replay at cells half as large
    (tetrahedron and open-cube at 0.40 mm: 0.2 °C), so σ/2.5 is within
    :data:`DISCRETISATION_BOUND_C` for the small models and not yet for the antenna's default
    plan (+3.0 °C), which the plan's own check reports. The adaptive A* still ranks edges on
    its coarse proxy grid, so planning pays the fine grid only along the chosen path.
    """
    pts = np.array([p for f in net.faces for p in f.polygon], dtype=float)
    size = float((pts.max(axis=0) - pts.min(axis=0)).max()) + 2 * margin_mm
    return max(2, math.ceil(size * CELLS_PER_SIGMA / material.heat_source_sigma_mm - 1e-9))


def face_width_mm(polygon: Sequence[Point]) -> float:
    """A face's width (mm): the least over its edges of the farthest vertex from the edge's
    line, which for a convex face is its least extent across (the calipers' width) and for
    a non-convex one at most its hull's."""
    p = np.asarray(polygon, dtype=float)
    edge = np.roll(p, -1, axis=0) - p
    length = np.hypot(edge[:, 0], edge[:, 1])
    keep = length > 0
    normal = np.stack([-edge[keep, 1], edge[keep, 0]], axis=1) / length[keep, None]
    # distances of every vertex from every edge's line: (edges, vertices)
    reach = np.abs(np.einsum("ek,evk->ev", normal, p[None, :, :] - p[keep][:, None, :]))
    return float(reach.max(axis=1).min())


def narrowest_face_mm(net: Net) -> float:
    """The least :func:`face_width_mm` of the net's faces.

    Why it matters: a cut is placed up to half a cell from its line, which moves a face's
    heat capacity and the share of a pass's heat it takes by a fraction of a cell over the
    face's width, so the error of a plan's peak grows as faces narrow toward the cell size
    and a finer replay is no longer near the limit (:data:`CELLS_ACROSS_FACE`)."""
    return min(face_width_mm(face.polygon) for face in net.faces)


def resolves_faces(face_mm: float, cell_mm: float) -> bool:
    """Cells of ``cell_mm`` span a face ``face_mm`` wide :data:`CELLS_ACROSS_FACE` times."""
    return face_mm / cell_mm >= CELLS_ACROSS_FACE


# --- grid ------------------------------------------------------------------------------------
@dataclass(frozen=True, eq=False)
class ThermalGrid:
    """Square cells over the sheet: ``shape`` (ny, nx), lower-left corner ``origin_mm``.

    ``sheet`` (ny, nx) marks the cells that are sheet; the others are void (no capacity, no
    links, laser energy falling there is lost).
    """

    origin_mm: tuple[float, float]
    cell_mm: float
    shape: tuple[int, int]
    sheet: np.ndarray

    @classmethod
    def for_rect(cls, origin_mm: Point, size_mm: Point, cell_mm: float) -> ThermalGrid:
        """Sheet cells covering the rectangle (rounded up to whole cells)."""
        if not cell_mm > 0 or not all(s > 0 for s in size_mm):
            raise ValueError("a thermal grid needs a positive cell size and rectangle")
        nx = max(1, math.ceil(size_mm[0] / cell_mm - 1e-9))
        ny = max(1, math.ceil(size_mm[1] / cell_mm - 1e-9))
        return cls(
            (float(origin_mm[0]), float(origin_mm[1])),
            float(cell_mm),
            (ny, nx),
            np.ones((ny, nx), dtype=bool),
        )

    @classmethod
    def for_net(cls, net: Net, cells: int = 50, margin_mm: float = MARGIN_MM) -> ThermalGrid:
        """The net's bounding box plus a margin of surrounding sheet (the scrap frame), with
        ``cells`` cells along its longer side and the shorter side centred."""
        if cells < 2:
            raise ValueError("a thermal grid needs at least 2 cells along the sheet")
        pts = np.array([p for f in net.faces for p in f.polygon], dtype=float)
        lo = pts.min(axis=0) - margin_mm
        hi = pts.max(axis=0) + margin_mm
        size = hi - lo
        cell = float(size.max()) / cells
        n = np.maximum(1, np.ceil(size / cell - 1e-9)).astype(int)
        origin = lo - (n * cell - size) / 2
        return cls(
            (float(origin[0]), float(origin[1])),
            cell,
            (int(n[1]), int(n[0])),
            np.ones((int(n[1]), int(n[0])), dtype=bool),
        )

    @classmethod
    def from_spec(cls, spec: ThermalGridSpec) -> ThermalGrid:
        """The all-sheet grid a plan's predictions were made on."""
        ny, nx = spec.shape
        return cls(
            (float(spec.origin_mm[0]), float(spec.origin_mm[1])),
            float(spec.cell_mm),
            (ny, nx),
            np.ones((ny, nx), dtype=bool),
        )

    def spec(self) -> ThermalGridSpec:
        return ThermalGridSpec(origin_mm=self.origin_mm, cell_mm=self.cell_mm, shape=self.shape)

    def cell_centers(self) -> np.ndarray:
        """(ny, nx, 2) centres of the cells (mm)."""
        ny, nx = self.shape
        xs = self.origin_mm[0] + (np.arange(nx) + 0.5) * self.cell_mm
        ys = self.origin_mm[1] + (np.arange(ny) + 0.5) * self.cell_mm
        gx, gy = np.meshgrid(xs, ys)
        return np.stack([gx, gy], axis=-1)


# --- state -----------------------------------------------------------------------------------
@dataclass(frozen=True, eq=False)
class Links:
    """Conductance factors of the links (see :mod:`thermal_kernels` for the layout) and the
    part mask they leave (:mod:`thermal_mask`); shared between states and never modified:
    a cut makes new arrays."""

    wx: np.ndarray
    wy: np.ndarray
    #: (ny + 2, nx + 2) 0 on the part's cells, -inf elsewhere: what the kernels' maxima see
    watch: np.ndarray
    #: whether some sheet is not part (isolated scrap): only then the kernels apply ``watch``
    masked: bool

    @property
    def part(self) -> np.ndarray:
        """(ny, nx) bool: the part mask of this cut pattern."""
        return self.watch[1:-1, 1:-1] == 0


@dataclass(frozen=True, eq=False)
class ThermalState:
    """The sheet at one moment: temperatures, the link pattern, and energy bookkeeping.

    Immutable and cheap to keep (the planner keeps one per search node): a pass or wait
    returns a new state; link arrays are shared until a cut changes them.
    """

    padded: np.ndarray
    links: Links
    #: ids of the completed cuts
    cut: frozenset[int] = frozenset()
    #: model time since the initial state (s)
    time_s: float = 0.0
    #: laser energy absorbed by the sheet and heat lost to the surroundings so far (J)
    deposited_j: float = 0.0
    lost_j: float = 0.0
    #: the part's maximum (°C): over the part mask (:mod:`thermal_mask`), the cells T_u
    #: and T_l protect; the whole sheet for a model without faces
    max_c: float = 0.0

    @property
    def field(self) -> np.ndarray:
        """(ny, nx) temperatures (°C), read-only."""
        view = self.padded[1:-1, 1:-1]
        view.flags.writeable = False
        return view


@dataclass(frozen=True, eq=False)
class ThermalHistory:
    """A command sequence replayed: the part's maximum over time and per command, and the
    maxima of the isolated scrap beside it (:mod:`thermal_mask`)."""

    #: sample times (s) and the part's maximum at each (°C)
    times: np.ndarray
    max_c: np.ndarray
    #: per command: actual start and end (s), part maximum reached during it and at its end
    command_start_s: np.ndarray
    command_end_s: np.ndarray
    command_peak_c: np.ndarray
    command_end_c: np.ndarray
    final: ThermalState
    #: at the sample times: the maximum over all isolated scrap, and over the scrap pieces the
    #: hard limit covers (-inf while there is none)
    scrap_max_c: np.ndarray
    guarded_scrap_max_c: np.ndarray

    @property
    def peak_c(self) -> float:
        """The part's peak, ``peak_part_c``: what T_u bounds."""
        return float(self.max_c.max()) if len(self.max_c) else float("nan")

    @property
    def peak_scrap_c(self) -> float:
        """The hottest isolated scrap (-inf when nothing was isolated)."""
        return float(self.scrap_max_c.max()) if len(self.scrap_max_c) else -math.inf

    @property
    def peak_sheet_c(self) -> float:
        """The hottest cell of the sheet, part or scrap."""
        return max(self.peak_c, self.peak_scrap_c)

    @property
    def peak_guarded_c(self) -> float:
        """The peak over where the hard limit holds: the part and the large scrap pieces."""
        scrap = float(self.guarded_scrap_max_c.max()) if len(self.guarded_scrap_max_c) else -1e300
        return max(self.peak_c, scrap)

    @property
    def duration_s(self) -> float:
        return float(self.times[-1] - self.times[0]) if len(self.times) else 0.0

    @property
    def avg_max_c(self) -> float:
        """Time average of the sheet maximum (trapezoid over the samples)."""
        if self.duration_s <= 0:
            return self.peak_c
        t, m = self.times, self.max_c
        return float(np.sum((m[1:] + m[:-1]) * np.diff(t)) / 2 / self.duration_s)

    def seconds_above(self, threshold_c: float) -> float:
        """Time the sheet maximum spent above ``threshold_c`` (linear between samples)."""
        t, m = self.times, self.max_c
        total = 0.0
        for t0, t1, m0, m1 in zip(t[:-1], t[1:], m[:-1], m[1:], strict=True):
            if m0 > threshold_c and m1 > threshold_c:
                total += t1 - t0
            elif (m0 > threshold_c) != (m1 > threshold_c):
                frac = (max(m0, m1) - threshold_c) / abs(m1 - m0)
                total += frac * (t1 - t0)
        return total


def _first_true(lo: float, hi: float, ok: Callable[[float], bool]) -> float:
    """Bisection to ``WAIT_RESOLUTION_S`` between ``lo`` (not ok) and ``hi`` (ok)."""
    while hi - lo > WAIT_RESOLUTION_S:
        mid = (lo + hi) / 2
        if ok(mid):
            hi = mid
        else:
            lo = mid
    return hi


def _advanced(
    state: ThermalState,
    padded: np.ndarray,
    seconds: float,
    deposited_j: float,
    lost_j: float,
    max_c: float,
) -> ThermalState:
    """``state`` moved on by ``seconds``: new temperatures, same links, energy accounted."""
    return _new_state(
        state,
        padded,
        state.time_s + seconds,
        state.deposited_j + deposited_j,
        state.lost_j + lost_j,
        float(max_c),
    )


def _new_state(
    state: ThermalState,
    padded: np.ndarray,
    time_s: float,
    deposited_j: float,
    lost_j: float,
    max_c: float,
) -> ThermalState:
    """The state ``state`` was stepped to: these temperatures and totals, same links and cuts.

    Built by filling the instance dictionary: a frozen dataclass's ``__init__`` sets each
    field through ``object.__setattr__``, which costs more than the kernel of a small pass,
    and the planner makes hundreds of thousands of states."""
    new = object.__new__(ThermalState)
    fields = new.__dict__
    fields["padded"] = padded
    fields["links"] = state.links
    fields["cut"] = state.cut
    fields["time_s"] = time_s
    fields["deposited_j"] = deposited_j
    fields["lost_j"] = lost_j
    fields["max_c"] = max_c
    return new


class _Scrap(NamedTuple):
    """A cut pattern's masks beside the part: where the hard limit holds, all isolated
    scrap, the scrap the hard limit covers, and the last two in the kernels' ``watch`` form
    ((2, ny + 2, nx + 2); None while nothing is isolated)."""

    guarded: np.ndarray
    scrap: np.ndarray
    guarded_scrap: np.ndarray
    watch: np.ndarray | None


class _Pass(NamedTuple):
    """What a pass needs besides the state, computed once per (segment, power, speed): a
    planner scans the same few hundred segments hundreds of thousands of times."""

    n: int
    dt: float
    duration: float
    #: the kernel's pass arguments: n, r, decay, rad, ptr, index, weight, amount
    args: tuple[Any, ...]


class _Cooling(NamedTuple):
    """The explicit steps of one wait: ``n_full`` whole steps (usually of ``dt_max``), then
    ``n_rem`` (0 or 1) of the remainder."""

    n_full: int
    n_rem: int
    #: the length of the whole steps (s)
    dt_full: float
    #: the kernel's wait arguments: n_full, its r, decay, rad, n_rem, its r, decay, rad
    args: tuple[Any, ...]


# --- model -----------------------------------------------------------------------------------
class ThermalModel:
    """The sheet's heat physics on a grid; states in, states out (see the module docstring)."""

    def __init__(
        self,
        grid: ThermalGrid,
        material: Material,
        *,
        cuts: Mapping[int, Segment] | None = None,
        faces: Sequence[Sequence[Point]] | None = None,
        dtype: type = np.float64,
        radiation: bool = False,
    ) -> None:
        """``faces``: the net's face polygons (mm), which define the part mask
        (:mod:`thermal_mask`): the maxima the model reports, and T_u and T_l, are over the
        part; without faces, over the whole sheet."""
        self.grid = grid
        self.material = material
        self.cuts = dict(cuts or {})
        self.dtype = np.dtype(dtype)
        self.radiation = radiation
        m = material
        delta_m = m.thickness_mm * 1e-3
        rho_c_delta = m.density_kg_m3 * m.specific_heat_j_kgk * delta_m  # J/(m²·K)
        #: diffusivity (mm²/s), convection rate β (1/s), capacity of one cell (J/K)
        self.alpha_mm2_s = m.conductivity_w_mk / (m.density_kg_m3 * m.specific_heat_j_kgk) * 1e6
        self.beta = 2 * m.convection_w_m2k / rho_c_delta
        self.cell_capacity_j_k = rho_c_delta * (grid.cell_mm * 1e-3) ** 2
        self.ambient_c = m.ambient_c
        self._r0 = self.alpha_mm2_s / grid.cell_mm**2
        self._kappa = 2 * m.emissivity * STEFAN_BOLTZMANN / rho_c_delta if radiation else 0.0
        rad_rate = 4 * self._kappa * (RADIATION_CAP_C + k.KELVIN) ** 3
        #: the largest explicit step (s): order-preserving with margin (module docstring)
        self.dt_max = STEP_FRACTION / (4 * self._r0 + rad_rate)
        if not (
            math.exp(-self.beta * self.dt_max) * (1 - 4 * self._r0 * self.dt_max)
            - rad_rate * self.dt_max
            >= 0
        ):
            raise ValueError("thermal step condition cannot be met for these parameters")
        self._sigma = m.heat_source_sigma_mm
        self._spacing = min(self._sigma, grid.cell_mm / 2)
        self.krylov_shift_s = KRYLOV_SHIFT_S
        #: (ny, nx) cells whose centre lies in a face: the seeds of the part mask
        self.face_cells = (
            face_cells(faces, grid.origin_mm, grid.cell_mm, grid.shape)
            if faces
            else np.zeros(grid.shape, dtype=bool)
        )
        self._scrap: dict[int, tuple[weakref.ref[Links], _Scrap]] = {}
        self._base_links = self._links_from_mask(grid.sheet)
        self._cut_index: dict[int, tuple[np.ndarray, np.ndarray]] = {}
        #: (id of a link pattern, cut id) -> the pattern and the one the cut leaves, weakly
        #: completed cuts -> the links they leave (see complete_cut)
        self._relinks: OrderedDict[frozenset[int], Links] = OrderedDict()
        self._passes: dict[Any, _Pass | None] = {}
        self._pass_bytes = 0
        self._coolings: dict[float, _Cooling | None] = {}
        self._factors: OrderedDict[int, tuple[weakref.ref[Links], Any]] = OrderedDict()
        # the last basis, pass and wait, each with the state it started from: held (not
        # weakly referenced) so that identity means the same state; one state each
        self._last_krylov: tuple[ThermalState, _Krylov] | None = None
        self._last_scan: tuple[ThermalState, _Pass, tuple[ThermalState, float]] | None = None
        self._last_cool: tuple[ThermalState, float, ThermalState] | None = None
        self._last_travel: tuple[ThermalState, float, _Pass, Any] | None = None
        self._rises: dict[tuple[int, int], tuple[weakref.ref[Links], _Pass | None, float]] = {}
        #: the kernels' scalars: in the field's dtype so that float32 is stepped in float32,
        #: Python floats for float64 (numba takes them about 0.3 µs faster per call)
        self._scalar: Callable[[float], Any] = (
            float if self.dtype == np.float64 else self.dtype.type
        )
        self._ta = self._scalar(self.ambient_c)
        self._zero = self._scalar(0.0)
        self._no_wait = (0, self._zero, self._zero, self._zero) * 2
        #: a whole step's coefficients
        self._full_coef = self._coef(self.dt_max)
        ny, nx = grid.shape
        #: the other half of every kernel call's ping-pong (its halo stays zero)
        self._scratch = np.zeros((ny + 2, nx + 2), dtype=self.dtype)
        #: the sheet at ambient, which :meth:`_ambient_rise` runs a pass from (never written)
        self._ambient = self.initial_state().padded

    # --- states --------------------------------------------------------------------------
    def initial_state(self) -> ThermalState:
        """The flat, uncut sheet at ambient."""
        ny, nx = self.grid.shape
        padded = np.zeros((ny + 2, nx + 2), dtype=self.dtype)
        padded[1:-1, 1:-1] = self.ambient_c
        return ThermalState(padded, self._base_links, max_c=self.ambient_c)

    def max_c(self, state: ThermalState) -> float:
        """The part's maximum (``peak_part_c`` at this moment)."""
        return state.max_c

    def part_mask(self, state: ThermalState) -> np.ndarray:
        """(ny, nx) bool: the cells T_u and T_l protect in this state (:mod:`thermal_mask`)."""
        return state.links.part

    def guarded_mask(self, state: ThermalState) -> np.ndarray:
        """(ny, nx) bool: the cells the hard limit covers in this state: the part and the
        isolated scrap pieces large enough to matter (:mod:`thermal_mask`)."""
        return self._scrap_of(state.links).guarded

    def _scrap_of(self, links: Links) -> _Scrap:
        """The scrap masks of a cut pattern, kept for the last few (a replay's)."""
        entry = self._scrap.get(id(links))
        if entry is not None and entry[0]() is links:
            return entry[1]
        g = self.grid
        part = links.part
        guarded = guarded_mask(links.wx, links.wy, g.sheet, part, g.cell_mm)
        scrap = g.sheet & ~part
        watch = None
        if scrap.any():
            watch = np.stack([self._watch(scrap), self._watch(guarded & ~part)])
        result = _Scrap(guarded, scrap, guarded & ~part, watch)
        if len(self._scrap) >= FACTOR_CACHE:
            self._scrap.clear()
        self._scrap[id(links)] = (weakref.ref(links), result)
        return result

    def _extra(self, links: Links, step_extra: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The kernel's further masks and rows for ``step_extra`` (steps, 2): the scrap
        maxima when a replay asks for them and there is scrap; otherwise none, and
        ``step_extra`` says -inf (nothing isolated)."""
        if not len(step_extra):
            return _NO_MASKS, _NO_EXTRA
        watch = self._scrap_of(links).watch
        if watch is None:
            step_extra[:] = -np.inf
            return _NO_MASKS, _NO_EXTRA
        return watch, step_extra

    def _watch(self, mask: np.ndarray) -> np.ndarray:
        ny, nx = mask.shape
        watch = np.full((ny + 2, nx + 2), -np.inf, dtype=self.dtype)
        watch[1:-1, 1:-1] = np.where(mask, 0.0, -np.inf)
        return watch

    def with_field(self, state: ThermalState, field_c: np.ndarray) -> ThermalState:
        """``state`` with its temperatures replaced by ``field_c`` (ny, nx); void stays
        ambient. For tests, calibration and a twin re-synchronised to a measurement."""
        padded = np.zeros_like(state.padded)
        padded[1:-1, 1:-1] = np.where(self.grid.sheet, field_c, self.ambient_c)
        return replace(state, padded=padded, max_c=k.masked_max(padded, state.links.watch))

    def stored_j(self, state: ThermalState) -> float:
        """Heat stored in the sheet above ambient (J)."""
        u = state.padded[1:-1, 1:-1].astype(np.float64) - self.ambient_c
        return float(u[self.grid.sheet].sum()) * self.cell_capacity_j_k

    # --- topology ------------------------------------------------------------------------
    def complete_cut(self, state: ThermalState, cut_id: int) -> ThermalState:
        """The cut ``cut_id`` is through: the links it crosses stop conducting, and what it
        isolates from the faces leaves the part mask (and the state's maximum)."""
        if cut_id in state.cut:
            return state
        if cut_id not in self.cuts:
            raise ValueError(f"cut {cut_id} is not one of the model's cuts")
        if cut_id not in self._cut_index:
            self._cut_index[cut_id] = self._crossed_links(self.cuts[cut_id])
        index = self._cut_index[cut_id]
        cut = state.cut | {cut_id}
        # a search completes the same cuts thousands of times (every edge out of every node
        # re-runs its cuts), and the links a set of cuts leaves do not depend on their order:
        # the patterns (with their part masks) of the newest RELINK_BUDGET_BYTES cut sets are
        # kept, for the states whose links are the kept ones of their cut set
        canonical = self._relinks.get(state.cut) is state.links or (
            not state.cut and state.links is self._base_links
        )
        links = self._relinks.get(cut) if canonical and len(index[0]) + len(index[1]) else None
        if links is None:
            links = self._without(state.links, index)
            if canonical:
                self._relinks[cut] = links
                keep = max(RELINK_BUDGET_BYTES // _links_bytes(links), 2)
                while len(self._relinks) > keep:
                    self._relinks.popitem(last=False)
        else:
            self._relinks.move_to_end(cut)
        return self._with_links(state, links, cut)

    def disconnect(self, state: ThermalState, segment: Segment) -> ThermalState:
        """The links an arbitrary segment crosses stop conducting (the simulated world)."""
        links = self._without(state.links, self._crossed_links(segment))
        return self._with_links(state, links, state.cut)

    def _with_links(self, state: ThermalState, links: Links, cut: frozenset[int]) -> ThermalState:
        if links is state.links:
            return replace(state, cut=cut)
        max_c = k.masked_max(state.padded, links.watch)
        return replace(state, links=links, cut=cut, max_c=max_c)

    # --- passes ----------------------------------------------------------------------------
    def scan(
        self, state: ThermalState, segment: Segment, power_w: float, speed_mm_s: float
    ) -> tuple[ThermalState, float]:
        """One pass of the beam along ``segment``: the state after it and the sheet maximum
        reached during it (its start included).

        The last pass is remembered: a planner asks :meth:`min_wait` and then scans the same
        pass from the same state, which is then free.
        """
        p = self._pass(segment, power_w, speed_mm_s)
        if p is None:
            return state, state.max_c
        last = self._last_scan
        if last is not None and last[0] is state and last[1] is p:
            return last[2]
        result = self._run_pass(state, p, _NO_HISTORY)
        self._last_scan = (state, p, result)
        return result

    def _run_pass(
        self,
        state: ThermalState,
        p: _Pass,
        step_max: np.ndarray,
        step_extra: np.ndarray = _NO_EXTRA,
    ) -> tuple[ThermalState, float]:
        """The pass; ``step_max`` (steps,) and ``step_extra`` (steps, 2), when not empty,
        receive the part's maximum and the scrap maxima (:meth:`_scrap_of`) per step."""
        out = np.empty_like(state.padded)
        links = state.links
        extra, step_extra = self._extra(links, step_extra)
        _, _, deposited, loss, last_max, peak = k.run_pass(
            state.padded, out, self._scratch, step_max, links.wx, links.wy, links.watch, links.masked,
            extra, step_extra, self._ta, *self._no_wait, *p.args,
        )  # fmt: skip
        c = self.cell_capacity_j_k
        new = _advanced(state, out, p.duration, deposited * c, loss * c, last_max)
        return new, max(state.max_c, peak)

    def travel_scan(
        self,
        state: ThermalState,
        travel_s: float,
        segment: Segment,
        power_w: float,
        speed_mm_s: float,
    ) -> tuple[ThermalState, float]:
        """``scan(cool(state, travel_s), segment, power_w, speed_mm_s)`` in one kernel call:
        the travel move before a pass and the pass, the same explicit steps as the two calls
        (a travel long enough for the fast path takes it, as :meth:`cool` does)."""
        result = self.travel_try(state, travel_s, segment, power_w, speed_mm_s, math.inf)
        assert result is not None  # nothing exceeds inf
        return result

    def travel_try(
        self,
        state: ThermalState,
        travel_s: float,
        segment: Segment,
        power_w: float,
        speed_mm_s: float,
        limit_c: float,
    ) -> tuple[ThermalState, float] | None:
        """:meth:`travel_scan` when its peak stays at or below ``limit_c``, else None; the
        kernel stops such a pass at its first step above ``limit_c`` (a planner drops the
        try whatever the rest of the pass does; antenna A* at 200²: the infeasible tries
        were 45 % of the pass steps tried and broke ``T_u`` about halfway)."""
        try:  # the planner's hot path: both remembered
            p = self._passes[(segment, power_w, speed_mm_s)]
            cooling = self._coolings[travel_s]
        except (KeyError, TypeError):
            p = self._pass(segment, power_w, speed_mm_s)
            cooling = self._cooling(travel_s)
        if p is None or cooling is None:
            result = self.scan(self.cool(state, travel_s), segment, power_w, speed_mm_s)
            return None if result[1] > limit_c else result
        last = self._last_travel
        if last is not None and last[0] is state and last[2] is p and last[1] == travel_s:
            result = last[3]
            return None if result[1] > limit_c else result
        result = self._travel_pass(state, travel_s, cooling, p, limit_c)
        if result is None:
            return None
        self._last_travel = (state, travel_s, p, result)
        return None if result[1] > limit_c else result

    def _travel_pass(
        self,
        state: ThermalState,
        travel_s: float,
        cooling: _Cooling,
        p: _Pass,
        limit_c: float = math.inf,
    ) -> tuple[ThermalState, float] | None:
        """:meth:`travel_scan`'s kernel call, for a wait of at least one step; None when
        the pass was stopped above ``limit_c`` (:meth:`travel_try`)."""
        out = np.empty_like(state.padded)
        links = state.links
        cool_loss, cool_max, deposited, loss, last_max, peak = k.run_pass(
            state.padded, out, self._scratch, _NO_HISTORY, links.wx, links.wy, links.watch, links.masked,
            _NO_MASKS, _NO_EXTRA, self._ta, *cooling.args, *p.args, limit_c,
        )  # fmt: skip
        if peak > limit_c:
            return None
        c = self.cell_capacity_j_k
        # as _advanced, summed in the order of the two calls: the same bookkeeping to the bit
        new = _new_state(
            state,
            out,
            state.time_s + travel_s + p.duration,
            state.deposited_j + 0.0 + deposited * c,
            state.lost_j + cool_loss * c + loss * c,
            last_max,
        )
        return new, cool_max if cool_max > peak else peak

    # --- for compiled callers (tour_kernels) ------------------------------------------------
    def step_constants(self) -> tuple[Any, ...] | None:
        """What a compiled caller of ``run_pass`` needs to step a travel and a pass exactly as
        :meth:`travel_scan` does: ``(scratch, ta, dt_max, r_full, decay_full, rad_full, r0,
        beta, kappa, fast_from_s, radiation, capacity)``; None for a float32 model (the
        compiled callers sum in float64)."""
        if self.dtype != np.float64:
            return None
        return (
            self._scratch, self._ta, self.dt_max, *self._full_coef, self._r0, self.beta,
            self._kappa, FAST_COOL_FROM_S, self.radiation, self.cell_capacity_j_k,
        )  # fmt: skip

    def pass_arguments(
        self, segment: Segment, power_w: float, speed_mm_s: float
    ) -> tuple[Any, ...] | None:
        """A pass's ``run_pass`` arguments ``(n, r, decay, rad, ptr, index, weight, amount)``
        and its duration; None for a pass of no length."""
        p = self._pass(segment, power_w, speed_mm_s)
        return None if p is None else (*p.args, p.duration)

    def wait_constants(self) -> tuple[np.ndarray, float, float]:
        """What a compiled caller of ``min_wait_steps`` needs besides :meth:`step_constants`
        to search as :meth:`min_wait` does: the sheet at ambient that :meth:`_ambient_rise`
        runs its pass from, the wait's resolution and the first guess's cooling rate."""
        return self._ambient, WAIT_RESOLUTION_S, WAIT_GUESS_RATE_C_S

    #: the state a compiled caller stepped a state to, with the bookkeeping it summed
    state_from = staticmethod(_new_state)

    def pass_seconds(self, segment: Segment, speed_mm_s: float) -> float:
        """How long a pass along ``segment`` lasts at ``speed_mm_s``."""
        (x0, y0), (x1, y1) = segment
        return math.hypot(x1 - x0, y1 - y0) / speed_mm_s

    def _pass(self, segment: Segment, power_w: float, speed_mm_s: float) -> _Pass | None:
        """The pass's steps and deposit pattern (None for a pass of no length), cached."""
        key: Any = (segment, power_w, speed_mm_s)
        try:
            return self._passes[key]
        except KeyError:
            pass
        except TypeError:  # a segment of lists or arrays: key by its numbers
            (ax, ay), (bx, by) = segment
            key = (float(ax), float(ay), float(bx), float(by), power_w, speed_mm_s)
            if key in self._passes:
                return self._passes[key]
        if not (speed_mm_s > 0 and power_w >= 0):
            raise ValueError("a pass needs a positive speed and a non-negative power")
        (ax, ay), (bx, by) = segment
        ax, ay, bx, by = float(ax), float(ay), float(bx), float(by)
        length = math.hypot(bx - ax, by - ay)
        duration = length / speed_mm_s
        p, size = None, 0
        if duration > 0:
            # the beam moves at most two footprints per step so the maximum is sampled finely
            per_step = 2 * max(self.grid.cell_mm, self._sigma)
            n = max(math.ceil(duration / self.dt_max), math.ceil(length / per_step), 1)
            dt = duration / n
            g = self.grid
            ptr, index, weight = k.deposit_pattern(
                g.sheet, g.origin_mm[0], g.origin_mm[1], g.cell_mm, self._sigma,
                ax, ay, bx, by, n, self._spacing,
            )  # fmt: skip
            amount = self.material.absorptivity * power_w * dt / self.cell_capacity_j_k
            p = _Pass(n, dt, duration, (n, *self._coef(dt), ptr, index, weight, amount))
            size = ptr.nbytes + index.nbytes + weight.nbytes
        if len(self._passes) >= PASS_CACHE or self._pass_bytes + size > PASS_CACHE_BYTES:
            self._passes.clear()
            self._pass_bytes = 0
        self._passes[key] = p
        self._pass_bytes += size
        return p

    def _scan_history(
        self,
        state: ThermalState,
        segment: Segment,
        power_w: float,
        speed_mm_s: float,
        scrap: bool = True,
    ) -> tuple[ThermalState, float, float, np.ndarray]:
        """:meth:`scan` plus the step length and, after each step, the part's maximum and
        the two scrap maxima of :meth:`_scrap_of` ((steps, 3), a replay; -inf without
        ``scrap``, which saves two thirds of a fine replay's time)."""
        p = self._pass(segment, power_w, speed_mm_s)
        if p is None:
            return state, state.max_c, 0.0, np.zeros((0, 3))
        maxima = np.full((p.n, 3), -np.inf)
        step_max, step_extra = np.empty(p.n), np.empty((p.n if scrap else 0, 2))
        new, peak = self._run_pass(state, p, step_max, step_extra)
        maxima[:, 0] = step_max
        if scrap:
            maxima[:, 1:] = step_extra
        return new, peak, p.dt, maxima

    # --- waits ---------------------------------------------------------------------------
    def cool(self, state: ThermalState, seconds: float) -> ThermalState:
        """The sheet after ``seconds`` without the laser (bounded work for any wait).

        The last wait is remembered, like the last pass: asking twice for the same wait from
        the same state (a planner's look-ahead, then its step) returns the same state, so the
        pass from it is remembered too.
        """
        if not seconds > 0:
            return state
        last = self._last_cool
        if last is not None and last[0] is state and last[1] == seconds:
            return last[2]
        cooling = self._cooling(seconds)
        if cooling is None:
            result = self._cool(state, seconds, scrap=False)[0]
        else:
            result = self._cool_steps(state, seconds, cooling, _NO_HISTORY)
        self._last_cool = (state, seconds, result)
        return result

    def _cooling(self, seconds: float) -> _Cooling | None:
        """The explicit steps of a wait, or None when it takes the fast path (or is no wait);
        cached (the planner's travel moves repeat)."""
        try:
            return self._coolings[seconds]
        except KeyError:
            pass
        cooling = None
        if seconds > 0 and self._stepped(seconds):
            cooling = self._explicit(seconds)
        if len(self._coolings) >= PASS_CACHE:
            self._coolings.clear()
        self._coolings[seconds] = cooling
        return cooling

    def _stepped(self, seconds: float) -> bool:
        """Whether a wait of ``seconds`` is stepped explicitly rather than on the fast path
        (radiation is not linear; short waits are cheaper stepped): the one rule for
        :meth:`cool`, :meth:`travel_scan` and :meth:`min_wait`'s candidates."""
        return self.radiation or seconds < FAST_COOL_FROM_S

    def _explicit(self, seconds: float) -> _Cooling:
        whole, rest = self._split(seconds)
        return self._steps(whole, self.dt_max, rest)

    def _split(self, seconds: float) -> tuple[int, float]:
        """An explicit wait as whole steps of ``dt_max`` and the remainder (s, ``≤ dt_max``).

        Whole steps first, so that a longer wait continues a shorter one exactly
        (:meth:`min_wait` cools once along its candidates) and the sheet after a wait does
        not jump where the step count grows, as it would with equal steps."""
        whole = math.floor(seconds / self.dt_max)
        rest = seconds - whole * self.dt_max
        if rest < 0:
            whole, rest = whole - 1, rest + self.dt_max
        return whole, rest

    def _steps(self, n_full: int, dt_full: float, rest: float) -> _Cooling:
        """``n_full`` steps of ``dt_full``, then one of ``rest`` if it is positive."""
        n_rem = 1 if rest > 0 else 0
        rest_coef = self._coef(rest) if n_rem else (self._zero,) * 3
        full_coef = self._full_coef if dt_full == self.dt_max else self._coef(dt_full)
        args = (n_full, *full_coef, n_rem, *rest_coef)
        return _Cooling(n_full, n_rem, dt_full, args)

    def _coef(self, dt: float) -> tuple[Any, Any, Any]:
        """The step's coefficients (r, convection decay, radiation) in the kernels' type."""
        d = self._scalar
        return d(self._r0 * dt), d(math.exp(-self.beta * dt)), d(self._kappa * dt)

    def _cool_steps(
        self,
        state: ThermalState,
        seconds: float,
        cooling: _Cooling,
        step_max: np.ndarray,
        step_extra: np.ndarray = _NO_EXTRA,
    ) -> ThermalState:
        out = np.empty_like(state.padded)
        links = state.links
        extra, step_extra = self._extra(links, step_extra)
        loss, last_max, _, _, _, _ = k.run_pass(
            state.padded, out, self._scratch, step_max, links.wx, links.wy, links.watch, links.masked,
            extra, step_extra, self._ta, *cooling.args,
            0, self._zero, self._zero, self._zero, *_NO_PATTERN, 0.0,
        )  # fmt: skip
        return _advanced(state, out, seconds, 0.0, loss * self.cell_capacity_j_k, last_max)

    def _whole_steps(self, state: ThermalState, n: int) -> ThermalState:
        """``n`` steps of ``dt_max`` without the laser (the start of a longer wait)."""
        return self._cool_steps(
            state, n * self.dt_max, self._steps(n, self.dt_max, 0.0), _NO_HISTORY
        )

    def _cool(
        self, state: ThermalState, seconds: float, samples: int = 0, scrap: bool = True
    ) -> tuple[ThermalState, np.ndarray, np.ndarray]:
        """:meth:`cool`, plus at relative times (explicit path: after every step; fast path:
        at ``samples`` evenly spaced times and the end) the part's maximum and the two scrap
        maxima of :meth:`_scrap_of` ((times, 3); -inf without ``scrap``)."""
        if not seconds > 0:
            return state, np.zeros(0), np.zeros((0, 3))
        cooling = self._cooling(seconds)
        if cooling is None:
            krylov = self._krylov(state)
            field_t = krylov.at(seconds)
            if field_t is not None:
                times = seconds * np.arange(1, samples + 2) / (samples + 1)
                none = np.zeros(self.grid.shape, dtype=bool)
                pieces = self._scrap_of(state.links) if scrap else None
                masks = [
                    state.links.part,
                    pieces.scrap if pieces else none,
                    pieces.guarded_scrap if pieces else none,
                ]
                fields = [krylov.at(t) for t in times[:-1]] + [field_t]
                maxima = np.array([[_masked(f, m) for m in masks] for f in fields if f is not None])
                if len(maxima) < len(times):  # a sample the basis could not reach
                    return self._cool_recorded(state, seconds, self._explicit(seconds), scrap)
                decay = math.exp(-self.beta * seconds)
                padded = np.zeros_like(state.padded)
                padded[1:-1, 1:-1] = field_t
                lost = krylov.sum_u0 * (1 - decay) * self.cell_capacity_j_k
                new = _advanced(state, padded, seconds, 0.0, lost, maxima[-1, 0])
                return new, times, maxima
            cooling = self._explicit(seconds)
        return self._cool_recorded(state, seconds, cooling, scrap)

    def _cool_recorded(
        self, state: ThermalState, seconds: float, cooling: _Cooling, scrap: bool = True
    ) -> tuple[ThermalState, np.ndarray, np.ndarray]:
        """The wait's steps with the maxima after each ((steps, 3), as :meth:`_cool`) and
        when they were reached."""
        n = cooling.n_full + cooling.n_rem
        maxima = np.full((n, 3), -np.inf)
        step_max, step_extra = np.empty(n), np.empty((n if scrap else 0, 2))
        new = self._cool_steps(state, seconds, cooling, step_max, step_extra)
        maxima[:, 0] = step_max
        if scrap:
            maxima[:, 1:] = step_extra
        times = cooling.dt_full * np.arange(1, cooling.n_full + 1)
        if cooling.n_rem:
            times = np.append(times, seconds)
        return new, times, maxima

    def _cool_explicit(
        self, state: ThermalState, seconds: float, n: int
    ) -> tuple[ThermalState, np.ndarray, np.ndarray]:
        """``seconds`` of cooling in ``n`` equal explicit steps, with the maximum after each
        (a finer reference than the model's own steps)."""
        return self._cool_recorded(state, seconds, self._steps(n, seconds / n, 0.0))

    def _krylov(self, state: ThermalState) -> _Krylov:
        """The fast-path basis of ``state``, kept for the last state only: the bisections of
        the waits ask for many times from one state, and a basis per kept state would cost
        megabytes per planner node."""
        if self._last_krylov is not None:
            kept, kry = self._last_krylov
            if kept is state:
                return kry
        kry = _Krylov(self, state)
        self._last_krylov = (state, kry)
        return kry

    def _shift_invert(self, links: Links) -> Callable[[np.ndarray], np.ndarray]:
        """``v ↦ (I + γ·D)⁻¹ v`` for a link pattern, factorised once; the last
        ``FACTOR_CACHE`` patterns are kept (a planner visits many, few need long waits)."""
        key = id(links)
        entry = self._factors.get(key)
        if entry is not None and entry[0]() is links:
            self._factors.move_to_end(key)
            return entry[1]
        import scipy.sparse as sp
        from scipy.sparse.linalg import factorized

        D = conduction_matrix(links, self._r0)
        solve = factorized(sp.identity(D.shape[0], format="csc") + self.krylov_shift_s * D)
        self._factors[key] = (weakref.ref(links), solve)
        while len(self._factors) > FACTOR_CACHE:
            self._factors.popitem(last=False)
        return solve

    def min_wait(
        self,
        state: ThermalState,
        segment: Segment,
        power_w: float,
        speed_mm_s: float,
        t_upper_c: float,
        kernel: bool = True,
        beaten_s: float = math.inf,
        offset_s: float = 0.0,
        first: tuple[ThermalState, float] | None = None,
    ) -> float:
        """The shortest wait before the pass such that the pass keeps the sheet maximum at or
        below ``t_upper_c`` (resolved to ``WAIT_RESOLUTION_S``); ``inf`` when even a sheet
        at ambient would exceed it.

        A caller that only wants a wait ``w`` with ``w + offset_s < beaten_s`` (a planner
        comparing it, travel included, with the best lane so far) gets ``inf`` as soon as an
        infeasible candidate ``lo`` has ``lo + offset_s >= beaten_s``: the search returns a
        wait above ``lo``, which rounds to a sum no smaller, so the rest of the search cannot
        change the caller's choice and is not run (antenna A* at 200²: 12.4 -> 11.6 s CPU).
        Such an answer is not remembered for :meth:`travel_scan`. ``first``: the search's
        first candidate, ``travel_scan(state, 0.0, …)``, when the caller has run it.

        Before a first candidate the caller could not use (a lane guessed to need a longer
        wait than would beat the best lane's), the search tries the shortest wait that
        already loses (:func:`wait_kernels.losing_from`) and gives up when the pass is still
        too hot after it. The first candidate would have cooled the sheet for the whole guess
        to learn the same: at 200² most of the waits' cooling went there (1007-triangle dome:
        395,000 cooling steps in 3,915 wait searches -> 109,000, the plan 58.9 -> 46.4 s),
        and the plans of every benchmark model are the same (command hashes). A longer wait
        can only lose, so a search that now gives up returns what its caller would have
        discarded, except where the excess rises again with the wait (a shorter wait safe,
        the losing one not): then the lane is passed over for the one the caller has.

        Waiting is not always monotone (heat from an earlier pass can spread towards this
        segment), so the wait is the first feasible one on an increasing sequence of
        candidates, refined against the infeasible candidate before it. The candidates follow
        the pass's excess over ``t_upper_c``, which falls almost linearly with the wait:
        the first from a typical cooling rate (``WAIT_GUESS_RATE_C_S``), each next where the
        secant through the last two predicts zero (slightly beyond, at most twice as far),
        never past the proven-feasible bound without trying it; the refinement is regula
        falsi (:meth:`_falsi`). About six passes in all where the bisection on a grid from
        the bound needed twelve. The bound: the pass from ambient peaks at ``Ta + S``; the
        rest of the field decays at least like ``exp(-β·t)`` in the maximum norm (conduction
        never raises a maximum), so any wait with ``exp(-β·w)·(max - Ta) ≤ T_u - Ta - S``
        is feasible.

        Every candidate is ``travel_scan(state, wait, …)``, the same steps to the bit, but
        the whole steps of the waits (:meth:`_split`) are run once: each candidate continues
        the longest cooled state not past it and adds its remainder step and the pass, so the
        cooling costs one wait instead of one per candidate (most of the work at 200², where
        a 0.3 s wait is 60 steps and a pass 37). The pass after the returned wait is
        remembered: asking :meth:`travel_scan` for it next costs nothing.

        After the first candidate the search runs in one numba call
        (:func:`wait_kernels.min_wait_steps`, the same steps and rounding); ``kernel`` False
        runs it here in Python, the kernel's reference, which also takes the candidates the
        kernel leaves to it.
        """
        p = self._pass(segment, power_w, speed_mm_s)
        tried: dict[float, tuple[ThermalState, float]] = {}
        cooled = {0: state}  # the state after so many whole steps of dt_max

        def excess(wait: float) -> float:
            whole, rest = self._split(wait)
            if p is None or rest <= 0 or not self._stepped(wait):
                tried[wait] = self.travel_scan(state, wait, segment, power_w, speed_mm_s)
            else:
                start = max(n for n in cooled if n <= whole)
                if start < whole:
                    cooled[whole] = self._whole_steps(cooled[start], whole - start)
                # the remainder's steps are not kept: each candidate has its own
                remainder = self._steps(0, self.dt_max, rest)
                scanned = self._travel_pass(cooled[whole], rest, remainder, p)
                assert scanned is not None  # no limit: never stopped
                tried[wait] = scanned
            return tried[wait][1] - t_upper_c

        if first is None:
            f_lo = excess(0.0)
        else:
            tried[0.0] = first
            f_lo = first[1] - t_upper_c
        if f_lo <= 0:
            return 0.0
        room = t_upper_c - self.ambient_c - self._ambient_rise(state.links, p)
        if room <= 0:
            return math.inf
        res = WAIT_RESOLUTION_S
        bound = math.inf
        if self.beta > 0:
            excess_c = state.max_c - self.ambient_c
            bound = max(math.log(max(excess_c, room) / room) / self.beta, res)
        lo, hi = 0.0, min(max(f_lo / WAIT_GUESS_RATE_C_S, res), bound)
        if lo + offset_s >= beaten_s:
            return math.inf
        if kernel and p is not None and self.dtype == np.float64:
            found = self._min_wait_kernel(state, p, t_upper_c, f_lo, hi, bound, beaten_s, offset_s)
            if found is not None:
                return found
        losing = wk.losing_from(beaten_s, offset_s)
        if losing < hi and excess(losing) > 0:
            return math.inf
        for _ in range(64):  # the bound holds in exact arithmetic; guard against rounding
            f_hi = excess(hi)
            if f_hi <= 0:
                break
            step = 2 * hi
            if f_hi < f_lo:
                step = min(step, hi + 1.1 * (hi - lo) * f_hi / (f_lo - f_hi))
            lo, f_lo = hi, f_hi
            if lo + offset_s >= beaten_s:
                return math.inf
            hi = max(step, hi + res) if hi >= bound else min(max(step, hi + res), bound)
        else:
            return math.inf
        hi = self._falsi(excess, lo, f_lo, hi, f_hi, beaten_s, offset_s)
        if math.isinf(hi):
            return hi
        if p is not None:
            self._last_travel = (state, hi, p, tried[hi])
        return hi

    def _min_wait_kernel(
        self,
        state: ThermalState,
        p: _Pass,
        t_upper_c: float,
        f_lo: float,
        hi: float,
        bound: float,
        beaten_s: float,
        offset_s: float,
    ) -> float | None:
        """:meth:`min_wait` from its first candidate ``hi`` on, in one kernel call; None when
        a candidate needs the Python search (the fast path, or no remainder step)."""
        links = state.links
        status, wait, padded, time_s, deposited_j, lost_j, max_c, peak = wk.min_wait_steps(
            state.padded, self._scratch, links.wx, links.wy, links.watch, links.masked,
            self._ta, state.time_s, state.deposited_j, state.lost_j, self.cell_capacity_j_k,
            self.dt_max, *self._full_coef, self._r0, self.beta, self._kappa,
            FAST_COOL_FROM_S, self.radiation, *p.args, p.duration,
            t_upper_c, f_lo, hi, bound, WAIT_RESOLUTION_S, beaten_s, offset_s,
        )  # fmt: skip
        if status == wk.FALLBACK:
            return None
        if status != wk.FOUND:
            return math.inf
        new = _new_state(state, padded, time_s, deposited_j, lost_j, max_c)
        self._last_travel = (state, wait, p, (new, peak))
        return wait

    @staticmethod
    def _falsi(
        f: Callable[[float], float],
        lo: float,
        f_lo: float,
        hi: float,
        f_hi: float,
        beaten_s: float = math.inf,
        offset_s: float = 0.0,
    ) -> float:
        """Regula falsi (Illinois) on ``f`` between ``lo`` (``f > 0``) and ``hi`` (``f ≤ 0``)
        to ``WAIT_RESOLUTION_S``: every point at least half a resolution inside the bracket,
        so that it shrinks to the resolution in a few steps once near the root. Returns the
        feasible end; ``inf`` once ``lo + offset_s >= beaten_s`` (:meth:`min_wait`)."""
        res = WAIT_RESOLUTION_S
        kept = 0  # which end the last step kept: -1 lo, 1 hi
        while hi - lo > res:
            x = lo + (hi - lo) * f_lo / (f_lo - f_hi)
            x = min(max(x, lo + res / 2), hi - res / 2)
            f_x = f(x)
            if f_x <= 0:
                hi, f_hi = x, f_x
                if kept == -1:
                    f_lo /= 2
                kept = -1
            else:
                lo, f_lo = x, f_x
                if lo + offset_s >= beaten_s:
                    return math.inf
                if kept == 1:
                    f_hi /= 2
                kept = 1
        return hi

    def _ambient_rise(self, links: Links, p: _Pass | None) -> float:
        """How far the pass takes a sheet at ambient with these links above ambient: what no
        wait can remove. Cached per link pattern and pass (the planner repeats both)."""
        key = (id(links), id(p))
        entry = self._rises.get(key)
        if entry is not None and entry[0]() is links and entry[1] is p:
            return entry[2]
        ambient = ThermalState(self._ambient, links, max_c=self.ambient_c)
        _, peak = self._run_pass(ambient, p, _NO_HISTORY) if p else (ambient, 0.0)
        rise = max(peak - self.ambient_c, 0.0)
        if len(self._rises) >= PASS_CACHE:
            self._rises.clear()
        # the links weakly: a search makes thousands of link patterns, 0.6 MB each at 200²
        self._rises[key] = (weakref.ref(links), p, rise)
        return rise

    def paper_wait(
        self,
        state: ThermalState,
        segment: Segment,
        power_w: float,
        speed_mm_s: float,
        t_upper_c: float,
        t_lower_c: float,
    ) -> float:
        """The paper's hysteresis rule as a wait before the pass: if the pass would take the
        sheet above ``t_upper_c``, pause until the sheet maximum is down to ``t_lower_c``.

        Unlike :meth:`min_wait` it does not promise the pass then stays below ``t_upper_c``
        (a pass that adds more than ``T_u - T_l`` still overshoots), and it usually waits
        longer than needed: the paper's behaviour, kept as the baseline to compare with.
        """
        if self.scan(state, segment, power_w, speed_mm_s)[1] <= t_upper_c:
            return 0.0
        if state.max_c <= t_lower_c:
            return 0.0
        if t_lower_c <= self.ambient_c:
            return math.inf
        # with the field at or above ambient the cooling maximum never rises: bisect
        hi = 1.0
        while self.cool(state, hi).max_c > t_lower_c:
            hi *= 2
            if hi > 1e6:
                return math.inf
        return _first_true(0.0, hi, lambda w: self.cool(state, w).max_c <= t_lower_c)

    # --- links ---------------------------------------------------------------------------
    def _links_from_mask(self, sheet: np.ndarray) -> Links:
        ny, nx = sheet.shape
        wx = np.zeros((ny, nx + 1), dtype=self.dtype)
        wy = np.zeros((ny + 1, nx), dtype=self.dtype)
        wx[:, 1:-1] = sheet[:, 1:] & sheet[:, :-1]
        wy[1:-1, :] = sheet[1:, :] & sheet[:-1, :]
        return self._linked(wx, wy)

    def _linked(self, wx: np.ndarray, wy: np.ndarray) -> Links:
        """The links with the part mask they leave (without faces: the whole sheet), in one
        kernel call (:func:`thermal_kernels.part_watch`, whose reference is
        :func:`thermal_mask.part_mask`)."""
        ny, nx = self.grid.shape
        watch = np.empty((ny + 2, nx + 2), dtype=self.dtype)
        masked = k.part_watch(wx, wy, self.grid.sheet, self.face_cells, watch)
        return Links(wx, wy, watch, masked)

    def _crossed_links(self, segment: Segment) -> tuple[np.ndarray, np.ndarray]:
        """Flat indices into ``wx`` and ``wy`` of the links ``segment`` crosses.

        A link (between two cell centres) is crossed when its ends lie on different sides of
        the segment's line (a centre exactly on the line counts as the left side, so a cut
        along a row of centres still separates) and it meets the line within the segment
        (with a tolerance so that cuts meeting at a vertex leave no gap).
        """
        g = self.grid
        (ax, ay), (bx, by) = segment
        ux, uy = bx - ax, by - ay
        length2 = ux * ux + uy * uy
        ny, nx = g.shape
        if length2 <= tol.merge_mm**2:
            return np.zeros(0, dtype=np.intp), np.zeros(0, dtype=np.intp)
        c = g.cell_mm
        ox, oy = g.origin_mm
        slack = tol.merge_mm / math.sqrt(length2)
        # cells whose centres are within one cell of the segment's bounding box
        j0 = max(int(math.floor((min(ax, bx) - ox) / c)) - 1, 0)
        j1 = min(int(math.floor((max(ax, bx) - ox) / c)) + 2, nx)
        i0 = max(int(math.floor((min(ay, by) - oy) / c)) - 1, 0)
        i1 = min(int(math.floor((max(ay, by) - oy) / c)) + 2, ny)
        if j0 >= j1 or i0 >= i1:
            return np.zeros(0, dtype=np.intp), np.zeros(0, dtype=np.intp)
        ii, jj = np.mgrid[i0:i1, j0:j1]
        px = ox + (jj + 0.5) * c
        py = oy + (ii + 0.5) * c
        side = ux * (py - ay) - uy * (px - ax)  # > 0 left of a→b
        left = side >= 0

        def crossing(d1: np.ndarray, d2: np.ndarray, x1, y1, x2, y2) -> np.ndarray:  # noqa: ANN001
            tau = d1 / np.where(d1 == d2, 1.0, d1 - d2)
            qx = x1 + tau * (x2 - x1)
            qy = y1 + tau * (y2 - y1)
            s = ((qx - ax) * ux + (qy - ay) * uy) / length2
            return (s >= -slack) & (s <= 1 + slack)

        # horizontal links: (i, j) – (i, j + 1) inside the window is wx[i, j + 1]
        hx = (left[:, :-1] != left[:, 1:]) & crossing(
            side[:, :-1], side[:, 1:], px[:, :-1], py[:, :-1], px[:, 1:], py[:, 1:]
        )
        hi_, hj = np.nonzero(hx)
        ix = np.ravel_multi_index((hi_ + i0, hj + j0 + 1), (ny, nx + 1))
        vy = (left[:-1, :] != left[1:, :]) & crossing(
            side[:-1, :], side[1:, :], px[:-1, :], py[:-1, :], px[1:, :], py[1:, :]
        )
        vi, vj = np.nonzero(vy)
        iy = np.ravel_multi_index((vi + i0 + 1, vj + j0), (ny + 1, nx))
        return ix, iy

    def _without(self, links: Links, index: tuple[np.ndarray, np.ndarray]) -> Links:
        ix, iy = index
        if len(ix) == 0 and len(iy) == 0:
            return links
        wx = links.wx.copy()
        wy = links.wy.copy()
        wx.ravel()[ix] = 0
        wy.ravel()[iy] = 0
        return self._linked(wx, wy)


def _links_bytes(links: Links) -> int:
    return links.wx.nbytes + links.wy.nbytes + links.watch.nbytes


def _masked(field: np.ndarray, mask: np.ndarray) -> float:
    """The maximum of ``field`` (ny, nx) over ``mask``; -inf over an empty mask."""
    return float(field[mask].max()) if mask.any() else -math.inf


def conduction_matrix(links: Links, r0: float) -> Any:
    """The conduction operator ``D`` (1/s) of a link pattern as a sparse matrix over the
    (ny·nx) cells: ``(D u)_p = r0·Σ_links w·(u_p - u_q)``; symmetric, positive
    semi-definite, zero on a field that is constant on each connected piece of sheet."""
    import scipy.sparse as sp

    ny, nx = links.wy.shape[0] - 1, links.wx.shape[1] - 1
    idx = np.arange(ny * nx).reshape(ny, nx)
    wx = links.wx[:, 1:-1].astype(np.float64) * r0
    wy = links.wy[1:-1, :].astype(np.float64) * r0
    p = np.concatenate([idx[:, :-1].ravel(), idx[:-1, :].ravel()])
    q = np.concatenate([idx[:, 1:].ravel(), idx[1:, :].ravel()])
    w = np.concatenate([wx.ravel(), wy.ravel()])
    keep = w > 0
    p, q, w = p[keep], q[keep], w[keep]
    diag = np.bincount(p, w, ny * nx) + np.bincount(q, w, ny * nx)
    rows = np.concatenate([p, q, np.arange(ny * nx)])
    cols = np.concatenate([q, p, np.arange(ny * nx)])
    vals = np.concatenate([-w, -w, diag])
    return sp.csc_matrix((vals, (rows, cols)), shape=(ny * nx, ny * nx))


class _Krylov:
    """``exp(-t·D)·u0`` for one state and any ``t``: rational (shift-and-invert) Krylov.

    The basis is built from ``(I + γ·D)⁻¹`` (one sparse factorisation per link pattern,
    shared by every state with that pattern), which maps the slow modes that survive a long
    wait close to 1 and squeezes the fast ones towards 0; the number of solves needed is then
    independent of the grid and of the wait (van den Eshof and Hochbruck 2006), so a long
    wait costs a fixed amount of work. The basis is kept, so further waits from the same
    state (the bisection of :meth:`ThermalModel.min_wait`) only cost a small combination.
    """

    def __init__(self, model: ThermalModel, state: ThermalState) -> None:
        self.model = model
        self.gamma = model.krylov_shift_s
        self.solve = model._shift_invert(state.links)
        u0 = state.padded[1:-1, 1:-1].astype(np.float64).ravel() - model.ambient_c
        u0[~model.grid.sheet.ravel()] = 0.0
        self.sum_u0 = float(u0.sum())
        self.part = state.links.part
        self.norm = float(np.linalg.norm(u0))
        self.V = np.zeros((KRYLOV_MAX_BASIS + 1, u0.size))
        self.H = np.zeros((KRYLOV_MAX_BASIS + 1, KRYLOV_MAX_BASIS))
        self.built = 0
        self.exhausted = self.norm == 0.0
        if self.norm > 0:
            self.V[0] = u0 / self.norm

    def _grow(self, m: int) -> None:
        """Arnoldi with twice-repeated Gram–Schmidt (the basis is small, keep it orthogonal)."""
        V, H = self.V, self.H
        for j in range(self.built, min(m, KRYLOV_MAX_BASIS)):
            w = self.solve(V[j])
            for _ in range(2):
                h = V[: j + 1] @ w
                w -= h @ V[: j + 1]
                H[: j + 1, j] += h
            b = float(np.linalg.norm(w))
            H[j + 1, j] = b
            self.built = j + 1
            if b <= 1e-12:
                self.exhausted = True
                return
            V[j + 1] = w / b

    def _coefficients(self, t: float, m: int) -> np.ndarray:
        T = self.H[:m, :m]
        mu, q = np.linalg.eigh((T + T.T) / 2)
        rate = (1.0 / np.clip(mu, 1e-300, 1.0) - 1.0) / self.gamma
        return q @ (np.exp(-t * rate) * q[0])

    def at(self, t: float) -> np.ndarray | None:
        """(ny, nx) temperatures after ``t`` s of cooling, or None if the basis cannot reach
        ``KRYLOV_TOL_C`` (the caller then steps explicitly)."""
        model = self.model
        if self.norm == 0.0:
            return np.full(model.grid.shape, model.ambient_c, dtype=model.dtype)
        m = max(self.built, 8)
        while True:
            self._grow(m)
            coef = self._coefficients(t, self.built)
            if self.exhausted:
                break
            previous = self._coefficients(t, self.built - 4)
            change = math.hypot(
                float(np.linalg.norm(coef[: len(previous)] - previous)),
                float(np.linalg.norm(coef[len(previous) :])),
            )
            if self.norm * math.exp(-model.beta * t) * change <= KRYLOV_TOL_C:
                break
            if self.built >= KRYLOV_MAX_BASIS:
                return None
            m = self.built + 8
        u = (coef @ self.V[: len(coef)]) * self.norm
        field_t = model.ambient_c + math.exp(-model.beta * t) * u.reshape(model.grid.shape)
        return field_t.astype(model.dtype)

    def max_at(self, t: float) -> float:
        """The part's maximum after ``t`` s (NaN when the basis cannot reach it)."""
        field_t = self.at(t)
        return _masked(field_t, self.part) if field_t is not None else math.nan


# --- replay ------------------------------------------------------------------------------------
#: a delay or gap on the fast path reports the sheet maximum at this many points
COOL_SAMPLES = 16


def simulate_commands(
    model: ThermalModel,
    commands: Sequence[CutCommand | FoldCommand | DelayCommand],
    start_times: Sequence[float] | None = None,
    state: ThermalState | None = None,
    observe: Callable[[int, float, ThermalState], None] | None = None,
    scrap: bool = True,
) -> ThermalHistory:
    """Replay plan commands on the model: the part's maximum (and, with ``scrap``, the
    isolated scrap's) over time and per command.

    Commands start at their plan ``start_s`` or, for the controller's twin, at the actual
    ``start_times``; the sheet cools in any gap between a command's end and the next start.
    A delay lasts its ``seconds`` (or until the next command starts, if that is sooner); the
    travel after it is a gap of its own, as the planner computed it: the explicit steps are
    first-order in time, so one wait split in two differs slightly (~0.1 °C at a fresh cut
    line) from the same wait in one piece, and the replay of a plan's own timeline reproduces
    its predictions only when it splits the time as the planner did. A pass lasts its length
    over its speed. A cut is complete after ``material.cut_passes`` passes
    with its id; its links then stop conducting. A start before the previous pass ended
    (clock jitter) counts as no gap. ``state`` continues from an earlier state (resuming);
    ``observe(i, end_s, state)`` sees the state at the end of every command (for recordings).
    """
    if start_times is not None and len(start_times) != len(commands):
        raise ValueError("start_times must give one start per command")
    n = len(commands)
    starts = np.array(
        [float(s) for s in start_times]
        if start_times is not None
        else [c.start_s for c in commands],
        dtype=float,
    )
    current: ThermalState = model.initial_state() if state is None else state
    t = float(starts[0]) if n else 0.0
    times: list[np.ndarray] = [np.array([t])]
    maxima: list[np.ndarray] = [_start_maxima(model, current)]
    passes_done: dict[int, int] = {}
    actual_start, ends = np.zeros(n), np.zeros(n)
    peaks, end_max = np.zeros(n), np.zeros(n)

    def cool_until(until: float) -> None:
        nonlocal current, t
        gap = until - t
        if gap > 0:
            current, ts, ms = model._cool(current, gap, COOL_SAMPLES, scrap)
            times.append(t + ts)
            maxima.append(ms)
            t = until

    for i, cmd in enumerate(commands):
        cool_until(starts[i])
        actual_start[i] = t
        start_max = current.max_c
        if isinstance(cmd, DelayCommand):
            end = t + cmd.seconds
            cool_until(min(end, starts[i + 1]) if i + 1 < n else end)
            peaks[i] = start_max
        else:
            current, peaks[i], dt, ms = model._scan_history(
                current, cmd.segment, cmd.power_w, cmd.speed_mm_s, scrap
            )
            if len(ms):
                times.append(t + dt * np.arange(1, len(ms) + 1))
                maxima.append(ms)
                t += dt * len(ms)
            if isinstance(cmd, CutCommand):
                passes_done[cmd.cut] = passes_done.get(cmd.cut, 0) + 1
                if passes_done[cmd.cut] == model.material.cut_passes:
                    current = model.complete_cut(current, cmd.cut)
        ends[i] = t
        end_max[i] = current.max_c
        if observe is not None:
            observe(i, t, current)
    m = np.concatenate(maxima)
    return ThermalHistory(
        np.concatenate(times), m[:, 0], actual_start, ends, peaks, end_max, current,
        m[:, 1], m[:, 2],
    )  # fmt: skip


def _start_maxima(model: ThermalModel, state: ThermalState) -> np.ndarray:
    """(1, 3): the part's maximum and the two scrap maxima of a replay's starting state."""
    field_c, scrap = state.field, model._scrap_of(state.links)
    return np.array(
        [[state.max_c, _masked(field_c, scrap.scrap), _masked(field_c, scrap.guarded_scrap)]]
    )


# --- the one replay of a plan ---------------------------------------------------------------
def net_model(net: Net, grid: ThermalGrid, material: Material, **kw: Any) -> ThermalModel:
    """The thermal model of a net on ``grid``: its cuts, and its faces for the part mask."""
    return ThermalModel(
        grid,
        material,
        cuts={c.id: c.segment for c in net.cuts},
        faces=[f.polygon for f in net.faces],
        **kw,
    )


def replay_grid(
    spec: ThermalGridSpec, refine: int | None = None, cell_mm: float | None = None
) -> ThermalGrid:
    """The grid a plan is replayed on: the plan's own (neither given), its cells split
    ``refine`` times along each side (the same cell borders and more), or cells of
    ``cell_mm`` over the same sheet rectangle (rounded up to whole cells, same origin)."""
    if refine is not None and cell_mm is not None:
        raise ValueError("give a refinement or a cell size, not both")
    if refine is not None:
        if refine < 1:
            raise ValueError(f"a refinement must be a whole number from 1, not {refine}")
        ny, nx = spec.shape
        shape = (ny * refine, nx * refine)
        return ThermalGrid(
            (float(spec.origin_mm[0]), float(spec.origin_mm[1])),
            float(spec.cell_mm) / refine,
            shape,
            np.ones(shape, dtype=bool),
        )
    if cell_mm is not None:
        ny, nx = spec.shape
        size = (nx * spec.cell_mm, ny * spec.cell_mm)
        return ThermalGrid.for_rect(spec.origin_mm, size, cell_mm)
    return ThermalGrid.from_spec(spec)


def plan_model(plan: Plan, grid: ThermalGrid | None = None, **kw: Any) -> ThermalModel:
    """The thermal model of a plan: its net, material and cuts on ``grid`` (default: the
    grid its predictions were made on). Raises ``ValueError`` when a command cuts a cut the
    net does not have."""
    known = {c.id for c in plan.net.cuts}
    for cmd in plan.commands:
        if isinstance(cmd, CutCommand) and cmd.cut not in known:
            raise ValueError(f"command {cmd.index} cuts {cmd.cut}, which is not a cut of the net")
    return net_model(plan.net, grid or ThermalGrid.from_spec(plan.thermal), plan.material, **kw)


def replay(
    plan: Plan,
    grid: ThermalGrid | None = None,
    start_times: Sequence[float] | None = None,
    observe: Callable[[int, float, ThermalState], None] | None = None,
    scrap: bool = True,
    commands: Sequence[CutCommand | FoldCommand | DelayCommand] | None = None,
) -> ThermalHistory:
    """The plan's commands (or those of them that ran, ``commands``, at the times they
    started, ``start_times``) replayed on ``grid`` (default: its own): the one replay that
    ``simulate``, validation, the review and the convergence check share
    (:func:`simulate_commands`; ``scrap=False`` skips the scrap maxima, a third of the time).
    Its ``peak_c`` is the part's peak, ``peak_part_c``."""
    model = plan_model(plan, grid)
    ran = plan.commands if commands is None else commands
    return simulate_commands(model, ran, start_times, observe=observe, scrap=scrap)


@dataclass(frozen=True)
class DiscretisationCheck:
    """A plan's part peak against the same timeline replayed on finer cells: the estimated
    discretisation error of its promise ``peak_part_c ≤ T_u``. ``fine_peak_part_c`` is None
    when the plan stayed more than ``margin_c`` below T_u and the replay was skipped."""

    refine: int
    cell_mm: float
    #: the part's peak on the plan's grid and on the finer one (°C)
    peak_part_c: float
    fine_peak_part_c: float | None
    t_upper_c: float
    bound_c: float
    margin_c: float = 0.0
    #: the net's narrowest face (mm; :func:`narrowest_face_mm`), which the finer cells must
    #: resolve for their replay to stand for the limit
    narrowest_face_mm: float = math.inf

    @property
    def error_c(self) -> float | None:
        """How much finer cells raise the part's peak (negative: they lower it)."""
        return None if self.fine_peak_part_c is None else self.fine_peak_part_c - self.peak_part_c

    @property
    def cells_across(self) -> float:
        """Cells of the finer grid across the net's narrowest face."""
        return self.narrowest_face_mm / self.cell_mm

    @property
    def resolved(self) -> bool:
        """The finer cells resolve the narrowest face :data:`CELLS_ACROSS_FACE` times across:
        below that, cells finer still can raise the peak by more than the bound, so the
        replay bounds nothing (README, "thermal resolution")."""
        return resolves_faces(self.narrowest_face_mm, self.cell_mm)

    @property
    def safe(self) -> bool:
        """The plan keeps T_u on its grid, the finer cells resolve its faces, and on them its
        part stays within the bound of T_u (or it kept the margin below T_u, which is larger
        than any error measured at the resolution rule's cells on nets they resolve). For a
        plan that touches T_u this is "finer cells raise its peak by at most the bound"; a
        plan made below T_u (:mod:`margin`) may rise more and still keep the promise, which
        is about T_u, not about its own peak."""
        if self.peak_part_c > self.t_upper_c + 1e-6 or not self.resolved:
            return False
        if self.fine_peak_part_c is None:
            return self.peak_part_c <= self.t_upper_c - self.margin_c
        return self.fine_peak_part_c <= self.t_upper_c + self.bound_c

    def as_dict(self) -> dict[str, Any]:
        return {
            "refine": self.refine,
            "cell_mm": self.cell_mm,
            "replayed": self.fine_peak_part_c is not None,
            "peak_part_c": self.peak_part_c,
            "fine_peak_part_c": self.fine_peak_part_c,
            "error_c": self.error_c,
            "bound_c": self.bound_c,
            "margin_c": self.margin_c,
            "narrowest_face_mm": self.narrowest_face_mm,
            "cells_across": self.cells_across,
            "resolved": self.resolved,
            "safe": self.safe,
        }


def discretisation_check(
    plan: Plan,
    refine: int = 2,
    bound_c: float = DISCRETISATION_BOUND_C,
    margin_c: float = 0.0,
    observe: Callable[[int, float, ThermalState], None] | None = None,
) -> DiscretisationCheck:
    """Replay ``plan`` on cells ``refine`` times smaller (part maxima only) and compare its
    part peak with the plan's own replay: the plan is called safe only when the finer cells
    resolve its narrowest face (:data:`CELLS_ACROSS_FACE`) and raise the peak by at most
    ``bound_c`` (:data:`DISCRETISATION_BOUND_C`). A plan whose own peak stays ``margin_c`` or
    more below T_u is not replayed when its own cells resolve its faces (``laserfold plan``
    uses :data:`CHECK_MARGIN_C`: the fine replay costs 16 times its own)."""
    own = replay(plan, scrap=False)
    grid = replay_grid(plan.thermal, refine=refine)
    t_upper = plan.machine.t_upper_c
    face_mm = narrowest_face_mm(plan.net)
    fine_peak = None
    if (
        margin_c <= 0
        or not resolves_faces(face_mm, plan.thermal.cell_mm)
        or own.peak_c > t_upper - margin_c
    ):
        # float32 halves the time of the fine replay and moves its peak by ~0.002 °C
        fine_model = plan_model(plan, grid, dtype=np.float32)
        fine = simulate_commands(fine_model, plan.commands, observe=observe, scrap=False)
        fine_peak = fine.peak_c
    return DiscretisationCheck(
        refine, grid.cell_mm, own.peak_c, fine_peak, t_upper, bound_c, margin_c, face_mm
    )

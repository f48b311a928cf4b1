"""The simulated "true" sheet: what the simulated camera sees.

The world runs the planner's thermal model (``laserfold.planner.thermal``) on a finer grid and
with its own material parameters (a perturbed copy of the profile), driven by what the simulated
marker really executed, at the times it executed it. So measurement and prediction differ the
way they do at a real machine: other parameters, another resolution, real execution times, and
cuts that go through when the physics says so rather than when the plan says so.

Resolution (:func:`world_cell_mm`: 0.25 mm everywhere on a sheet up to 64 mm square): the world
must not share the planner's blind spot. A plan made on 1.27 mm cells cannot see a scrap sliver a few tenths of a millimetre
wide between two cuts, nor the beam's 1 mm Gaussian at its true height; the world resolves
both (four cells per standard deviation of the default heat source, three per pixel of the
default camera, whose pixels then average resolved physics), so a plan that is safe only at its
own resolution shows it on the simulated camera. One global grid rather than refinement near
the beam path: the antenna's 331 s job costs the world 8.6 s of one core at 0.25 mm (0.7 s at
1 mm; ``bench/calibration.py`` reports it), well inside what a 10x time-scaled demo leaves, and
a uniform grid keeps conduction, cuts and the camera's footprint one simple operator. The
cost grows as the cell's inverse fourth power (cells times explicit steps), so a larger sheet
keeps :data:`WORLD_MAX_CELLS` and coarser cells (0.43 mm on the 110 mm work area, still 2.3 per
standard deviation of the beam): every built-in model's sheet gets the full 0.25 mm. A
simulation run faster than real time (the simulated marker's ``time_scale``) must also keep up,
so the cell grows until the world's explicit steps fit :data:`WORLD_UPDATES_PER_S`: the demo
(10x, antenna) gets 0.45 mm, a 50x open-cube run 0.73 mm (:func:`world_cell_mm`); a run in real
time (a real marker's clock), or any world made without one (tests, benchmarks), 0.25 mm.

Inputs are the marker's execution records (``sim_hw.execution_log``): lit
:class:`MotionSegment` slices heat the sheet along their path at their speed; everything else
(travel, device events) carries no heat. Records arrive on the device's thread through
:meth:`SimWorld.on_record`, which only queues them; the work is done when a frame asks for the
field (:meth:`SimWorld.field_at`), on the camera's thread.

Time: the committed state only ever advances through records already received (a slice still
running is split at the asked time), and the field between records is a cooled copy that is not
kept. So a record that arrives after a frame was rendered past its start is still applied at its
true time; only records older than what was already committed (out of order) are applied late,
and counted in :attr:`SimWorld.late_records`.

Cutting: a pass at cut power (at least ``cut_power_fraction`` of the material's ``cut_power_w``)
removes material along its path; a point of the sheet is cut through once ``cut_passes`` such
passes have crossed it (per :class:`KerfTracker`), and from then on conduction across that stretch
is gone (``ThermalModel.disconnect``), part and scrap cool separately.
"""

from __future__ import annotations

import math
import threading
import time
from collections import deque
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np

from laserfold.planner.profiles import Material
from laserfold.planner.thermal import (
    FAST_COOL_FROM_S,
    ThermalGrid,
    ThermalModel,
    ThermalState,
)

from .execution_log import ExecutionRecord, MotionSegment, read_log

Point = tuple[float, float]
Segment = tuple[Point, Point]

#: a lit slice that stands still (a dwell under M3) heats one point; it is scanned as a segment
#: this short (mm), at the speed that gives the dwell's duration, so its energy is the same
_DWELL_LENGTH_MM = 1e-3
#: slices closer than this to a kerf's line belong to it (mm): positions come from G-code with
#: three decimals, a real kerf is about 30 µm wide
_KERF_TOLERANCE_MM = 0.02
#: records that start this much before the committed time are late (s)
_LATE_S = 1e-9
#: the longest piece of explicit cooling between two chances for other threads (machine s)
_COOL_PIECE_S = 0.25
#: the world's finest default cell (mm), its cell budget, and its work budget (cell updates
#: per wall-clock second: a few per cent of an idle core, so that it keeps up on a machine
#: loaded ten times over too, where 0.30 mm at 10x made the demo fail: a world that falls
#: behind takes ever longer frames and starves the simulated marker): see the module docstring
WORLD_CELL_MM = 0.25
WORLD_MAX_CELLS = 256 * 256
WORLD_UPDATES_PER_S = 2e7


def world_cell_mm(size_mm: Sequence[float], material: Material, time_scale: float = 1.0) -> float:
    """The default cell (mm) of a world over a sheet of ``size_mm``: :data:`WORLD_CELL_MM`, or
    coarser where that would take more than :data:`WORLD_MAX_CELLS` cells or, run
    ``time_scale`` times faster than real, more cell updates than the work budget.

    Explicit steps: ``A / c²`` cells, each stepped ``4·α / (0.8·c²)`` times per second of
    machine time (the order-preserving step), so ``5·α·A / c⁴`` updates per machine second.
    """
    area = float(size_mm[0]) * float(size_mm[1])
    alpha = material.conductivity_w_mk / (material.density_kg_m3 * material.specific_heat_j_kgk)
    work = 5 * alpha * 1e6 * area * time_scale / WORLD_UPDATES_PER_S
    return max(WORLD_CELL_MM, math.sqrt(area / WORLD_MAX_CELLS), work**0.25)


@dataclass(frozen=True)
class Perturbation:
    """How the true sheet differs from the profile: factors on its uncertain parameters.

    Absorptivity and convection are the two a calibration has to find (the surface state and the
    air around the sheet are never known well); conductivity scales with the alloy.
    """

    absorptivity_scale: float = 1.0
    convection_scale: float = 1.0
    conductivity_scale: float = 1.0

    def __post_init__(self) -> None:
        for name in ("absorptivity_scale", "convection_scale", "conductivity_scale"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0):
                raise ValueError(f"{name} must be a positive number, got {value}")

    def apply(self, material: Material) -> Material:
        """The perturbed copy of ``material`` (absorptivity must stay at most 1)."""
        absorptivity = material.absorptivity * self.absorptivity_scale
        if absorptivity > 1.0:
            raise ValueError(
                f"absorptivity_scale {self.absorptivity_scale} takes the absorptivity "
                f"{material.absorptivity} above 1"
            )
        return material.model_copy(
            update={
                "absorptivity": absorptivity,
                "convection_w_m2k": material.convection_w_m2k * self.convection_scale,
                "conductivity_w_mk": material.conductivity_w_mk * self.conductivity_scale,
            }
        )


@dataclass
class _Kerf:
    """One straight line along which the beam has cut, and how often each stretch was passed."""

    origin: np.ndarray
    direction: np.ndarray
    #: passes per sample along the line: sample k covers [k·step, (k+1)·step) from the origin
    passes: dict[int, int] = field(default_factory=dict)
    through: set[int] = field(default_factory=set)
    #: the farthest the beam went along the line either way (mm from the origin)
    low: float = math.inf
    high: float = -math.inf


class KerfTracker:
    """Counts cutting passes per point of every kerf line and says which stretches are through.

    Passes are counted per short stretch (``step_mm``) rather than per command, so a pass that
    comes in slices, one interrupted by a hold, or a cut scanned in the other direction all count
    for exactly the material they crossed.
    """

    def __init__(self, passes_needed: int, step_mm: float = 0.25) -> None:
        self.passes_needed = passes_needed
        self.step_mm = step_mm
        self.kerfs: list[_Kerf] = []

    def add(self, start: Point, end: Point) -> list[Segment]:
        """Count one cutting pass from ``start`` to ``end``; the stretches it cut through."""
        a, b = np.asarray(start, float), np.asarray(end, float)
        length = float(np.hypot(*(b - a)))
        if length <= _KERF_TOLERANCE_MM:
            return []
        kerf = self._kerf_of(a, b, length)
        s0, s1 = sorted(
            (float((a - kerf.origin) @ kerf.direction), float((b - kerf.origin) @ kerf.direction))
        )
        kerf.low, kerf.high = min(kerf.low, s0), max(kerf.high, s1)
        first, last = math.ceil(s0 / self.step_mm - 0.5), math.ceil(s1 / self.step_mm - 0.5) - 1
        newly = []
        for k in range(first, last + 1):
            kerf.passes[k] = kerf.passes.get(k, 0) + 1
            if kerf.passes[k] >= self.passes_needed and k not in kerf.through:
                kerf.through.add(k)
                newly.append(k)
        return self._stretches(kerf, newly)

    def through(self) -> list[Segment]:
        """Every stretch cut through so far, merged into segments."""
        segments: list[Segment] = []
        for kerf in self.kerfs:
            segments += self._stretches(kerf, sorted(kerf.through))
        return segments

    def _kerf_of(self, a: np.ndarray, b: np.ndarray, length: float) -> _Kerf:
        direction = (b - a) / length
        for kerf in self.kerfs:
            normal = np.array([-kerf.direction[1], kerf.direction[0]])
            parallel = abs(direction @ normal) <= _KERF_TOLERANCE_MM / length
            if parallel and max(
                abs((a - kerf.origin) @ normal), abs((b - kerf.origin) @ normal)
            ) <= (_KERF_TOLERANCE_MM):
                return kerf
        kerf = _Kerf(origin=a, direction=direction if direction[0] >= 0 else -direction)
        self.kerfs.append(kerf)
        return kerf

    def _stretches(self, kerf: _Kerf, samples: Sequence[int]) -> list[Segment]:
        """Runs of consecutive samples as segments."""
        runs: list[Segment] = []
        ordered = sorted(samples)
        begin = 0
        for n in range(1, len(ordered) + 1):
            if n == len(ordered) or ordered[n] != ordered[n - 1] + 1:
                runs.append(self._segment(kerf, ordered[begin], ordered[n - 1]))
                begin = n
        return runs

    def _segment(self, kerf: _Kerf, first: int, last: int) -> Segment:
        """Samples ``first..last`` as a segment; a stretch that reaches the kerf's outermost
        sample reaches as far as the beam went, so a cut ends where its passes ended (a corner
        of the net), not at a sample boundary short of it."""
        low = kerf.low if first == min(kerf.passes) else first * self.step_mm
        high = kerf.high if last == max(kerf.passes) else (last + 1) * self.step_mm
        p = kerf.origin + kerf.direction * low
        q = kerf.origin + kerf.direction * high
        return ((float(p[0]), float(p[1])), (float(q[0]), float(q[1])))


class SimWorld:
    """The true temperature of a rectangular sheet, driven by the marker's execution records.

    Parameters
    ----------
    sheet_origin_mm, sheet_size_mm : the sheet's lower-left corner and size (mm)
    material : the profile the plan was made with; the world uses ``perturb.apply(material)``
    cell_mm : the world's grid step, finer than the planner's (default :func:`world_cell_mm`:
        254 × 254 cells over the antenna's 63 mm sheet, against the planner's 50 × 50)
    perturb : the true parameters' factors
    cut_power_fraction : a pass at this fraction of the cut power or more cuts material
    """

    def __init__(
        self,
        sheet_origin_mm: Sequence[float],
        sheet_size_mm: Sequence[float],
        material: Material,
        *,
        cell_mm: float | None = None,
        perturb: Perturbation | None = None,
        cut_power_fraction: float = 0.5,
    ) -> None:
        self.perturbation = perturb or Perturbation()
        self.material = self.perturbation.apply(material)
        if cell_mm is None:
            cell_mm = world_cell_mm(sheet_size_mm, self.material)
        if not (cell_mm > 0 and math.isfinite(cell_mm)):
            raise ValueError(f"cell_mm must be positive, got {cell_mm}")
        if not (0 < cut_power_fraction <= 1):
            raise ValueError(f"cut_power_fraction must be in (0, 1], got {cut_power_fraction}")
        self.grid = ThermalGrid.for_rect(
            (float(sheet_origin_mm[0]), float(sheet_origin_mm[1])),
            (float(sheet_size_mm[0]), float(sheet_size_mm[1])),
            cell_mm,
        )
        self.model = ThermalModel(self.grid, self.material)
        self.cut_power_w = cut_power_fraction * self.material.cut_power_w
        self.kerfs = KerfTracker(self.material.cut_passes, step_mm=min(0.25, cell_mm / 2))
        self.late_records = 0
        self.peak_c = self.material.ambient_c
        self._state: ThermalState = self.model.initial_state()
        self._time: float | None = None
        #: the field last shown to a frame, cooled on from the committed state: (time, state)
        self._preview: tuple[float, ThermalState] | None = None
        self._pending: deque[MotionSegment] = deque()
        self._to_disconnect: list[Segment] = []
        self._inbox: deque[MotionSegment] = deque()
        self._inbox_lock = threading.Lock()
        self._lock = threading.Lock()
        # load the compiled pass kernel now, not while the first frame of a job waits for it
        x, y = self.origin_mm
        self.model.scan(self._state, ((x, y), (x + cell_mm, y)), 0.0, 1.0)

    @property
    def ambient_c(self) -> float:
        return self.material.ambient_c

    @property
    def origin_mm(self) -> tuple[float, float]:
        return (float(self.grid.origin_mm[0]), float(self.grid.origin_mm[1]))

    @property
    def cell_mm(self) -> float:
        return float(self.grid.cell_mm)

    @property
    def shape(self) -> tuple[int, int]:
        return (int(self.grid.shape[0]), int(self.grid.shape[1]))

    def on_record(self, record: ExecutionRecord) -> None:
        """The marker's listener: queue the record and return at once (device thread)."""
        if isinstance(record, MotionSegment) and record.power_w > 0:
            with self._inbox_lock:
                self._inbox.append(record)

    def feed(self, records: Iterable[ExecutionRecord]) -> None:
        """Queue many records, e.g. a whole execution log."""
        for record in records:
            self.on_record(record)

    def feed_log(self, path: str | Path) -> None:
        """Queue every complete record of an execution log file (JSON lines)."""
        self.feed(read_log(path))

    def field_at(self, t: float) -> np.ndarray:
        """The true (ny, nx) field (°C) at machine time ``t``, from the records received so far."""
        with self._lock:
            self._advance(t)
            self._flush_cuts()
            if self._time is None or t <= self._time:
                return np.array(self._state.field, dtype=np.float64, copy=True)
            # frames come in time order: cool on from the previous frame (a few explicit
            # steps) rather than from the last record (a long, ever longer wait)
            since, base = self._time, self._state
            if self._preview is not None and since <= self._preview[0] <= t:
                since, base = self._preview
            state = self._cool(base, t - since)
            self._preview = (t, state)
            return np.array(state.field, dtype=np.float64, copy=True)

    def cuts_through(self) -> list[Segment]:
        """Every stretch of sheet the beam has cut through so far (mm)."""
        with self._lock:
            return self.kerfs.through()

    def _advance(self, t: float) -> None:
        with self._inbox_lock:
            arrived = list(self._inbox)
            self._inbox.clear()
        if arrived:
            self._pending.extend(arrived)
            self._pending = deque(sorted(self._pending, key=lambda r: r.t0))
        while self._pending and self._pending[0].t0 < t:
            record = self._pending[0]
            start = record.t0 if self._time is None else max(record.t0, self._time)
            if start >= t:
                break  # a late record, and the world is already at or past t
            self._pending.popleft()
            if self._time is not None and record.t0 < self._time - _LATE_S:
                self.late_records += 1
            end = start + (record.t1 - record.t0)
            preview = self._preview
            self._preview = None
            if preview is not None and self._time is not None and self._time <= preview[0] <= start:
                # nothing happened between the last record and the last frame: that frame's
                # cooled state is the committed state at its time
                self._time, self._state = preview
            if self._time is not None and start > self._time:
                self._flush_cuts()
                self._state = self._cool(self._state, start - self._time)
            if end > t:
                # still running at t: heat the part done by t, keep the rest for later
                fraction = (t - start) / (end - start)
                xm = record.x0 + fraction * (record.x1 - record.x0)
                ym = record.y0 + fraction * (record.y1 - record.y0)
                self._pending.appendleft(replace(record, t0=t, t1=end, x0=xm, y0=ym))
                record = replace(record, t0=start, t1=t, x1=xm, y1=ym)
                end = t
            self._heat(record, end - start)
            self._time = end

    def _cool(self, state: ThermalState, seconds: float) -> ThermalState:
        """``model.cool`` in pieces of at most :data:`_COOL_PIECE_S` with the GIL given up
        between them: a compiled kernel holds it while it runs, and one long wait on fine
        cells would keep the simulated marker's thread from answering its host. Waits long
        enough for the fast path (bounded work) stay one call."""
        if seconds >= FAST_COOL_FROM_S:
            return self.model.cool(state, seconds)
        while seconds > _COOL_PIECE_S:
            state = self.model.cool(state, _COOL_PIECE_S)
            seconds -= _COOL_PIECE_S
            time.sleep(0)
        return self.model.cool(state, seconds)

    def _heat(self, record: MotionSegment, duration: float) -> None:
        if duration <= 0:
            return
        p, q = (record.x0, record.y0), (record.x1, record.y1)
        length = math.hypot(q[0] - p[0], q[1] - p[1])
        if length < _DWELL_LENGTH_MM:
            q, length = (p[0] + _DWELL_LENGTH_MM, p[1]), _DWELL_LENGTH_MM
        self._state, peak = self.model.scan(self._state, (p, q), record.power_w, length / duration)
        self.peak_c = max(self.peak_c, float(peak))
        if record.power_w >= self.cut_power_w:
            self._to_disconnect += self.kerfs.add(p, q)

    def _flush_cuts(self) -> None:
        for segment in self._to_disconnect:
            self._state = self.model.disconnect(self._state, segment)
        self._to_disconnect = []

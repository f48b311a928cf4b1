"""Fit the thermal model's uncertain parameters to logged runs (``laserfold calibrate``).

What is fitted: the material parameters nobody knows well for a given sheet and bed —
absorptivity (surface state, oxide), the convection coefficient (air around the sheet, the
bed under it) and, on request, conductivity (the alloy) and the heat source width. Density,
specific heat and thickness are known from the stock and stay fixed: they only enter as
``ρ·c·δ``, which absorptivity and convection already scale.

How: the commands that ran are replayed at their *actual* start times (from the recording)
through :class:`~laserfold.planner.thermal.ThermalModel`, and the model's field is compared
with every measured grid taken between passes (during a pass the camera's blur and timing
dominate; between passes the field says how much energy went in and how fast it leaves).
``scipy.optimize.least_squares`` (trust region, soft-L1 loss so a few bad pixels do not pull)
works on log-scale factors, so every parameter is fitted relative to its starting value.

The replay domain is the whole sheet on the bed, taken to be the machine's work area, on the
plan's grid step: in reality heat flows from the net into the surrounding stock, and a model
cut off at the net's margin would mistake that for convection. The plan's grid is a window of
that domain, where the measured grids are compared.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from laserfold.planner.errors import InputError
from laserfold.planner.planfile import Command, CutCommand, DelayCommand, Plan
from laserfold.planner.profiles import Material

from .review import command_starts
from .rrd_read import Recording

#: parameters that can be fitted, with the range of their factor on the starting value
FITTABLE: dict[str, tuple[float, float]] = {
    "absorptivity": (0.2, 5.0),
    "convection_w_m2k": (0.1, 10.0),
    "conductivity_w_mk": (0.3, 3.0),
    "heat_source_sigma_mm": (0.25, 4.0),
}
DEFAULT_FIT = ("absorptivity", "convection_w_m2k")
#: measured grids used per run at most (evenly spread): bounds the work per model evaluation
MAX_FRAMES = 240
#: soft-L1 loss scale (°C): residuals beyond this count less than quadratically
LOSS_SCALE_C = 2.0


@dataclass(frozen=True)
class RunData:
    """What one recording contributes to the fit."""

    name: str
    plan: Plan
    commands: list[Command]
    starts: np.ndarray
    #: measured grids taken between passes: times (k,), fields (k, ny, nx) with NaN = no data
    frame_t: np.ndarray
    frames: np.ndarray


@dataclass(frozen=True)
class Calibration:
    material: Material
    fitted: dict[str, float]
    initial: dict[str, float]
    #: RMSE (°C) of the model's field against the measured grids, before and after
    rmse_before_c: float
    rmse_after_c: float
    residuals: int
    evaluations: int
    success: bool
    message: str
    runs: list[str]

    def to_json(self) -> dict[str, Any]:
        return {
            "fitted": self.fitted,
            "initial": self.initial,
            "factors": {k: self.fitted[k] / self.initial[k] for k in self.fitted},
            "rmse_before_c": self.rmse_before_c,
            "rmse_after_c": self.rmse_after_c,
            "residuals": self.residuals,
            "evaluations": self.evaluations,
            "success": self.success,
            "message": self.message,
            "runs": self.runs,
        }


# --- preparing the data ---------------------------------------------------------------------
def pass_windows(commands: Sequence[Command], starts: np.ndarray) -> list[tuple[float, float]]:
    """(start, end) of every pass (cut or fold) at its actual start and nominal duration."""
    out = []
    for cmd, t in zip(commands, starts, strict=True):
        if not isinstance(cmd, DelayCommand):
            (x0, y0), (x1, y1) = cmd.segment
            out.append((float(t), float(t) + math.hypot(x1 - x0, y1 - y0) / cmd.speed_mm_s))
    return out


def prepare(rec: Recording, max_frames: int = MAX_FRAMES) -> RunData:
    """The commands that ran with their start times, and the measured grids between passes."""
    starts_by_index = command_starts(rec)
    by_index = {c.index: c for c in rec.plan.commands}
    indices = [i for i in starts_by_index if i in by_index]
    if not indices:
        raise InputError(f"{rec.path}: no command of the plan ran, nothing to calibrate on")
    commands = [by_index[i] for i in indices]
    starts = np.maximum.accumulate(np.array([starts_by_index[i] for i in indices]))
    if len(rec.measured) == 0:
        raise InputError(f"{rec.path}: no measured grids (no camera), calibration needs them")
    windows = pass_windows(commands, starts)
    t = rec.measured.t
    during = np.zeros(len(t), dtype=bool)
    for a, b in windows:
        during |= (t >= a) & (t <= b)
    has_data = np.isfinite(rec.measured.fields).reshape(len(t), -1).any(axis=1)
    keep = np.nonzero(~during & has_data & (t >= starts[0]))[0]
    if len(keep) < 3:
        raise InputError(
            f"{rec.path}: only {len(keep)} measured grids between passes, calibration needs more "
            "(was the camera on?)"
        )
    if len(keep) > max_frames:
        keep = keep[np.linspace(0, len(keep) - 1, max_frames).round().astype(int)]
    return RunData(
        name=str(rec.path),
        plan=rec.plan,
        commands=commands,
        starts=starts,
        frame_t=t[keep],
        frames=rec.measured.fields[keep],
    )


# --- the model replay -----------------------------------------------------------------------
def sheet_domain(plan: Plan) -> tuple[Any, tuple[int, int]]:
    """The replay grid (the work area on the plan's grid step, aligned with the plan's cells)
    and the (row, column) of the plan grid's first cell in it."""
    from laserfold.planner.thermal import ThermalGrid

    spec, machine = plan.thermal, plan.machine
    cell = spec.cell_mm
    (ox, oy), (ny, nx) = spec.origin_mm, spec.shape
    (wx, wy), (ww, wh) = machine.work_area_origin_mm, machine.work_area_size_mm
    left = max(0, math.ceil((ox - wx) / cell - 1e-9))
    below = max(0, math.ceil((oy - wy) / cell - 1e-9))
    right = max(0, math.ceil((wx + ww - (ox + nx * cell)) / cell - 1e-9))
    above = max(0, math.ceil((wy + wh - (oy + ny * cell)) / cell - 1e-9))
    shape = (ny + below + above, nx + left + right)
    origin = (ox - left * cell, oy - below * cell)
    return ThermalGrid(origin, cell, shape, np.ones(shape, dtype=bool)), (below, left)


def replay_fields(run: RunData, material: Material) -> np.ndarray:
    """The model's field on the plan grid at each of ``run.frame_t`` (k, ny, nx).

    The commands run at their recorded starts; a delay lasts until the next start; a cut stops
    conducting after ``material.cut_passes`` passes, as in the planner's replay.
    """
    from laserfold.planner.thermal import ThermalModel

    grid, (r0, c0) = sheet_domain(run.plan)
    ny, nx = run.plan.thermal.shape
    model = ThermalModel(grid, material, cuts={c.id: c.segment for c in run.plan.net.cuts})
    state = model.initial_state()
    out = np.full((len(run.frame_t), ny, nx), material.ambient_c, dtype=np.float64)
    times = run.frame_t
    j = 0
    t = float(run.starts[0])

    def cool_until(until: float) -> None:
        nonlocal state, t, j
        while j < len(times) and times[j] <= until:
            state = model.cool(state, max(0.0, times[j] - t))
            t = max(t, float(times[j]))
            out[j] = state.field[r0 : r0 + ny, c0 : c0 + nx]
            j += 1
        state = model.cool(state, max(0.0, until - t))
        t = max(t, until)

    passes: dict[int, int] = {}
    for i, cmd in enumerate(run.commands):
        cool_until(float(run.starts[i]))
        if isinstance(cmd, DelayCommand):
            nxt = float(run.starts[i + 1]) if i + 1 < len(run.commands) else t + cmd.seconds
            cool_until(nxt)
            continue
        state, _ = model.scan(state, cmd.segment, cmd.power_w, cmd.speed_mm_s)
        t += model.pass_seconds(cmd.segment, cmd.speed_mm_s)
        while j < len(times) and times[j] < t:
            j += 1  # a frame inside the pass (only with clock jitter): left at ambient, masked
        if isinstance(cmd, CutCommand):
            passes[cmd.cut] = passes.get(cmd.cut, 0) + 1
            if passes[cmd.cut] == material.cut_passes:
                state = model.complete_cut(state, cmd.cut)
    cool_until(float(times[-1]) if len(times) else t)
    return out


# --- the fit --------------------------------------------------------------------------------
def with_values(material: Material, values: dict[str, float]) -> Material:
    return material.model_copy(update=values)


def _residuals(runs: Sequence[RunData], values: dict[str, float]) -> np.ndarray:
    """Model − measured over every measured cell of every run (each run keeps its own plan's
    material, with the fitted values)."""
    parts = []
    for run in runs:
        diff = replay_fields(run, with_values(run.plan.material, values)) - run.frames
        parts.append(diff[np.isfinite(diff)])
    return np.concatenate(parts)


def calibrate(
    recordings: Sequence[Recording],
    fit: Sequence[str] = DEFAULT_FIT,
    max_frames: int = MAX_FRAMES,
) -> Calibration:
    """Fit ``fit`` (names of :data:`FITTABLE`) to the measured grids of ``recordings``."""
    from scipy.optimize import least_squares

    unknown = [name for name in fit if name not in FITTABLE]
    if unknown or not fit:
        raise InputError(
            f"cannot fit {', '.join(unknown) or 'nothing'}: choose from {', '.join(FITTABLE)}"
        )
    runs = [prepare(rec, max_frames) for rec in recordings]
    base = recordings[0].plan.material
    initial = {name: float(getattr(base, name)) for name in fit}
    lower = np.log([FITTABLE[n][0] for n in fit])
    upper = np.log([FITTABLE[n][1] for n in fit])
    if "absorptivity" in fit:  # absorptivity is a fraction: at most 1
        k = list(fit).index("absorptivity")
        upper[k] = min(upper[k], math.log(1.0 / initial["absorptivity"]))
    evaluations = 0

    def values_of(x: np.ndarray) -> dict[str, float]:
        return {n: initial[n] * math.exp(v) for n, v in zip(fit, x, strict=True)}

    def fun(x: np.ndarray) -> np.ndarray:
        nonlocal evaluations
        evaluations += 1
        return _residuals(runs, values_of(x))

    r0 = fun(np.zeros(len(fit)))
    if len(r0) < 10 * len(fit):
        raise InputError(f"only {len(r0)} measured cells to fit {len(fit)} parameters")
    result = least_squares(
        fun,
        np.zeros(len(fit)),
        bounds=(lower, upper),
        loss="soft_l1",
        f_scale=LOSS_SCALE_C,
        x_scale=np.full(len(fit), 0.1),
        diff_step=1e-3,
        xtol=1e-4,
        ftol=1e-6,
        max_nfev=60,
    )
    fitted = values_of(result.x)
    r1 = _residuals(runs, fitted)
    return Calibration(
        material=with_values(base, fitted),
        fitted=fitted,
        initial=initial,
        rmse_before_c=float(np.sqrt(np.mean(r0**2))),
        rmse_after_c=float(np.sqrt(np.mean(r1**2))),
        residuals=len(r1),
        evaluations=evaluations,
        success=bool(result.success),
        message=str(result.message),
        runs=[run.name for run in runs],
    )


def write_material(calibration: Calibration, path: str | Path) -> None:
    """Write the fitted material as a TOML profile that ``laserfold plan --material`` loads."""
    import tomli_w

    fitted = ", ".join(f"{k} = {v:.6g}" for k, v in calibration.fitted.items())
    header = (
        "# material profile fitted by `laserfold calibrate`\n"
        f"# from: {', '.join(calibration.runs)}\n"
        f"# fitted: {fitted}\n"
        f"# field RMSE {calibration.rmse_before_c:.2f} °C before, "
        f"{calibration.rmse_after_c:.2f} °C after\n"
    )
    body = tomli_w.dumps(calibration.material.model_dump(mode="json"))
    Path(path).write_text(header + body)

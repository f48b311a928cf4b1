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

The replay is the controller's twin, so the fitted model is exactly the one that predicts the
next run: its grid (the plan's: the net plus a margin of surrounding sheet), its timing rules
and its cut bookkeeping.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from laserfold.planner.errors import InputError
from laserfold.planner.planfile import Command, DelayCommand, Plan
from laserfold.planner.profiles import Material

from .review import during_passes, executed
from .rrd_read import Recording

#: parameters that can be fitted, with the range of their factor on the starting value
FITTABLE: dict[str, tuple[float, float]] = {
    "absorptivity": (0.2, 5.0),
    "convection_w_m2k": (0.1, 10.0),
    "conductivity_w_mk": (0.3, 3.0),
    "heat_source_sigma_mm": (0.25, 4.0),
}
#: conductivity is in by default: the measured grids identify it (it sets how heat spreads
#: between passes), and leaving a wrong one out biases the other two by several per cent
DEFAULT_FIT = ("absorptivity", "convection_w_m2k", "conductivity_w_mk")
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
    #: recorded start and end of each command (s)
    starts: np.ndarray
    ends: np.ndarray
    #: measured grids taken between passes: times (k,), fields (k, ny, nx) with NaN = no data
    frame_t: np.ndarray
    frames: np.ndarray


@dataclass(frozen=True)
class Calibration:
    material: Material
    fitted: dict[str, float]
    initial: dict[str, float]
    #: formal standard errors of the fitted values (Gauss-Newton at the solution, cells taken
    #: as independent: neighbouring cells are not, so these are optimistic; a large one means
    #: the runs do not pin that parameter down)
    std_errors: dict[str, float]
    #: RMSE (°C) of the model's field against the measured grids, before and after
    rmse_before_c: float
    rmse_after_c: float
    #: RMSE and bias (measured − model) of the sheet maximum of the same grids
    max_rmse_before_c: float
    max_rmse_after_c: float
    max_bias_before_c: float
    max_bias_after_c: float
    residuals: int
    evaluations: int
    success: bool
    message: str
    runs: list[str]

    def to_json(self) -> dict[str, Any]:
        return {
            "fitted": self.fitted,
            "initial": self.initial,
            "std_errors": self.std_errors,
            "factors": {k: self.fitted[k] / self.initial[k] for k in self.fitted},
            "rmse_before_c": self.rmse_before_c,
            "rmse_after_c": self.rmse_after_c,
            "max_rmse_before_c": self.max_rmse_before_c,
            "max_rmse_after_c": self.max_rmse_after_c,
            "max_bias_before_c": self.max_bias_before_c,
            "max_bias_after_c": self.max_bias_after_c,
            "residuals": self.residuals,
            "evaluations": self.evaluations,
            "success": self.success,
            "message": self.message,
            "runs": self.runs,
        }


# --- preparing the data ---------------------------------------------------------------------
def prepare(rec: Recording, max_frames: int = MAX_FRAMES) -> RunData:
    """The commands that ran with their start times, and the measured grids between passes."""
    if rec.dry_run:
        raise InputError(f"{rec.path}: a dry run (beam off) says nothing about heating")
    commands, starts, ends = executed(rec)
    if not commands:
        raise InputError(f"{rec.path}: no command of the plan ran, nothing to calibrate on")
    if len(rec.measured) == 0:
        raise InputError(f"{rec.path}: no measured grids (no camera), calibration needs them")
    t = rec.measured.t
    during = during_passes(t, commands, starts, ends)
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
        ends=ends,
        frame_t=t[keep],
        frames=rec.measured.fields[keep],
    )


# --- the model replay -----------------------------------------------------------------------
def replay_fields(run: RunData, material: Material) -> np.ndarray:
    """The model's field at each of ``run.frame_t`` (k, ny, nx), with ``material``.

    The replay is the controller's :class:`~laserfold.controller.twin.Twin` (the same timing
    rules, grid and cut bookkeeping as the prediction logged during the run) fed the recorded
    start and end of every command.
    """
    from .twin import Twin

    twin = Twin(run.plan.model_copy(update={"material": material}))
    out = np.empty((len(run.frame_t), *run.plan.thermal.shape), dtype=np.float64)
    j = 0
    for cmd, started, finished in zip(run.commands, run.starts, run.ends, strict=True):
        if isinstance(cmd, DelayCommand):
            horizon = finished  # nothing happens in a delay: frames in it cool from its start
        else:
            horizon = max(finished - twin.model.pass_seconds(cmd.segment, cmd.speed_mm_s), started)
        while j < len(out) and run.frame_t[j] <= horizon:
            out[j] = twin.field_at(float(run.frame_t[j]))
            j += 1
        twin.execute(cmd, float(started), float(finished))
        while j < len(out) and run.frame_t[j] <= twin.t_s:
            out[j] = twin.field_at(twin.t_s)  # a frame inside a pass (clock jitter): its end
            j += 1
    for k in range(j, len(out)):
        out[k] = twin.field_at(float(run.frame_t[k]))
    return out


# --- the fit --------------------------------------------------------------------------------
def with_values(material: Material, values: dict[str, float]) -> Material:
    return material.model_copy(update=values)


def max_errors(runs: Sequence[RunData], values: dict[str, float]) -> tuple[float, float]:
    """RMSE and bias (°C) of the model's sheet maximum against the measured maximum of the
    same grids (measured − model), with ``values`` in each run's material."""
    diffs = []
    for run in runs:
        model = replay_fields(run, with_values(run.plan.material, values))
        with np.errstate(all="ignore"):
            measured = np.nanmax(run.frames.reshape(len(run.frames), -1), axis=1)
        predicted = np.nanmax(
            np.where(np.isfinite(run.frames), model, np.nan).reshape(len(model), -1), axis=1
        )
        diffs.append(measured - predicted)
    d = np.concatenate(diffs)
    return float(np.sqrt(np.mean(d**2))), float(d.mean())


def field_residuals(runs: Sequence[RunData], values: dict[str, float]) -> np.ndarray:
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
        return field_residuals(runs, values_of(x))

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
    r1 = field_residuals(runs, fitted)
    std_errors = _standard_errors(result.jac, r1, fit, fitted)
    max_before, max_after = max_errors(runs, initial), max_errors(runs, fitted)
    return Calibration(
        material=with_values(base, fitted),
        fitted=fitted,
        initial=initial,
        std_errors=std_errors,
        rmse_before_c=float(np.sqrt(np.mean(r0**2))),
        rmse_after_c=float(np.sqrt(np.mean(r1**2))),
        max_rmse_before_c=max_before[0],
        max_rmse_after_c=max_after[0],
        max_bias_before_c=max_before[1],
        max_bias_after_c=max_after[1],
        residuals=len(r1),
        evaluations=evaluations,
        success=bool(result.success),
        message=str(result.message),
        runs=[run.name for run in runs],
    )


def _standard_errors(
    jac: np.ndarray, residuals: np.ndarray, fit: Sequence[str], fitted: dict[str, float]
) -> dict[str, float]:
    """Standard errors of the fitted values from the Jacobian in log-factor space."""
    dof = max(1, len(residuals) - len(fit))
    s2 = float(np.sum(residuals**2)) / dof
    try:
        cov = np.linalg.inv(jac.T @ jac) * s2
    except np.linalg.LinAlgError:
        return dict.fromkeys(fit, math.inf)
    return {n: fitted[n] * math.sqrt(max(cov[i, i], 0.0)) for i, n in enumerate(fit)}


def write_material(calibration: Calibration, path: str | Path) -> None:
    """Write the fitted material as a TOML profile that ``laserfold plan --material`` loads."""
    import tomli_w

    fitted = ", ".join(f"{k} = {v:.6g}" for k, v in calibration.fitted.items())
    header = (
        "# material profile fitted by `laserfold calibrate`\n"
        f"# from: {', '.join(calibration.runs)}\n"
        f"# fitted: {fitted}\n"
        f"# field RMSE {calibration.rmse_before_c:.2f} °C before, "
        f"{calibration.rmse_after_c:.2f} °C after; sheet maximum RMSE "
        f"{calibration.max_rmse_before_c:.2f} °C before, {calibration.max_rmse_after_c:.2f} °C after\n"
    )
    body = tomli_w.dumps(calibration.material.model_dump(mode="json"))
    Path(path).write_text(header + body)

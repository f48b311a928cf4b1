"""Fit the thermal model's uncertain parameters to logged runs (``laserfold calibrate``).

What is fitted: the material parameters nobody knows well for a given sheet and bed —
absorptivity (surface state, oxide), the convection coefficient (air around the sheet, the
bed under it) and, on request, conductivity (the alloy) and the heat source width. Density,
specific heat and thickness are known from the stock and stay fixed: they only enter as
``ρ·c·δ``, which absorptivity and convection already scale.

How: the commands that ran are replayed at their *actual* start times (from the recording)
through the controller's twin, and the model's field is compared with every measured grid
taken between passes (during a pass the camera's blur and timing dominate; between passes the
field says how much energy went in and how fast it leaves). ``scipy.optimize.least_squares``
(trust region, soft-L1 loss so a few bad pixels do not pull) works on log-scale factors, so
every parameter is fitted relative to its starting value.

The model is seen through the camera. A measured cell is the registered mean of pixels, each
the mean of the sheet over its ~0.8 mm footprint, blurred by the lens: narrow hot lines come
out lower and wider than they are. Comparing that with the model's cell values read the
averaging as physics (absorptivity 2 % low on the simulator). So the model's field is drawn
through the same optics (:class:`~laserfold.hw.optics.CameraOptics` of the plan's camera
profile: homography, pixel footprint, ``psf_px``) and registered onto the same grid, one sparse
matrix per run, and only then compared.

The model must also resolve what the camera resolves: on the plan's own cells (1.27 mm for
the antenna) the heat source and the fields just after a pass are smeared over a cell, and the
fit pays for it in conductivity and absorptivity (0.3 % and 0.1 % on 1 mm cells against the
0.25 mm world). The replay runs on the plan's grid refined by an integer factor until its
cells are at most ``model_cell_mm`` (:data:`MODEL_CELL_MM`, 0.7 mm: every default plan's cells
halved, four times the replay work of the plan's grid); what is left of the discretisation
error is estimated and reported (below).

Uncertainty: the residuals are correlated in space (the optics) and in time (a model error
lasts as long as the heat it concerns), so the textbook ``(JᵀJ)⁻¹ s²`` treats ~10⁵ correlated
cells as independent and comes out tens of times too small. The reported standard errors
combine two parts. The statistical one is a cluster-robust ("sandwich") covariance over blocks
of consecutive frames (:data:`BLOCKS` per run), the linearised form of a block bootstrap over
time, its 95 % interval from Student's t on (blocks − 1) degrees of freedom: cheap (no refits)
and honest about few blocks. The systematic one is the model's own discretisation error, which
no resampling of the residuals sees: the shift of the fit when the replay's cells double (one
more replay and a Gauss-Newton step from the solution, :func:`other_grid`), taken as one
standard deviation. ``bench/calibration.py`` checks bias and coverage over seeded runs.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np
import scipy.sparse as sp

from laserfold.hw.optics import CameraOptics
from laserfold.hw.registration import Registration
from laserfold.planner.errors import InputError
from laserfold.planner.planfile import Command, DelayCommand, Plan, ThermalGridSpec
from laserfold.planner.profiles import Material

from .map_blocks import block_mean_matrix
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
#: the replay's cells are at most this size (mm): see the module docstring
MODEL_CELL_MM = 0.7
#: blocks of consecutive frames per run for the standard errors (module docstring)
BLOCKS = 12
#: a frame whose maximum comes this close to the camera's saturation is left out: saturated
#: pixels are invalid and the cells around them average only their cooler neighbours (°C)
SATURATION_MARGIN_C = 1.0
#: step of the forward differences for the Jacobian at the solution (log factor)
JACOBIAN_STEP = 1e-3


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
    #: the grid the model is replayed on (the plan's, refined)
    model_grid: ThermalGridSpec
    #: the grid of the recorded maps (``frames``): the plan's, or blocks of its cells
    map_grid: ThermalGridSpec
    #: (ny·nx, my·mx) the model grid's excess over ambient as the camera measures it on the
    #: recorded maps' grid (:meth:`CameraOptics.as_measured` onto the plan's grid, then the
    #: run log's block means, :mod:`map_blocks`)
    seen: sp.csr_matrix
    #: (k,) the time block of each frame, for the standard errors
    block: np.ndarray


@dataclass(frozen=True)
class Calibration:
    material: Material
    fitted: dict[str, float]
    initial: dict[str, float]
    #: standard errors of the fitted values, cluster-robust over time blocks (module
    #: docstring); a large one means the runs do not pin that parameter down
    std_errors: dict[str, float]
    #: 95 % intervals (low, high) of the fitted values
    intervals: dict[str, tuple[float, float]]
    #: what the textbook least-squares covariance would say (cells independent): for comparison
    naive_std_errors: dict[str, float]
    #: the discretisation part of ``std_errors``: the fit's shift on the other grid
    grid_errors: dict[str, float]
    #: time blocks the errors were estimated from, and the replay's cell (mm)
    blocks: int
    model_cell_mm: float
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
            "intervals_95": {k: list(v) for k, v in self.intervals.items()},
            "naive_std_errors": self.naive_std_errors,
            "grid_errors": self.grid_errors,
            "blocks": self.blocks,
            "model_cell_mm": self.model_cell_mm,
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
def prepare(
    rec: Recording, max_frames: int = MAX_FRAMES, model_cell_mm: float = MODEL_CELL_MM
) -> RunData:
    """The commands that ran with their start times, the measured grids between passes, and
    how the camera sees the model's grid."""
    if rec.dry_run:
        raise InputError(f"{rec.path}: a dry run (beam off) says nothing about heating")
    commands, starts, ends = executed(rec)
    if not commands:
        raise InputError(f"{rec.path}: no command of the plan ran, nothing to calibrate on")
    if len(rec.measured) == 0:
        raise InputError(f"{rec.path}: no measured grids (no camera), calibration needs them")
    t = rec.measured.t
    during = during_passes(t, commands, starts, ends)
    flat = rec.measured.fields.reshape(len(t), -1)
    has_data = np.isfinite(flat).any(axis=1)
    camera = rec.plan.machine.camera
    with np.errstate(all="ignore"):
        peak = np.nanmax(np.where(np.isfinite(flat), flat, -np.inf), axis=1)
    unsaturated = peak < camera.saturation_c - SATURATION_MARGIN_C
    keep = np.nonzero(~during & has_data & unsaturated & (t >= starts[0]))[0]
    if len(keep) < 3:
        raise InputError(
            f"{rec.path}: only {len(keep)} measured grids between passes, calibration needs more "
            "(was the camera on?)"
        )
    if len(keep) > max_frames:
        keep = keep[np.linspace(0, len(keep) - 1, max_frames).round().astype(int)]
    model_grid = refined(rec.plan.thermal, model_cell_mm)
    blocks = min(BLOCKS, len(keep))
    return RunData(
        name=str(rec.path),
        plan=rec.plan,
        commands=commands,
        starts=starts,
        ends=ends,
        frame_t=t[keep],
        frames=rec.measured.fields[keep],
        model_grid=model_grid,
        map_grid=rec.grid,
        seen=seen_by_camera(rec.plan, model_grid, rec.grid),
        block=np.arange(len(keep)) * blocks // len(keep),
    )


def seen_by_camera(
    plan: Plan, model_grid: ThermalGridSpec, map_grid: ThermalGridSpec | None = None
) -> sp.csr_matrix:
    """(ny·nx, my·mx): ``model_grid``'s excess over ambient as the plan's camera measures it
    on the plan's grid, recorded on ``map_grid`` (the plan's, or blocks of its cells)."""
    camera, spec = plan.machine.camera, plan.thermal
    optics = CameraOptics(
        Registration(camera.reference_mm, camera.reference_px),
        (camera.resolution_px[1], camera.resolution_px[0]),
        camera.psf_px,
    )
    seen, _ = optics.as_measured(
        (model_grid.origin_mm, model_grid.cell_mm, model_grid.shape),
        (spec.origin_mm, spec.cell_mm, spec.shape),
    )
    if map_grid is not None and tuple(map_grid.shape) != tuple(spec.shape):
        b = round(map_grid.cell_mm / spec.cell_mm)
        seen = (block_mean_matrix(spec.shape, b) @ seen).tocsr()
    return seen


def with_model_grid(run: RunData, model_grid: ThermalGridSpec) -> RunData:
    """``run`` replayed on another grid (for the discretisation error)."""
    return replace(
        run, model_grid=model_grid, seen=seen_by_camera(run.plan, model_grid, run.map_grid)
    )


def other_grid(spec: ThermalGridSpec, model_grid: ThermalGridSpec) -> ThermalGridSpec:
    """The grid the discretisation error is estimated against: cells twice as large (half the
    refinement), or, for a replay on the plan's own cells, half as large."""
    k = round(spec.cell_mm / model_grid.cell_mm)
    return refined(spec, spec.cell_mm / (k // 2 if k >= 2 else 2))


def refined(spec: ThermalGridSpec, max_cell_mm: float) -> ThermalGridSpec:
    """``spec`` with its cells split by the smallest integer factor that makes them at most
    ``max_cell_mm``: the same sheet, so the plan's cells are whole blocks of the new ones."""
    if not (max_cell_mm > 0 and math.isfinite(max_cell_mm)):
        raise InputError(f"the model's cell must be a positive number of mm, got {max_cell_mm}")
    k = max(1, math.ceil(spec.cell_mm / max_cell_mm - 1e-9))
    ny, nx = spec.shape
    return spec.model_copy(update={"cell_mm": spec.cell_mm / k, "shape": (ny * k, nx * k)})


# --- the model replay -----------------------------------------------------------------------
def replay_fields(run: RunData, material: Material) -> np.ndarray:
    """The model's field at each of ``run.frame_t`` as the camera measures it on the plan's
    grid (k, ny, nx), with ``material``.

    The replay is the controller's :class:`~laserfold.controller.twin.Twin` (the same timing
    rules and cut bookkeeping as the prediction logged during the run) on ``run.model_grid``,
    fed the recorded start and end of every command, each field then drawn through
    ``run.seen``.
    """
    from .twin import Twin

    twin = Twin(run.plan.model_copy(update={"material": material, "thermal": run.model_grid}))
    ambient = material.ambient_c
    out = np.empty(run.frames.shape, dtype=np.float64)

    def seen(field: np.ndarray) -> np.ndarray:
        excess = run.seen @ (field.ravel() - ambient)
        return (excess + ambient).reshape(run.frames.shape[1:])

    j = 0
    for cmd, started, finished in zip(run.commands, run.starts, run.ends, strict=True):
        if isinstance(cmd, DelayCommand):
            horizon = finished  # nothing happens in a delay: frames in it cool from its start
        else:
            horizon = max(finished - twin.model.pass_seconds(cmd.segment, cmd.speed_mm_s), started)
        while j < len(out) and run.frame_t[j] <= horizon:
            # nothing heats before the horizon: commit the cooling, so frames in a long
            # delay each cool on from the last rather than all from the delay's start
            twin.cool_to(float(run.frame_t[j]))
            out[j] = seen(twin.field_at(float(run.frame_t[j])))
            j += 1
        twin.execute(cmd, float(started), float(finished))
        while j < len(out) and run.frame_t[j] <= twin.t_s:
            out[j] = seen(twin.field_at(twin.t_s))  # a frame inside a pass (clock jitter)
            j += 1
    for k in range(j, len(out)):
        out[k] = seen(twin.field_at(float(run.frame_t[k])))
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


def block_labels(runs: Sequence[RunData]) -> np.ndarray:
    """The time block of every residual of :func:`field_residuals` (in its order), numbered
    across runs."""
    parts, offset = [], 0
    for run in runs:
        cells = np.isfinite(run.frames).reshape(len(run.frames), -1).sum(axis=1)
        parts.append(np.repeat(run.block + offset, cells))
        offset += int(run.block.max()) + 1
    return np.concatenate(parts)


def calibrate(
    recordings: Sequence[Recording],
    fit: Sequence[str] = DEFAULT_FIT,
    max_frames: int = MAX_FRAMES,
    model_cell_mm: float = MODEL_CELL_MM,
) -> Calibration:
    """Fit ``fit`` (names of :data:`FITTABLE`) to the measured grids of ``recordings``, the
    model replayed on cells of at most ``model_cell_mm``."""
    from scipy.optimize import least_squares

    unknown = [name for name in fit if name not in FITTABLE]
    if unknown or not fit:
        raise InputError(
            f"cannot fit {', '.join(unknown) or 'nothing'}: choose from {', '.join(FITTABLE)}"
        )
    runs = [prepare(rec, max_frames, model_cell_mm) for rec in recordings]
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
        diff_step=JACOBIAN_STEP,
        xtol=1e-4,
        ftol=1e-6,
        max_nfev=60,
    )
    fitted = values_of(result.x)
    r1 = field_residuals(runs, fitted)
    # the Jacobian of the raw residuals (least_squares's is scaled by the loss), stepping
    # inward from a bound
    jac = np.empty((len(r1), len(fit)))
    for i in range(len(fit)):
        step = JACOBIAN_STEP if result.x[i] + JACOBIAN_STEP <= upper[i] else -JACOBIAN_STEP
        x = result.x.copy()
        x[i] += step
        jac[:, i] = (fun(x) - r1) / step
    errors = block_errors(jac, r1, block_labels(runs))
    # the discretisation error: how far the fit would move on the other grid, by one
    # Gauss-Newton step from the solution (one more replay instead of a second fit)
    others = [with_model_grid(run, other_grid(run.plan.thermal, run.model_grid)) for run in runs]
    moved = field_residuals(others, fitted) - r1
    w = 1.0 / np.sqrt(1.0 + (r1 / LOSS_SCALE_C) ** 2)
    try:
        shift = -np.linalg.solve(jac.T @ (w[:, None] * jac), jac.T @ (w * moved))
    except np.linalg.LinAlgError:
        shift = np.full(len(fit), math.inf)
    log_std = np.hypot(errors.log_std, shift)
    half = np.hypot(errors.half_width, 1.96 * shift)
    std_errors = {n: fitted[n] * log_std[i] for i, n in enumerate(fit)}
    intervals = {
        n: (fitted[n] * math.exp(-half[i]), fitted[n] * math.exp(half[i]))
        for i, n in enumerate(fit)
    }
    max_before, max_after = max_errors(runs, initial), max_errors(runs, fitted)
    return Calibration(
        material=with_values(base, fitted),
        fitted=fitted,
        initial=initial,
        std_errors=std_errors,
        intervals=intervals,
        naive_std_errors={n: fitted[n] * errors.naive_log_std[i] for i, n in enumerate(fit)},
        grid_errors={n: fitted[n] * abs(float(shift[i])) for i, n in enumerate(fit)},
        blocks=errors.blocks,
        model_cell_mm=runs[0].model_grid.cell_mm,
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


@dataclass(frozen=True)
class BlockErrors:
    """Errors of log-scale parameters: standard deviations, 95 % half-widths, and the naive
    standard deviations for comparison."""

    log_std: np.ndarray
    half_width: np.ndarray
    naive_log_std: np.ndarray
    blocks: int


def block_errors(jac: np.ndarray, residuals: np.ndarray, labels: np.ndarray) -> BlockErrors:
    """Cluster-robust covariance of a least-squares fit whose residuals are independent
    between blocks (``labels``) but not within them.

    With the soft-L1 loss the fit solves ``Σ w·J·r = 0`` (``w`` its weights at the solution);
    the sandwich ``A⁻¹ B A⁻¹``, ``A = Jᵀ W J`` and ``B`` the sum over blocks of the outer
    products of each block's score ``J_bᵀ W_b r_b``, is that estimate's covariance whatever the
    correlation inside a block (the linearised block bootstrap). ``G/(G−1)`` corrects ``B``
    for the G blocks' own fit, and the interval takes Student's t on ``G − 1`` degrees of
    freedom, since B is estimated from only G scores.
    """
    from scipy.stats import t as student

    z = (residuals / LOSS_SCALE_C) ** 2
    w = 1.0 / np.sqrt(1.0 + z)  # the soft-L1 loss's weights ρ'(z)
    a = jac.T @ (w[:, None] * jac)
    n, p = jac.shape
    g = int(labels.max()) + 1
    scores = np.zeros((g, p))
    np.add.at(scores, labels, jac * (w * residuals)[:, None])
    b = scores.T @ scores * (g / max(g - 1, 1))
    nan = np.full(p, math.inf)
    try:
        a_inv = np.linalg.inv(a)
        naive_inv = np.linalg.inv(jac.T @ jac)
    except np.linalg.LinAlgError:
        return BlockErrors(nan, nan, nan, g)
    cov = a_inv @ b @ a_inv
    log_std = np.sqrt(np.maximum(np.diag(cov), 0.0))
    s2 = float(residuals @ residuals) / max(1, n - p)
    naive = np.sqrt(np.maximum(np.diag(naive_inv) * s2, 0.0))
    quantile = float(student.ppf(0.975, max(g - 1, 1)))
    return BlockErrors(log_std, quantile * log_std, naive, g)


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

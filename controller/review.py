"""Post-run thermal review: what the part saw against what the plan and the twin promised.

Pure computation on a decoded :class:`~laserfold.controller.rrd_read.Recording`; plotting and
HTML live in :mod:`review_report`, the command in :mod:`cli_review`.

Definitions (so the numbers can be checked by hand):

- *planned time* is the plan's own fabrication time; *actual time* runs from the first
  command's start to the last moment recorded.
- *peak* and *time-averaged maximum* are over the sheet-maximum series (trapezoidal average
  over each series' own samples).
- *RMSE / bias of the maximum*: measured minus predicted sheet maximum, predicted interpolated
  linearly at each measured sample; samples at or above the camera's saturation level are left
  out (a saturated reading is a lower bound, not a measurement) and counted.
- *seconds above T_u*: sample-and-hold time with the maximum above ``t_upper_c``, from the
  measurement when there is one, else from the prediction.
- *per crease / per cut peak*: the highest sheet maximum while that crease's (cut's) passes ran,
  from the samples tagged with those commands and the series at each pass's end (linear between
  the samples around it). The hottest spot during a pass is under or near the beam, so this is
  the temperature the crease saw, with full time resolution (grids are decimated, scalars are
  not). The pass ends count because a pass can be shorter than the sampling interval (the twin
  and the camera sample in wall time, so a simulated machine at ``time_scale=10`` takes a
  sample every machine second, and a 0.2 s fold pass often holds none of its own).
- *hottest moment*: the measured grid with the highest maximum (else the hottest predicted
  grid); its residual map is measured − the nearest predicted grid in time (at most
  ``PAIR_MAX_DT_S`` apart; the same pairing gives the RMSE over the sheet).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import asdict, dataclass, field
from typing import Any

import numpy as np

from laserfold.planner.planfile import Command, DelayCommand

from .rrd_read import Grids, Recording, Series

FAULT_LEVELS = ("ERROR", "CRITICAL")
#: a measured grid is compared with a predicted grid at most this far apart in time (s): the
#: writer keeps the other kind's next sample, a twin tick or a camera frame later
PAIR_MAX_DT_S = 0.25


@dataclass(frozen=True)
class PartPeak:
    """The peaks of one crease or cut."""

    id: int
    passes_planned: int
    passes_run: int
    #: the plan's own prediction (the highest ``predicted_max_c`` of its commands)
    planned_peak_c: float
    #: the twin's prediction for the run as it happened
    predicted_peak_c: float | None
    measured_peak_c: float | None


@dataclass(frozen=True)
class Hottest:
    t: float
    command: int
    measured_max_c: float | None
    predicted_max_c: float
    residual_mean_c: float | None
    residual_max_abs_c: float | None
    #: (ny, nx) measured − predicted (°C), NaN where nothing was measured; not in the JSON
    residual: np.ndarray | None = field(default=None, repr=False)
    predicted: np.ndarray | None = field(default=None, repr=False)


@dataclass(frozen=True)
class Review:
    job_id: str
    dry_run: bool
    completed: bool
    final_state: str | None
    final_reason: str
    planned_time_s: float
    #: from the first command's start to the end of the recording (connecting, homing and
    #: waiting before the first command are not fabrication time)
    actual_time_s: float
    #: fab_time at which the first command started
    first_start_s: float
    #: plan time up to the end of the last command that ran (equals planned time when complete)
    planned_time_to_stop_s: float
    commands_total: int
    commands_run: int
    #: where the run stopped when it did not complete: {command, op, crease|cut, t}
    stopped_at: dict[str, Any] | None
    planned_peak_c: float
    predicted_peak_c: float | None
    #: the part's predicted peak (what T_u bounds, ``planner.thermal_mask``): the commands that
    #: ran replayed at their recorded starts (``thermal.replay``); the recorded maximum above
    #: is where the hard limit holds (the part and large isolated scrap)
    peak_part_c: float | None
    measured_peak_c: float | None
    predicted_avg_max_c: float | None
    measured_avg_max_c: float | None
    rmse_max_c: float | None
    bias_max_c: float | None
    max_samples_compared: int
    #: the same, leaving out samples taken while a pass ran: the twin puts a pass where the
    #: marker reported it (up to a status poll late), so during passes the comparison mostly
    #: measures that latency; between passes it measures the model
    rmse_max_between_passes_c: float | None
    bias_max_between_passes_c: float | None
    saturated_samples: int
    #: RMSE of measured − predicted over every valid cell of the paired grids
    rmse_field_c: float | None
    seconds_above_t_upper: float
    seconds_above_t_upper_predicted: float
    seconds_above_t_upper_measured: float | None
    t_upper_c: float
    t_lower_c: float
    t_limit_c: float
    per_crease: list[PartPeak]
    per_cut: list[PartPeak]
    faults: list[dict[str, Any]]
    holds: list[dict[str, Any]]
    warnings: list[dict[str, Any]]
    hottest: Hottest | None
    problems: list[str]

    def to_json(self) -> dict[str, Any]:
        """The ``--json`` object: plain numbers, lists and strings (no arrays)."""
        out = asdict(self)
        if self.hottest is not None:
            out["hottest"] = {
                k: v for k, v in out["hottest"].items() if k not in ("residual", "predicted")
            }
        return out


# --- pure helpers ---------------------------------------------------------------------------
def time_average(series: Series) -> float | None:
    """Trapezoidal time average of a series; its single value when it has one sample."""
    if len(series) == 0:
        return None
    if len(series) == 1 or series.t[-1] <= series.t[0]:
        return float(series.value.mean())
    return float(np.trapezoid(series.value, series.t) / (series.t[-1] - series.t[0]))


def seconds_above(series: Series, threshold: float, end_s: float) -> float:
    """Sample-and-hold time (s) with the value above ``threshold``; the last sample holds to
    ``end_s``."""
    if len(series) == 0:
        return 0.0
    t_next = np.append(series.t[1:], max(end_s, series.t[-1]))
    return float(np.sum((t_next - series.t)[series.value > threshold]))


def max_residuals(
    predicted: Series, measured: Series, saturation_c: float
) -> tuple[np.ndarray, np.ndarray, int]:
    """Times and values of measured − predicted maximum at each usable measured sample, and
    how many samples were saturated.

    Measured samples outside the predicted series' time span are not compared.
    """
    if len(predicted) == 0 or len(measured) == 0:
        return np.zeros(0), np.zeros(0), 0
    inside = (measured.t >= predicted.t[0]) & (measured.t <= predicted.t[-1])
    saturated = measured.value >= saturation_c
    use = inside & ~saturated
    pred = np.interp(measured.t[use], predicted.t, predicted.value)
    return measured.t[use], measured.value[use] - pred, int(np.sum(inside & saturated))


def pair_grids(
    pred: Grids, meas: Grids, max_dt_s: float = PAIR_MAX_DT_S
) -> tuple[np.ndarray, np.ndarray]:
    """Indices (into ``pred``, into ``meas``) pairing each measured grid with the nearest
    predicted grid in time, when that is at most ``max_dt_s`` away."""
    if len(pred) == 0 or len(meas) == 0:
        return np.zeros(0, np.int64), np.zeros(0, np.int64)
    right = np.clip(np.searchsorted(pred.t, meas.t), 0, len(pred) - 1)
    left = np.clip(right - 1, 0, len(pred) - 1)
    nearest = np.where(np.abs(pred.t[left] - meas.t) <= np.abs(pred.t[right] - meas.t), left, right)
    ok = np.abs(pred.t[nearest] - meas.t) <= max_dt_s
    return nearest[ok], np.nonzero(ok)[0]


def command_starts(rec: Recording) -> dict[int, float]:
    """The actual start time of every command that ran: the earliest moment anything was
    recorded under its index (pass, event or sample)."""
    starts: dict[int, float] = {}

    def see(command: int, t: float) -> None:
        if command >= 0 and (command not in starts or t < starts[command]):
            starts[command] = t

    for p in rec.passes:
        see(p.command, p.t)
    for e in rec.events:
        see(e.command, e.t)
    for s in (rec.predicted_max, rec.measured_max):
        if len(s):
            commands, first = np.unique(s.command, return_index=True)
            for c, i in zip(commands, first, strict=True):
                see(int(c), float(s.t[i]))
    return dict(sorted(starts.items()))


def command_ends(rec: Recording, commands: Sequence[Command], starts: np.ndarray) -> np.ndarray:
    """When each command finished: a pass when its laser path was logged (``RunLog.laser_path``
    is called once the pass has run), else its start plus its nominal duration; a delay when
    the next command started."""
    logged = {p.command: p.t for p in rec.passes}
    ends = np.empty(len(commands))
    for i, (cmd, t) in enumerate(zip(commands, starts, strict=True)):
        if isinstance(cmd, DelayCommand):
            ends[i] = starts[i + 1] if i + 1 < len(commands) else t + cmd.seconds
        else:
            (x0, y0), (x1, y1) = cmd.segment
            nominal = t + math.hypot(x1 - x0, y1 - y0) / cmd.speed_mm_s
            ends[i] = max(logged.get(cmd.index, nominal), t)
    return ends


def executed(rec: Recording) -> tuple[list[Command], np.ndarray, np.ndarray]:
    """The plan commands that ran, in order, with their recorded starts and ends (s)."""
    starts_by_index = command_starts(rec)
    by_index = {c.index: c for c in rec.plan.commands}
    commands = [by_index[i] for i in starts_by_index if i in by_index]
    starts = np.maximum.accumulate(np.array([starts_by_index[c.index] for c in commands] or [0.0]))
    starts = starts[: len(commands)]
    return commands, starts, command_ends(rec, commands, starts)


def during_passes(
    t: np.ndarray, commands: Sequence[Command], starts: np.ndarray, ends: np.ndarray
) -> np.ndarray:
    """Which of the times ``t`` fall while a pass (cut or fold) ran."""
    mask = np.zeros(len(t), dtype=bool)
    for cmd, a, b in zip(commands, starts, ends, strict=True):
        if not isinstance(cmd, DelayCommand):
            mask |= (t >= a) & (t <= b)
    return mask


def _peak_of_passes(series: Series, commands: set[int], ends: np.ndarray) -> float | None:
    """The highest sample tagged with one of ``commands`` and the series at the passes' ``ends``
    (s) that fall within its samples; None when there is neither."""
    if not commands or len(series) == 0:
        return None
    tagged = series.value[np.isin(series.command, list(commands))]
    ends = ends[(ends >= series.t[0]) & (ends <= series.t[-1])]
    candidates = np.concatenate([tagged, np.interp(ends, series.t, series.value)])
    return float(candidates.max()) if len(candidates) else None


def _part_peaks(rec: Recording, kind: str, ran: set[int]) -> list[PartPeak]:
    commands, _, ends = executed(rec)
    end_of = {c.index: float(e) for c, e in zip(commands, ends, strict=True)}
    by_part: dict[int, list[Any]] = {}
    for cmd in rec.plan.commands:
        if cmd.op == kind:
            by_part.setdefault(cmd.crease if kind == "fold" else cmd.cut, []).append(cmd)  # type: ignore[union-attr]
    out = []
    for part, cmds in sorted(by_part.items()):
        indices = {c.index for c in cmds}
        pass_ends = np.array([end_of[i] for i in indices if i in end_of])
        out.append(
            PartPeak(
                id=part,
                passes_planned=len(cmds),
                passes_run=len(indices & ran),
                planned_peak_c=max(c.predicted_max_c for c in cmds),
                predicted_peak_c=_peak_of_passes(rec.predicted_max, indices, pass_ends),
                measured_peak_c=_peak_of_passes(rec.measured_max, indices, pass_ends),
            )
        )
    return out


def _hottest(rec: Recording) -> Hottest | None:
    pred, meas = rec.predicted, rec.measured
    if len(pred) == 0:
        return None
    ip, im = pair_grids(pred, meas)
    with np.errstate(all="ignore"):
        meas_max = np.array(
            [np.nanmax(f) if np.isfinite(f).any() else -np.inf for f in meas.fields[im]]
        )
    if len(im) and np.isfinite(meas_max).any():
        k = int(np.argmax(meas_max))
        p_field, m_field = pred.fields[ip[k]], meas.fields[im[k]]
        residual = m_field - p_field
        valid = np.isfinite(residual)
        return Hottest(
            t=float(meas.t[im[k]]),
            command=int(meas.command[im[k]]),
            measured_max_c=float(meas_max[k]),
            predicted_max_c=float(np.nanmax(p_field)),
            residual_mean_c=float(residual[valid].mean()) if valid.any() else None,
            residual_max_abs_c=float(np.abs(residual[valid]).max()) if valid.any() else None,
            residual=residual,
            predicted=p_field,
        )
    with np.errstate(all="ignore"):
        k = int(np.argmax([np.nanmax(f) if np.isfinite(f).any() else -np.inf for f in pred.fields]))
    return Hottest(
        t=float(pred.t[k]),
        command=int(pred.command[k]),
        measured_max_c=None,
        predicted_max_c=float(np.nanmax(pred.fields[k])),
        residual_mean_c=None,
        residual_max_abs_c=None,
        residual=None,
        predicted=pred.fields[k],
    )


def _field_rmse(rec: Recording) -> float | None:
    ip, im = pair_grids(rec.predicted, rec.measured)
    if not len(ip):
        return None
    diff = rec.measured.fields[im] - rec.predicted.fields[ip]
    valid = np.isfinite(diff)
    return float(np.sqrt(np.mean(diff[valid] ** 2))) if valid.any() else None


def _peak_part(rec: Recording) -> float | None:
    """The part's predicted peak over the commands that ran, each pass at the end of its
    recorded interval as the twin places it (None when none ran or the run was dry: the beam
    never heated the part)."""
    from laserfold.planner.thermal import replay

    commands, starts, ends = executed(rec)
    if not commands or rec.dry_run:
        return None
    lit = np.array([c.op != "delay" for c in commands])
    durations = np.array([c.duration_s for c in commands])
    at = np.where(lit, np.maximum(ends - durations, starts), starts)
    at = np.maximum.accumulate(at)
    return replay(rec.plan, start_times=list(at), scrap=False, commands=commands).peak_c


def _event_dict(e: Any) -> dict[str, Any]:
    return {"t": e.t, "command": e.command, "level": e.level, "text": e.text}


def _finite_or_none(x: float | None) -> float | None:
    return None if x is None or not math.isfinite(x) else float(x)


# --- the review -----------------------------------------------------------------------------
def review(rec: Recording) -> Review:
    """All the numbers of a post-run review of ``rec``."""
    plan, machine = rec.plan, rec.plan.machine
    starts = command_starts(rec)
    ran = set(starts)
    by_index = {c.index: c for c in plan.commands}
    last = max(ran) if ran else None
    first_start = min(starts.values()) if starts else 0.0
    completed = rec.final_state == "completed"

    stopped_at = None
    if not completed:
        stopped_at = {"command": last, "t": rec.end_time_s}
        if last is not None and last in by_index:
            cmd = by_index[last]
            stopped_at["op"] = cmd.op
            if cmd.op == "fold":
                stopped_at["crease"] = cmd.crease
            elif cmd.op == "cut":
                stopped_at["cut"] = cmd.cut
    planned_to_stop = (
        plan.summary.fabrication_time_s
        if completed or last is None or last not in by_index
        else by_index[last].start_s + by_index[last].duration_s
    )

    res_t, residuals, saturated = max_residuals(
        rec.predicted_max, rec.measured_max, machine.camera.saturation_c
    )
    between = residuals[~during_passes(res_t, *executed(rec))]
    above_pred = seconds_above(rec.predicted_max, machine.t_upper_c, rec.end_time_s)
    above_meas = (
        seconds_above(rec.measured_max, machine.t_upper_c, rec.end_time_s)
        if len(rec.measured_max)
        else None
    )
    faults = [_event_dict(e) for e in rec.events if e.level in FAULT_LEVELS]
    # a guard's hold is logged at ERROR: it is both a hold and a fault
    holds = [_event_dict(e) for e in rec.events if e.text.lower().startswith("hold")]
    warns = [
        _event_dict(e)
        for e in rec.events
        if e.level == "WARN" and not e.text.lower().startswith("hold")
    ]
    if rec.final_state in ("failed", "aborted", "interrupted") and not faults:
        faults.append(
            {
                "t": rec.end_time_s,
                "command": last,
                "level": "ERROR",
                "text": f"job {rec.final_state}: {rec.final_reason}".rstrip(": "),
            }
        )
    problems = list(rec.problems)
    if len(rec.measured_max) == 0:
        problems.append("no measured temperatures (no camera): measured figures are absent")

    return Review(
        job_id=rec.job_id,
        dry_run=rec.dry_run,
        completed=completed,
        final_state=rec.final_state,
        final_reason=rec.final_reason,
        planned_time_s=plan.summary.fabrication_time_s,
        actual_time_s=rec.end_time_s - first_start,
        first_start_s=first_start,
        planned_time_to_stop_s=planned_to_stop,
        commands_total=len(plan.commands),
        commands_run=len(ran),
        stopped_at=stopped_at,
        planned_peak_c=plan.summary.peak_temp_c,
        predicted_peak_c=float(rec.predicted_max.value.max()) if len(rec.predicted_max) else None,
        peak_part_c=_peak_part(rec),
        measured_peak_c=float(rec.measured_max.value.max()) if len(rec.measured_max) else None,
        predicted_avg_max_c=time_average(rec.predicted_max),
        measured_avg_max_c=time_average(rec.measured_max),
        rmse_max_c=float(np.sqrt(np.mean(residuals**2))) if len(residuals) else None,
        bias_max_c=float(residuals.mean()) if len(residuals) else None,
        max_samples_compared=len(residuals),
        rmse_max_between_passes_c=float(np.sqrt(np.mean(between**2))) if len(between) else None,
        bias_max_between_passes_c=float(between.mean()) if len(between) else None,
        saturated_samples=saturated,
        rmse_field_c=_finite_or_none(_field_rmse(rec)),
        seconds_above_t_upper=above_meas if above_meas is not None else above_pred,
        seconds_above_t_upper_predicted=above_pred,
        seconds_above_t_upper_measured=above_meas,
        t_upper_c=machine.t_upper_c,
        t_lower_c=machine.t_lower_c,
        t_limit_c=machine.t_limit_c,
        per_crease=_part_peaks(rec, "fold", ran),
        per_cut=_part_peaks(rec, "cut", ran),
        faults=faults,
        holds=holds,
        warnings=warns,
        hottest=_hottest(rec),
        problems=problems,
    )

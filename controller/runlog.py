"""The run recording: one rerun ``.rrd`` file per job, written while the job runs.

The recording is the whole record of a run: a review or a calibration needs nothing else, so
the plan itself (thresholds, net, planned timeline, profiles) is stored in it as static data.

Layout (format ``laserfold.runlog/1``; :mod:`laserfold.controller.rrd_read` reads it back):

- timelines ``fab_time`` (seconds of machine time since the job started) and ``command``
  (the plan index of the command executing at that moment);
- static: ``job`` (format, job id, dry run, start time), ``plan`` (the plan JSON),
  ``sheet/grid`` (the thermal grid spec), ``sheet/outline`` and ``sheet/creases`` (mm);
- ``sheet/predicted``, ``sheet/measured``: maps on ``sheet/grid``, blocks of the plan's cells
  about the camera's pixel on the sheet (:mod:`map_blocks`: predicted block maxima, measured
  block means; the twin and the guard keep the plan's cells);
- ``sheet/predicted``, ``sheet/measured``, ``camera/frame``: temperature images in °C as
  float16 (NaN = no data), so that hovering a map in the viewer reads °C; half the bytes of
  float32, as many as the uint16 centi-kelvin of format 1 (which :mod:`rrd_read` still reads).
  float16 steps are 0.03 °C below 64 °C, 0.06 °C to 128 °C and 0.125 °C to 256 °C: finer than
  any camera's noise and than the model's error;
- ``sheet/difference``: measured − predicted (°C) at measured grids, at most one per
  ``difference_interval_s`` plus each new largest disagreement (the live view's third map);
- ``temperature/max/predicted``, ``temperature/max/measured``: the sheet maximum (°C), every
  sample; ``temperature/threshold/*``: T_u, T_l and the hard limit as lines for the viewer,
  logged at the start, about once a second while it runs (so a live plot shows them) and at
  the end;
- ``plan/summary``: the plan in a few lines of Markdown for the viewer;
- the blueprint (:mod:`run_view`): the viewer's layout, sent with the recording in a blueprint
  store of the same file and stream (``rerun.chunk.RrdReader(path).blueprints()``);
- ``laser/path``: one line strip per pass with its power; ``events``: a text log;
  ``model/folded``: the model's mesh where the net folded by the crease angles reached so far
  puts it (:class:`~laserfold.planner.kinematics.FoldedMesh`; flat at the start, then after
  fold passes, :meth:`RunLog.pass_done`); ``job/final``: the final state and reason at close.

Decimation keeps a job at about 1.3 MB per minute (``bench/review.py``: 20 MB for a 16-minute
job at the controller's rates, 50 × 50 grid, 160 × 120 camera) instead of ~26 MB per minute
undecimated. The scalar maxima keep every sample; grids are kept every ``grid_interval_s``
(0.5 s) *and* whenever their maximum beats every earlier one, so the hottest moment is always
there for the residual map. Predicted grids come at the twin's ticks and measured ones at camera
frames, so when one kind is kept the other's sample of the same instant, or else its next one,
is kept too: the review pairs each measured grid with the nearest predicted grid, at most a tick
or a frame away. Camera frames (which the measured grid already carries) are kept every
``camera_interval_s`` (5 s) and at new peaks, for looking at; the folded mesh at most every
``mesh_interval_s`` and always its last state.

rerun's batcher writes to the file every ``flush_s`` (0.2 s), so a crash loses at most that
much; a file without the final state was not closed (crash, or still being written).

Live view (optional, :mod:`laserfold.controller.live_view`): with ``live_url`` the same stream
also goes to a rerun gRPC proxy (``rr.GrpcSink`` beside the ``rr.FileSink``). The file stays
the record; the proxy's copy is best effort: rerun's gRPC client sends from its own thread,
so logging never waits for it, and a proxy that dies mid-job changes nothing for the job or
its file (``close()`` took 1-10 ms with the proxy killed mid-run). Two waits of rerun 0.41's
client are kept out of the job: set-up waits 5 s for a proxy that is not listening, so the
recording starts file-only when nothing listens; and the final disconnect waits without a
bound for a proxy that is alive but frozen, so close waits ``LIVE_DISCONNECT_S`` for it (the
file is complete before) and leaves the client to finish when the connection breaks.
``tests/test_live_view.py`` bounds close at 2 s in each case.

Conventions for :meth:`RunLog.event` that the review relies on: faults at level ``ERROR`` (or
``CRITICAL``); a hold's text starts with "hold" (at ``WARN`` for a requested pause, ``ERROR``
when a guard tripped); everything else at ``INFO``.
"""

from __future__ import annotations

import logging
import math
import socket
import threading
from dataclasses import dataclass
from datetime import UTC, datetime
from pathlib import Path
from types import TracebackType
from urllib.parse import urlsplit

import numpy as np
import rerun as rr

from laserfold.planner.errors import InputError
from laserfold.planner.kinematics import FoldedMesh
from laserfold.planner.planfile import Command, DelayCommand, FoldCommand, Plan, ThermalGridSpec

from . import run_view
from .map_blocks import block_factor, block_grid, block_max, block_mean

log = logging.getLogger(__name__)

RUNLOG_FORMAT = "laserfold.runlog/1"
#: how temperature images are stored: ``celsius-f16`` (this writer) or ``centikelvin-u16``
#: (recordings made before the viewer read °C; same layout otherwise)
GRID_ENCODING = "celsius-f16"
APPLICATION_ID = "laserfold"

#: Kelvin offset of the centi-kelvin encoding of format-1 grids; code 0 is "no data"
KELVIN_OFFSET_C = 273.15

#: how long close() waits for the live view's connection to finish (s)
LIVE_DISCONNECT_S = 0.5

LEVELS = ("CRITICAL", "ERROR", "WARN", "INFO", "DEBUG", "TRACE")

_CUT_COLOR = (230, 60, 40)
_FOLD_COLOR = (40, 180, 80)
#: the folded shape's colour: stainless steel
_SHEET_COLOR = (175, 180, 190)


def decode_centikelvin(ck: np.ndarray) -> np.ndarray:
    """uint16 centi-kelvin (the grids of the first recordings) → float32 °C, NaN where the
    code is 0 (no data)."""
    ck = np.asarray(ck)
    out = ck.astype(np.float32) / np.float32(100.0) - np.float32(KELVIN_OFFSET_C)
    out[ck == 0] = np.nan
    return out


def encode_celsius(celsius: np.ndarray) -> np.ndarray:
    """°C (NaN = no data) → the float16 °C the recording stores (the viewer shows °C)."""
    with np.errstate(over="ignore"):
        return np.asarray(celsius, dtype=np.float16)


def _proxy_listens(url: str) -> bool:
    """Whether the gRPC proxy at ``url`` (``rerun+http://host:port/proxy``) takes connections
    now: set-up with rerun's gRPC sink waits 5 s for one that does not."""
    parts = urlsplit(url)
    if parts.hostname is None or parts.port is None:
        raise ValueError(f"live view URL {url!r} has no host and port")
    try:
        with socket.create_connection((parts.hostname, parts.port), timeout=0.5):
            return True
    except OSError:
        return False


@dataclass
class Keyframes:
    """Which samples of a stream to keep: one per ``interval_s``, plus every new peak.

    Pure bookkeeping, separate from I/O so it can be tested on its own.
    """

    interval_s: float
    last_t: float = -math.inf
    peak: float = -math.inf

    def due(self, t: float, value: float) -> bool:
        """Whether the sample ``value`` at time ``t`` is kept; updates the state if so."""
        new_peak = math.isfinite(value) and value > self.peak
        if new_peak or t - self.last_t >= self.interval_s:
            self.last_t = t
            if new_peak:
                self.peak = value
            return True
        return False


class RunLog:
    """The recording of one job. Every method is thread-safe and cheap enough to call per frame.

    ``path``'s directory must exist; the file is created (or replaced) at once. Use as a context
    manager, or call :meth:`close` with the final job state. ``live_url``: also stream to this
    rerun gRPC proxy (``rerun+http://…/proxy``), best effort. ``grid``: the cells of the
    temperature maps when they are not the plan's (``simulate --refine``), recorded as they
    are; the plan's cells are recorded on blocks about the camera's pixel (:mod:`map_blocks`).
    """

    def __init__(
        self,
        path: str | Path,
        *,
        job_id: str,
        plan: Plan,
        dry_run: bool = False,
        grid_interval_s: float = 0.5,
        camera_interval_s: float = 5.0,
        mesh_interval_s: float = 1.0,
        difference_interval_s: float = 1.0,
        flush_s: float = 0.2,
        live_url: str | None = None,
        grid: ThermalGridSpec | None = None,
    ) -> None:
        path = Path(path)
        if not path.parent.is_dir():
            raise InputError(
                f"{path}: cannot write the run log, directory {path.parent} does not exist"
            )
        if path.is_dir():
            raise InputError(f"{path}: cannot write the run log, it is a directory")
        try:
            path.touch()
        except OSError as e:
            raise InputError(f"{path}: cannot write the run log ({e.strerror})") from e
        self.path = path
        self.job_id = job_id
        self.plan = plan
        #: the cells the maps are given on (the plan's, unless a replay on other cells says
        #: so) and the blocks they are recorded on: a run's about the camera's pixel
        #: (:mod:`map_blocks`); a replay's on its own cells, which are what it is for
        self.field_grid = grid or plan.thermal
        self._block = block_factor(plan) if grid is None else 1
        self.grid = block_grid(self.field_grid, self._block)
        self._shape = tuple(self.field_grid.shape)
        self._live = live_url is not None and _proxy_listens(live_url)
        if live_url is not None and not self._live:
            log.warning(
                "run log %s: no live view at %s, recording to the file only", path, live_url
            )
        self._lock = threading.Lock()
        self._t = 0.0
        self._command: int | None = None
        self._closed = False
        self._grid_interval_s = grid_interval_s
        self._grid_clock = -math.inf
        self._grid_peaks = {"predicted": -math.inf, "measured": -math.inf}
        #: kinds whose next grid is kept because the other kind's was (pairs for residuals)
        self._follow: set[str] = set()
        self._logged_t = dict.fromkeys(self._grid_peaks, -math.inf)
        self._pending: dict[str, tuple[float, np.ndarray]] = {}
        self._camera = Keyframes(camera_interval_s)
        self._difference = Keyframes(difference_interval_s)
        #: the twin's latest field, for measured − predicted (the twin runs ahead of the camera)
        self._last_predicted: np.ndarray | None = None
        self._thresholds_t = -math.inf
        self._mesh_interval_s = mesh_interval_s
        self._mesh_last_t = -math.inf
        self._mesh_pending: tuple[float, int | None, np.ndarray, np.ndarray] | None = None
        #: the net folded by the angles reached so far (built before the job: numba compiles)
        self._shape_of = FoldedMesh(plan.net)
        self._crease_at = {c.id: k for k, c in enumerate(plan.net.creases)}
        self._angles = np.zeros(len(plan.net.creases))
        self._rec = rr.RecordingStream(
            APPLICATION_ID,
            recording_id=job_id,
            batcher_config=rr.ChunkBatcherConfig(flush_tick=flush_s),
        )
        if self._live:
            self._rec.set_sinks(rr.FileSink(path), rr.GrpcSink(live_url))
        else:
            self._rec.save(path)
        self._rec.send_recording_name(f"laserfold job {job_id}")
        self._rec.send_blueprint(run_view.blueprint(plan, self.grid))
        self._log_static(dry_run)
        self._stamp()
        self._log_thresholds()
        self._log_shape()

    # --- static content -----------------------------------------------------------------------
    def _log_static(self, dry_run: bool) -> None:
        plan, rec = self.plan, self._rec
        started = datetime.now(UTC).isoformat(timespec="seconds")
        rec.log(
            "job",
            rr.AnyValues(
                format=RUNLOG_FORMAT,
                job_id=self.job_id,
                dry_run=bool(dry_run),
                started_utc=started,
                grid_encoding=GRID_ENCODING,
            ),
            static=True,
        )
        rec.log(
            "plan", rr.TextDocument(plan.model_dump_json(), media_type="text/plain"), static=True
        )
        summary = run_view.plan_summary(
            plan, job_id=self.job_id, dry_run=dry_run, started_utc=started.replace("+00:00", "")
        )
        rec.log(run_view.SUMMARY, rr.TextDocument(summary, media_type="text/markdown"), static=True)
        spec = self.grid
        rec.log(
            "sheet/grid",
            rr.AnyValues(
                origin_mm=list(spec.origin_mm), cell_mm=spec.cell_mm, shape=list(spec.shape)
            ),
            static=True,
        )
        outlines = [[*f.polygon, f.polygon[0]] for f in plan.net.faces]
        # thin (in screen points, whatever the zoom): the antenna's 191 outlines at rerun's
        # default width covered half of each heat map and took the mouse from it
        rec.log(
            "sheet/outline",
            rr.LineStrips2D(
                outlines, colors=[(160, 160, 160)], radii=rr.components.Radius.ui_points(0.5)
            ),
            static=True,
        )
        creases = plan.net.scanned_creases()
        if creases:
            rec.log(
                "sheet/creases",
                rr.LineStrips2D(
                    [c.segment for c in creases],
                    colors=[_FOLD_COLOR],
                    labels=[f"crease {c.id}" for c in creases],
                ),
                static=True,
            )
        # grid cell (row, col) lies at origin + cell·(col, row): the images share the outline's mm
        placement = rr.Transform3D(
            translation=[spec.origin_mm[0], spec.origin_mm[1], 0.0],
            scale=[spec.cell_mm, spec.cell_mm, 1.0],
        )
        heat = list(run_view.heat_range(plan))
        for name, colormap, value_range in (
            (run_view.PREDICTED, run_view.HEAT_COLORMAP, heat),
            (run_view.MEASURED, run_view.HEAT_COLORMAP, heat),
            (
                run_view.DIFFERENCE,
                run_view.DIFFERENCE_COLORMAP,
                list(run_view.difference_range(plan)),
            ),
        ):
            rec.log(name, placement, static=True)
            rec.log(
                name,
                rr.DepthImage.from_fields(meter=1.0, colormap=colormap, depth_range=value_range),
                static=True,
            )
        rec.log(
            "camera/frame",
            rr.DepthImage.from_fields(meter=1.0, colormap=run_view.HEAT_COLORMAP, depth_range=heat),
            static=True,
        )
        run_view.log_sheet_frame(rec)
        run_view.log_scales(rec, plan, spec)
        # passes over the outline they follow, not under it
        rec.log("laser/path", rr.LineStrips2D.from_fields(draw_order=40.0), static=True)
        for kind, color in (("predicted", (60, 120, 220)), ("measured", (220, 90, 40))):
            rec.log(
                f"temperature/max/{kind}",
                rr.SeriesLines(colors=[color], names=[f"{kind} maximum"], widths=[1.5]),
                static=True,
            )
        for path, style in run_view.threshold_styles(plan):
            rec.log(path, style, static=True)

    def _log_thresholds(self) -> None:
        self._thresholds_t = self._t
        m = self.plan.machine
        for name, value in (("upper", m.t_upper_c), ("lower", m.t_lower_c), ("limit", m.t_limit_c)):
            self._rec.log(f"temperature/threshold/{name}", rr.Scalars(value))

    # --- time ---------------------------------------------------------------------------------
    def set_time(self, fab_time_s: float, command: int | None = None) -> None:
        """Set the moment that the following calls describe (from any thread).

        ``fab_time_s`` is machine time since the job started; ``command`` the plan index now
        executing (None keeps the previous one).
        """
        if not math.isfinite(fab_time_s):
            raise ValueError(f"fab_time_s must be finite, got {fab_time_s}")
        with self._lock:
            self._t = float(fab_time_s)
            if command is not None:
                self._command = int(command)

    def _stamp(self) -> None:
        # rerun's time is per thread: stamp each log call from the shared state instead.
        self._rec.set_time("fab_time", duration=self._t)
        if self._command is not None:
            self._rec.set_time("command", sequence=self._command)

    # --- temperatures -------------------------------------------------------------------------
    def predicted(self, field: np.ndarray, max_c: float) -> None:
        """The twin's field (°C, the plan's grid shape) and the sheet maximum it predicts;
        recorded as block maxima (:mod:`map_blocks`)."""
        self._temperature("predicted", field, max_c)

    def measured(self, field: np.ndarray, max_c: float) -> None:
        """The registered camera field (°C, NaN = no data) and its maximum (NaN when none);
        recorded as block means (:mod:`map_blocks`)."""
        self._temperature("measured", field, max_c)

    def _temperature(self, kind: str, field: np.ndarray, max_c: float) -> None:
        field = np.asarray(field)
        if field.shape != self._shape:
            raise ValueError(
                f"{kind} field has shape {field.shape}, the plan's grid is {self._shape}"
            )
        pool = block_max if kind == "predicted" else block_mean
        field = pool(field, self._block)
        with self._lock:
            if self._closed:
                return
            self._stamp()
            if math.isfinite(max_c):
                self._rec.log(f"temperature/max/{kind}", rr.Scalars(float(max_c)))
            t = self._t
            if t - self._thresholds_t >= 1.0:
                self._log_thresholds()
            if kind == "predicted":
                self._last_predicted = np.array(field, dtype=np.float32)
            new_peak = math.isfinite(max_c) and max_c > self._grid_peaks[kind]
            if new_peak:
                self._grid_peaks[kind] = float(max_c)
            # one clock for both kinds: the first grid after each interval, the other follows
            own = new_peak or t - self._grid_clock >= self._grid_interval_s
            if own:
                self._grid_clock = max(self._grid_clock, t)
            followed = kind in self._follow
            self._follow.discard(kind)
            encoded = encode_celsius(field)
            if not (own or followed):
                self._pending[kind] = (t, encoded)
                return
            self._rec.log(f"sheet/{kind}", rr.DepthImage(encoded, meter=1.0))
            if kind == "measured":
                self._log_difference(field)
            self._pending.pop(kind, None)
            self._logged_t[kind] = t
            if not own:
                return  # kept only to pair with the other kind's grid: no chain of follows
            for other in self._grid_peaks:
                if other == kind or self._logged_t[other] == t:
                    continue
                pending = self._pending.pop(other, None)
                if pending is not None and pending[0] == t:
                    self._rec.log(f"sheet/{other}", rr.DepthImage(pending[1], meter=1.0))
                    self._logged_t[other] = t
                else:
                    self._follow.add(other)

    def _log_difference(self, measured: np.ndarray) -> None:
        """measured − the twin's latest field, kept per :attr:`_difference` (lock held)."""
        if self._last_predicted is None:
            return
        with np.errstate(invalid="ignore"):
            diff = np.asarray(measured, dtype=np.float32) - self._last_predicted
        finite = np.isfinite(diff)
        worst = float(np.abs(diff[finite]).max()) if finite.any() else -math.inf
        if self._difference.due(self._t, worst):
            self._rec.log(run_view.DIFFERENCE, rr.DepthImage(encode_celsius(diff), meter=1.0))

    def camera_frame(self, celsius: np.ndarray) -> None:
        """A raw camera frame (°C, NaN for invalid pixels), kept every ``camera_interval_s``."""
        celsius = np.asarray(celsius)
        if celsius.ndim != 2:
            raise ValueError(f"camera frame must be 2D, got shape {celsius.shape}")
        with self._lock:
            if self._closed:
                return
            peak = float(np.nanmax(celsius)) if np.isfinite(celsius).any() else -math.inf
            if self._camera.due(self._t, peak):
                self._stamp()
                self._rec.log("camera/frame", rr.DepthImage(encode_celsius(celsius), meter=1.0))

    # --- laser, events, shape -----------------------------------------------------------------
    def laser_path(self, segment: np.ndarray, power_w: float) -> None:
        """One pass of the beam along ``segment`` ((2, 2) mm) at ``power_w``, logged once the
        pass has run (at its end time, under its command index): calibration takes the pass's
        end from here."""
        seg = np.asarray(segment, dtype=np.float64)
        if seg.shape != (2, 2) or not np.isfinite(seg).all():
            raise ValueError(f"laser segment must be two finite (x, y) points, got {seg.tolist()}")
        threshold = 0.5 * (self.plan.material.fold_power_w + self.plan.material.cut_power_w)
        color = _CUT_COLOR if power_w >= threshold else _FOLD_COLOR
        with self._lock:
            if self._closed:
                return
            self._stamp()
            self._rec.log(
                "laser/path",
                rr.LineStrips2D([seg], colors=[color], radii=[0.3]),
                rr.AnyValues(power_w=float(power_w)),
            )

    def pass_done(self, cmd: Command) -> None:
        """A cut or fold pass has run (logged at its end): its laser path, and after a fold the
        folded shape with the pass's angle added to its crease. A delay logs nothing."""
        if isinstance(cmd, DelayCommand):
            return
        self.laser_path(np.asarray(cmd.segment, dtype=np.float64), cmd.power_w)
        if isinstance(cmd, FoldCommand):
            with self._lock:
                self._angles[self._crease_at[cmd.crease]] += cmd.angle_delta
            self._log_shape()

    def _log_shape(self) -> None:
        with self._lock:
            angles = self._angles.copy()
        triangles = self._shape_of.triangles(angles)
        self.folded(triangles.reshape(-1, 3), self._shape_of.faces)

    def event(self, text: str, level: str = "INFO") -> None:
        """A line of the event log: pass starts and ends, holds, faults, state changes."""
        level = "WARN" if level.upper() == "WARNING" else level.upper()
        if level not in LEVELS:
            raise ValueError(f"event level {level!r} is not one of {', '.join(LEVELS)}")
        with self._lock:
            if self._closed:
                return
            self._stamp()
            self._rec.log("events", rr.TextLog(text, level=level))

    def folded(self, vertices: np.ndarray, faces: np.ndarray) -> None:
        """The current folded shape ((n, 3) mm, (m, 3) vertex indices)."""
        v = np.asarray(vertices, dtype=np.float32)
        f = np.asarray(faces, dtype=np.uint32)
        if v.ndim != 2 or v.shape[1] != 3 or f.ndim != 2 or f.shape[1] != 3:
            raise ValueError(
                f"folded mesh needs (n, 3) vertices and (m, 3) faces, got {v.shape}, {f.shape}"
            )
        with self._lock:
            if self._closed:
                return
            if self._t - self._mesh_last_t >= self._mesh_interval_s:
                self._stamp()
                self._log_mesh(v, f)
                self._mesh_last_t = self._t
                self._mesh_pending = None
            else:
                self._mesh_pending = (self._t, self._command, v, f)

    def _log_mesh(self, v: np.ndarray, f: np.ndarray) -> None:
        # the triangles' normals at their corners (FoldedMesh shares no corners: flat faces)
        corners = v[f]
        normals = np.cross(corners[:, 1] - corners[:, 0], corners[:, 2] - corners[:, 0])
        length = np.linalg.norm(normals, axis=1, keepdims=True)
        normals = np.divide(normals, length, out=np.zeros_like(normals), where=length > 0)
        vertex_normals = np.zeros_like(v)
        np.add.at(vertex_normals, f.reshape(-1), np.repeat(normals, 3, axis=0))
        length = np.linalg.norm(vertex_normals, axis=1, keepdims=True)
        np.divide(vertex_normals, length, out=vertex_normals, where=length > 0)
        self._rec.log(
            run_view.FOLDED,
            rr.Mesh3D(
                vertex_positions=v,
                triangle_indices=f,
                vertex_normals=vertex_normals,
                albedo_factor=_SHEET_COLOR,
            ),
        )

    # --- the end ------------------------------------------------------------------------------
    def close(self, state: object, reason: str = "") -> None:
        """Record the final job state and why, then finish the file. A second call does nothing."""
        with self._lock:
            if self._closed:
                return
            if self._mesh_pending is not None:
                t, command, v, f = self._mesh_pending
                self._rec.set_time("fab_time", duration=t)
                if command is not None:
                    self._rec.set_time("command", sequence=command)
                self._log_mesh(v, f)
            self._stamp()
            self._log_thresholds()
            # a JobState enum or its string value
            final = str(getattr(state, "value", state))
            self._rec.log("job/final", rr.AnyValues(state=final, reason=str(reason)))
            self._closed = True
            try:
                self._rec.flush(timeout_sec=10.0)
            except RuntimeError as e:
                # close runs on every fault path: a slow disk must not turn into a second fault
                log.warning("run log %s: final flush incomplete (%s)", self.path, e)
            self._disconnect()

    def _disconnect(self) -> None:
        if not self._live:
            self._rec.disconnect()
            return
        # rerun's gRPC client waits without a bound for a proxy that took the connection and
        # then stopped answering (frozen); the file is flushed by now, so the job waits a
        # bounded time and the client finishes on its own once the connection breaks
        worker = threading.Thread(target=self._rec.disconnect, name="runlog-disconnect")
        worker.daemon = True
        worker.start()
        worker.join(LIVE_DISCONNECT_S)
        if worker.is_alive():
            log.warning("run log %s: the live view did not take the last data", self.path)

    @property
    def closed(self) -> bool:
        return self._closed

    def __enter__(self) -> RunLog:
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        if exc is None:
            self.close("completed")
        else:
            self.close("failed", f"{type(exc).__name__}: {exc}")

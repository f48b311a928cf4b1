"""Reading a run recording back with rerun's own reader (``rerun.chunk.RrdReader``).

The reader turns the chunks of a ``laserfold.runlog/1`` file (see :mod:`runlog`) into numpy
arrays sorted by ``fab_time``. It never fails with a traceback on a damaged file:

- a file that is not an RRD at all, or holds no laserfold plan, is an :class:`InputError`;
- a file cut off mid-write (crash, full disk, interrupted copy) is read up to its last complete
  message: rerun's reader refuses such a file whole, so the RRD framing (a 12-byte stream
  header, then messages of a little-endian u64 kind and u64 length followed by the payload) is
  walked to find that prefix, which rerun then reads. What was lost is listed in
  :attr:`Recording.problems`;
- a file without the final state was not closed (crash, or still running): also a problem,
  and the recording says so, so a review can report where the run stopped.
"""

from __future__ import annotations

import struct
import tempfile
import warnings
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow as pa
import pyarrow.compute as pc

from laserfold.planner.errors import InputError
from laserfold.planner.planfile import Plan, ThermalGridSpec, parse_plan

from .runlog import RUNLOG_FORMAT, decode_centikelvin

_STREAM_HEADER = 12
_MESSAGE_HEADER = 16
_MAGIC = b"RRF2"
_END_MESSAGE = 0
#: rerun's channel datatypes of the temperature images: uint16 centi-kelvin (the first
#: recordings), float16 / float32 °C
_CHANNEL_U16, _CHANNEL_F16, _CHANNEL_F32 = 8, 33, 34
_CELSIUS = {_CHANNEL_F16: "<f2", _CHANNEL_F32: "<f4"}


@dataclass(frozen=True)
class Series:
    """Scalar samples: times (s), the command executing then (−1 before the first), values."""

    t: np.ndarray
    command: np.ndarray
    value: np.ndarray

    def __len__(self) -> int:
        return len(self.t)


@dataclass(frozen=True)
class Grids:
    """Temperature images: times (s), commands, and fields (n, h, w) float32 °C, NaN = no data."""

    t: np.ndarray
    command: np.ndarray
    fields: np.ndarray

    def __len__(self) -> int:
        return len(self.t)


@dataclass(frozen=True)
class Event:
    t: float
    command: int
    level: str
    text: str


@dataclass(frozen=True)
class LaserPass:
    t: float
    command: int
    segment: np.ndarray
    power_w: float


@dataclass
class Recording:
    """Everything a run recording holds, decoded."""

    path: Path
    job_id: str
    dry_run: bool
    started_utc: str
    plan: Plan
    grid: ThermalGridSpec
    predicted_max: Series
    measured_max: Series
    predicted: Grids
    measured: Grids
    camera: Grids | None
    passes: list[LaserPass]
    events: list[Event]
    #: the last folded shape, (vertices (n, 3), faces (m, 3)), when one was logged
    folded: tuple[np.ndarray, np.ndarray] | None
    #: the state passed to ``RunLog.close``; None when the file was never closed
    final_state: str | None
    final_reason: str
    #: time of the last sample of any kind (s)
    end_time_s: float
    #: what is missing or damaged, one sentence each; empty for a complete file
    problems: list[str] = field(default_factory=list)

    @property
    def closed(self) -> bool:
        return self.final_state is not None


# --- framing recovery -----------------------------------------------------------------------
def complete_prefix(data: bytes) -> tuple[int, bool]:
    """Length of the longest prefix of whole RRD messages, and whether it reached the end message.

    Only the framing is read (lengths), never the payloads: rerun decodes those.
    """
    if len(data) < _STREAM_HEADER or data[:4] != _MAGIC:
        return 0, False
    offset = _STREAM_HEADER
    while offset + _MESSAGE_HEADER <= len(data):
        kind, length = struct.unpack_from("<QQ", data, offset)
        end = offset + _MESSAGE_HEADER + length
        if end > len(data):
            break
        if kind == _END_MESSAGE:
            return offset, True
        offset = end
    return offset, False


def _read_chunks(path: Path, content_drop: list[str]) -> tuple[list[Any], list[str]]:
    """All chunks of ``path`` (minus dropped entities), recovering a truncated file's prefix."""
    problems: list[str] = []
    try:
        return _stream(path, content_drop, problems), problems
    except RuntimeError as first:
        data = path.read_bytes()
        prefix, _ = complete_prefix(data)
        if prefix <= _STREAM_HEADER:
            raise InputError(f"{path}: not a readable rerun recording ({_short(first)})") from None
        with tempfile.TemporaryDirectory() as tmp:
            part = Path(tmp) / "prefix.rrd"
            part.write_bytes(data[:prefix])
            try:
                chunks = _stream(part, content_drop, problems)
            except RuntimeError as e:
                raise InputError(f"{path}: damaged rerun recording ({_short(e)})") from None
        problems.insert(
            0,
            f"the file is cut off or damaged after byte {prefix} of {len(data)}: "
            "only what precedes it was read",
        )
        return chunks, problems


def _stream(path: Path, content_drop: list[str], problems: list[str]) -> list[Any]:
    from rerun.chunk import RrdReader

    with warnings.catch_warnings():
        # a file without footer (crash, or still being written) is expected here
        warnings.simplefilter("ignore")
        try:
            stream = RrdReader(path).stream()
        except ValueError as e:
            raise InputError(f"{path}: {_short(e)}") from None
        if content_drop:
            stream = stream.drop(content=content_drop)
        chunks = []
        try:
            for chunk in stream:
                chunks.append(chunk)
        except RuntimeError as e:
            if not chunks:
                raise
            problems.append(f"reading stopped at a damaged message ({_short(e)})")
    return chunks


def _short(error: Exception) -> str:
    return str(error).strip().splitlines()[0] if str(error).strip() else type(error).__name__


# --- decoding -------------------------------------------------------------------------------
def _times(batch: pa.RecordBatch) -> tuple[np.ndarray, np.ndarray]:
    n = batch.num_rows
    names = batch.schema.names
    if "fab_time" in names:
        t = pc.cast(batch.column("fab_time"), pa.int64()).to_numpy(zero_copy_only=False) / 1e9
    else:
        t = np.zeros(n)
    if "command" in names:
        cmd = pc.fill_null(batch.column("command"), -1).to_numpy(zero_copy_only=False)
    else:
        cmd = np.full(n, -1, dtype=np.int64)
    return np.asarray(t, dtype=np.float64), np.asarray(cmd, dtype=np.int64)


def _first_values(column: pa.Array) -> list[Any]:
    """The first element of each row's component list (None for an empty or null row)."""
    return [row[0] if row else None for row in column.to_pylist()]


def _series(batches: list[pa.RecordBatch]) -> Series:
    ts, cs, vs = [], [], []
    for b in batches:
        if "Scalars:scalars" not in b.schema.names:
            continue
        t, c = _times(b)
        col = b.column("Scalars:scalars")
        lengths = pc.fill_null(pc.list_value_length(col), 0).to_numpy(zero_copy_only=False)
        values = pc.list_flatten(col).to_numpy(zero_copy_only=False)
        keep = lengths == 1
        if not keep.all():
            # rows with no scalar (cleared) are skipped; only one-value rows are samples
            starts = np.concatenate([[0], np.cumsum(lengths)[:-1]])
            values = values[starts[keep]]
        ts.append(t[keep])
        cs.append(c[keep])
        vs.append(np.asarray(values, dtype=np.float64))
    return _sorted_series(ts, cs, vs)


def _sorted_series(ts: list, cs: list, vs: list) -> Series:
    if not ts:
        return Series(np.zeros(0), np.zeros(0, np.int64), np.zeros(0))
    t, c, v = np.concatenate(ts), np.concatenate(cs), np.concatenate(vs)
    order = np.argsort(t, kind="stable")
    return Series(t[order], c[order], v[order])


def _grids(batches: list[pa.RecordBatch], shape: tuple[int, int] | None) -> Grids:
    ts, cs, fs = [], [], []
    for b in batches:
        if "DepthImage:buffer" not in b.schema.names or "DepthImage:format" not in b.schema.names:
            continue
        t, c = _times(b)
        inner = pc.list_flatten(b.column("DepthImage:buffer"))
        raw = pc.list_flatten(inner).to_numpy(zero_copy_only=False)
        sizes = pc.list_value_length(inner).to_numpy(zero_copy_only=False)
        formats = pc.list_flatten(b.column("DepthImage:format"))
        width = formats.field("width").to_numpy(zero_copy_only=False)
        height = formats.field("height").to_numpy(zero_copy_only=False)
        dtype = pc.fill_null(formats.field("channel_datatype"), 0).to_numpy(zero_copy_only=False)
        offsets = np.concatenate([[0], np.cumsum(sizes)])
        for i in range(len(sizes)):
            h, w = int(height[i]), int(width[i])
            if shape is not None and (h, w) != shape:
                continue
            data = raw[offsets[i] : offsets[i + 1]]
            if dtype[i] == _CHANNEL_U16 and sizes[i] == 2 * h * w:
                fs.append(decode_centikelvin(data.view("<u2").reshape(h, w)))
            elif dtype[i] in _CELSIUS and sizes[i] == np.dtype(_CELSIUS[dtype[i]]).itemsize * h * w:
                fs.append(data.view(_CELSIUS[dtype[i]]).reshape(h, w).astype(np.float32))
            else:
                continue
            ts.append(t[i])
            cs.append(c[i])
    if not fs:
        h, w = shape if shape is not None else (0, 0)
        return Grids(np.zeros(0), np.zeros(0, np.int64), np.zeros((0, h, w), np.float32))
    t_arr, c_arr = np.asarray(ts, dtype=np.float64), np.asarray(cs, dtype=np.int64)
    if len({f.shape for f in fs}) > 1:
        common = fs[-1].shape
        keep = [i for i, f in enumerate(fs) if f.shape == common]
        fs, t_arr, c_arr = [fs[i] for i in keep], t_arr[keep], c_arr[keep]
    order = np.argsort(t_arr, kind="stable")
    return Grids(t_arr[order], c_arr[order], np.stack(fs)[order])


def _events(batches: list[pa.RecordBatch]) -> list[Event]:
    out: list[Event] = []
    for b in batches:
        if "TextLog:text" not in b.schema.names:
            continue
        t, c = _times(b)
        texts = _first_values(b.column("TextLog:text"))
        levels = (
            _first_values(b.column("TextLog:level"))
            if "TextLog:level" in b.schema.names
            else [None] * len(texts)
        )
        for i, text in enumerate(texts):
            if text is not None:
                out.append(Event(float(t[i]), int(c[i]), levels[i] or "INFO", text))
    out.sort(key=lambda e: e.t)
    return out


def _passes(batches: list[pa.RecordBatch]) -> list[LaserPass]:
    out: list[LaserPass] = []
    for b in batches:
        if "LineStrips2D:strips" not in b.schema.names:
            continue
        t, c = _times(b)
        strips = b.column("LineStrips2D:strips").to_pylist()
        powers = (
            _first_values(b.column("power_w"))
            if "power_w" in b.schema.names
            else [None] * len(strips)
        )
        for i, row in enumerate(strips):
            if row and len(row[0]) >= 2:
                seg = np.asarray(row[0][:2], dtype=np.float64)
                value = powers[i]
                power = float(value) if value is not None else float("nan")
                out.append(LaserPass(float(t[i]), int(c[i]), seg, power))
    out.sort(key=lambda p: p.t)
    return out


def _last_mesh(batches: list[pa.RecordBatch]) -> tuple[np.ndarray, np.ndarray] | None:
    best: tuple[float, np.ndarray, np.ndarray] | None = None
    for b in batches:
        names = b.schema.names
        if "Mesh3D:vertex_positions" not in names or "Mesh3D:triangle_indices" not in names:
            continue
        t, _ = _times(b)
        i = int(np.argmax(t))
        if best is None or t[i] >= best[0]:
            v = np.asarray(b.column("Mesh3D:vertex_positions")[i].as_py(), dtype=np.float64)
            f = np.asarray(b.column("Mesh3D:triangle_indices")[i].as_py(), dtype=np.int64)
            best = (float(t[i]), v.reshape(-1, 3), f.reshape(-1, 3))
    return None if best is None else (best[1], best[2])


def _static_values(batch: pa.RecordBatch) -> dict[str, Any]:
    return {
        name: batch.column(name)[batch.num_rows - 1].as_py()
        for name in batch.schema.names
        if not name.startswith("rerun.")
    }


# --- the layout -----------------------------------------------------------------------------
@dataclass(frozen=True)
class BlueprintView:
    """One view of a recording's blueprint, as the viewer stores it."""

    #: rerun's view class: ``TimeSeries``, ``2D``, ``3D``, ``TextLog``, ``TextDocument``, …
    kind: str
    name: str
    origin: str
    #: the entity query: paths or ``$origin/**``-style expressions
    contents: tuple[str, ...]


def read_blueprint(path: str | Path) -> list[BlueprintView]:
    """The views of the blueprint sent with the recording at ``path`` (rerun keeps it in a
    store of its own in the same file); empty when there is none."""
    from rerun.chunk import RrdReader

    reader = RrdReader(Path(path))
    stores = reader.blueprints()
    if not stores:
        return []
    fields: dict[str, dict[str, Any]] = {}
    for chunk in reader.stream(store=stores[-1]):
        batch = chunk.to_record_batch()
        for name in batch.schema.names:
            if name.startswith(("ViewBlueprint:", "ViewContents:")):
                fields.setdefault(chunk.entity_path, {})[name] = batch.column(name)[-1].as_py()
    views = []
    for entity, values in fields.items():
        if "ViewBlueprint:class_identifier" not in values:
            continue
        query = fields.get(f"{entity}/ViewContents", {}).get("ViewContents:query") or []
        views.append(
            BlueprintView(
                kind=(values.get("ViewBlueprint:class_identifier") or [""])[0],
                name=(values.get("ViewBlueprint:display_name") or [""])[0],
                origin=(values.get("ViewBlueprint:space_origin") or [""])[0],
                contents=tuple(query),
            )
        )
    return sorted(views, key=lambda v: (v.kind, v.name))


# --- the front door -------------------------------------------------------------------------
def read_recording(path: str | Path, *, camera: bool = False) -> Recording:
    """Decode the run recording at ``path``. Camera frames are read only when ``camera``."""
    path = Path(path)
    if not path.is_file():
        raise InputError(f"{path}: no such run recording")
    # the viewer's own entities (difference map, colour bars) are not read back
    viewer_only = ["/sheet/difference", "/sheet/scale/**"]
    chunks, problems = _read_chunks(path, viewer_only + ([] if camera else ["/camera/**"]))
    static: dict[str, dict[str, Any]] = {}
    temporal: dict[str, list[pa.RecordBatch]] = {}
    for chunk in chunks:
        batch = chunk.to_record_batch()
        if chunk.is_static:
            static.setdefault(chunk.entity_path, {}).update(_static_values(batch))
        elif batch.num_rows:
            temporal.setdefault(chunk.entity_path, []).append(batch)

    def first(entity: str, key: str, default: Any) -> Any:
        value = static.get(entity, {}).get(key)
        if isinstance(value, list):
            return value[0] if value else default
        return default if value is None else value

    found = first("/job", "format", None)
    if found not in (None, RUNLOG_FORMAT):
        raise InputError(f"{path}: unsupported run log format {found!r}")
    plan_text = first("/plan", "TextDocument:text", None)
    if not plan_text:
        if problems:
            raise InputError(f"{path}: damaged run recording, its plan is lost ({problems[0]})")
        raise InputError(f"{path}: not a laserfold run recording (it holds no plan)")
    plan = parse_plan(plan_text, f"{path} (recorded plan)")
    # the maps' cells as recorded (a replay on finer cells records its own), else the plan's
    recorded = static.get("/sheet/grid", {})
    try:
        grid = ThermalGridSpec(
            origin_mm=recorded["origin_mm"], cell_mm=recorded["cell_mm"][0],
            shape=recorded["shape"],
        )  # fmt: skip
    except (KeyError, TypeError, IndexError, ValueError):
        grid = plan.thermal
    shape = (int(grid.shape[0]), int(grid.shape[1]))

    final_batches = temporal.get("/job/final", [])
    final_state, final_reason = None, ""
    for b in final_batches:
        values = _first_values(b.column("state")) if "state" in b.schema.names else []
        reasons = _first_values(b.column("reason")) if "reason" in b.schema.names else []
        if values:
            final_state = values[-1]
            final_reason = (reasons[-1] if reasons else "") or ""
    if final_state is None:
        problems.append("the recording was never closed (the run crashed or is still running)")

    ends = [float(_times(b)[0].max()) for bs in temporal.values() for b in bs]
    camera_grids = _grids(temporal.get("/camera/frame", []), None) if camera else None
    return Recording(
        path=path,
        job_id=str(first("/job", "job_id", "")),
        dry_run=bool(first("/job", "dry_run", False)),
        started_utc=str(first("/job", "started_utc", "")),
        plan=plan,
        grid=grid,
        predicted_max=_series(temporal.get("/temperature/max/predicted", [])),
        measured_max=_series(temporal.get("/temperature/max/measured", [])),
        predicted=_grids(temporal.get("/sheet/predicted", []), shape),
        measured=_grids(temporal.get("/sheet/measured", []), shape),
        camera=camera_grids,
        passes=_passes(temporal.get("/laser/path", [])),
        events=_events(temporal.get("/events", [])),
        folded=_last_mesh(temporal.get("/model/folded", [])),
        final_state=final_state,
        final_reason=final_reason,
        end_time_s=max(ends) if ends else 0.0,
        problems=problems,
    )

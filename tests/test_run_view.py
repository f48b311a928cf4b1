"""The viewer's layout and °C maps, read back from the .rrd file (issue #15's acceptance).

rerun 0.41 keeps the blueprint in a store of its own inside the same file (kind "blueprint",
same application id); :func:`read_blueprint` reads it with rerun's own reader.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pyarrow.compute as pc
from rerun.chunk import RrdReader
from runlog_support import bump, two_face_plan, write_synthetic_run

from laserfold.controller import run_view
from laserfold.controller.rrd_read import read_blueprint, read_recording


def _views(path: Path) -> dict[str, object]:
    return {v.name: v for v in read_blueprint(path)}


def test_the_recording_carries_its_layout_with_the_views_and_their_entities(tmp_path):
    plan = two_face_plan()
    path = tmp_path / "run.rrd"
    write_synthetic_run(path, plan)
    views = read_blueprint(path)
    by_kind: dict[str, list] = {}
    for v in views:
        by_kind.setdefault(v.kind, []).append(v)
    # one plot for maxima and thresholds together, not a plot per series
    (series,) = by_kind["TimeSeries"]
    assert series.origin == "/temperature" and series.contents == ("$origin/**",)
    images = {"/sheet/predicted", "/sheet/measured", "/sheet/difference"}
    maps = {c: v for v in by_kind["2D"] for c in v.contents if c in images}
    assert set(maps) == images and len({id(v) for v in maps.values()}) == 3
    lo, hi = run_view.heat_range(plan)
    assert lo == plan.material.ambient_c and hi == plan.machine.t_limit_c
    for image in ("/sheet/predicted", "/sheet/measured"):
        assert (
            "/sheet/scale/heat/**" in maps[image].contents
            and "/sheet/outline" in maps[image].contents
        )
        assert f"{lo:g} … {hi:g}" in maps[image].name and "°C" in maps[image].name
    assert "/sheet/scale/difference/**" in maps["/sheet/difference"].contents
    origins = {v.origin for v in views}
    assert {"/camera", "/events", "/plan/summary"} <= origins
    laser = next(v for v in by_kind["2D"] if "/laser/**" in v.contents)
    assert "/sheet/outline" in laser.contents
    assert [v.kind for v in views if v.origin == "/plan/summary"] == ["TextDocument"]
    assert [v.kind for v in views if v.origin == "/events"] == ["TextLog"]
    (shape,) = by_kind["3D"]  # the folded shape, which the run logs after every fold pass
    assert shape.origin == "/model/folded"


def _depth_images(path: Path, entity: str) -> list[tuple[int, np.ndarray]]:
    """(channel datatype, pixel values) of every temporal DepthImage at ``entity``."""
    out = []
    for chunk in RrdReader(path).stream():
        if chunk.entity_path != entity or chunk.is_static:
            continue
        batch = chunk.to_record_batch()
        formats = pc.list_flatten(batch.column("DepthImage:format"))
        kinds = formats.field("channel_datatype").to_numpy(zero_copy_only=False)
        for i, kind in enumerate(kinds):
            raw = np.asarray(batch.column("DepthImage:buffer")[i].as_py()[0], dtype=np.uint8)
            out.append((int(kind), raw.view("<f2")))
    return out


def test_heat_maps_hold_degrees_celsius_that_the_viewer_shows_on_hover(tmp_path):
    plan = two_face_plan()
    path = tmp_path / "run.rrd"
    write_synthetic_run(path, plan, measured_offset_c=2.0)
    hottest = float(bump(plan, (30.0, 20.0), 50.0).max())
    for entity, top in (("/sheet/predicted", hottest), ("/sheet/measured", hottest + 2.0)):
        images = _depth_images(path, entity)
        assert images and {kind for kind, _ in images} == {33}  # rerun's F16
        peak = max(float(np.nanmax(values)) for _, values in images)
        assert abs(peak - top) < 0.07  # °C itself: float16 steps are 1/16 °C at 64-128 °C
    # measured − predicted is +2 °C wherever both exist
    diffs = _depth_images(path, "/sheet/difference")
    assert diffs and all(np.allclose(v[np.isfinite(v)], 2.0, atol=0.01) for _, v in diffs)
    # the static colour mapping: the fixed range, the colormap, one unit per °C
    static = {}
    for chunk in RrdReader(path).stream():
        if chunk.entity_path == "/sheet/predicted" and chunk.is_static:
            static.update({k: chunk.to_record_batch().column(k)[0].as_py() for k in
                           chunk.to_record_batch().schema.names if k.startswith("DepthImage:")})  # fmt: skip
    assert static["DepthImage:depth_range"] == [list(run_view.heat_range(plan))]
    assert static["DepthImage:meter"] == [1.0]
    rec = read_recording(path)
    assert rec.predicted.fields.dtype == np.float32
    assert abs(float(np.nanmax(rec.measured.fields)) - (hottest + 2.0)) < 0.07


def test_the_plan_summary_is_a_short_human_document(tmp_path):
    plan = two_face_plan()
    text = run_view.plan_summary(plan, job_id="7", dry_run=True, started_utc="2026-12-16T15:00")
    assert text.startswith(f"# {plan.net.name}: job 7 (dry run")
    for needle in ("strategy", "planned time", f"T_u {plan.machine.t_upper_c:g} °C",
                   f"hard limit {plan.machine.t_limit_c:g} °C", "fold passes"):  # fmt: skip
        assert needle in text
    assert len(text) < 2000 and "{" not in text
    # the executor's recording ids are "<job>-<run>": words, not the id, in what people read
    first = run_view.plan_summary(plan, job_id="7-0", dry_run=False, started_utc="")
    assert first.startswith(f"# {plan.net.name}: job 7\n")
    resumed = run_view.plan_summary(plan, job_id="7-2", dry_run=False, started_utc="")
    assert resumed.startswith(f"# {plan.net.name}: job 7, resumed (run 2)\n")


def test_a_replay_on_finer_cells_records_and_reads_back_its_own_grid(tmp_path):
    from laserfold.controller.runlog import RunLog
    from laserfold.planner.planfile import ThermalGridSpec

    plan = two_face_plan()
    spec = plan.thermal
    fine = ThermalGridSpec(
        origin_mm=spec.origin_mm,
        cell_mm=spec.cell_mm / 2,
        shape=(2 * spec.shape[0], 2 * spec.shape[1]),
    )
    path = tmp_path / "sim.rrd"
    with RunLog(path, job_id="simulate", plan=plan, dry_run=True, grid=fine) as log:
        log.set_time(1.0, 0)
        log.predicted(np.full(fine.shape, 40.0), 40.0)
    rec = read_recording(path)
    assert rec.grid == fine and rec.predicted.fields.shape == (1, *fine.shape)
    assert float(rec.predicted.fields.max()) == 40.0

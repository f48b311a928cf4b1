"""The run recording: written with RunLog, read back with rerun's reader (rrd_read)."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.compute as pc
import pytest
from rerun.chunk import RrdReader
from runlog_support import bump, two_face_plan, write_synthetic_run

from laserfold.controller.rrd_read import Recording, complete_prefix, read_recording
from laserfold.controller.runlog import Keyframes, RunLog, decode_centikelvin, encode_celsius
from laserfold.planner.errors import InputError


def test_first_format_centikelvin_decodes_with_nan_as_no_data() -> None:
    back = decode_centikelvin(np.array([[29815, 42314, 0]], dtype=np.uint16))
    np.testing.assert_allclose(back[0, :2], [25.0, 149.99], atol=1e-4)
    assert np.isnan(back[0, 2])


def test_celsius_encoding_keeps_nan_and_reads_in_degrees() -> None:
    c = np.array([[25.0, 99.97, np.nan], [-20.0, 144.9, 1e6]])
    back = encode_celsius(c).astype(np.float64)
    assert np.isnan(back[0, 2]) and np.isinf(back[1, 2])  # out of range: never a wrong number
    np.testing.assert_allclose(back[0, :2], [25.0, 99.97], atol=0.032)
    np.testing.assert_allclose(back[1, :2], [-20.0, 144.9], atol=0.0625)


def test_keyframes_keep_one_per_interval_and_every_new_peak() -> None:
    k = Keyframes(1.0)
    kept = [k.due(t, v) for t, v in [(0.0, 30), (0.2, 29), (0.4, 31), (0.6, 30), (1.5, 20)]]
    assert kept == [True, False, True, False, True]


def test_recording_round_trip(tmp_path: Path) -> None:
    plan = two_face_plan()
    path = tmp_path / "run.rrd"
    write_synthetic_run(path, plan, measured_offset_c=2.0)
    rec = read_recording(path, camera=True)
    assert rec.problems == []
    assert rec.closed and rec.final_state == "completed"
    assert rec.job_id == "test-job" and not rec.dry_run
    assert rec.plan == plan
    assert rec.grid == plan.thermal
    # scalars: every sample, sorted, with the command that was executing
    assert len(rec.predicted_max) == len(rec.measured_max) > 50
    assert np.all(np.diff(rec.predicted_max.t) >= 0)
    np.testing.assert_allclose(rec.measured_max.value - rec.predicted_max.value, 2.0, atol=1e-9)
    assert set(rec.predicted_max.command) == {c.index for c in plan.commands}
    # grids: decimated, but the hottest instant is there for both, at the same times
    assert 0 < len(rec.predicted) < len(rec.predicted_max)
    np.testing.assert_array_equal(rec.predicted.t, rec.measured.t)
    assert rec.predicted.fields.shape[1:] == tuple(plan.thermal.shape)
    np.testing.assert_allclose(rec.measured.fields - rec.predicted.fields, 2.0, atol=0.02)
    hottest = rec.predicted_max.t[np.argmax(rec.predicted_max.value)]
    assert hottest in rec.predicted.t
    # laser passes, events, mesh, camera
    assert [p.command for p in rec.passes] == [c.index for c in plan.commands if c.op != "delay"]
    np.testing.assert_allclose(rec.passes[0].segment, plan.commands[0].segment)
    assert rec.passes[0].power_w == plan.commands[0].power_w
    assert rec.events[0].text == "pass start 0" and rec.events[0].level == "INFO"
    assert rec.folded is not None and rec.folded[1].shape == (4, 3)
    assert rec.camera is not None and rec.camera.fields.shape[1:] == (12, 16)
    assert rec.end_time_s == pytest.approx(plan.summary.fabrication_time_s, abs=1e-6)


def _meshes(path: Path, entity: str) -> list[tuple[float, np.ndarray]]:
    """(time, vertex positions (n, 3)) of every temporal Mesh3D at ``entity``, read with
    rerun's own reader, in time order."""
    out = []
    for chunk in RrdReader(path).stream():
        if chunk.entity_path != entity or chunk.is_static:
            continue
        batch = chunk.to_record_batch()
        t = pc.cast(batch.column("fab_time"), pa.int64()).to_numpy(zero_copy_only=False) / 1e9
        for i, row in enumerate(batch.column("Mesh3D:vertex_positions").to_pylist()):
            out.append((float(t[i]), np.asarray(row, dtype=np.float64)))
    return sorted(out, key=lambda m: m[0])


def _corners(vertices: np.ndarray) -> set[tuple[float, float, float]]:
    return {tuple(float(x) for x in np.round(v, 4) + 0.0) for v in vertices}


def test_the_folded_shape_turns_the_child_face_about_the_crease(tmp_path: Path) -> None:
    """Two 20 mm squares with the crease at x = 30, folded 90° in three passes: the child's
    far edge rises from x = 50 to straight above the crease (z = +20: a positive fold lifts
    the child toward the laser), the root stays flat, and each pass adds its angle."""
    plan = two_face_plan(fold_passes=3, target=np.pi / 2)
    path = tmp_path / "run.rrd"
    log = RunLog(path, job_id="fold", plan=plan, mesh_interval_s=0.0)
    for t, cmd in enumerate(plan.commands, start=1):
        log.set_time(float(t), cmd.index)
        log.pass_done(cmd)
    log.close("completed")
    meshes = _meshes(path, "/model/folded")
    folds = [t for t, cmd in enumerate(plan.commands, start=1) if cmd.op == "fold"]
    assert [t for t, _ in meshes] == [0.0, *folds]  # flat at the start, then after each pass
    root = {(10.0, 10.0, 0.0), (30.0, 10.0, 0.0), (30.0, 30.0, 0.0), (10.0, 30.0, 0.0)}
    assert _corners(meshes[0][1]) == root | {(50.0, 10.0, 0.0), (50.0, 30.0, 0.0)}
    far = 20.0 * np.array([np.cos(np.pi / 3), np.sin(np.pi / 3)])  # after two passes: 60°
    assert _corners(meshes[2][1]) == root | {
        (round(float(30.0 + far[0]), 4), y, round(float(far[1]), 4)) for y in (10.0, 30.0)
    }
    assert _corners(meshes[-1][1]) == root | {(30.0, 10.0, 20.0), (30.0, 30.0, 20.0)}
    # and the reader of the review finds the last shape
    folded = read_recording(path).folded
    assert folded is not None
    np.testing.assert_allclose(folded[0], meshes[-1][1], atol=1e-5)


def test_grid_decimation_bounds_the_file_size(tmp_path: Path) -> None:
    """Ten minutes of 8 Hz frames on a 50×30 grid: grids at 2 Hz, so about 2 MB per minute."""
    plan = two_face_plan()
    path = tmp_path / "long.rrd"
    log = RunLog(path, job_id="size", plan=plan)
    rng = np.random.default_rng(1)
    frames = 8 * 600
    for i in range(frames):
        t = i / 8
        field = bump(plan, (30.0, 20.0), 20.0 + 5 * np.sin(t)) + rng.normal(
            0, 0.3, plan.thermal.shape
        )
        log.set_time(t, i // 80)
        log.predicted(field, float(field.max()))
        log.measured(field, float(field.max()))
        log.camera_frame(field[:24, :32])
    log.close("completed")
    rec = read_recording(path)
    assert len(rec.predicted_max) == frames
    assert len(rec.predicted) < frames / 3
    bytes_per_minute = path.stat().st_size / 10
    assert bytes_per_minute < 2.5e6


def test_predicted_and_measured_grids_pair_up_whatever_the_call_order(tmp_path: Path) -> None:
    plan = two_face_plan()
    path = tmp_path / "pair.rrd"
    log = RunLog(path, job_id="pair", plan=plan, grid_interval_s=10.0)
    base = bump(plan, (20.0, 20.0), 10.0)
    log.set_time(0.0)
    log.predicted(base, float(base.max()))
    log.measured(base, float(base.max()))
    log.set_time(1.0)
    log.predicted(base, float(base.max()))  # not a new peak, interval not elapsed
    log.measured(base + 5, float(base.max() + 5))  # a new measured peak: both are kept
    log.close("completed")
    rec = read_recording(path)
    np.testing.assert_array_equal(rec.predicted.t, [0.0, 1.0])
    np.testing.assert_array_equal(rec.measured.t, [0.0, 1.0])


def test_grids_at_different_instants_pair_within_a_tick(tmp_path: Path) -> None:
    """The twin ticks at 20 Hz, the camera runs at 8.7 Hz: never at the same instant."""
    plan = two_face_plan()
    path = tmp_path / "ticks.rrd"
    log = RunLog(path, job_id="ticks", plan=plan, grid_interval_s=0.5)
    events = [(k * 0.05, "predicted") for k in range(400)]
    events += [(0.013 + k / 8.7, "measured") for k in range(170)]
    for t, kind in sorted(events):
        field = bump(plan, (20.0, 20.0), 10.0 + 5 * np.sin(t))
        log.set_time(t)
        getattr(log, kind)(field, float(field.max()))
    log.close("completed")
    rec = read_recording(path)
    assert 20 <= len(rec.measured) <= 60 and len(rec.predicted) <= 2 * len(rec.measured) + 5
    nearest = np.abs(rec.predicted.t[None, :] - rec.measured.t[:, None]).min(axis=1)
    assert nearest.max() <= 1 / 8.7 + 1e-9  # a frame period at most


def test_nan_measurements_are_no_data(tmp_path: Path) -> None:
    plan = two_face_plan()
    path = tmp_path / "nan.rrd"
    log = RunLog(path, job_id="nan", plan=plan)
    field = bump(plan, (20.0, 20.0), 10.0)
    field[:5, :] = np.nan
    log.set_time(0.5, 0)
    log.measured(field, float(np.nanmax(field)))
    log.set_time(0.6, 0)
    log.measured(np.full(plan.thermal.shape, np.nan), float("nan"))
    log.close("completed")
    rec = read_recording(path)
    assert len(rec.measured_max) == 1  # a frame without data is not a sample of the maximum
    assert np.isnan(rec.measured.fields[0, :5]).all()
    assert np.isfinite(rec.measured.fields[0, 5:]).all()


def test_bad_inputs_are_refused(tmp_path: Path) -> None:
    plan = two_face_plan()
    with pytest.raises(InputError, match="does not exist"):
        RunLog(tmp_path / "missing" / "run.rrd", job_id="x", plan=plan)
    log = RunLog(tmp_path / "run.rrd", job_id="x", plan=plan)
    with pytest.raises(ValueError, match="shape"):
        log.predicted(np.zeros((3, 3)), 25.0)
    with pytest.raises(ValueError, match="level"):
        log.event("hello", level="LOUD")
    with pytest.raises(ValueError, match="segment"):
        log.laser_path(np.zeros(3), 2.0)
    log.close("aborted", "by the user")
    log.close("completed")  # a second close changes nothing
    log.event("after close")  # ignored, never an error during shutdown
    rec = read_recording(tmp_path / "run.rrd")
    assert (rec.final_state, rec.final_reason) == ("aborted", "by the user")


def test_context_manager_records_the_exception(tmp_path: Path) -> None:
    plan = two_face_plan()
    with pytest.raises(RuntimeError), RunLog(tmp_path / "e.rrd", job_id="e", plan=plan):
        raise RuntimeError("camera unplugged")
    rec = read_recording(tmp_path / "e.rrd")
    assert rec.final_state == "failed" and "camera unplugged" in rec.final_reason


def test_truncated_file_reads_its_complete_prefix(tmp_path: Path) -> None:
    plan = two_face_plan()
    path = tmp_path / "run.rrd"
    write_synthetic_run(path, plan)
    data = path.read_bytes()
    full = read_recording(path)
    cut = tmp_path / "cut.rrd"
    cut.write_bytes(data[: int(len(data) * 0.5)])
    prefix, ended = complete_prefix(cut.read_bytes())
    assert 0 < prefix < len(data) * 0.5 and not ended
    rec = read_recording(cut)
    assert any("cut off" in p for p in rec.problems)

    # a fast run is written in one batch and rerun's batcher decides which chunks come first:
    # here a half file keeps 160 of 174 rows, on CI it once kept all 174 (the rest of the bytes
    # were other chunks), so the count is bounded, not required to drop; what the cut loses is
    # checked by the prefix and the problem above
    def rows(r: Recording) -> int:
        camera = len(r.camera.t) if r.camera is not None else 0
        return sum(map(len, (r.predicted_max, r.measured_max, r.predicted, r.measured,
                             r.events, r.passes))) + camera  # fmt: skip

    assert 0 < rows(rec) <= rows(full) and full.final_state == "completed"


@pytest.mark.parametrize(
    "content, message",
    [(b"", "not a readable"), (b"garbage" * 10, "not a readable"), (b"RRF2", "not a readable")],
)
def test_not_a_recording_is_a_clear_error(tmp_path: Path, content: bytes, message: str) -> None:
    path = tmp_path / "bad.rrd"
    path.write_bytes(content)
    with pytest.raises(InputError, match=message):
        read_recording(path)


def test_header_only_file_is_not_a_laserfold_recording(tmp_path: Path) -> None:
    plan = two_face_plan()
    path = tmp_path / "run.rrd"
    write_synthetic_run(path, plan)
    head = tmp_path / "head.rrd"
    head.write_bytes(path.read_bytes()[:200])
    with pytest.raises(InputError, match="plan is lost|not a readable"):
        read_recording(head)
    with pytest.raises(InputError, match="no such"):
        read_recording(tmp_path / "absent.rrd")


@pytest.mark.parametrize("where", [0.1, 0.4, 0.7, 0.95])
def test_damaged_bytes_give_a_partial_recording_or_a_clear_error(
    tmp_path: Path, where: float
) -> None:
    plan = two_face_plan()
    path = tmp_path / "run.rrd"
    write_synthetic_run(path, plan)
    data = bytearray(path.read_bytes())
    at = int(len(data) * where)
    data[at : at + 8] = bytes(b ^ 0xFF for b in data[at : at + 8])
    bad = tmp_path / "bad.rrd"
    bad.write_bytes(bytes(data))
    try:
        rec = read_recording(bad)
    except InputError as e:
        assert str(bad) in str(e) and "\n" not in str(e)
    else:
        assert rec.plan == plan


def test_a_recording_of_another_application_is_refused(tmp_path: Path) -> None:
    import rerun as rr

    path = tmp_path / "other.rrd"
    rec = rr.RecordingStream("someone-else", recording_id="x")
    rec.save(path)
    rec.log("points", rr.Points2D([[0, 0], [1, 1]]))
    rec.flush()
    rec.disconnect()
    with pytest.raises(InputError, match="not a laserfold run recording"):
        read_recording(path)


def test_a_killed_writer_loses_at_most_a_second(tmp_path: Path) -> None:
    """A real crash: the writing process is SIGKILLed mid-job."""
    plan_path = tmp_path / "plan.json"
    plan_path.write_text(two_face_plan().model_dump_json())
    path = tmp_path / "crash.rrd"
    script = textwrap.dedent(
        f"""
        import sys, time
        sys.path.insert(0, {str(Path(__file__).parent)!r})
        from runlog_support import bump
        from laserfold.controller.runlog import RunLog
        from laserfold.planner.planfile import load_plan
        plan = load_plan({str(plan_path)!r})
        log = RunLog({str(path)!r}, job_id="crash", plan=plan)
        t0 = time.monotonic()
        i = 0
        while True:
            t = time.monotonic() - t0
            log.set_time(t, i // 10)
            f = bump(plan, (20.0, 20.0), 10.0)
            log.predicted(f, float(f.max()))
            print(f"{{t:.3f}}", flush=True)
            i += 1
            time.sleep(0.02)
        """
    )
    proc = subprocess.Popen([sys.executable, "-c", script], stdout=subprocess.PIPE, text=True)
    assert proc.stdout is not None
    last = 0.0
    while last < 2.0:
        line = proc.stdout.readline()
        assert line, "writer died early"
        last = float(line)
    os.kill(proc.pid, signal.SIGKILL)
    proc.wait(timeout=10)
    time.sleep(0.1)
    rec = read_recording(path)
    assert not rec.closed
    assert rec.predicted_max.t[-1] >= last - 1.0

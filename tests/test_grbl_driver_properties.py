"""Random jobs through the real driver and the simulated device: what must hold for any job.

Every block starts and finishes exactly once and in order, every lit piece runs exactly once
(the device's own log, by line number), the receive buffer never overflows and the firmware
never holds more laser-on time than the bound.
"""

import threading
import time

from hypothesis import given, settings
from hypothesis import strategies as st

from laserfold.controller.encoders import grbl_encoder
from laserfold.controller.marker_urls import open_marker
from laserfold.controller.plan_motion import mark_moves
from laserfold.hw import gcode
from laserfold.hw.interfaces import Dwell, MarkerEventKind, MotionBlock
from laserfold.planner.profiles import Machine
from laserfold.sim_hw import execution_log as xlog

coordinate = st.floats(5.0, 100.0)
pass_spec = st.tuples(
    st.just("pass"),
    st.tuples(coordinate, coordinate),
    st.tuples(coordinate, coordinate),
    st.floats(20.0, 600.0),  # speed mm/s
    st.floats(0.2, 20.0),  # W (S 10 to 1000 at $30 = 1000 for 20 W)
)
dwell_spec = st.tuples(st.just("dwell"), st.floats(0.0, 0.6))
job = st.lists(st.one_of(pass_spec, pass_spec, dwell_spec), min_size=1, max_size=12)
ENCODER = grbl_encoder(Machine())


def blocks_of(specs):
    blocks = []
    for index, spec in enumerate(specs):
        if spec[0] == "pass":
            _, a, b, speed, watts = spec
            moves, laser_on = mark_moves(a, b, watts, speed, max_piece_s=0.5)
            blocks.append(MotionBlock(index, tuple(moves), laser_on))
        else:
            blocks.append(MotionBlock(index, (Dwell(spec[1]),)))
    return blocks


@settings(max_examples=6, deadline=None)
@given(job)
def test_any_job_runs_exactly_once_in_order_within_the_bounds(tmp_path_factory, specs):
    log = tmp_path_factory.mktemp("job") / "exec.jsonl"
    marker, _ = open_marker(f"sim://?time_scale=20&log={log}", Machine())
    device = marker.device
    samples, stop = [], threading.Event()

    def watch():
        while not stop.is_set():
            samples.append(device.queued_laser_s())
            time.sleep(0.003)

    watcher = threading.Thread(target=watch)
    try:
        marker.connect()
        blocks = blocks_of(specs)
        watcher.start()
        for block in blocks:
            marker.submit(block)
        events = []
        deadline = time.monotonic() + 30
        while not marker.idle() and time.monotonic() < deadline:
            events += marker.events(0.05)
        events += marker.events(0.0)
    finally:
        stop.set()
        if watcher.is_alive():
            watcher.join()
        marker.shutdown()
    order = [
        (e.kind, e.index)
        for e in events
        if e.kind in (MarkerEventKind.STARTED, MarkerEventKind.FINISHED)
    ]
    assert order == [
        (k, b.index) for b in blocks for k in (MarkerEventKind.STARTED, MarkerEventKind.FINISHED)
    ]
    assert not [e for e in events if e.kind is MarkerEventKind.FAULT]
    times = [e.time_s for e in events if e.index is not None]
    assert times == sorted(times)
    assert device.violations == [] and max(samples) <= marker.max_queued_laser_s + 1e-6
    lit: dict[int, float] = {}
    for seg in xlog.lit_segments(xlog.read_log(log)):
        index = gcode.index_of_line(seg.line)
        lit[index] = lit.get(index, 0.0) + seg.t1 - seg.t0
    for block in blocks:
        # laser time as streamed (coordinates rounded to µm) against the block's nominal time
        lines = len(ENCODER.block_lines(block))
        assert abs(lit.get(block.index, 0.0) - block.laser_on_s) <= 1e-3 * lines

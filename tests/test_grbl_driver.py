"""The real GRBL driver against the simulated device through a real pty (pyserial on both ends).

Every fault must end with the laser off in the simulator's own execution log and a clear
MarkerError carrying the recent traffic; the simulator checks that the bytes in flight never
overflow its receive buffer and reports how much laser-on motion it holds.
"""

import math
import threading
import time

import pytest
from runlog_support import two_face_plan

from laserfold.controller.encoders import grbl_encoder
from laserfold.controller.marker_urls import open_marker
from laserfold.controller.plan_motion import mark_moves, motion_blocks
from laserfold.hw import gcode
from laserfold.hw.grbl import GrblMarker
from laserfold.hw.interfaces import (
    Dwell,
    Mark,
    MarkerError,
    MarkerEventKind,
    MotionBlock,
    Travel,
)
from laserfold.planner.errors import InputError
from laserfold.planner.profiles import Machine
from laserfold.sim_hw import execution_log as xlog

SCALE = 20.0


ENCODER = grbl_encoder(Machine())


def pass_block(index: int, y: float, length: float = 30.0, speed: float = 30.0) -> MotionBlock:
    """A 2 W pass along y (S100 at $30 = 1000 for 20 W) in pieces of at most 0.5 s."""
    moves, laser_on = mark_moves((10.0, y), (10.0 + length, y), 2.0, speed, max_piece_s=0.5)
    return MotionBlock(index, tuple(moves), laser_on)


def dwell_block(index: int, seconds: float) -> MotionBlock:
    return MotionBlock(index, (Dwell(seconds),))


def line_numbers(block: MotionBlock) -> list[int]:
    return [gcode.line_number(block.index, k) for k in range(len(ENCODER.block_lines(block)))]


@pytest.fixture
def sim(tmp_path):
    """``sim(query) -> (marker, device, log_path)``: a connected driver on a fresh device."""
    opened = []

    def make(query: str = "", *, connect: bool = True, scale: float = SCALE, **driver):
        log = tmp_path / f"exec{len(opened)}.jsonl"
        url = f"sim://?time_scale={scale}&log={log}" + (f"&{query}" if query else "")
        marker, clock = open_marker(url, Machine())
        marker._stall_timeout_s = driver.get("stall_timeout_s", 1.0)
        opened.append(marker)
        if connect:
            marker.connect()
        return marker, marker.device, log

    yield make
    for marker in opened:
        marker.shutdown()


def collect(marker, until, timeout=10.0):
    """Events until ``until(events)`` holds (or the wall timeout)."""
    events = []
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline and not until(events):
        events += marker.events(0.05)
    return events


def finished(n):
    return lambda evs: sum(e.kind is MarkerEventKind.FINISHED for e in evs) >= n


def faulted(evs):
    return any(e.kind is MarkerEventKind.FAULT for e in evs)


def test_connect_reads_buffers_settings_and_enables_buffer_reports(sim):
    marker, device, _ = sim()
    info = marker._info
    details = info.details
    assert details["banner"].startswith("Grbl 1.1") and info.description.startswith("Grbl 1.1")
    assert (details["planner_blocks"], details["rx_buffer_bytes"]) == (15, 128)
    settings = details["settings"]
    assert settings[32] == 1 and settings[30] == 1000 and settings[10] == 3
    assert device.settings[10] == 3  # written once through send-response


def test_blocks_are_dated_from_status_reports_like_the_device_executed_them(sim):
    marker, device, log = sim()
    blocks = [
        pass_block(0, 10),
        dwell_block(1, 1.0),
        pass_block(2, 12),
        dwell_block(3, 0.5),
        pass_block(4, 14),
    ]
    for block in blocks:
        marker.submit(block)
    events = collect(marker, finished(5))
    assert device.wait_idle(2.0)
    kinds = [
        (e.kind, e.index)
        for e in events
        if e.kind in (MarkerEventKind.STARTED, MarkerEventKind.FINISHED)
    ]
    assert kinds == [
        (k, t) for t in range(5) for k in (MarkerEventKind.STARTED, MarkerEventKind.FINISHED)
    ]
    times = [e.time_s for e in events if e.index is not None]
    assert times == sorted(times)
    records = xlog.read_log(log)
    lit = xlog.lit_segments(records)
    by_index: dict[int, list] = {}
    for seg in lit:
        by_index.setdefault(gcode.index_of_line(seg.line), []).append(seg)
    assert sorted(by_index) == [0, 2, 4]
    tolerance = 0.25  # machine s: one status period at 5 Hz, plus thread jitter at 20x
    for e in events:
        if e.index in by_index and e.kind is MarkerEventKind.FINISHED:
            assert e.time_s == pytest.approx(max(s.t1 for s in by_index[e.index]), abs=tolerance)
        if e.index in by_index and e.kind is MarkerEventKind.STARTED:
            assert e.time_s <= min(s.t0 for s in by_index[e.index]) + tolerance
    dwells = xlog.events(records, "dwell")
    starts = {e.index: e.time_s for e in events if e.kind is MarkerEventKind.STARTED}
    assert starts[1] == pytest.approx(dwells[0].t, abs=tolerance)
    assert starts[3] == pytest.approx(dwells[1].t, abs=tolerance)
    assert sum(s.t1 - s.t0 for s in lit) == pytest.approx(3.0, abs=1e-5)
    assert device.violations == [] and device.max_rx_fill <= 127
    assert marker.idle() and marker.queued_laser_s == 0


def test_queued_laser_time_never_exceeds_the_bound(sim):
    marker, device, _ = sim()
    bound = marker.max_queued_laser_s
    for index in range(12):
        marker.submit(pass_block(index, 10 + index, length=40))
    samples, stop = [], threading.Event()

    def watch():
        while not stop.is_set():
            samples.append((device.queued_laser_s(), marker.queued_laser_s))
            time.sleep(0.002)

    watcher = threading.Thread(target=watch)
    watcher.start()
    collect(marker, finished(12), timeout=20)
    stop.set()
    watcher.join()
    in_device = max(s[0] for s in samples)
    assert in_device <= bound + 1e-6
    assert in_device > bound * 0.6  # the bound is used, not starved
    assert max(s[1] for s in samples) <= bound + 1e-6
    assert device.violations == []


def test_a_block_goes_to_the_firmware_whole_in_one_write(sim):
    """A host that dies mid-stream must leave whole blocks in the firmware (the executor reads
    from the position how many ran): never a pass's travel without its lit motion. Passes of
    1.3 s wait for the laser bound; a 3.3 s pass that can never fit at once goes line by line."""
    marker, _, _ = sim(connect=False)
    writes: list[bytes] = []
    marker._wire_tap = lambda data, _t: writes.append(data)
    marker.connect()
    blocks = [pass_block(index, 10 + index, length=40) for index in range(4)]
    blocks.append(pass_block(4, 20, length=100))
    for block in blocks:
        marker.submit(block)
    collect(marker, finished(len(blocks)), timeout=20)
    sent = [
        [int(text.split()[0][1:]) for text in data.decode().splitlines()]
        for data in writes
        if data.startswith(b"N")
    ]
    whole = [n for b in blocks[:4] for n in line_numbers(b)]
    assert [n for chunk in sent[:4] for n in chunk] == whole
    for chunk, block in zip(sent[:4], blocks[:4], strict=True):
        assert chunk == line_numbers(block)
    # the long pass starts line by line (its remainder goes whole once it fits) and completes
    long = blocks[4]
    assert [n for chunk in sent[4:] for n in chunk] == line_numbers(long)
    assert sent[4][0] == gcode.line_number(long.index, 0) and len(sent[4]) == 1


def test_character_counting_keeps_the_receive_buffer_from_overflowing(sim):
    marker, device, _ = sim()
    moves = tuple(Mark(i % 2, i % 3, 0.0, 10.0) for i in range(60))
    marker.submit(MotionBlock(0, moves))
    collect(marker, finished(1))
    assert device.violations == []
    assert 90 <= device.max_rx_fill <= 127  # it filled the buffer, and no more


def test_send_response_mode_has_one_line_in_flight(sim):
    marker, device, _ = sim(send_response=True)
    marker._send_response = True
    marker.submit(MotionBlock(0, tuple(Travel(i, 1) for i in range(20))))
    collect(marker, finished(1))
    assert device.max_rx_fill <= len("N20 G0 X19 Y1 S0\n")


def test_emergency_stop_reaches_the_wire_ahead_of_queued_lines(sim):
    marker, device, log = sim()
    for index in range(10):
        marker.submit(pass_block(index, 10 + index))
    collect(marker, lambda evs: any(e.kind is MarkerEventKind.STARTED for e in evs))
    marker.emergency_stop()
    events = collect(marker, faulted)
    time.sleep(0.1)
    wire = device.wire
    reset_at = next(
        i
        for i, (_, kind, text) in enumerate(wire)
        if kind == "realtime" and text == "\x18" and i > 5
    )
    assert [w for w in wire[reset_at + 1 :] if w[1] == "line"] == []
    records = xlog.read_log(log)
    reset = [e for e in xlog.events(records, "reset") if e.t >= wire[reset_at][0] - 1e-9][0]
    assert xlog.laser_off_time(records) <= reset.t + 1e-9
    assert [e.detail for e in xlog.events(records, "alarm")] == ["ALARM:3"]
    assert "emergency stop" in next(e.detail for e in events if e.kind is MarkerEventKind.FAULT)
    with pytest.raises(MarkerError):
        marker.submit(pass_block(99, 50))


def test_hold_and_resume_are_reported_and_the_beam_is_off_while_held(sim):
    marker, device, log = sim()
    marker.submit(pass_block(0, 10, length=60, speed=10))  # 6 s of machine time
    collect(marker, lambda evs: any(e.kind is MarkerEventKind.STARTED for e in evs))
    time.sleep(0.02)
    marker.hold()
    events = collect(marker, lambda evs: any(e.kind is MarkerEventKind.HOLD for e in evs))
    deadline = time.monotonic() + 2.0
    while not marker.status().held and time.monotonic() < deadline:
        events += marker.events(0.02)
    held = marker.status()
    assert held.held and held.state == "Hold:0" and held.power_w == 0
    time.sleep(0.05)
    marker.resume()
    events += collect(marker, finished(1))
    assert not marker.status().held
    kinds = [e.kind for e in events]
    assert (
        kinds.index(MarkerEventKind.HOLD)
        < kinds.index(MarkerEventKind.RESUMED)
        < kinds.index(MarkerEventKind.FINISHED)
    )
    records = xlog.read_log(log)
    (hold,), (resume,) = xlog.events(records, "hold"), xlog.events(records, "resume")
    assert resume.t - hold.t > 0.5
    # braking fades the beam out in v/a: microseconds at a galvo's acceleration
    assert not any(
        s.t0 < resume.t - 1e-9 and s.t1 > hold.t + 1e-4 for s in xlog.lit_segments(records)
    )


def fault_case(sim, query, submit=8):
    marker, device, log = sim(query)
    for index in range(submit):
        marker.submit(pass_block(index, 10 + index))
    events = collect(marker, faulted, timeout=15)
    fault = next(e for e in events if e.kind is MarkerEventKind.FAULT)
    with pytest.raises(MarkerError) as error:
        marker.submit(pass_block(99, 50))
    assert 0 < len(error.value.traffic) <= 200
    assert device.wait_idle(10.0)
    return fault, str(error.value), xlog.read_log(log), device


def lit_after(records, t):
    """Laser-on seconds the device executed after machine time ``t``."""
    return sum(s.t1 - max(s.t0, t) for s in xlog.lit_segments(records) if s.t1 > t)


def stopped_by_the_device(records):
    """The beam went out no later than the device's first reset or alarm once motion began."""
    began = min(r.t0 for r in records if isinstance(r, xlog.MotionSegment))
    stops = [
        e.t
        for e in records
        if isinstance(e, xlog.DeviceEvent) and e.event in ("reset", "alarm") and e.t > began
    ]
    assert stops and lit_after(records, min(stops)) == 0


@pytest.mark.parametrize(
    ("query", "words", "device_event"),
    [
        ("alarm_at=9", "ALARM:1 (hard limit", "alarm"),
        ("error_at=9", "error:20 (unsupported", "error"),
        ("reset_at=9", "reset unexpectedly", "reset"),
        ("garbage=0.02&garbage_after=9&seed=3", "unintelligible", None),
    ],
)
def test_faults_end_with_the_laser_off_and_a_clear_error(sim, query, words, device_event):
    fault, message, records, _ = fault_case(sim, query)
    assert words in message and words in fault.detail
    if device_event:
        assert xlog.events(records, device_event)
    stopped_by_the_device(records)


def test_a_dropped_line_is_a_fault_and_the_bound_limits_the_beam_after_it(sim):
    fault, message, records, _ = fault_case(sim, "drop_after=10")
    assert "serial line" in message and "lost" in message
    (drop,) = xlog.events(records, "line_dropped")
    # the firmware runs out what it holds; the driver never let that exceed the bound
    assert lit_after(records, drop.t) <= 2.0 + 1e-6


def test_a_silent_marker_is_a_fault(sim):
    fault, message, records, _ = fault_case(sim, "stall_after=10")
    assert "stopped answering" in message
    (stall,) = xlog.events(records, "stalled")
    assert lit_after(records, stall.t) <= 2.0 + 1e-6


def test_dry_run_moves_identically_with_the_beam_off(sim):
    plan = two_face_plan(fold_passes=1, delay_s=0.5)
    durations = []
    for dry in (False, True):
        marker, device, log = sim()
        for block in motion_blocks(plan.commands, plan.machine, dry_run=dry):
            marker.submit(block)
        events = collect(marker, finished(len(plan.commands)), timeout=20)
        assert device.wait_idle(2.0)
        records = xlog.read_log(log)
        moves = [r for r in records if isinstance(r, xlog.MotionSegment)]
        durations.append(sum(s.t1 - s.t0 for s in moves))
        assert bool(xlog.lit_segments(records)) is not dry
        assert len([e for e in events if e.kind is MarkerEventKind.FINISHED]) == len(plan.commands)
        marker.shutdown()
    # the laser-on bound may drain the planner where the dry run's does not: each stop costs
    # v/a, microseconds at a galvo's acceleration
    assert durations[0] == pytest.approx(durations[1], abs=1e-3)


def test_garbage_while_connecting_is_refused_clearly(sim):
    marker, _, _ = sim("garbage=0.05&seed=1", connect=False)
    with pytest.raises(MarkerError, match="unintelligible|no GRBL banner"):
        marker.connect()


def test_laser_mode_off_is_refused(sim):
    marker, _, _ = sim("laser_mode=0", connect=False)
    with pytest.raises(MarkerError, match=r"\$32=0"):
        marker.connect()


def test_alarm_at_power_up_is_cleared_only_when_allowed(sim):
    marker, device, _ = sim("start_alarm=1", connect=False)
    with pytest.raises(MarkerError, match="alarm state"):
        marker.connect()
    info = marker.connect(unlock_alarm=True)
    assert info.details["settings"][32] == 1 and device.snapshot()["state"] == "Idle"


def test_power_scaling_must_match_the_machine_profile(tmp_path):
    machine = Machine(spindle_max_s=255.0)
    marker, _ = open_marker(f"sim://?time_scale={SCALE}", Machine())
    marker._expect = {30: machine.spindle_max_s}
    try:
        with pytest.raises(MarkerError, match=r"\$30=1000"):
            marker.connect()
    finally:
        marker.shutdown()


@pytest.mark.parametrize(
    ("moves", "words"),
    [
        ((Travel(0, 0), Mark(100, 0, 2.0, 10.0)), "split the pass"),
        ((Travel(0, 0), Mark(10, 0, 25.0, 10.0)), "outside 0..20 W"),
        ((Travel(0, 0), Mark(10, 0, 2.0, 0.0)), "speed"),
        ((Travel(math.nan, 0),), "move to"),
        ((Travel(2e9, 0),), "out of range"),
        ((Dwell(-1.0),), "dwell"),
        ((), "no motion"),
    ],
)
def test_bad_blocks_are_refused_before_anything_is_sent(sim, moves, words):
    marker, device, _ = sim()
    before = len(device.wire)
    with pytest.raises(ValueError, match=words):
        marker.submit(MotionBlock(0, moves))
    time.sleep(0.05)
    assert [w for w in device.wire[before:] if w[1] == "line"] == []


def test_shutdown_is_idempotent_and_safe_without_a_line(sim):
    marker, device, _ = sim()
    marker.shutdown()
    marker.shutdown()
    with pytest.raises(MarkerError, match="not connected"):
        marker.submit(pass_block(0, 10))
    marker.emergency_stop()


def test_unreachable_port_is_a_marker_error():
    marker = GrblMarker("/dev/nonexistent-laserfold-tty", encoder=ENCODER)
    with pytest.raises(MarkerError, match="cannot open"):
        marker.connect()
    marker.shutdown()


@pytest.mark.parametrize(
    ("url", "words"),
    [
        ("sim://?alarm_at=forty", "alarm_at"),
        ("sim://?colour=red", "unknown sim option"),
        ("ftp://laser", "expected sim://"),
        ("socket://laser", "HOST:PORT"),
        ("none", "expected sim://"),
    ],
)
def test_bad_marker_urls_are_input_errors(url, words):
    with pytest.raises(InputError, match=words):
        open_marker(url, Machine())


def test_pyserial_urls_reach_the_marker_spy_and_socket(tmp_path):
    """``spy://`` (traffic dump) and ``socket://`` (a TCP bridge, as ser2net gives) both work."""
    import os
    import select
    import socket

    from laserfold.sim_hw.grbl_device import GrblDevice

    device = GrblDevice()
    port = device.start()
    dump = tmp_path / "spy.txt"
    try:
        spy = GrblMarker(f"spy://{port}?file={dump}", encoder=ENCODER)
        assert spy.connect().details["rx_buffer_bytes"] == 128
        spy.shutdown()
        assert "$I" in dump.read_text()

        server = socket.create_server(("127.0.0.1", 0))
        fd = os.open(port, os.O_RDWR | os.O_NOCTTY)
        stop = threading.Event()

        def bridge():
            conn, _ = server.accept()
            while not stop.is_set():
                ready, _, _ = select.select([conn, fd], [], [], 0.05)
                if conn in ready:
                    data = conn.recv(4096)
                    if not data:
                        break
                    os.write(fd, data)
                if fd in ready:
                    conn.sendall(os.read(fd, 4096))
            conn.close()

        thread = threading.Thread(target=bridge, daemon=True)
        thread.start()
        marker = GrblMarker(f"socket://127.0.0.1:{server.getsockname()[1]}", encoder=ENCODER)
        marker.connect()
        marker.submit(pass_block(0, 10, length=10))
        assert finished(1)(collect(marker, finished(1)))
        marker.shutdown()
        stop.set()
        thread.join(timeout=2)
        os.close(fd)
        server.close()
    finally:
        device.close(drain_timeout_s=1.0)


def test_a_whole_plan_submitted_at_once_is_dated_closely(sim):
    """The controller may hand over every block at once: the driver paces them and dates each
    block within a few milliseconds of what the device's own log says (machine time, 10x)."""
    plan = two_face_plan(fold_passes=6, delay_s=0.3)
    marker, device, log = sim(scale=10)  # the host has 10 ms (wall) to refill a 0.1 s cut
    for block in motion_blocks(plan.commands, plan.machine):
        marker.submit(block)
    events = collect(marker, finished(len(plan.commands)), timeout=30)
    assert device.wait_idle(2.0)
    ends: dict[int, float] = {}
    for r in xlog.read_log(log):
        if r.line is None:
            continue
        # a block ends with its last motion, or with its dwell (a delay steps aside first)
        if isinstance(r, xlog.MotionSegment):
            end = r.t1
        elif r.event == "dwell":
            end = r.t + float(r.detail)
        else:
            continue
        index = gcode.index_of_line(r.line)
        ends[index] = max(ends.get(index, 0.0), end)
    finishes = {e.index: e.time_s for e in events if e.kind is MarkerEventKind.FINISHED}
    errors = sorted(abs(finishes[index] - end) for index, end in ends.items())
    assert errors[len(errors) // 2] < 0.05 and errors[-1] < 0.25
    span = max(finishes.values()) - min(
        e.time_s for e in events if e.kind is MarkerEventKind.STARTED
    )
    # streaming kept the firmware fed (the margin is for travel moves and a busy test machine)
    assert span < plan.summary.fabrication_time_s * 1.5


def test_nothing_is_sent_after_a_hold_until_resume(sim):
    marker, device, _ = sim()
    marker.submit(pass_block(0, 10, length=15, speed=10))  # 1.5 s of machine time, all sent
    collect(marker, lambda evs: any(e.kind is MarkerEventKind.STARTED for e in evs))
    marker.hold()
    collect(marker, lambda evs: any(e.kind is MarkerEventKind.HOLD for e in evs))
    # no laser time and room in the planner: only the hold keeps them back
    marker.submit(MotionBlock(1, (Travel(40.0, 40.0),)))
    marker.submit(dwell_block(2, 0.1))
    time.sleep(0.2)  # 4 s of machine time held
    wire = list(device.wire)
    held = max(i for i, (_, kind, text) in enumerate(wire) if kind == "realtime" and text == "!")
    assert not [text for _, kind, text in wire[held:] if kind == "line"]
    marker.resume()
    events = collect(marker, finished(3), timeout=15)
    assert [e.index for e in events if e.kind is MarkerEventKind.FINISHED] == [0, 1, 2]
    after = list(device.wire)
    resumed = max(
        i for i, (_, kind, text) in enumerate(after) if kind == "realtime" and text == "~"
    )
    assert resumed > held and [t for _, k, t in after[resumed:] if k == "line"]


def test_a_host_that_asks_nothing_is_not_taken_for_a_silent_marker(sim):
    # a status poll every 5 s of a real-time device, a 1 s bound: the driver sends nothing
    # for seconds, and silence is counted from what it sent, not from the last byte it got
    marker, _, _ = sim(scale=1.0, connect=False)
    marker._poll_s = 5.0
    marker.connect()
    time.sleep(2.5)
    assert not [e for e in marker.events(0.0) if e.kind is MarkerEventKind.FAULT]
    marker.submit(dwell_block(0, 0.1))
    events = collect(marker, finished(1), timeout=10)
    assert not [e for e in events if e.kind is MarkerEventKind.FAULT]


def test_a_second_driver_cannot_open_the_same_port(sim):
    marker, device, _ = sim()
    other = GrblMarker(device.port, encoder=ENCODER)
    with pytest.raises(MarkerError, match="lock"):
        other.connect()
    other.shutdown()

"""The LMC galvo backend against the simulated board, checked with a decoder of our own.

The decoder below is written from the public description of the protocol (galvoplotter's and
meerk40t's notes: 12-byte ``<6H`` commands, 0xC00-byte list packets, opcodes, units), with its
own constants, not from ``laserfold.hw.lmc_protocol``, so a wrong opcode or unit in the encoder
cannot be mirrored by the check.
"""

from __future__ import annotations

import math
import struct
import time
from pathlib import Path

import pytest

from laserfold.controller.marker_urls import check_marker_url, open_marker
from laserfold.hw.interfaces import (
    Dwell,
    Mark,
    Marker,
    MarkerError,
    MarkerEventKind,
    MotionBlock,
    Travel,
)
from laserfold.hw.lmc_field import CorrectionError, GalvoField, load_correction, write_correction
from laserfold.hw.lmc_protocol import Cmd, single
from laserfold.planner.errors import InputError
from laserfold.planner.profiles import LmcProfile, Machine
from laserfold.sim_hw.execution_log import DeviceEvent, MotionSegment, read_log

BOUND_S = Machine().marker.max_queued_laser_s


# --- an independent decoder ---------------------------------------------------------------
LENS_MM, CENTRE_MM, RATED_W = 110.0, (55.0, 55.0), 20.0


def _mm(g: int) -> float:
    return (g - 0x8000) * LENS_MM / 65536


def decode_job(transfers: list[bytes]) -> list[tuple]:
    """Transfers a host wrote → the job they describe: ("travel", x, y), ("mark", x, y, W,
    mm/s) and ("dwell", s), merging consecutive waits; checks the list framing on the way."""
    job: list[tuple] = []
    laser_bit = False
    current = speed = 0
    expect_run = False
    for data in transfers:
        if len(data) == 12:
            op = struct.unpack("<6H", data)[0]
            if op == 0x0005:  # ExecuteList
                assert expect_run, "ExecuteList without a closed list"
                expect_run = False
            elif op == 0x0019:  # SetEndOfList
                expect_run = True
            continue
        assert len(data) == 0xC00
        for k in range(256):
            op, a, b, c, d, e = struct.unpack_from("<6H", data, 12 * k)
            if op == 0x8002:  # end of list
                break
            if op == 0x8001:
                job.append(("travel", _mm(a) + CENTRE_MM[0], _mm(b) + CENTRE_MM[1]))
            elif op == 0x8005:
                on = laser_bit and current > 0
                job.append(
                    ("mark", _mm(a) + CENTRE_MM[0], _mm(b) + CENTRE_MM[1],
                     RATED_W * current / 4095 if on else 0.0, speed * 1000 * LENS_MM / 65536)
                )  # fmt: skip
            elif op == 0x8004:
                if job and job[-1][0] == "dwell":
                    job[-1] = ("dwell", job[-1][1] + a * 10e-6)
                else:
                    job.append(("dwell", a * 10e-6))
            elif op == 0x8011:
                laser_bit = bool(a & 1)
            elif op == 0x8012:
                current = a
            elif op == 0x800C:
                speed = a
            else:
                assert op in (0x8051, 0x8006, 0x8007, 0x8008, 0x800F, 0x800D, 0x801B), hex(op)
    return job


SQUARE = [(40.0, 40.0), (60.0, 40.0), (60.0, 60.0), (40.0, 60.0), (40.0, 40.0)]


def _square_blocks() -> list[MotionBlock]:
    marks = tuple(Mark(x, y, 2.0, 30.0) for x, y in SQUARE[1:])
    return [
        MotionBlock(0, (Travel(*SQUARE[0]), *marks), 80 / 30),
        MotionBlock(1, (Dwell(1.5),), 0.0),
    ]


def _wait_finished(marker, index: int, timeout_s: float = 20.0) -> list:
    seen = []
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        seen += marker.events(0.05)
        if any(e.kind is MarkerEventKind.FINISHED and e.index == index for e in seen):
            return seen
        if any(e.kind is MarkerEventKind.FAULT for e in seen):
            return seen
    raise AssertionError(f"block {index} never finished: {seen}")


def _machine(**lmc: object) -> Machine:
    return Machine(lmc=LmcProfile(**lmc))  # type: ignore[arg-type]


def test_the_bytes_sent_for_a_square_and_a_dwell_decode_to_that_job(tmp_path: Path) -> None:
    opened = open_marker("sim-lmc://?time_scale=20", Machine())
    marker = opened.marker
    marker.connect()
    for block in _square_blocks():
        marker.submit(block)
    events = _wait_finished(marker, 1)
    marker.shutdown()
    board = marker.device
    job = decode_job([data for _, data in board.wire])
    unit = LENS_MM / 65536
    assert [j[0] for j in job] == ["travel", "mark", "mark", "mark", "mark", "dwell"]
    for step, (x, y) in zip(job[:5], SQUARE, strict=True):
        assert step[1] == pytest.approx(x, abs=unit) and step[2] == pytest.approx(y, abs=unit)
    for mark in job[1:5]:
        assert mark[3] == pytest.approx(2.0, rel=2e-3)  # 410/4095 of 20 W
        assert mark[4] == pytest.approx(30.0, rel=0.02)  # 18 units/ms at 595.8 units/mm
    assert job[5][1] == pytest.approx(1.5, abs=1e-5)
    kinds = [(e.kind, e.index) for e in events]
    assert kinds == [
        (MarkerEventKind.STARTED, 0), (MarkerEventKind.FINISHED, 0),
        (MarkerEventKind.STARTED, 1), (MarkerEventKind.FINISHED, 1),
    ]  # fmt: skip
    assert not board.violations


def test_execution_is_dated_and_the_beam_follows_the_marks(tmp_path: Path) -> None:
    log = tmp_path / "exec.jsonl"
    opened = open_marker(f"sim-lmc://?time_scale=20&log={log}", Machine())
    marker = opened.marker
    marker.connect()
    for block in _square_blocks():
        marker.submit(block)
    events = {(e.kind, e.index): e.time_s for e in _wait_finished(marker, 1)}
    marker.shutdown()
    records = read_log(log)
    lit = [r for r in records if isinstance(r, MotionSegment) and r.power_w > 0]
    moved = sum(math.hypot(r.x1 - r.x0, r.y1 - r.y0) for r in lit)
    assert moved == pytest.approx(80.0, abs=0.01)
    # dated within a poll of what the board did (its log is the truth)
    assert events[(MarkerEventKind.FINISHED, 0)] == pytest.approx(max(r.t1 for r in lit), abs=0.02)
    (dwell,) = [r for r in records if isinstance(r, DeviceEvent) and r.event == "dwell"]
    assert float(dwell.detail) == pytest.approx(1.5)
    finish = events[(MarkerEventKind.FINISHED, 1)]
    assert finish == pytest.approx(dwell.t + 1.5, abs=0.02)


@pytest.mark.parametrize("layout", ["float", "int"])
def test_correction_files_in_both_layouts_are_uploaded_on_connect(
    tmp_path: Path, layout: str
) -> None:
    offsets = [(float((k % 65) - 32), -float(k // 65)) for k in range(65 * 65)]
    path = tmp_path / f"lens.{layout}.cor"
    write_correction(path, offsets, layout)
    table = load_correction(path)
    assert table.layout == layout and table.offsets[1] == (-31, 0)
    machine = _machine(correction_file=str(path))
    marker = open_marker("sim-lmc://?time_scale=20", machine).marker
    marker.connect()
    marker.shutdown()
    board = marker.device
    lines = [struct.unpack("<6H", d) for _, d in board.wire if d[:2] == b"\x10\x00"]
    assert len(lines) == 65 * 65 and board.cor_lines == 65 * 65
    assert lines[0][3] == 0 and all(w[3] == 1 for w in lines[1:])
    # sign and magnitude: -32 → 0x8020
    assert lines[0][1] == 0x8000 + 32 and lines[1][1] == 0x8000 + 31


def test_a_malformed_correction_file_is_an_error_before_anything_is_opened(tmp_path: Path) -> None:
    short = tmp_path / "short.cor"
    short.write_bytes(b"LMC1COR_1.0".decode().encode("utf-16-le") + bytes(100))
    with pytest.raises(CorrectionError, match="not an EZCAD correction file"):
        load_correction(short)
    wild = tmp_path / "wild.cor"
    write_correction(wild, [(1e9, 0.0)] * (65 * 65), "float")
    with pytest.raises(CorrectionError, match="beyond"):
        load_correction(wild)
    with pytest.raises(InputError, match="cannot read correction file"):
        open_marker("sim-lmc://", _machine(correction_file=str(tmp_path / "missing.cor")))


def test_the_lens_field_maps_both_ways_with_swap_and_flips() -> None:
    for swap in (False, True):
        for fx in (False, True):
            field = GalvoField(110.0, (55.0, 55.0), swap, fx, not fx)
            g = field.to_units(12.5, 97.0)
            x, y = field.to_mm(*g)
            assert (x, y) == pytest.approx((12.5, 97.0), abs=110 / 65536)
    field = GalvoField(110.0, (55.0, 55.0), swap_xy=True)
    assert field.to_units(55.0 + 10.0, 55.0)[1] > 0x8000  # x drives the second mirror
    with pytest.raises(ValueError, match="outside the 110 mm lens field"):
        field.to_units(120.0, 0.0)
    with pytest.raises(InputError, match="outside the 100 mm lens field"):
        open_marker("sim-lmc://", _machine(lens_field_mm=100.0))


def test_speed_and_power_the_board_cannot_express_are_refused() -> None:
    marker = open_marker("sim-lmc://?time_scale=20", Machine()).marker
    marker.connect()
    try:
        with pytest.raises(ValueError, match="cannot be expressed"):
            marker.submit(MotionBlock(0, (Travel(40, 40), Mark(41, 40, 2.0, 2.5)), 0.4))
        with pytest.raises(ValueError, match="outside the source's"):
            marker.submit(MotionBlock(0, (Travel(40, 40), Mark(41, 40, 25.0, 30.0)), 0.03))
        with pytest.raises(ValueError, match="bound on queued laser time"):
            marker.submit(MotionBlock(0, (Travel(10, 40), Mark(100, 40, 2.0, 30.0)), 3.0))
    finally:
        marker.shutdown()
    assert marker.device.lists_executed == 0


def test_a_block_with_more_laser_time_than_the_bound_goes_as_several_lists(tmp_path: Path) -> None:
    log = tmp_path / "exec.jsonl"
    marker = open_marker(f"sim-lmc://?time_scale=20&log={log}", Machine()).marker
    marker.connect()
    pieces = tuple(Mark(10 + 10 * k, 40, 2.0, 30.0) for k in range(1, 10))  # 3 s of marks
    marker.submit(MotionBlock(0, (Travel(10, 40), *pieces), 3.0))
    _wait_finished(marker, 0)
    marker.shutdown()
    assert marker.device.lists_executed >= 2
    lit = [r for r in read_log(log) if isinstance(r, MotionSegment) and r.power_w > 0]
    assert sum(r.x1 - r.x0 for r in lit) == pytest.approx(90.0, abs=0.01)


LMC_FAULTS = [
    ("usb_timeout_at=3", "usb_timeout", "did not answer"),
    ("unplug_at=3", "unplugged", "unplugged"),
    ("busy_stuck_at=3", "busy_stuck", "still busy"),
    ("status_garbage=0.05&seed=3", "status_garbage", "no lmc board sets"),
]


@pytest.mark.parametrize(("option", "event", "words"), LMC_FAULTS, ids=[f[0] for f in LMC_FAULTS])
def test_every_lmc_fault_ends_with_the_laser_off_within_the_bound(
    tmp_path: Path, option: str, event: str, words: str
) -> None:
    log = tmp_path / "exec.jsonl"
    marker = open_marker(f"sim-lmc://?time_scale=20&log={log}&{option}", Machine()).marker
    try:
        marker.connect()
        for k in range(12):
            y = 20 + 5 * k
            marker.submit(MotionBlock(k, (Travel(20, y), Mark(70, y, 2.0, 30.0)), 50 / 30))
        seen = _wait_finished(marker, 11, timeout_s=30)
    except MarkerError as e:  # a fault while connecting (garbage) is a fault too
        seen = [e]
    finally:
        marker.shutdown()
    faults = [
        e
        for e in seen
        if getattr(e, "kind", None) is MarkerEventKind.FAULT or isinstance(e, MarkerError)
    ]
    assert faults, seen
    reason = str(faults[0].detail if hasattr(faults[0], "detail") else faults[0]).lower()
    assert words in reason, reason
    with pytest.raises(MarkerError):
        marker.submit(MotionBlock(99, (Travel(10, 10),), 0.0))
    records = read_log(log)
    fault_t = min(r.t for r in records if isinstance(r, DeviceEvent) and r.event == event)
    lit = [r for r in records if isinstance(r, MotionSegment) and r.power_w > 0]
    last_lit = max((r.t1 for r in lit), default=fault_t)
    assert last_lit <= fault_t + BOUND_S + 0.05, (fault_t, last_lit)
    offs = [r.t for r in records if isinstance(r, DeviceEvent) and r.event == "laser_off"]
    assert offs and max(offs) >= last_lit


def test_an_unknown_list_command_is_a_protocol_violation_in_the_log(tmp_path: Path) -> None:
    log = tmp_path / "exec.jsonl"
    marker = open_marker(f"sim-lmc://?time_scale=20&log={log}", Machine()).marker
    marker.connect()
    marker.shutdown()
    board = marker.device
    bad = (
        struct.pack("<6H", 0x80EE, 1, 2, 3, 4, 5) + struct.pack("<6H", 0x8002, 0, 0, 0, 0, 0) * 255
    )
    board.usb.write(0x02, struct.pack("<6H", 0x0012, 0, 0, 0, 0, 0))
    board.usb.read(0x88, 8)
    board.usb.write(0x02, bad)
    board.usb.write(0x02, struct.pack("<6H", 0x0005, 0, 0, 0, 0, 0))
    board.usb.read(0x88, 8)
    deadline = time.monotonic() + 2
    while not board.violations and time.monotonic() < deadline:
        time.sleep(0.01)
    assert board.violations == ["unknown list command 0x80EE in list 1"]


@pytest.mark.parametrize(
    ("url", "words"),
    [
        ("sim-lmc://?warp=9", "unknown sim-lmc option 'warp'"),
        ("sim-lmc://?unplug_at=0", "counts list packets from 1"),
        ("sim-lmc://?status_garbage=2", "probability"),
        ("sim-lmc://board", "options go in the query"),
        ("lmc://?color=red", "lmc://?serial=S"),
        ("lmc://host", "malformed LMC URL"),
    ],
)
def test_malformed_lmc_urls_are_input_errors(url: str, words: str) -> None:
    with pytest.raises(InputError, match=words.replace("?", r"\?")):
        check_marker_url(url)


def test_no_board_on_the_bus_is_a_one_line_error_with_the_fix() -> None:
    marker = open_marker("lmc://?bus=250&address=250", Machine()).marker
    with pytest.raises(MarkerError) as e:
        marker.connect()
    text = str(e.value)
    assert "\n" not in text
    assert "lsusb" in text or "libusb" in text


def _held(marker: Marker) -> list:
    """Hold, wait until the hold is confirmed, and return the events until shortly after."""
    marker.hold()
    events: list = []
    deadline = time.monotonic() + 20
    while not any(e.kind is MarkerEventKind.HOLD for e in events):
        assert time.monotonic() < deadline, f"the hold was never confirmed: {events}"
        events += marker.events(0.05)
    return events + marker.events(0.2)


@pytest.mark.parametrize("hold_after_s", [0.013 * k for k in range(12)] + [0.3])
def test_a_pass_a_hold_cuts_short_is_never_reported_finished(
    tmp_path: Path, hold_after_s: float
) -> None:
    """Twenty 2 mm passes in one list, held at one of twelve moments: every pass reported
    finished before the hold took effect was lit over its whole length on the board; a hold
    as the list ends (or after it) is confirmed too."""
    log = tmp_path / "exec.jsonl"
    marker = open_marker(f"sim-lmc://?time_scale=10&log={log}", Machine()).marker
    marker.connect()
    for k in range(20):  # 2 mm at 30 mm/s: 67 ms each, one list (merged)
        marker.submit(MotionBlock(k, (Travel(10, 10 + k), Mark(12, 10 + k, 2.0, 30.0)), 0.07))
    events: list = []
    while not any(e.kind is MarkerEventKind.STARTED for e in events):
        events += marker.events(0.05)
    time.sleep(hold_after_s)
    events += _held(marker)
    marker.shutdown()
    lit: dict[int, float] = {}
    for r in read_log(log):
        if isinstance(r, MotionSegment) and r.power_w > 0:
            row = round(r.y0) - 10
            lit[row] = lit.get(row, 0.0) + abs(r.x1 - r.x0)
    finished = [e.index for e in events if e.kind is MarkerEventKind.FINISHED]
    short = {k: round(lit.get(k, 0.0), 3) for k in finished if lit.get(k, 0.0) < 2.0 - 1e-3}
    assert not short, f"reported finished but lit only {short} mm of 2 mm"


def test_every_pass_the_board_lit_before_a_hold_is_reported_started(tmp_path: Path) -> None:
    """The host reads its clock only after the transfer that starts a list returns; when it
    is descheduled in between, the board is ahead of the host's timing. A hold then must
    still report every pass the board reached as started: the executor sends the unstarted
    ones again on resume, and a pass it took for unstarted would run twice."""
    log = tmp_path / "exec.jsonl"
    marker = open_marker(f"sim-lmc://?time_scale=10&log={log}", Machine()).marker
    marker.connect()
    transfer = marker._transfer
    execute = single(Cmd.EXECUTE_LIST)

    def late(data: bytes, *, answer: bool) -> bytes | None:
        reply = transfer(data, answer=answer)
        if data == execute:
            time.sleep(0.03)  # 0.3 s of machine time: the board runs ~4 passes meanwhile
        return reply

    marker._transfer = late  # type: ignore[method-assign]
    for k in range(20):  # 2 mm at 30 mm/s: 67 ms each, one list (merged)
        marker.submit(MotionBlock(k, (Travel(10, 10 + k), Mark(12, 10 + k, 2.0, 30.0)), 0.07))
    events: list = []
    while not any(e.kind is MarkerEventKind.STARTED for e in events):
        events += marker.events(0.05)
    events += _held(marker)
    marker.shutdown()
    lit = {
        round(r.y0) - 10
        for r in read_log(log)
        if isinstance(r, MotionSegment) and r.power_w > 0 and r.x1 > r.x0
    }
    started = {e.index for e in events if e.kind is MarkerEventKind.STARTED}
    assert len(lit) >= 3, lit  # the board did get ahead of the host
    assert lit <= started, f"lit on the board but never reported started: {sorted(lit - started)}"


def test_hold_stops_the_beam_and_resume_finishes_the_pass(tmp_path: Path) -> None:
    log = tmp_path / "exec.jsonl"
    opened = open_marker(f"sim-lmc://?time_scale=10&log={log}", Machine())
    marker = opened.marker
    marker.connect()
    marker.submit(MotionBlock(0, (Travel(10, 50), Mark(55, 50, 2.0, 30.0)), 1.5))
    while not any(e.kind is MarkerEventKind.STARTED for e in marker.events(0.2)):
        pass
    time.sleep(0.05)
    marker.hold()
    held: list = []
    while not any(e.kind is MarkerEventKind.HOLD for e in held):
        held += marker.events(0.2)
    status = marker.status()
    assert status is not None and status.state == "Hold:0"
    time.sleep(0.1)  # 1 s of machine time held
    marker.resume()
    events = _wait_finished(marker, 0)
    marker.shutdown()
    records = read_log(log)
    (hold,) = [r for r in records if isinstance(r, DeviceEvent) and r.event == "hold"]
    (resume,) = [r for r in records if isinstance(r, DeviceEvent) and r.event == "resume"]
    lit = [r for r in records if isinstance(r, MotionSegment) and r.power_w > 0]
    assert not [r for r in lit if r.t1 > hold.t + 1e-9 and r.t0 < resume.t - 1e-9]
    assert sum(r.x1 - r.x0 for r in lit) == pytest.approx(45.0, abs=0.01)
    (finished,) = [e for e in events if e.kind is MarkerEventKind.FINISHED]
    assert finished.time_s == pytest.approx(max(r.t1 for r in lit), abs=0.05)
    assert any(e.kind is MarkerEventKind.RESUMED for e in events)

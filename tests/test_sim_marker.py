"""The simulated GRBL device on a real pty, driven with raw pyserial (no driver in between)."""

import time

import pytest
import serial

from laserfold.planner.errors import InputError
from laserfold.sim_hw import execution_log as xlog
from laserfold.sim_hw.faults import parse_query, parse_sim_url
from laserfold.sim_hw.grbl_device import BANNER, GrblDevice


class Wire:
    """A raw serial client: write bytes, read the lines that come back."""

    def __init__(self, device: GrblDevice) -> None:
        self.port = serial.serial_for_url(device.port, baudrate=115200, timeout=0.01)
        self.buf = b""

    def send(self, data: bytes) -> None:
        self.port.write(data)

    def lines(
        self, until: str | None = None, count: int | None = None, timeout: float = 2.0
    ) -> list[str]:
        out: list[str] = []
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            self.buf += self.port.read(max(1, self.port.in_waiting))
            while b"\n" in self.buf:
                line, self.buf = self.buf.split(b"\n", 1)
                out.append(line.rstrip(b"\r").decode("ascii", "replace"))
                if (until is not None and out[-1].startswith(until)) or (
                    count is not None and len(out) >= count
                ):
                    return out
        return out


@pytest.fixture
def sim(tmp_path):
    made = []

    def make(query: str = "time_scale=20"):
        device = GrblDevice(parse_query(query + f"&log={tmp_path / 'exec.jsonl'}"))
        device.start()
        wire = Wire(device)
        wire.lines(timeout=0.1)  # drain the power-up banner, if opening did not flush it
        wire.send(b"\x18")
        banner = wire.lines(count=1)
        assert "garbage" in query or banner == [BANNER]
        made.append((device, wire))
        return device, wire

    yield make
    for device, wire in made:
        wire.port.close()
        device.close(drain_timeout_s=2.0)


def test_banner_build_info_settings_and_help(sim):
    _, wire = sim()
    wire.send(b"$I\n")
    assert wire.lines(until="ok") == ["[VER:1.1h.20190825:]", "[OPT:V,15,128]", "ok"]
    wire.send(b"$$\n")
    settings = wire.lines(until="ok")
    assert "$32=1" in settings and "$30=1000" in settings and settings[-1] == "ok"
    wire.send(b"$\n$Q\n")
    assert wire.lines(count=3)[1:] == ["ok", "error:3"]


def test_every_line_end_earns_an_ok(sim):
    _, wire = sim()
    wire.send(b"\n\r\nG21\r\n")
    assert wire.lines(count=5, timeout=1.0) == ["ok"] * 5


def test_overflowing_the_receive_buffer_is_a_recorded_violation(sim):
    device, wire = sim()
    wire.send(b"G4 P5\n")  # keeps the parser busy while the rest piles up
    wire.send(b"G0 X1\n" * 30)
    time.sleep(0.2)
    assert device.violations and "overflow" in device.violations[0]
    assert device.max_rx_fill == 127


def test_status_reports_buffer_state_when_asked(sim):
    _, wire = sim()
    wire.send(b"?")
    first = wire.lines(count=1)[0]
    assert first.startswith("<Idle|MPos:0.000,0.000,0.000|FS:0,0") and "Bf:" not in first
    wire.send(b"$10=3\n")
    assert wire.lines(count=1) == ["ok"]
    wire.send(b"G1 X20 F120 S100\n")  # 10 s of machine time: still running when asked
    wire.lines(count=1)
    wire.send(b"?")
    report = wire.lines(count=1)[0]
    assert report.startswith("<Run|MPos:") and "|Bf:14,128|" in report and "|FS:120,0" in report


def test_reset_during_motion_alarms_and_locks_gcode_until_unlock(sim, tmp_path):
    device, wire = sim()
    wire.send(b"M4 S500\nG1 X100 F60\n")  # 100 s of machine time: still moving at the reset
    assert wire.lines(count=2) == ["ok", "ok"]
    time.sleep(0.05)
    wire.send(b"\x18")
    assert wire.lines(count=3) == ["ALARM:3", BANNER, "[MSG:'$H'|'$X' to unlock]"]
    wire.send(b"G0 X0\n$X\nG0 X0\n")
    assert wire.lines(count=4) == ["error:9", "[MSG:Caution: Unlocked]", "ok", "ok"]
    records = xlog.read_log(tmp_path / "exec.jsonl")
    assert [e.detail for e in xlog.events(records, "alarm")] == ["ALARM:3"]
    reset_t = xlog.events(records, "reset")[-1].t
    assert xlog.laser_off_time(records) == pytest.approx(reset_t, abs=1e-9)


def test_reset_while_idle_keeps_the_machine_unlocked(sim):
    _, wire = sim()
    wire.send(b"\x18")
    assert wire.lines(count=1) == [BANNER]
    wire.send(b"G0 X1\n")
    assert wire.lines(count=1) == ["ok"]


def test_dwell_waits_for_the_planner_and_m3_keeps_the_laser_on(sim, tmp_path):
    device, wire = sim()
    wire.send(b"M3 S250\nG1 X10 F600\nG4 P0.52\nM5\n")
    wire.lines(count=4, timeout=3.0)
    assert device.wait_idle(2.0)
    records = xlog.read_log(tmp_path / "exec.jsonl")
    motion_end = max(s.t1 for s in xlog.lit_segments(records) if s.x1 != s.x0)
    (dwell,) = xlog.events(records, "dwell")
    assert dwell.t == pytest.approx(motion_end, abs=1e-9) and dwell.detail == "0.55"
    (still,) = [s for s in xlog.lit_segments(records) if s.x0 == s.x1]
    assert still.power_w == pytest.approx(5.0) and still.t1 - still.t0 == pytest.approx(0.55)


def test_motion_is_timed_from_the_feed_in_machine_seconds(sim, tmp_path):
    device, wire = sim("time_scale=50")
    wire.send(b"G21 G90 G94 M4\nG1 X30 F1800 S100\nG1 X30 Y30\nG0 X0 Y0 S0\n")
    wire.lines(count=4)
    assert device.wait_idle(3.0)
    segments = [
        r for r in xlog.read_log(tmp_path / "exec.jsonl") if isinstance(r, xlog.MotionSegment)
    ]
    lit = [s for s in segments if s.power_w > 0]
    # 60 mm at 30 mm/s; a galvo's 1e7 mm/s² ramps add microseconds
    assert sum(s.t1 - s.t0 for s in lit) == pytest.approx(2.0, abs=1e-5)
    assert all(s.t1 - s.t0 <= xlog.SLICE_S + 1e-9 for s in segments)
    assert all(
        b.t0 == pytest.approx(a.t1, abs=1e-9) for a, b in zip(segments, segments[1:], strict=False)
    )
    assert max(s.power_w for s in lit) == pytest.approx(2.0)  # S100 of $30=1000 at 20 W
    travel = segments[-1]
    assert travel.power_w == 0 and (travel.x1, travel.y1) == (0, 0)


def test_hold_stops_motion_and_beam_resume_continues(sim, tmp_path):
    device, wire = sim()
    wire.send(b"M4 S500\nG1 X40 F240\n")  # 10 s of machine time, 0.5 s of wall time
    wire.lines(count=2)
    time.sleep(0.03)
    wire.send(b"!")
    time.sleep(0.05)
    wire.send(b"?")
    held = wire.lines(count=1)[0]
    assert held.startswith("<Hold:0|")
    time.sleep(0.05)
    wire.send(b"~")
    assert device.wait_idle(3.0)
    records = xlog.read_log(tmp_path / "exec.jsonl")
    (hold,), (resume,) = xlog.events(records, "hold"), xlog.events(records, "resume")
    lit = xlog.lit_segments(records)
    # braking fades the beam out in v/a: microseconds at a galvo's acceleration
    assert not any(s.t0 < resume.t - 1e-9 and s.t1 > hold.t + 1e-4 for s in lit)
    assert sum(s.x1 - s.x0 for s in lit) == pytest.approx(40.0)


def test_check_mode_parses_without_moving(sim, tmp_path):
    device, wire = sim()
    wire.send(b"$C\nG1 X10 F100 S10\nG4 P5\n")
    assert wire.lines(count=4) == ["[MSG:Enabled]", "ok", "ok", "ok"]
    wire.send(b"$C\n")
    assert wire.lines(count=3) == ["[MSG:Disabled]", "ok", BANNER]
    assert not [
        r for r in xlog.read_log(tmp_path / "exec.jsonl") if isinstance(r, xlog.MotionSegment)
    ]


def test_alarm_at_is_a_critical_hard_limit(sim):
    _, wire = sim("time_scale=20&alarm_at=2")
    wire.send(b"G0 X1\nG0 X2\nG0 X3\n")
    assert wire.lines(count=3) == ["ok", "ALARM:1", "[MSG:Reset to continue]"]
    wire.send(b"?")
    assert wire.lines(count=1, timeout=0.3) == []  # a critical alarm answers nothing but reset
    wire.send(b"\x18")
    assert wire.lines(count=2) == [BANNER, "[MSG:'$H'|'$X' to unlock]"]


def test_error_reset_drop_and_stall_faults_count_gcode_lines(sim):
    _, wire = sim("time_scale=20&error_at=2")
    wire.send(b"$I\nG0 X1\nG0 X2\nG0 X3\n")
    assert wire.lines(count=6)[-3:] == ["ok", "error:20", "ok"]
    _, wire = sim("time_scale=20&reset_at=2")
    wire.send(b"G0 X1\nG0 X2\n")
    assert wire.lines(count=2) == ["ok", BANNER]
    _, wire = sim("time_scale=20&stall_after=1")
    wire.send(b"G0 X1\nG0 X2\n")
    time.sleep(0.05)
    wire.send(b"?")
    assert wire.lines(count=2, timeout=0.3) == ["ok"]  # line 1 is answered, then silence
    _, wire = sim("time_scale=20&drop_after=1")
    wire.send(b"G0 X1\n")
    with pytest.raises(serial.SerialException):
        for _ in range(100):
            wire.lines(count=1, timeout=0.02)


def test_garbage_corrupts_what_the_device_sends_deterministically(sim):
    replies = []
    for _ in range(2):
        _, wire = sim("time_scale=20&garbage=0.2&seed=7")
        wire.send(b"$$\n")
        replies.append(wire.lines(count=20, timeout=1.0))
    assert replies[0] == replies[1]
    assert any(not (line.startswith("$") or line == "ok") for line in replies[0])


@pytest.mark.parametrize(
    ("url", "message"),
    [
        ("sim://?bogus=1", "unknown sim option 'bogus'"),
        ("sim://?alarm_at=x", "alarm_at"),
        ("sim://?alarm_at=0", "alarm_at"),
        ("sim://?garbage=2", "garbage"),
        ("sim://?time_scale=-1", "time_scale"),
        ("sim://host?x=1", "malformed"),
        ("sim://?time_scale=2&time_scale=3", "twice"),
        ("sim://?baud=12", "baud"),
        ("sim://?&&", "malformed"),
    ],
)
def test_bad_sim_urls_name_the_problem(url, message):
    with pytest.raises(InputError, match=message):
        parse_sim_url(url)


def test_sim_url_options():
    options = parse_sim_url("sim://?time_scale=20&alarm_at=40&garbage=0.01&log=x.jsonl")
    assert (options.time_scale, options.alarm_at, options.garbage, options.log) == (
        20.0,
        40,
        0.01,
        "x.jsonl",
    )
    assert parse_sim_url("sim://").time_scale == 1.0

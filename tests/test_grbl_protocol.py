"""GRBL 1.1 message parsing against the report variants documented in gnea/grbl interface.md."""

import pytest
from hypothesis import given
from hypothesis import strategies as st

from laserfold.hw.grbl_protocol import (
    Kind,
    ProtocolError,
    banner_version,
    classify,
    describe_alarm,
    describe_error,
    parse_build_info,
    parse_setting,
    parse_status,
)


@pytest.mark.parametrize(
    ("line", "kind", "code"),
    [
        ("ok", Kind.OK, None),
        ("error:9", Kind.ERROR, 9),
        ("ALARM:3", Kind.ALARM, 3),
        ("<Idle|MPos:0.000,0.000,0.000|FS:0,0>", Kind.STATUS, None),
        ("Grbl 1.1h ['$' for help]", Kind.BANNER, None),
        ("$32=1", Kind.SETTING, None),
        ("$N0=G54", Kind.SETTING, None),
        ("[MSG:'$H'|'$X' to unlock]", Kind.FEEDBACK, None),
        ("[GC:G0 G54 G17 G21 G90 G94 M5 M9 T0 F0 S0]", Kind.FEEDBACK, None),
        (">G54G20:ok", Kind.STARTUP, None),
        (">G54G20:error:20", Kind.STARTUP, None),
    ],
)
def test_classify_every_message_type(line, kind, code):
    message = classify(line)
    assert message.kind is kind and message.code == code


@pytest.mark.parametrize("line", ["o k", "ok\x85", "error:x", "Grbl", "<Idle", "garbage", ""])
def test_garbage_is_a_protocol_error(line):
    with pytest.raises(ProtocolError):
        classify(line)


def test_minimal_report_has_state_and_position_only():
    r = parse_status("<Idle|MPos:0.000,-10.000,5.000>")
    assert (r.state, r.substate, r.mpos, r.wpos) == ("Idle", None, (0.0, -10.0, 5.0), None)
    assert r.planner_free is r.feed is r.line is None


def test_full_report_in_any_order():
    r = parse_status(
        "<Hold:1|WPos:-2.500,0.000,11.000|A:SFM|Ov:100,90,110|Pn:XYZPDHRS|FS:500,8000|Ln:99999"
        "|Bf:15,128|WCO:0.000,1.551,5.664>"
    )
    assert (r.state, r.substate) == ("Hold", 1)
    assert r.wpos == (-2.5, 0.0, 11.0) and r.mpos is None and r.wco == (0.0, 1.551, 5.664)
    assert (r.planner_free, r.rx_free, r.line) == (15, 128, 99999)
    assert (r.feed, r.speed) == (500.0, 8000.0)
    assert r.pins == "XYZPDHRS" and r.overrides == (100, 90, 110) and r.accessories == "SFM"


def test_feed_only_variant_and_four_axes():
    r = parse_status("<Run|MPos:1.000,2.000,3.000,4.000|F:500>")
    assert r.mpos == (1.0, 2.0, 3.0, 4.0) and r.feed == 500.0 and r.speed is None


@pytest.mark.parametrize(
    "state", ["Idle", "Run", "Hold:0", "Jog", "Alarm", "Door:2", "Check", "Home", "Sleep"]
)
def test_every_documented_state(state):
    assert parse_status(f"<{state}|MPos:0.000,0.000,0.000|FS:0,0>").state == state.split(":")[0]


@pytest.mark.parametrize(
    "line",
    [
        "<Walk|MPos:0,0,0>",
        "<Idle|FS:0,0>",
        "<Idle|MPos:0.000,0.0x0,0.000>",
        "<Idle|MPos:0,0,0|Bf:15>",
        "<Idle|MPos:0,0,0|zz:1>",
        "<Idle|MPos:0,0,0|Pn:q>",
        "<Idle|MPos:0,0>",
        "<Idle|MPos:0,0,0|FS>",
    ],
)
def test_malformed_reports_are_refused(line):
    with pytest.raises(ProtocolError):
        parse_status(line)


def test_build_info_with_and_without_sizes():
    info = parse_build_info(["[VER:1.1h.20190825:]", "[OPT:V,15,128]"])
    assert (info.version, info.options, info.planner_blocks, info.rx_buffer_bytes) == (
        "1.1h.20190825",
        "V",
        15,
        128,
    )
    assert info.sizes_reported
    old = parse_build_info(["[VER:1.1d.20161014:Some string]", "[OPT:VL]"])
    assert old.options == "VL" and not old.sizes_reported and old.rx_buffer_bytes == 128
    with pytest.raises(ProtocolError):
        parse_build_info(["[OPT:V,15,128]"])


def test_fields_of_forks_are_kept_not_refused():
    r = parse_status("<Idle|MPos:0.000,0.000,0.000|FS:0,0|Pn:PE|SD:4.2,job.nc|H:1>")
    assert r.pins == "PE" and r.extra == (("SD", "4.2,job.nc"), ("H", "1"))


def test_banner_and_settings():
    assert banner_version("Grbl 1.1h ['$' for help]") == (1, 1, "h")
    assert banner_version("GrblHAL 1.1f ['$' or '$HELP' for help]") == (1, 1, "f")
    assert banner_version("Grbl 0.9j ['$' for help]") == (0, 9, "j")
    assert banner_version("ok") is None
    assert parse_setting("$30=1000") == (30, 1000.0)
    assert parse_setting("$11=0.010") == (11, 0.01)


def test_codes_carry_their_documented_meaning():
    assert "locked out during alarm" in describe_error(9)
    assert "reset while in motion" in describe_alarm(3).lower()
    assert "undocumented" in describe_error(99)


@given(st.text(max_size=80))
def test_any_line_is_classified_or_refused_as_a_protocol_error(text):
    for line in (text, f"<{text}>", f"<Idle|MPos:0,0,0|{text}>", f"[{text}]", f"$1={text}"):
        try:
            message = classify(line)
            if message.kind is Kind.STATUS:
                parse_status(line)
        except ProtocolError:
            pass


def test_absurd_numbers_are_protocol_errors():
    with pytest.raises(ProtocolError):
        parse_status("<Run|MPos:0,0,0|Ln:" + "9" * 400 + ">")
    with pytest.raises(ProtocolError):
        parse_setting("$10=" + "9" * 400)

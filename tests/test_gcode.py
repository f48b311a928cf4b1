"""The G-code dialect: writing passes and dwells, reading lines back, and plan → G-code."""

import math

import pytest
from hypothesis import given
from hypothesis import strategies as st
from runlog_support import two_face_plan

from laserfold.controller.plan_gcode import blocks_for_plan, power_s, program_text
from laserfold.hw import gcode
from laserfold.hw.gcode import GcodeError, ModalState, interpret
from laserfold.planner.errors import InputError


def run(lines, state=None):
    state = state or ModalState()
    actions = []
    for line in lines:
        action, state = interpret(line, state)
        actions.append(action)
    return actions, state


@pytest.mark.parametrize(
    ("value", "text"),
    [(1.0, "1"), (-0.0001, "0"), (12.3456, "12.346"), (1800.0, "1800"), (-2.5, "-2.5")],
)
def test_numbers_are_short_and_never_negative_zero(value, text):
    assert gcode.fmt(value) == text


@given(
    st.tuples(st.floats(0, 100), st.floats(0, 100)),
    st.tuples(st.floats(0, 100), st.floats(0, 100)),
    st.floats(1, 200),
    st.floats(0.05, 1.0),
)
def test_pass_pieces_are_bounded_and_reach_the_end(start, end, speed, piece):
    lines, laser_on = gcode.pass_lines(start, end, 100.0, speed, max_piece_s=piece)
    actions, state = run(lines)
    rapid = 1000.0
    assert actions[1].kind == "motion" and actions[1].feed_mm_s is None and not actions[1].lit
    lit = actions[2:]
    assert all(a.kind == "motion" and a.spindle == 4 and a.power_s == 100.0 for a in lit)
    assert all(a.laser_on_s(rapid) <= piece + 0.002 / speed + 1e-9 for a in lit)
    assert math.dist(state.position[:2], end) < 1e-3
    assert sum(a.laser_on_s(rapid) for a in lit) == pytest.approx(
        laser_on, abs=len(lit) * 0.002 / speed + 1e-9
    )


def test_pass_in_laser_mode_lights_only_the_g1_pieces():
    lines, laser_on = gcode.pass_lines((0, 0), (30, 0), 500, 30, max_piece_s=0.5)
    assert lines[0] == "G21 G90 G94 M4" and lines[1] == "G0 X0 Y0 S0"
    assert lines[2] == "G1 X15 Y0 F1800 S500" and lines[3] == "G1 X30 Y0"
    assert laser_on == pytest.approx(1.0)


def test_dry_run_moves_the_same_with_the_beam_off():
    wet, _ = gcode.pass_lines((1, 2), (40, 2), 500, 30, max_piece_s=0.5)
    dry, laser_on = gcode.pass_lines((1, 2), (40, 2), 500, 30, max_piece_s=0.5, dry_run=True)
    (wet_actions, _), (dry_actions, _) = run(wet), run(dry)
    assert [(a.start, a.end, a.feed_mm_s) for a in wet_actions] == [
        (a.start, a.end, a.feed_mm_s) for a in dry_actions
    ]
    assert laser_on == 0 and not any(a.lit for a in dry_actions) and dry[0].endswith("M5")


def test_dwell_turns_the_laser_off_first_and_rounds_to_50ms_steps():
    assert gcode.dwell_lines(1.23) == ["M5", "G4 P1.23"]
    assert gcode.dwell_duration(1.23) == pytest.approx(1.25)
    assert gcode.dwell_duration(1.25) == pytest.approx(1.25)
    assert gcode.dwell_duration(0) == 0
    with pytest.raises(ValueError):
        gcode.dwell_lines(-1)


def test_m3_keeps_the_beam_on_during_a_dwell_m4_and_m5_do_not():
    (m3,), _ = run(["G4 P1"], ModalState(spindle=3, s=100))
    (m4,), _ = run(["G4 P1"], ModalState(spindle=4, s=100))
    assert m3.lit and m3.laser_on_s(1000) == 1.0 and not m4.lit


@pytest.mark.parametrize(
    ("line", "code"),
    [
        ("G2 X1 Y1", 20),
        ("G0 G1 X1", 21),
        ("G1 X10", 22),
        ("G1 X1 X2 F100", 25),
        ("G4", 28),
        ("G1 X1 F-5", 4),
        ("X1 Q5", 20),
        ("1X", 1),
        ("G1 X1.2.3", 1),
        ("G0 X1 P3", 36),
        ("N99999999 G0 X1", 27),
        ("G0 X" + "1" * 80, 11),
    ],
)
def test_lines_grbl_refuses_carry_its_error_code(line, code):
    with pytest.raises(GcodeError) as e:
        interpret(line, ModalState())
    assert e.value.code == code


def test_modal_state_comments_incremental_and_program_end():
    actions, state = run(["G91 G0 X5 (travel) Y5", "G1 X5 F600 ; feed", "G90 M3 S10", "M2"])
    assert actions[0].end == (5, 5, 0) and actions[1].end == (10, 5, 0)
    assert actions[1].feed_mm_s == 10 and actions[2].spindle_changed
    assert actions[3].program_end and state.spindle == 5


def test_zero_step_moves_never_enter_the_planner():
    (move,), _ = run(["G0 X0.0001"])
    assert move.is_empty((1000, 1000, 1000)) and not move.is_empty((100000, 1, 1))


@given(st.integers(0, 99_998), st.integers(0, 98))
def test_line_numbers_encode_the_block(tag, k):
    n = gcode.line_number(tag, k)
    assert 1 <= n <= gcode.MAX_LINE_NUMBER and gcode.tag_of_line(n) == tag


def test_line_numbers_out_of_range_are_refused():
    with pytest.raises(ValueError):
        gcode.line_number(100_000, 0)
    with pytest.raises(ValueError):
        gcode.line_number(3, 99)


def test_plan_blocks_are_tagged_scaled_and_bounded():
    plan = two_face_plan(fold_passes=2, delay_s=1.5)
    blocks = blocks_for_plan(plan)
    assert [b.tag for b in blocks] == [c.index for c in plan.commands]
    cut, fold, delay = blocks[0], blocks[6], blocks[7]
    assert "S1000" in cut.lines[2]  # 20 W of 20 W at $30 = 1000
    assert "S100" in fold.lines[2] and "F1800" in fold.lines[2]  # 2 W at 30 mm/s
    assert delay.lines == ("M5", "G4 P1.5") and delay.laser_on_s == 0
    assert fold.laser_on_s == pytest.approx(20 / 30)
    bound = plan.machine.marker.max_queued_laser_s
    for block in blocks:
        actions, _ = run(block.lines)
        assert all(a.laser_on_s(1000) <= bound / 4 + 1e-6 for a in actions)
    assert all(b.laser_on_s == 0 for b in blocks_for_plan(plan, dry_run=True))


def test_program_text_uses_newlines_only_and_turns_the_beam_off_before_dwells():
    plan = two_face_plan(fold_passes=2)
    text = program_text(plan)
    assert "\r" not in text and text.endswith("M2\n")
    lines = text.splitlines()
    for i, line in enumerate(lines):
        if line.startswith("G4"):
            assert lines[i - 1] == "M5"
    _, state = run(lines)
    assert state.spindle == 5
    assert text.count("G4 P") == 2 and "DRY RUN" in program_text(plan, dry_run=True)


def test_power_outside_the_machine_is_refused():
    plan = two_face_plan()
    with pytest.raises(InputError, match="outside"):
        power_s(25.0, plan.machine)


@given(st.text(alphabet="GMXYZFSPN0123456789.-+ ;()", max_size=60))
def test_any_line_is_understood_or_refused_with_a_grbl_code(line):
    try:
        action, _ = interpret(line, ModalState())
    except GcodeError as e:
        assert e.code in (1, 2, 4, 11, 20, 21, 22, 24, 25, 27, 28, 36)
        return
    assert all(math.isfinite(v) for v in action.end) and math.isfinite(action.duration_s(1000.0))

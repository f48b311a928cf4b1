"""The G-code dialect: motion blocks → lines (the GRBL encoder), lines read back, plan → blocks."""

import math

import pytest
from hypothesis import given
from hypothesis import strategies as st
from runlog_support import two_face_plan

from laserfold.controller.plan_motion import mark_moves, motion_blocks
from laserfold.hw import gcode
from laserfold.hw.gcode import GcodeError, GrblEncoder, ModalState, interpret
from laserfold.hw.interfaces import Dwell, MotionBlock, Travel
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


ENCODER = GrblEncoder(max_power_w=20.0, spindle_max_s=1000.0)
BARE = GrblEncoder(max_power_w=20.0, spindle_max_s=1000.0, line_numbers=False)


def pass_lines(start, end, power_w, speed, piece_s, encoder=BARE):
    moves, laser_on = mark_moves(start, end, power_w, speed, max_piece_s=piece_s)
    return encoder.block_lines(MotionBlock(0, tuple(moves), laser_on)), laser_on


@given(
    st.tuples(st.floats(0, 100), st.floats(0, 100)),
    st.tuples(st.floats(0, 100), st.floats(0, 100)),
    st.floats(1, 200),
    st.floats(0.05, 1.0),
)
def test_pass_pieces_are_bounded_and_reach_the_end(start, end, speed, piece):
    lines, laser_on = pass_lines(start, end, 2.0, speed, piece)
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
    lines, laser_on = pass_lines((0, 0), (30, 0), 10.0, 30, 0.5)
    assert lines[0] == "G21 G90 G94 M4" and lines[1] == "G0 X0 Y0 S0"
    assert lines[2] == "G1 X15 Y0 F1800 S500" and lines[3] == "G1 X30 Y0"
    assert laser_on == pytest.approx(1.0)


def test_line_numbers_name_the_block_on_every_line():
    moves, laser_on = mark_moves((0, 0), (30, 0), 10.0, 30, max_piece_s=0.5)
    lines = ENCODER.block_lines(MotionBlock(7, (*moves, Travel(30.02, 0)), laser_on))
    assert lines[0] == "N701 G21 G90 G94 M4" and lines[-1] == "N705 G0 X30.02 Y0 S0"
    assert [gcode.index_of_line(a.line_number) for a in run(lines)[0]] == [7] * 5


def test_dry_run_moves_the_same_with_the_beam_off():
    wet, _ = pass_lines((1, 2), (40, 2), 10.0, 30, 0.5)
    dry, laser_on = pass_lines((1, 2), (40, 2), 0.0, 30, 0.5)
    (wet_actions, _), (dry_actions, _) = run(wet), run(dry)
    assert [(a.start, a.end, a.feed_mm_s) for a in wet_actions] == [
        (a.start, a.end, a.feed_mm_s) for a in dry_actions
    ]
    assert laser_on == 0 and not any(a.lit for a in dry_actions) and dry[0].endswith("M5")


def test_dwell_turns_the_laser_off_first_and_rounds_to_50ms_steps():
    assert BARE.block_lines(MotionBlock(0, (Dwell(1.23),))) == ["M5", "G4 P1.23"]
    assert gcode.dwell_duration(1.23) == pytest.approx(1.25)
    assert gcode.dwell_duration(1.25) == pytest.approx(1.25)
    assert gcode.dwell_duration(0) == 0
    with pytest.raises(ValueError):
        BARE.block_lines(MotionBlock(0, (Dwell(-1.0),)))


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
def test_line_numbers_encode_the_block(index, k):
    n = gcode.line_number(index, k)
    assert 1 <= n <= gcode.MAX_LINE_NUMBER and gcode.index_of_line(n) == index


def test_line_numbers_out_of_range_are_refused():
    with pytest.raises(ValueError):
        gcode.line_number(100_000, 0)
    with pytest.raises(ValueError):
        gcode.line_number(3, 99)


def test_plan_blocks_are_indexed_scaled_and_bounded():
    plan = two_face_plan(fold_passes=2, delay_s=1.5)
    blocks = motion_blocks(plan.commands, plan.machine)
    assert [b.index for b in blocks] == [c.index for c in plan.commands]
    cut, fold, delay = (BARE.block_lines(blocks[i]) for i in (0, 6, 7))
    assert "S1000" in cut[2]  # 20 W of 20 W at $30 = 1000
    assert "S100" in fold[2] and "F1800" in fold[2]  # 2 W at 30 mm/s
    assert delay[1:] == ["M5", "G4 P1.5"] and blocks[7].laser_on_s == 0
    assert blocks[6].laser_on_s == pytest.approx(20 / 30)
    bound = plan.machine.marker.max_queued_laser_s
    for block in blocks:
        actions, _ = run(BARE.block_lines(block))
        assert all(a.laser_on_s(1000) <= bound / 4 + 1e-6 for a in actions)
    dry = motion_blocks(plan.commands, plan.machine, dry_run=True)
    assert all(b.laser_on_s == 0 for b in dry)


def test_the_program_has_newlines_only_and_leaves_the_beam_off_after_every_block():
    plan = two_face_plan(fold_passes=2)
    blocks = motion_blocks(plan.commands, plan.machine)
    text = ENCODER.encode(blocks).decode("ascii")
    assert "\r" not in text and text.endswith("\n")
    lines = text.splitlines()
    for i, line in enumerate(lines):
        if " G4 " in line:
            assert lines[i - 1].endswith(" M5")
    state = ModalState()
    for block in blocks:
        for line in ENCODER.block_lines(block):
            _, state = interpret(line, state)
        assert state.s == 0 or state.spindle == 5  # no block leaves a lit modal state
    assert text.count("G4 P") == 2


def test_the_listing_decodes_the_bytes():
    plan = two_face_plan(fold_passes=1, delay_s=0.5)
    blocks = motion_blocks(plan.commands, plan.machine)
    listing = ENCODER.listing(blocks)
    coded = [line.split(" ;")[0].rstrip() for line in listing.splitlines() if line[0] != ";"]
    assert "\n".join(coded) + "\n" == ENCODER.encode(blocks).decode("ascii")
    assert "mark to (30, 30) mm at 2 W, 30 mm/s, 0.333 s" in listing
    assert "dwell 0.5 s (GRBL: 0.5 s)" in listing and listing.count("; block ") == len(blocks)


def test_power_or_speed_outside_the_machine_is_refused():
    plan = two_face_plan()
    hot = plan.commands[0].model_copy(update={"power_w": 25.0})
    with pytest.raises(InputError, match="command 0: power 25 W is outside"):
        motion_blocks([hot, *plan.commands[1:]], plan.machine)
    fast = plan.commands[0].model_copy(update={"speed_mm_s": 1e6})
    with pytest.raises(InputError, match="speed"):
        motion_blocks([fast], plan.machine)
    with pytest.raises(ValueError, match="outside"):
        ENCODER.s_word(25.0)


@given(st.text(alphabet="GMXYZFSPN0123456789.-+ ;()", max_size=60))
def test_any_line_is_understood_or_refused_with_a_grbl_code(line):
    try:
        action, _ = interpret(line, ModalState())
    except GcodeError as e:
        assert e.code in (1, 2, 4, 11, 20, 21, 22, 24, 25, 27, 28, 36)
        return
    assert all(math.isfinite(v) for v in action.end) and math.isfinite(action.duration_s(1000.0))

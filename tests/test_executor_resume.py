"""Resuming after a crash on GRBL: the blocks' signature points (``plan_motion``) and the
decision what the firmware ran from where it stands (``hw.grbl_resume``)."""

from __future__ import annotations

import math

from test_plan_check import GOOD, make_plan

from laserfold.controller.encoders import grbl_encoder
from laserfold.controller.lookahead import MAX_LOOKAHEAD, SIGNATURE_MM, SIGNATURE_WINDOW
from laserfold.controller.plan_motion import motion_blocks
from laserfold.hw import grbl_resume
from laserfold.hw.gcode import ModalState, interpret

PLAN = make_plan(GOOD)
COMMANDS = PLAN.commands
BLOCKS = motion_blocks(COMMANDS, PLAN.machine)
AFTER = [b.end_mm for b in BLOCKS]
ENCODER = grbl_encoder(PLAN.machine)


def executed_prefix(last_done, uncertain, here):
    before = BLOCKS[last_done] if last_done is not None else None
    return grbl_resume.executed_prefix([BLOCKS[i] for i in uncertain], before, here)


def test_each_block_leaves_the_firmware_where_it_says_and_apart_from_its_neighbour() -> None:
    state = ModalState()
    for block, cmd, after in zip(BLOCKS, COMMANDS, AFTER, strict=True):
        lines = ENCODER.block_lines(block)
        for line in lines:
            _, state = interpret(line, state)
        if after is not None:
            assert math.dist(state.position[:2], after) < 1e-9, (block.index, state.position)
        if cmd.op != "delay" and after != tuple(cmd.segment[1]):
            # the step aside is laser-off travel after the lit motion
            assert lines[-1].split()[1] == "G0" and lines[-1].endswith("S0")
    known = [a for a in AFTER if a is not None]
    assert all(
        math.dist(a, b) >= SIGNATURE_MM - 1e-9 for a, b in zip(known, known[1:], strict=False)
    )
    # the repeated passes of a cut are exactly the case positions alone could not tell apart
    assert COMMANDS[0].segment == COMMANDS[1].segment


def test_the_firmware_position_decides_what_ran() -> None:
    k = 5  # a cut pass repeating pass 4
    end_before, end_after = AFTER[k - 1], AFTER[k]
    start = COMMANDS[k].segment[0]
    assert executed_prefix(k - 1, [k], end_after) == 1
    assert executed_prefix(k - 1, [k], end_before) == 0
    assert executed_prefix(k - 1, [k], start) == 0
    # nothing fits (a lost position) or no position at all: counted run, never repeated
    assert executed_prefix(k - 1, [k], (99.0, 99.0)) == 1
    assert executed_prefix(k - 1, [k], None) == 1
    # two in flight: the first ran, the second only travelled
    assert executed_prefix(k - 1, [k, k + 1], end_after) == 1
    assert executed_prefix(k - 1, [k, k + 1], AFTER[k + 1]) == 2
    # before any pass, the firmware stands wherever it was: only what it reached counts
    assert executed_prefix(None, [0], AFTER[0]) == 1
    assert executed_prefix(None, [0], (0.0, 0.0)) == 0


def test_every_block_in_a_full_lookahead_is_told_apart() -> None:
    """With the most blocks in flight the lookahead allows, the position still says exactly how
    many ran, also across repeated passes of one cut (the same segment again and again)."""
    known = [i for i, a in enumerate(AFTER) if a is not None]
    for w in range(len(known) - SIGNATURE_WINDOW + 1):
        window = [AFTER[i] for i in known[w : w + SIGNATURE_WINDOW]]
        assert all(
            math.dist(a, b) >= SIGNATURE_MM - 1e-9
            for j, a in enumerate(window)
            for b in window[j + 1 :]
        )
    first = known[0] + 1
    in_flight = list(range(first, first + MAX_LOOKAHEAD + 1))
    assert len(in_flight) <= len(COMMANDS) - first
    for ran in range(1, len(in_flight) + 1):
        here = AFTER[in_flight[ran - 1]]
        assert executed_prefix(first - 1, in_flight, here) == ran


def test_a_delay_is_signed_too() -> None:
    delays = [c.index for c in COMMANDS if c.op == "delay"]
    assert delays
    d = delays[0]
    assert ENCODER.block_lines(BLOCKS[d])[0].split()[1] == "G0" and AFTER[d] != AFTER[d - 1]
    assert executed_prefix(d - 1, [d], AFTER[d]) == 1
    assert executed_prefix(d - 1, [d], AFTER[d - 1]) == 0


def test_a_pass_end_is_never_a_block_end() -> None:
    """A pass whose lit motion ran but not its step aside (one streamed line by line) counts
    run; it is never taken for an earlier block of the same cut whose step was zero, which
    once counted two passes not run and sent them again."""
    passes = {i for i, c in enumerate(COMMANDS) if c.op != "delay"}
    repeated = [
        i
        for i in sorted(passes)
        if i - 1 in passes and COMMANDS[i].segment == COMMANDS[i - 1].segment
    ]
    for i in repeated:
        assert math.dist(AFTER[i], COMMANDS[i].segment[1]) >= SIGNATURE_MM - 1e-9
    k = next(i for i in repeated if all(i + n in repeated for n in range(1, 5)))
    in_flight = list(range(k, k + 5))
    end = COMMANDS[k + 4].segment[1]
    assert executed_prefix(k - 1, in_flight, end) == 5
    for ran in range(len(in_flight) + 1):
        here = AFTER[k - 1 + ran]
        assert executed_prefix(k - 1, in_flight, here) == ran

"""Resuming after a crash: the signature positions and the decision what the firmware ran."""

from __future__ import annotations

import math

from test_plan_check import GOOD, make_plan

from laserfold.controller.executor import SIGNATURE_MM, executed_prefix, signed_blocks
from laserfold.hw.gcode import ModalState, interpret

PLAN = make_plan(GOOD)
COMMANDS = PLAN.commands
BLOCKS, AFTER = signed_blocks(COMMANDS, PLAN.machine, dry_run=False)


def test_each_block_leaves_the_firmware_where_it_says_and_apart_from_its_neighbour() -> None:
    state = ModalState()
    for block, cmd, after in zip(BLOCKS, COMMANDS, AFTER, strict=True):
        for line in block.lines:
            _, state = interpret(line, state)
        if after is not None:
            assert math.dist(state.position[:2], after) < 1e-9, (block.tag, state.position, after)
        if cmd.op != "delay" and after != tuple(cmd.segment[1]):
            # the step aside is laser-off travel after the lit motion
            assert block.lines[-1].startswith("G0") and block.lines[-1].endswith("S0")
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
    assert executed_prefix(COMMANDS, AFTER, k - 1, [k], end_after) == 1
    assert executed_prefix(COMMANDS, AFTER, k - 1, [k], end_before) == 0
    assert executed_prefix(COMMANDS, AFTER, k - 1, [k], start) == 0
    # nothing fits (a lost position) or no position at all: counted run, never repeated
    assert executed_prefix(COMMANDS, AFTER, k - 1, [k], (99.0, 99.0)) == 1
    assert executed_prefix(COMMANDS, AFTER, k - 1, [k], None) == 1
    # two in flight: the first ran, the second only travelled
    assert executed_prefix(COMMANDS, AFTER, k - 1, [k, k + 1], end_after) == 1
    assert executed_prefix(COMMANDS, AFTER, k - 1, [k, k + 1], AFTER[k + 1]) == 2
    # before any pass, the firmware stands wherever it was: only what it reached counts
    assert executed_prefix(COMMANDS, AFTER, None, [0], AFTER[0]) == 1
    assert executed_prefix(COMMANDS, AFTER, None, [0], (0.0, 0.0)) == 0


def test_a_delay_is_signed_too() -> None:
    delays = [c.index for c in COMMANDS if c.op == "delay"]
    assert delays
    d = delays[0]
    assert BLOCKS[d].lines[0].startswith("G0") and AFTER[d] != AFTER[d - 1]
    assert executed_prefix(COMMANDS, AFTER, d - 1, [d], AFTER[d]) == 1
    assert executed_prefix(COMMANDS, AFTER, d - 1, [d], AFTER[d - 1]) == 0

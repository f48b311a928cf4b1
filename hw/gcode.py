"""The G-code laserfold speaks to a GRBL laser: motion blocks → lines, and lines read back.

One module for both directions so that what we emit and what we understand cannot drift apart:
the driver reads every line it streams (to know where each motion starts and ends, and how much
laser-on time it queues), the simulated device executes the same subset, and the export's
listing is the encoded bytes decoded by the same parser.

:class:`GrblEncoder` is the only place motion blocks become G-code (dialect per GRBL 1.1 laser
mode, ``$32=1``, gnea/grbl ``doc/markdown/laser_mode.md``; the lines are listed at
:meth:`GrblEncoder.block_lines`). Splitting a long pass into pieces of bounded laser-on time,
and the laser-off step aside that ends every block at its own point, are motion, decided
before encoding (``controller.plan_motion``): this module turns each move into one line.

The interpreter understands exactly this subset (plus ``G17``, ``G91``, ``M3``, ``M2``/``M30``,
``N`` numbers and comments) and raises :class:`GcodeError` carrying the GRBL error code that a
real controller would answer for anything else.
"""

from __future__ import annotations

import math
import re
from collections.abc import Sequence
from dataclasses import dataclass, replace

from .interfaces import Dwell, Mark, MotionBlock, Travel

#: GRBL's line buffer (LINE_BUFFER_SIZE 80, the terminating NUL included)
MAX_LINE_CHARS = 79
#: line numbers encode the block: N = index * LINES_PER_BLOCK + k + 1 for line k of the block
LINES_PER_BLOCK = 100
MAX_LINE_NUMBER = 9_999_999
#: larger numbers are refused: GRBL's step counters are 32-bit, far below what 79 digits say
MAX_VALUE = 1e9
#: GRBL dwells in steps of 50 ms (DWELL_TIME_STEP) and rounds the dwell up to whole steps
DWELL_STEP_S = 0.05


class GcodeError(ValueError):
    """A line GRBL would refuse; ``code`` is its ``error:N``."""

    def __init__(self, code: int, message: str) -> None:
        super().__init__(message)
        self.code = code


def fmt(value: float) -> str:
    """A number as GRBL reads it: at most three decimals, no trailing zeros, never ``-0``."""
    text = f"{value:.3f}".rstrip("0").rstrip(".")
    return "0" if text in ("-0", "") else text


# --- writing --------------------------------------------------------------------------------
def line_number(index: int, k: int) -> int:
    """The ``N`` number of line ``k`` of the block of command ``index`` (see :data:`LINES_PER_BLOCK`)."""
    n = index * LINES_PER_BLOCK + k + 1
    if not (0 <= k < LINES_PER_BLOCK - 1 and 0 <= index and n <= MAX_LINE_NUMBER):
        raise ValueError(f"block {index} line {k} has no GRBL line number (N ≤ {MAX_LINE_NUMBER})")
    return n


def index_of_line(n: int) -> int:
    """The command index a line number from :func:`line_number` belongs to."""
    return (n - 1) // LINES_PER_BLOCK


def dwell_duration(seconds: float) -> float:
    """How long GRBL actually dwells for ``G4 P<seconds>``: rounded up to whole 50 ms steps."""
    return math.ceil(seconds / DWELL_STEP_S - 1e-9) * DWELL_STEP_S if seconds > 0 else 0.0


@dataclass(frozen=True)
class GrblEncoder:
    """Motion blocks → the G-code lines a GRBL 1.1 laser runs; the one GRBL wire encoder.

    The driver streams :meth:`block_lines` of each block it is given, and ``export-gcode`` /
    ``export-job`` write :meth:`encode` of all of them, so the file is byte for byte what a run
    sends (a resumed run sends the tail of it). There is no preamble or postamble: each block
    sets the modal state it needs, and every block that marks ends on a ``G0 … S0`` travel
    (``controller.plan_motion`` ends each block on its own signature point), so after any block
    the S word is 0 and the beam is off even on a controller not in laser mode.

    ``max_power_w`` is the beam power at ``S = spindle_max_s`` (GRBL's ``$30``).
    """

    max_power_w: float
    spindle_max_s: float
    #: prefix every line with ``N`` = :func:`line_number` so a device's log names the command
    line_numbers: bool = True
    kind: str = "grbl"

    def s_word(self, power_w: float) -> float:
        """The ``S`` value for ``power_w`` (``$30`` = ``max_power_w``)."""
        if not 0 <= power_w <= self.max_power_w:
            raise ValueError(f"power {power_w:g} W is outside 0..{self.max_power_w:g} W")
        return power_w / self.max_power_w * self.spindle_max_s

    def block_lines(self, block: MotionBlock) -> list[str]:
        """The block's lines without line ends.

        - a block that marks opens with ``G21 G90 G94 M4`` (mm, absolute, feed per minute,
          dynamic power: M4 turns the beam off whenever motion stops, so a hold never burns a
          spot), or ``… M5`` when none of its marks has power (a dry run moves the same);
        - a travel is ``G0 X… Y… S0`` (G0 never lights the laser in laser mode; S0 keeps it
          off even where laser mode was switched off by mistake);
        - a mark is ``G1 X… Y…`` with ``F`` (mm/min) and ``S`` whenever they change;
        - a dwell is ``M5`` then ``G4 P…``: under ``M3`` the laser would stay on during it.
        """
        marks = [m for m in block.moves if isinstance(m, Mark)]
        lines = []
        if marks:
            lit = any(m.power_w > 0 for m in marks)
            lines.append("G21 G90 G94 M4" if lit else "G21 G90 G94 M5")
        feed_s: tuple[float, float] | None = None
        for move in block.moves:
            if not isinstance(move, Dwell) and not (
                math.isfinite(move.x_mm) and math.isfinite(move.y_mm)
            ):
                raise ValueError(f"block {block.index}: move to ({move.x_mm}, {move.y_mm})")
            if isinstance(move, Travel):
                lines.append(f"G0 X{fmt(move.x_mm)} Y{fmt(move.y_mm)} S0")
                feed_s = None
            elif isinstance(move, Mark):
                if not (move.speed_mm_s > 0 and math.isfinite(move.speed_mm_s)):
                    raise ValueError(f"block {block.index}: mark speed {move.speed_mm_s} mm/s")
                words = (move.speed_mm_s * 60.0, self.s_word(move.power_w))
                head = f"G1 X{fmt(move.x_mm)} Y{fmt(move.y_mm)}"
                lines.append(
                    head if words == feed_s else f"{head} F{fmt(words[0])} S{fmt(words[1])}"
                )
                feed_s = words
            else:
                if not (move.seconds >= 0 and math.isfinite(move.seconds)):
                    raise ValueError(f"block {block.index}: dwell of {move.seconds} s")
                lines += ["M5", f"G4 P{fmt(move.seconds)}"]
                feed_s = None
        if self.line_numbers:
            lines = [f"N{line_number(block.index, k)} {text}" for k, text in enumerate(lines)]
        return lines

    def encode(self, blocks: Sequence[MotionBlock]) -> bytes:
        """The bytes a run streams for ``blocks``: every line ended by ``\\n`` only (``\\r\\n``
        would earn two ``ok`` and break character counting)."""
        return "".join(f"{line}\n" for b in blocks for line in self.block_lines(b)).encode("ascii")

    def listing(self, blocks: Sequence[MotionBlock]) -> str:
        """The encoded lines read back by :func:`interpret` (the parser the simulator runs),
        each beside what GRBL does with it: a decoded check of :meth:`encode`, not a restating
        of the blocks."""
        out = [
            f"; GRBL 1.1 laser mode ($32=1), $30={fmt(self.spindle_max_s)} "
            f"(S{fmt(self.spindle_max_s)} = {self.max_power_w:g} W); {len(blocks)} blocks"
        ]
        state = ModalState()
        for line in self.encode(blocks).decode("ascii").splitlines():
            action, state = interpret(line, state)
            if action.line_number is not None and (action.line_number - 1) % LINES_PER_BLOCK == 0:
                out.append(f"; block {index_of_line(action.line_number)}")
            out.append(f"{line:<44} ; {self._describe(action)}")
        return "\n".join(out) + "\n"

    def _describe(self, action: Action) -> str:
        x, y, feed = action.end[0], action.end[1], action.feed_mm_s
        if action.kind == "dwell":
            return f"dwell {action.dwell_s:g} s (GRBL: {dwell_duration(action.dwell_s):g} s)"
        if action.kind == "motion" and feed is None:
            return f"travel to ({x:g}, {y:g}) mm, beam off"
        if action.kind == "motion" and feed is not None:
            watts = action.power_s / self.spindle_max_s * self.max_power_w if action.lit else 0.0
            return (
                f"mark to ({x:g}, {y:g}) mm at {watts:g} W, {feed:g} mm/s, "
                f"{action.length_mm / feed:.3f} s"
            )
        return f"mm, absolute, mm/min; {_SPINDLE[action.spindle]}"


_SPINDLE = {
    3: "beam on at constant power (M3)",
    4: "beam follows motion, off when it stops (M4)",
    5: "beam off (M5)",
}


# --- reading --------------------------------------------------------------------------------
@dataclass(frozen=True)
class ModalState:
    """The parser state GRBL keeps between lines (the part this dialect touches)."""

    motion: int = 0  # 0 rapid, 1 linear feed
    absolute: bool = True
    feed_mm_min: float = 0.0
    spindle: int = 5  # 3 constant laser, 4 dynamic laser, 5 off
    s: float = 0.0
    position: tuple[float, float, float] = (0.0, 0.0, 0.0)


@dataclass(frozen=True)
class Action:
    """What one line does."""

    #: "motion", "dwell" or "none" (modal changes only)
    kind: str
    start: tuple[float, float, float]
    end: tuple[float, float, float]
    #: feed of a G1 motion (mm/s); None for a rapid (its rate is the machine's)
    feed_mm_s: float | None = None
    #: S in effect and the spindle mode (3, 4, 5) during this line
    power_s: float = 0.0
    spindle: int = 5
    #: programmed dwell (s) of a G4
    dwell_s: float = 0.0
    #: M3/M4/M5 changed: GRBL waits for the planner to empty before it answers
    spindle_changed: bool = False
    program_end: bool = False
    line_number: int | None = None

    @property
    def length_mm(self) -> float:
        return math.dist(self.start, self.end)

    @property
    def lit(self) -> bool:
        """The beam is on during this line: a G1 move, or any dwell under constant-power M3."""
        powered = self.spindle in (3, 4) and self.power_s > 0
        if self.kind == "motion":
            return powered and self.feed_mm_s is not None
        return self.kind == "dwell" and powered and self.spindle == 3

    def duration_s(self, rapid_mm_s: float) -> float:
        """Time the line takes at its programmed rate (constant speed, no acceleration)."""
        if self.kind == "dwell":
            return dwell_duration(self.dwell_s)
        if self.kind != "motion":
            return 0.0
        return self.length_mm / (self.feed_mm_s or rapid_mm_s)

    def laser_on_s(self, rapid_mm_s: float) -> float:
        return self.duration_s(rapid_mm_s) if self.lit else 0.0

    def is_empty(self, steps_per_mm: tuple[float, float, float]) -> bool:
        """A move GRBL drops because it spans no whole step (it never enters the planner)."""
        return all(
            round(a * k) == round(b * k)
            for a, b, k in zip(self.start, self.end, steps_per_mm, strict=True)
        )


_WORD = re.compile(r"([A-Z])([-+]?(?:\d+\.?\d*|\.\d+))")
_COMMENT = re.compile(r"\([^)]*\)")
_G_SUPPORTED = {0.0: "motion", 1.0: "motion", 4.0: "dwell", 17.0: "plane", 21.0: "units"}
_G_SUPPORTED |= {90.0: "distance", 91.0: "distance", 94.0: "feedmode"}
_M_SUPPORTED = {2.0: "stop", 30.0: "stop", 3.0: "spindle", 4.0: "spindle", 5.0: "spindle"}


def _words(line: str) -> list[tuple[str, float]]:
    text = _COMMENT.sub("", line).split(";", 1)[0].replace(" ", "").replace("\t", "").upper()
    if "(" in text or ")" in text:
        raise GcodeError(1, f"unbalanced comment in {line!r}")
    words, pos = [], 0
    while pos < len(text):
        if not text[pos].isalpha():
            raise GcodeError(1, f"expected a G-code letter at {text[pos:]!r} in {line!r}")
        m = _WORD.match(text, pos)
        if not m:
            raise GcodeError(2, f"bad number after {text[pos]!r} in {line!r}")
        value = float(m.group(2))
        if abs(value) > MAX_VALUE:
            raise GcodeError(2, f"number out of range after {text[pos]!r} in {line!r}")
        words.append((m.group(1), value))
        pos = m.end()
    return words


def interpret(line: str, state: ModalState) -> tuple[Action, ModalState]:
    """What ``line`` does from ``state``, and the state after it (GRBL's checks, our subset)."""
    if len(line) > MAX_LINE_CHARS:
        raise GcodeError(11, f"line longer than {MAX_LINE_CHARS} characters")
    groups: dict[str, float] = {}
    values: dict[str, float] = {}
    for letter, value in _words(line):
        if letter in "GM":
            table = _G_SUPPORTED if letter == "G" else _M_SUPPORTED
            group = table.get(value)
            if group is None:
                raise GcodeError(20, f"unsupported command {letter}{fmt(value)} in {line!r}")
            if group in groups:
                raise GcodeError(21, f"two commands of one modal group in {line!r}")
            groups[group] = value
        elif letter in "XYZFSPN":
            if letter in values:
                raise GcodeError(25, f"word {letter} repeated in {line!r}")
            values[letter] = value
        else:
            raise GcodeError(20, f"unsupported word {letter} in {line!r}")
    n = values.pop("N", None)
    if n is not None and not (n == int(n) and 0 <= n <= MAX_LINE_NUMBER):
        raise GcodeError(27, f"line number out of range in {line!r}")
    for letter in "FSP":
        if values.get(letter, 0.0) < 0:
            raise GcodeError(4, f"negative {letter} in {line!r}")

    motion = int(groups.get("motion", state.motion))
    absolute = groups.get("distance", 90.0 if state.absolute else 91.0) == 90.0
    feed = values.pop("F", state.feed_mm_min)
    s = values.pop("S", state.s)
    spindle = int(groups["spindle"]) if "spindle" in groups else state.spindle
    end_program = "stop" in groups
    axes = {k: values.pop(k) for k in "XYZ" if k in values}
    start = state.position
    kind, dwell, target = "none", 0.0, start

    if "dwell" in groups:
        if "P" not in values:
            raise GcodeError(28, f"G4 without P in {line!r}")
        if axes:
            raise GcodeError(24, f"G4 with axis words in {line!r}")
        kind, dwell = "dwell", values.pop("P")
    elif axes:
        if motion == 1 and feed <= 0:
            raise GcodeError(22, f"feed rate undefined for G1 in {line!r}")
        target = tuple(
            (axes[a] if absolute else p + axes[a]) if a in axes else p
            for a, p in zip("XYZ", start, strict=True)
        )  # type: ignore[assignment]
        kind = "motion"
    if values:
        raise GcodeError(36, f"unused words {', '.join(values)} in {line!r}")

    if end_program:
        spindle, motion, absolute = 5, 1, True
    action = Action(
        kind=kind,
        start=start,
        end=target,
        feed_mm_s=feed / 60.0 if (kind == "motion" and motion == 1) else None,
        power_s=s,
        spindle=spindle,
        dwell_s=dwell,
        spindle_changed=spindle != state.spindle,
        program_end=end_program,
        line_number=int(n) if n else None,
    )
    after = replace(
        state,
        motion=motion,
        absolute=absolute,
        feed_mm_min=feed,
        spindle=spindle,
        s=s,
        position=target,
    )
    return action, after

"""The G-code laserfold speaks to a GRBL laser: writing pass and dwell lines, and reading them back.

One module for both directions so that what we emit and what we understand cannot drift apart:
the driver reads every line it streams (to know where each motion starts and ends, and how much
laser-on time it queues), and the simulated device executes the same subset.

Dialect, per GRBL 1.1 laser mode (``$32=1``, gnea/grbl ``doc/markdown/laser_mode.md``):

- ``G21 G90 G94 M4`` opens every pass: mm, absolute, feed per minute, dynamic laser power (M4
  turns the beam off whenever motion stops, so a hold never burns a spot).
- ``G0 X… Y… S0`` travels with the beam off (G0 never lights the laser in laser mode; ``S0``
  keeps it off even on a machine where laser mode was switched off by mistake).
- ``G1 X… Y… F… S…`` along the segment, split into pieces of bounded laser-on time so that
  the driver can keep at most ``max_queued_laser_s`` of beam time inside the firmware.
- ``M5`` then ``G4 P…`` for a delay: with ``M3`` the laser would stay on during a dwell.

The interpreter understands exactly this subset (plus ``G17``, ``G91``, ``M3``, ``M2``/``M30``,
``N`` numbers and comments) and raises :class:`GcodeError` carrying the GRBL error code that a
real controller would answer for anything else.
"""

from __future__ import annotations

import math
import re
from dataclasses import dataclass, replace

#: GRBL's line buffer (LINE_BUFFER_SIZE 80, the terminating NUL included)
MAX_LINE_CHARS = 79
#: line numbers encode the block: N = tag * LINES_PER_TAG + k + 1 for line k of the block
LINES_PER_TAG = 100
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
def setup_line(*, dry_run: bool = False) -> str:
    """Modal state every pass relies on, so a block is correct wherever a stream resumes."""
    return "G21 G90 G94 M5" if dry_run else "G21 G90 G94 M4"


def travel_line(x: float, y: float) -> str:
    return f"G0 X{fmt(x)} Y{fmt(y)} S0"


def pass_lines(
    start: tuple[float, float],
    end: tuple[float, float],
    power_s: float,
    speed_mm_s: float,
    *,
    max_piece_s: float,
    dry_run: bool = False,
) -> tuple[list[str], float]:
    """Setup, travel to ``start`` and the lit ``G1`` pieces to ``end``; returns (lines, laser-on s).

    The segment is cut into equal pieces of at most ``max_piece_s`` of motion each; in laser mode
    GRBL runs consecutive G1 moves without stopping, so the split costs nothing at the work piece.
    A dry run is the same motion with ``M5`` and ``S0``: timing is real, the beam stays off.
    """
    if not (speed_mm_s > 0 and max_piece_s > 0 and power_s >= 0):
        raise ValueError("pass needs speed > 0, max_piece_s > 0 and power >= 0")
    (x0, y0), (x1, y1) = start, end
    length = math.hypot(x1 - x0, y1 - y0)
    pieces = max(1, math.ceil(length / speed_mm_s / max_piece_s - 1e-9))
    s = 0.0 if dry_run else power_s
    lines = [setup_line(dry_run=dry_run), travel_line(x0, y0)]
    for k in range(1, pieces + 1):
        x, y = x0 + (x1 - x0) * k / pieces, y0 + (y1 - y0) * k / pieces
        head = f"G1 X{fmt(x)} Y{fmt(y)}"
        lines.append(f"{head} F{fmt(speed_mm_s * 60.0)} S{fmt(s)}" if k == 1 else head)
    laser_on = 0.0 if s <= 0 else length / speed_mm_s
    return lines, laser_on


def dwell_lines(seconds: float) -> list[str]:
    """Beam off, then wait: GRBL first drains its planner, then dwells in 50 ms steps."""
    if not (seconds >= 0 and math.isfinite(seconds)):
        raise ValueError(f"dwell must be a finite non-negative time, got {seconds}")
    return ["M5", f"G4 P{fmt(seconds)}"]


def dwell_duration(seconds: float) -> float:
    """How long GRBL actually dwells for ``G4 P<seconds>``: rounded up to whole 50 ms steps."""
    return math.ceil(seconds / DWELL_STEP_S - 1e-9) * DWELL_STEP_S if seconds > 0 else 0.0


def line_number(tag: int, k: int) -> int:
    """The ``N`` number of line ``k`` of the block tagged ``tag`` (see :data:`LINES_PER_TAG`)."""
    n = tag * LINES_PER_TAG + k + 1
    if not (0 <= k < LINES_PER_TAG - 1 and 0 <= tag and n <= MAX_LINE_NUMBER):
        raise ValueError(f"block {tag} line {k} has no GRBL line number (N ≤ {MAX_LINE_NUMBER})")
    return n


def tag_of_line(n: int) -> int:
    """The block tag a line number from :func:`line_number` belongs to."""
    return (n - 1) // LINES_PER_TAG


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

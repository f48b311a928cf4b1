"""GRBL 1.1 messages as data: classify each line the firmware sends and parse its fields.

Pure functions only (no port, no clock), so that the driver and the tests share one reading of
the protocol as documented in gnea/grbl ``doc/markdown/interface.md``: every line is one of
``ok``, ``error:N``, ``ALARM:N``, a status report ``<…>``, the welcome banner, a ``$N=value``
setting, a ``[…]`` feedback message or a ``>…:ok`` startup-line echo. Anything else is garbage
on the line, which the driver treats as a fault rather than guessing.
"""

from __future__ import annotations

import enum
import re
from dataclasses import dataclass

#: realtime bytes: intercepted by the firmware as they arrive, never part of the stream
SOFT_RESET = b"\x18"
STATUS_QUERY = b"?"
FEED_HOLD = b"!"
CYCLE_START = b"~"
REALTIME_BYTES = frozenset(b"\x18?!~") | frozenset(range(0x80, 0x100))

#: the GRBL 1.1 defaults when ``$I`` does not report them (builds before 1.1e)
DEFAULT_PLANNER_BLOCKS = 15
DEFAULT_RX_BUFFER_BYTES = 128

ERROR_CODES: dict[int, str] = {
    1: "G-code words consist of a letter and a value; letter was not found",
    2: "numeric value format is not valid or missing an expected value",
    3: "'$' system command was not recognized or supported",
    4: "negative value received for an expected positive value",
    5: "homing cycle is not enabled via settings",
    6: "minimum step pulse time must be greater than 3 µs",
    7: "EEPROM read failed; reset and restored to default values",
    8: "'$' command cannot be used unless Grbl is IDLE",
    9: "G-code locked out during alarm or jog state",
    10: "soft limits cannot be enabled without homing also enabled",
    11: "max characters per line exceeded; line was not processed",
    12: "'$' setting value exceeds the maximum step rate supported",
    13: "safety door detected as opened and door state initiated",
    14: "build info or startup line exceeded EEPROM line length limit",
    15: "jog target exceeds machine travel; command ignored",
    16: "jog command with no '=' or contains prohibited g-code",
    17: "laser mode requires PWM output",
    20: "unsupported or invalid g-code command found in block",
    21: "more than one g-code command from same modal group found in block",
    22: "feed rate has not yet been set or is undefined",
    23: "g-code command in block requires an integer value",
    24: "two g-code commands that both require the use of the XYZ axis words were detected",
    25: "a g-code word was repeated in the block",
    26: "a g-code command requires XYZ axis words in the block, but none were detected",
    27: "N line number value is not within the valid range of 1 - 9,999,999",
    28: "a g-code command was sent, but is missing some required P or L value words",
    29: "Grbl supports six work coordinate systems G54-G59",
    30: "G53 requires either a G0 seek or G1 feed motion mode to be active",
    31: "there are unused axis words in the block and G80 motion mode cancel is active",
    32: "a G2 or G3 arc was commanded but there are no XYZ axis words in the selected plane",
    33: "the motion command has an invalid target",
    34: "arc radius definition had a mathematical error when computing the arc geometry",
    35: "arc offset definition is missing the IJK offset word in the selected plane",
    36: "there are unused, leftover g-code words that aren't used by any command in the block",
    37: "G43.1 dynamic tool length offset cannot apply an offset to an axis other than its configured axis",
}

ALARM_CODES: dict[int, str] = {
    1: "hard limit triggered; machine position is likely lost",
    2: "G-code motion target exceeds machine travel",
    3: "reset while in motion; position may be lost",
    4: "probe fail: probe not in the expected initial state",
    5: "probe fail: probe did not contact the workpiece",
    6: "homing fail: reset during active homing cycle",
    7: "homing fail: safety door was opened during homing",
    8: "homing fail: cycle failed to clear limit switch when pulling off",
    9: "homing fail: could not find limit switch within search distance",
}


def describe_error(code: int) -> str:
    """``error:N`` with its documented meaning, for messages a user can act on."""
    return f"error:{code} ({ERROR_CODES.get(code, 'undocumented error code')})"


def describe_alarm(code: int) -> str:
    """``ALARM:N`` with its documented meaning."""
    return f"ALARM:{code} ({ALARM_CODES.get(code, 'undocumented alarm code')})"


class ProtocolError(ValueError):
    """A line from the firmware that is not valid GRBL 1.1 (noise, a wrong device, a bug)."""


class Kind(enum.Enum):
    OK = "ok"
    ERROR = "error"
    ALARM = "alarm"
    STATUS = "status"
    BANNER = "banner"
    SETTING = "setting"
    FEEDBACK = "feedback"
    STARTUP = "startup"


@dataclass(frozen=True)
class Message:
    """One classified line: its kind, the code for errors and alarms, and the raw text."""

    kind: Kind
    text: str
    code: int | None = None


# GRBL 1.1 and its grblHAL descendant ("GrblHAL 1.1f ['$' or '$HELP' for help]")
_BANNER = re.compile(r"^Grbl(?:HAL)? (\d+)\.(\d+)([a-z]?) \['\$' (?:or '\$HELP' )?for help\]$")
_SETTING = re.compile(r"^\$(\d+)=(-?\d+(?:\.\d*)?)$")
_CODE = re.compile(r"^(error|ALARM):(\d+)$")
_NUMBER = re.compile(r"^-?\d+(?:\.\d*)?$")


def classify(line: str) -> Message:
    """The kind of one received line (without its line end); :class:`ProtocolError` if none."""
    if line == "ok":
        return Message(Kind.OK, line)
    if m := _CODE.match(line):
        kind = Kind.ERROR if m.group(1) == "error" else Kind.ALARM
        return Message(kind, line, int(m.group(2)))
    if line.startswith("<") and line.endswith(">"):
        return Message(Kind.STATUS, line)
    if line.startswith("[") and line.endswith("]"):
        return Message(Kind.FEEDBACK, line)
    if _SETTING.match(line) or line.startswith("$N"):
        return Message(Kind.SETTING, line)
    if line.startswith(">") and (line.endswith(":ok") or ":error:" in line):
        return Message(Kind.STARTUP, line)
    if _BANNER.match(line):
        return Message(Kind.BANNER, line)
    raise ProtocolError(f"not a GRBL 1.1 message: {line!r}")


def banner_version(line: str) -> tuple[int, int, str] | None:
    """``(1, 1, 'h')`` for ``Grbl 1.1h ['$' for help]``, None when the line is no banner."""
    m = _BANNER.match(line)
    return (int(m.group(1)), int(m.group(2)), m.group(3)) if m else None


def parse_setting(line: str) -> tuple[int, float]:
    """``(30, 1000.0)`` for ``$30=1000``."""
    m = _SETTING.match(line)
    if not m or abs(float(m.group(2))) >= 1e12:
        raise ProtocolError(f"not a setting line: {line!r}")
    return int(m.group(1)), float(m.group(2))


@dataclass(frozen=True)
class BuildInfo:
    """``$I``: version string, option letters and the buffer sizes the firmware was built with."""

    version: str
    options: str
    planner_blocks: int
    rx_buffer_bytes: int
    #: False when ``[OPT:]`` carried no sizes and the GRBL 1.1 defaults were assumed
    sizes_reported: bool


def parse_build_info(lines: list[str]) -> BuildInfo:
    """The feedback lines of a ``$I`` reply: ``[VER:1.1h.20190825:]`` and ``[OPT:V,15,128]``."""
    version, options, blocks, rx, reported = (
        "",
        "",
        DEFAULT_PLANNER_BLOCKS,
        DEFAULT_RX_BUFFER_BYTES,
        False,
    )
    for line in lines:
        if line.startswith("[VER:") and line.endswith("]"):
            version = line[5:-1].split(":", 1)[0]
        elif line.startswith("[OPT:") and line.endswith("]"):
            parts = line[5:-1].split(",")
            options = parts[0]
            if len(parts) >= 3:
                try:
                    blocks, rx = int(parts[1]), int(parts[2])
                except ValueError as e:
                    raise ProtocolError(f"bad buffer sizes in {line!r}") from e
                if blocks < 1 or rx < 16:
                    raise ProtocolError(f"implausible buffer sizes in {line!r}")
                reported = True
    if not version:
        raise ProtocolError("no [VER:] line in the $I reply")
    return BuildInfo(version, options, blocks, rx, reported)


@dataclass(frozen=True)
class StatusReport:
    """A parsed ``<…>`` report. Fields other than state and position are None when absent.

    GRBL sends feed in mm/min; this keeps the firmware's units (mm/min, S units) so the parser
    stays a faithful reading, and the driver converts.
    """

    state: str
    #: the sub-state after ``:`` (``Hold:0`` → 0), None when absent
    substate: int | None
    #: machine position (MPos) or None when the report gives WPos
    mpos: tuple[float, ...] | None
    #: work position (WPos) or None when the report gives MPos
    wpos: tuple[float, ...] | None
    wco: tuple[float, ...] | None = None
    #: ``Bf:`` free planner blocks and free receive-buffer bytes
    planner_free: int | None = None
    rx_free: int | None = None
    #: ``Ln:`` the line number being executed
    line: int | None = None
    #: ``FS:`` / ``F:`` current feed (mm/min) and spindle speed (S units; None with ``F:``)
    feed: float | None = None
    speed: float | None = None
    #: ``Pn:`` triggered input pins
    pins: str | None = None
    #: ``Ov:`` feed, rapid and spindle overrides (%)
    overrides: tuple[int, int, int] | None = None
    #: ``A:`` accessory state letters (S, C, F, M)
    accessories: str | None = None
    #: fields GRBL 1.1 does not document (forks such as grblHAL add some), kept verbatim
    extra: tuple[tuple[str, str], ...] = ()


_STATES = {"Idle", "Run", "Hold", "Jog", "Alarm", "Door", "Check", "Home", "Sleep"}
_EXTRA_NAME = re.compile(r"^[A-Z][A-Za-z]{0,3}$")


def _numbers(value: str, field: str, count: int | None = None) -> tuple[float, ...]:
    parts = value.split(",")
    if (count is not None and len(parts) != count) or not all(_NUMBER.match(p) for p in parts):
        raise ProtocolError(f"bad {field} field {value!r}")
    numbers = tuple(float(p) for p in parts)
    if not all(abs(n) < 1e12 for n in numbers):
        raise ProtocolError(f"implausible {field} field {value!r}")
    return numbers


def parse_status(line: str) -> StatusReport:
    """Parse a status report, accepting every documented optional field in any order."""
    if not (line.startswith("<") and line.endswith(">")):
        raise ProtocolError(f"not a status report: {line!r}")
    fields = line[1:-1].split("|")
    state, _, sub = fields[0].partition(":")
    if state not in _STATES or (sub and not sub.isdigit()):
        raise ProtocolError(f"unknown machine state {fields[0]!r} in {line!r}")
    values: dict[str, object] = {"state": state, "substate": int(sub) if sub else None}
    values.update(mpos=None, wpos=None)
    extra: list[tuple[str, str]] = []
    for item in fields[1:]:
        name, sep, value = item.partition(":")
        if not sep:
            raise ProtocolError(f"bad field {item!r} in {line!r}")
        if name in ("MPos", "WPos", "WCO"):
            pos = _numbers(value, name)
            if len(pos) not in (3, 4):
                raise ProtocolError(f"bad {name} field {value!r}")
            values[name.lower()] = pos
        elif name == "Bf":
            free = _numbers(value, name, 2)
            values.update(planner_free=int(free[0]), rx_free=int(free[1]))
        elif name == "Ln":
            values["line"] = int(_numbers(value, name, 1)[0])
        elif name == "FS":
            feed, speed = _numbers(value, name, 2)
            values.update(feed=feed, speed=speed)
        elif name == "F":
            values["feed"] = _numbers(value, name, 1)[0]
        elif name == "Pn":
            if not value or not value.isalpha() or not value.isupper():
                raise ProtocolError(f"bad Pn field {value!r}")
            values["pins"] = value
        elif name == "Ov":
            ov = _numbers(value, name, 3)
            values["overrides"] = (int(ov[0]), int(ov[1]), int(ov[2]))
        elif name == "A":
            if any(c not in "SCFM" for c in value):
                raise ProtocolError(f"bad A field {value!r}")
            values["accessories"] = value
        elif _EXTRA_NAME.match(name) and value.isprintable():
            extra.append((name, value))
        else:
            raise ProtocolError(f"unknown field {name!r} in {line!r}")
    if values["mpos"] is None and values["wpos"] is None:
        raise ProtocolError(f"status report without a position: {line!r}")
    values["extra"] = tuple(extra)
    return StatusReport(**values)  # type: ignore[arg-type]

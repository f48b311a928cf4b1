"""The BJJCZ "LMC" galvo board's wire format (EZCAD2 boards, USB VID 0x9588 PID 0x9899).

Pure encoding and decoding, no USB: the backend (:mod:`.lmc`) and the simulated board
(``laserfold.sim_hw.lmc_device``) both speak through this module, and the tests decode its bytes
with a decoder of their own.

The protocol, as the public sources describe it (galvoplotter ``galvo/consts.py`` and
``galvo/controller.py``, MIT; meerk40t ``meerk40t/balormk/controller.py``; both tested on real
boards, read here as reference only):

- bulk OUT endpoint 0x02, bulk IN endpoint 0x88;
- a *single command* is 12 bytes, six little-endian 16-bit words ``<6H`` (opcode, five
  parameters), answered by 8 bytes ``<4H`` whose last word is the status word;
  ``WriteCorLine`` alone gets no answer;
- a *list packet* is 0xC00 bytes: 256 list commands of 12 bytes each (opcode >= 0x8000), padded
  with ``listEndOfList`` (0x8002); it gets no answer. A list is started with ``ResetList``, filled
  with packets, closed with ``SetEndOfList(0)`` and run with ``ExecuteList``;
- status word bits: READY 0x20 (room for another packet), BUSY 0x04 (a list is executing),
  0x08 paused (meerk40t's list-status notes: idle 0x0220, running 0x0224, paused 0x0228);
- coordinates are galvo units 0..0xFFFF with the field centre at 0x8000; speeds are galvo
  units per millisecond; ``listDelayTime`` and ``listLaserOnPoint`` count 10 µs;
  laser on/off/jump delays are µs with a sign word (0x8000 = negative); fiber power
  (``listMarkCurrent``) is 0..0xFFF for 0..100 %; the Q-switch period is ``20000 / f[kHz]``;
- output port bits are written whole (``WritePort`` / ``listWritePort``): bit 0 enables the
  laser, bit 8 is the red aiming light on the usual wiring (both configurable in ``[lmc]``).

Where the two references disagree, and what we do:

- polygon delay: galvoplotter sends µs with a sign word, meerk40t (since its commit 3616dfe5
  "Make polygon delay positive and value / 10") sends µs / 10 and no sign. We follow meerk40t,
  the later change made against a board; it is 10 µs units here.
- the sign word of a zero delay: galvoplotter sets the "negative" flag 0x8000 for a delay of 0
  (``delay > 0``), meerk40t does not (``delay >= 0``). A zero delay is not negative: no flag.
- where the status word is read: galvoplotter reads it from the ``GetVersion`` reply, meerk40t
  polls ``GetListStatus`` for execution state. We poll ``GetListStatus`` (both agree that
  every reply's fourth word is the status word).
- speed units: both truncate ``mm/s × units/mm / 1000`` to an integer; at a 110 mm lens that
  turns 30 mm/s into 28.5 mm/s. We round, and refuse a speed the board cannot express within
  :data:`SPEED_TOLERANCE`.
- the reset opcode (``Reset`` 0x0040 at connect, ``ResetList`` 0x0012 before a list) and the
  red-light and laser-enable port bits (8 and 0) are the same in both versions read here.
"""

from __future__ import annotations

import enum
import math
import struct
from collections.abc import Iterable, Iterator
from dataclasses import dataclass

VENDOR_ID = 0x9588
PRODUCT_ID = 0x9899
ENDPOINT_OUT = 0x02
ENDPOINT_IN = 0x88

COMMAND_BYTES = 12
REPLY_BYTES = 8
PACKET_COMMANDS = 256
PACKET_BYTES = PACKET_COMMANDS * COMMAND_BYTES  # 0xC00

#: galvo units of the field centre and the largest coordinate
CENTRE = 0x8000
UNITS_MAX = 0xFFFF
#: ``listMarkCurrent`` at 100 %
CURRENT_MAX = 0xFFF
#: ``listDelayTime`` / ``listLaserOnPoint`` tick (s) and the largest count sent in one command
#: (both references split longer waits into commands of 60000 ticks)
DELAY_TICK_S = 10e-6
DELAY_CHUNK_TICKS = 60000
#: relative error allowed between a requested speed and the nearest one the board can run
SPEED_TOLERANCE = 0.02

STATUS_BUSY = 0x0004
STATUS_PAUSED = 0x0008
STATUS_READY = 0x0020
STATUS_AXIS = 0x0040
#: bit seen set in every status word reported by real boards (idle 0x0220)
STATUS_ALWAYS = 0x0200
STATUS_KNOWN = STATUS_BUSY | STATUS_PAUSED | STATUS_READY | STATUS_AXIS | STATUS_ALWAYS


class ListOp(enum.IntEnum):
    """List commands (executed in order by the board, from a list packet)."""

    JUMP_TO = 0x8001
    END_OF_LIST = 0x8002
    LASER_ON_POINT = 0x8003
    DELAY_TIME = 0x8004
    MARK_TO = 0x8005
    JUMP_SPEED = 0x8006
    LASER_ON_DELAY = 0x8007
    LASER_OFF_DELAY = 0x8008
    MARK_SPEED = 0x800C
    JUMP_DELAY = 0x800D
    POLYGON_DELAY = 0x800F
    WRITE_PORT = 0x8011
    MARK_CURRENT = 0x8012
    QSWITCH_PERIOD = 0x801B
    FIBER_PULSE_WIDTH = 0x8026
    READY_MARK = 0x8051


class Cmd(enum.IntEnum):
    """Single commands (executed at once, answered with a status reply)."""

    DISABLE_LASER = 0x0002
    ENABLE_LASER = 0x0004
    EXECUTE_LIST = 0x0005
    SET_PWM_PULSE_WIDTH = 0x0006
    GET_VERSION = 0x0007
    GET_SERIAL_NO = 0x0009
    GET_LIST_STATUS = 0x000A
    GET_POSITION_XY = 0x000C
    WRITE_COR_LINE = 0x0010
    RESET_LIST = 0x0012
    RESTART_LIST = 0x0013
    WRITE_COR_TABLE = 0x0015
    SET_CONTROL_MODE = 0x0016
    SET_DELAY_MODE = 0x0017
    SET_END_OF_LIST = 0x0019
    SET_FIRST_PULSE_KILLER = 0x001A
    SET_LASER_MODE = 0x001B
    SET_TIMING = 0x001C
    SET_STANDBY = 0x001D
    SET_PWM_HALF_PERIOD = 0x001E
    STOP_EXECUTE = 0x001F
    STOP_LIST = 0x0020
    WRITE_PORT = 0x0021
    FIBER_SET_MO = 0x0033
    RESET = 0x0040


class LmcProtocolError(ValueError):
    """Bytes that are not what the protocol allows (a short reply, an unknown opcode)."""


# --- framing -------------------------------------------------------------------------------
def _words(opcode: int, params: tuple[int, ...]) -> bytes:
    if len(params) > 5:
        raise ValueError(f"opcode 0x{opcode:04X} takes at most 5 parameters, got {len(params)}")
    values = (opcode, *params, *([0] * (5 - len(params))))
    for v in values:
        if not 0 <= v <= 0xFFFF:
            raise ValueError(f"opcode 0x{opcode:04X}: word {v} is outside 0..0xFFFF")
    return struct.pack("<6H", *values)


def single(cmd: Cmd, *params: int) -> bytes:
    """A 12-byte single command."""
    return _words(int(cmd), params)


@dataclass(frozen=True)
class ListCommand:
    op: ListOp
    params: tuple[int, ...] = ()

    def encode(self) -> bytes:
        return _words(int(self.op), self.params)


def packets(commands: Iterable[ListCommand]) -> list[bytes]:
    """The list packets carrying ``commands``, the last padded with ``listEndOfList``."""
    pad = ListCommand(ListOp.END_OF_LIST).encode()
    out: list[bytes] = []
    chunk: list[bytes] = []
    for c in commands:
        chunk.append(c.encode())
        if len(chunk) == PACKET_COMMANDS:
            out.append(b"".join(chunk))
            chunk = []
    if chunk:
        out.append(b"".join(chunk) + pad * (PACKET_COMMANDS - len(chunk)))
    return out


def split_packet(packet: bytes) -> Iterator[tuple[int, tuple[int, ...]]]:
    """(opcode, five parameters) of each command of a list packet."""
    if len(packet) != PACKET_BYTES:
        raise LmcProtocolError(f"a list packet is {PACKET_BYTES} bytes, got {len(packet)}")
    for k in range(0, PACKET_BYTES, COMMAND_BYTES):
        op, *params = struct.unpack_from("<6H", packet, k)
        yield op, tuple(params)


@dataclass(frozen=True)
class Reply:
    words: tuple[int, int, int, int]

    @property
    def status(self) -> int:
        return self.words[3]

    @property
    def busy(self) -> bool:
        return bool(self.status & STATUS_BUSY)

    @property
    def ready(self) -> bool:
        return bool(self.status & STATUS_READY)

    @property
    def paused(self) -> bool:
        return bool(self.status & STATUS_PAUSED)


def parse_reply(data: bytes) -> Reply:
    """An 8-byte reply; a short one or a status word with bits no board sets is an error."""
    if len(data) != REPLY_BYTES:
        raise LmcProtocolError(f"a reply is {REPLY_BYTES} bytes, got {len(data)}")
    words = struct.unpack("<4H", data)
    status = words[3]
    if status & ~STATUS_KNOWN or not status & STATUS_ALWAYS:
        raise LmcProtocolError(f"status word 0x{status:04X} has bits no LMC board sets")
    return Reply((words[0], words[1], words[2], words[3]))


def encode_reply(status: int, w0: int = 0, w1: int = 0, w2: int = 0) -> bytes:
    return struct.pack("<4H", w0, w1, w2, status)


# --- values --------------------------------------------------------------------------------
def signed_delay(us: float) -> tuple[int, int]:
    """A laser on/off or jump delay (µs) as (magnitude, sign word)."""
    magnitude = round(abs(us))
    if magnitude > 0xFFFF:
        raise ValueError(f"delay {us:g} µs is beyond the board's 65535 µs")
    return magnitude, 0x8000 if us < 0 else 0x0000


def from_signed_delay(magnitude: int, sign: int) -> float:
    return -float(magnitude) if sign & 0x8000 else float(magnitude)


def polygon_delay(us: float) -> int:
    """The polygon delay word: 10 µs units, never negative (see the module docstring)."""
    if us < 0 or us > 655350:
        raise ValueError(f"polygon delay {us:g} µs is outside 0..655350 µs")
    return round(us / 10.0)


def current_word(percent: float) -> int:
    """``listMarkCurrent`` for ``percent`` of the source's rated power."""
    if not 0 <= percent <= 100:
        raise ValueError(f"power {percent:g} % is outside 0..100 %")
    return round(percent * CURRENT_MAX / 100.0)


def qswitch_period(frequency_khz: float) -> int:
    """``listQSwitchPeriod`` for a pulse repetition rate in kHz (20000 / kHz)."""
    period = round(20000.0 / frequency_khz)
    if not 1 <= period <= 0xFFFF:
        raise ValueError(f"frequency {frequency_khz:g} kHz is outside what the board can set")
    return period


def delay_commands(seconds: float, op: ListOp = ListOp.DELAY_TIME) -> list[ListCommand]:
    """``seconds`` of ``listDelayTime`` (or ``listLaserOnPoint``) in 10 µs ticks."""
    ticks = round(seconds / DELAY_TICK_S)
    out = []
    while ticks > 0:
        n = min(ticks, DELAY_CHUNK_TICKS)
        out.append(ListCommand(op, (n,)))
        ticks -= n
    return out


def distance_word(a: tuple[int, int], b: tuple[int, int]) -> int:
    """The distance parameter of a jump or mark (galvo units, clamped to one word)."""
    return min(int(math.hypot(b[0] - a[0], b[1] - a[1])), UNITS_MAX)


# --- a listing, for export and for the traffic of a fault report ------------------------------
_NAMES = {**{int(op): op.name for op in ListOp}, **{int(c): c.name for c in Cmd}}


def describe(opcode: int, params: tuple[int, ...]) -> str:
    """One command as text: name and its non-zero-tail parameters."""
    name = _NAMES.get(opcode, f"UNKNOWN_0x{opcode:04X}")
    shown = list(params)
    while shown and shown[-1] == 0:
        shown.pop()
    return " ".join([name, *(str(p) for p in shown)])


def describe_transfer(data: bytes) -> list[str]:
    """A single command (one line) or a list packet (its commands up to the first end of list)."""
    if len(data) == COMMAND_BYTES:
        words = struct.unpack("<6H", data)
        return [describe(words[0], tuple(words[1:]))]
    lines = []
    for opcode, params in split_packet(data):
        lines.append(describe(opcode, params))
        if opcode == ListOp.END_OF_LIST:
            break
    return lines

"""Motion blocks → LMC lists: what the backend sends and ``export-job --marker-kind lmc`` writes.

A block becomes one or more *lists*, each one list packet, each run on its own (``ResetList``,
the packet, ``SetEndOfList(0)``, ``ExecuteList``) and each self-contained: it sets every speed,
delay and source setting it relies on, and it switches the laser-enable port bit on only for
its lit marks and off again before its end. So a list needs nothing from the lists before it
(a resumed job may start anywhere), and when the host dies the board finishes the one list it
has and is left with the laser disabled.

A list never holds more than ``max_queued_laser_s`` of laser-on time (the marks of a block are
spread over several lists when needed; a mark piece longer than the bound alone is refused),
nor more commands than one packet (a long dwell is spread over several lists). Speeds and power
are checked against what the board can express (see :mod:`.lmc_protocol`); a value it cannot is
a :class:`ValueError` naming the block, before anything is sent.

``duration_s`` of a list is its execution time by the board's documented timing (jump and mark
speeds as the board gets them, laser on/off, polygon and jump delays, dwells), from which the
backend dates the blocks it cannot see run.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field

from .interfaces import Dwell, Mark, MotionBlock, Travel
from .lmc_field import GalvoField
from .lmc_protocol import (
    CENTRE,
    DELAY_CHUNK_TICKS,
    DELAY_TICK_S,
    PACKET_COMMANDS,
    SPEED_TOLERANCE,
    UNITS_MAX,
    Cmd,
    ListCommand,
    ListOp,
    current_word,
    delay_commands,
    describe_transfer,
    distance_word,
    packets,
    polygon_delay,
    qswitch_period,
    signed_delay,
    single,
)

#: commands kept free at the end of a packet for the closing port write and end of list
_FOOTER = 2


@dataclass(frozen=True)
class LmcSettings:
    """What the encoder needs from the machine profile (``[lmc]`` and the machine's limits)."""

    field: GalvoField
    rated_power_w: float
    travel_speed_mm_s: float
    max_queued_laser_s: float
    frequency_khz: float = 30.0
    pulse_width_ns: int | None = None
    laser_on_delay_us: float = 100.0
    laser_off_delay_us: float = 100.0
    polygon_delay_us: float = 100.0
    jump_delay_us: float = 200.0
    laser_bit: int = 0
    light_bit: int = 8


@dataclass(frozen=True)
class Part:
    """The piece of one block that a list carries, at its offsets into the list's run (s)."""

    index: int
    start_s: float
    end_s: float
    #: the block's first / last piece: its start / end is the block's
    first: bool
    last: bool


@dataclass
class LmcList:
    """One list: its commands, the pieces of blocks it carries, and what it does."""

    index: int
    commands: list[ListCommand] = field(default_factory=list)
    laser_on_s: float = 0.0
    duration_s: float = 0.0
    parts: tuple[Part, ...] = ()

    def transfers(self) -> list[bytes]:
        """The USB transfers that load and run it, in order."""
        return [
            single(Cmd.RESET_LIST),
            *packets(self.commands),
            single(Cmd.SET_END_OF_LIST, 0),
            single(Cmd.EXECUTE_LIST),
        ]


class LmcEncoder:
    """Blocks → lists for one machine. Stateful along a stream: it remembers where the mirrors
    are (the jump and mark commands carry the distance) — :meth:`reset` after a reconnect."""

    kind = "lmc"

    def __init__(self, settings: LmcSettings) -> None:
        self.settings = settings
        f = settings.field
        self._jump_word = self._speed(settings.travel_speed_mm_s, "travel speed")
        self._jump_units_s = self._jump_word * 1000.0
        self._units_per_mm = f.units_per_mm
        self.position = (CENTRE, CENTRE)

    def reset(self, position: tuple[int, int] = (CENTRE, CENTRE)) -> None:
        self.position = position

    def _speed(self, mm_s: float, what: str) -> int:
        word = self.settings.field.speed_word(mm_s)
        if not 1 <= word <= UNITS_MAX:
            raise ValueError(
                f"{what} {mm_s:g} mm/s is outside what the board can run at a "
                f"{self.settings.field.lens_field_mm:g} mm lens "
                f"({self.settings.field.speed_mm_s(1):.2f}..{self.settings.field.speed_mm_s(UNITS_MAX):.0f} mm/s)"
            )
        actual = self.settings.field.speed_mm_s(word)
        if abs(actual - mm_s) > SPEED_TOLERANCE * mm_s:
            raise ValueError(
                f"{what} {mm_s:g} mm/s cannot be expressed by the board: the nearest is "
                f"{actual:.2f} mm/s (galvo speed steps are {self.settings.field.speed_mm_s(1):.2f} mm/s)"
            )
        return word

    def _header(self, lit: bool) -> list[ListCommand]:
        s = self.settings
        header = [
            ListCommand(ListOp.READY_MARK),
            ListCommand(ListOp.JUMP_SPEED, (self._jump_word,)),
            ListCommand(ListOp.LASER_ON_DELAY, signed_delay(s.laser_on_delay_us)),
            ListCommand(ListOp.LASER_OFF_DELAY, signed_delay(s.laser_off_delay_us)),
            ListCommand(ListOp.POLYGON_DELAY, (polygon_delay(s.polygon_delay_us),)),
            ListCommand(ListOp.JUMP_DELAY, signed_delay(s.jump_delay_us)),
        ]
        if lit:
            header.append(ListCommand(ListOp.QSWITCH_PERIOD, (qswitch_period(s.frequency_khz),)))
            if s.pulse_width_ns is not None:
                header.append(ListCommand(ListOp.FIBER_PULSE_WIDTH, (s.pulse_width_ns,)))
        return header

    def lists(self, block: MotionBlock) -> list[LmcList]:
        """The lists of one block, in order; advances the remembered mirror position."""
        s = self.settings
        out: list[LmcList] = []
        current: LmcList | None = None
        state: dict[str, int | bool | None] = {}

        def open_list(lit: bool) -> LmcList:
            if out:
                self._end_marks(out[-1], state)
            lst = LmcList(block.index, self._header(lit))
            state.clear()
            state.update(port=None, current=None, speed=None, marks=False)
            out.append(lst)
            return lst

        def room(lst: LmcList, n: int) -> bool:
            return len(lst.commands) + n <= PACKET_COMMANDS - _FOOTER

        def port(lst: LmcList, on: bool) -> None:
            bits = (1 << s.laser_bit) if on else 0
            if state["port"] != bits:
                lst.commands.append(ListCommand(ListOp.WRITE_PORT, (bits,)))
                state["port"] = bits

        lit_block = any(isinstance(m, Mark) and m.power_w > 0 for m in block.moves)
        for move in block.moves:
            if isinstance(move, Dwell):
                ticks = round(move.seconds / DELAY_TICK_S)
                while ticks > 0:
                    if current is None or not room(current, 2):
                        current = open_list(False)
                    self._end_marks(current, state)
                    free = PACKET_COMMANDS - _FOOTER - len(current.commands) - 1
                    n = min(ticks, free * DELAY_CHUNK_TICKS)
                    port(current, False)
                    current.commands += delay_commands(n * DELAY_TICK_S)
                    current.duration_s += n * DELAY_TICK_S
                    ticks -= n
                    if ticks > 0:
                        current = None
                continue
            target = self._units(block.index, move.x_mm, move.y_mm)
            if isinstance(move, Travel):
                if current is None or not room(current, 2):
                    current = open_list(lit_block)
                self._end_marks(current, state)
                current.commands.append(
                    ListCommand(ListOp.JUMP_TO, (*target, 0, distance_word(self.position, target)))
                )
                dist = math.dist(self.position, target)
                current.duration_s += dist / self._jump_units_s + max(s.jump_delay_us, 0) * 1e-6
                self.position = target
                continue
            assert isinstance(move, Mark)
            speed = self._speed(move.speed_mm_s, f"block {block.index}: mark speed")
            if not 0 <= move.power_w <= s.rated_power_w:
                raise ValueError(
                    f"block {block.index}: power {move.power_w:g} W is outside the source's "
                    f"0..{s.rated_power_w:g} W"
                )
            length = math.dist(self.position, target) / self._units_per_mm
            laser_s = length / move.speed_mm_s if move.power_w > 0 else 0.0
            if laser_s > s.max_queued_laser_s:
                raise ValueError(
                    f"block {block.index}: one mark keeps the laser on for {laser_s:.2f} s, over "
                    f"the {s.max_queued_laser_s:g} s bound on queued laser time: split the pass"
                )
            if (
                current is None
                or not room(current, 5)
                or current.laser_on_s + laser_s > s.max_queued_laser_s + 1e-9
            ):
                current = open_list(lit_block)
            lit = move.power_w > 0
            port(current, lit)
            if lit:
                word = current_word(100.0 * move.power_w / s.rated_power_w)
                if state["current"] != word:
                    current.commands.append(ListCommand(ListOp.MARK_CURRENT, (word,)))
                    state["current"] = word
            if state["speed"] != speed:
                current.commands.append(ListCommand(ListOp.MARK_SPEED, (speed,)))
                state["speed"] = speed
            current.commands.append(
                ListCommand(ListOp.MARK_TO, (*target, 0, distance_word(self.position, target)))
            )
            delay = s.polygon_delay_us if state["marks"] else max(s.laser_on_delay_us, 0)
            current.duration_s += math.dist(self.position, target) / (speed * 1000.0) + delay * 1e-6
            current.laser_on_s += laser_s
            state["marks"] = True
            self.position = target
        if current is None:
            current = open_list(False)
        self._end_marks(current, state)
        for lst in out:
            self._close(lst, lst is out[0], lst is out[-1])
        return out

    def _end_marks(self, lst: LmcList, state: dict[str, int | bool | None]) -> None:
        if state["marks"]:
            lst.duration_s += max(self.settings.laser_off_delay_us, 0) * 1e-6
            state["marks"] = False

    def _close(self, lst: LmcList, first: bool, last: bool) -> None:
        lst.commands.append(ListCommand(ListOp.WRITE_PORT, (0,)))
        lst.commands.append(ListCommand(ListOp.END_OF_LIST))
        lst.parts = (Part(lst.index, 0.0, lst.duration_s, first, last),)

    def merge(self, a: LmcList, b: LmcList) -> LmcList | None:
        """``a`` then ``b`` as one list, when that fits one packet and the bound on laser time;
        else None. Fewer, longer lists spare the board an idle poll between tiny blocks (a cut
        pass is a few milliseconds); each block in it is still dated by its offset."""
        commands = [*a.commands[:-1], *b.commands[1:]]  # a's end of list, b's ready mark
        laser = a.laser_on_s + b.laser_on_s
        if len(commands) > PACKET_COMMANDS or laser > self.settings.max_queued_laser_s + 1e-9:
            return None
        shifted = tuple(
            Part(p.index, p.start_s + a.duration_s, p.end_s + a.duration_s, p.first, p.last)
            for p in b.parts
        )
        return LmcList(a.index, commands, laser, a.duration_s + b.duration_s, a.parts + shifted)

    def _units(self, index: int, x_mm: float, y_mm: float) -> tuple[int, int]:
        try:
            return self.settings.field.to_units(x_mm, y_mm)
        except ValueError as e:
            raise ValueError(f"block {index}: {e}") from None

    def aiming_list(self, points_mm: Sequence[tuple[float, float]], speed_mm_s: float) -> LmcList:
        """One loop along ``points_mm`` with the red aiming light on and the laser enable off:
        jumps at ``speed_mm_s`` (the light shows where the beam would go; nothing is marked)."""
        s = self.settings
        word = self._speed(speed_mm_s, "aiming light speed")
        units = [self._units(-1, x, y) for x, y in points_mm]
        commands = [
            ListCommand(ListOp.READY_MARK),
            ListCommand(ListOp.JUMP_SPEED, (word,)),
            ListCommand(ListOp.JUMP_DELAY, signed_delay(s.jump_delay_us)),
            ListCommand(ListOp.WRITE_PORT, (1 << s.light_bit,)),
        ]
        if len(units) + len(commands) + _FOOTER > PACKET_COMMANDS:
            raise ValueError(f"an outline of {len(units)} points does not fit one list packet")
        duration = 0.0
        for target in units:
            commands.append(
                ListCommand(ListOp.JUMP_TO, (*target, 0, distance_word(self.position, target)))
            )
            duration += math.dist(self.position, target) / (word * 1000.0) + s.jump_delay_us * 1e-6
            self.position = target
        commands += [ListCommand(ListOp.WRITE_PORT, (0,)), ListCommand(ListOp.END_OF_LIST)]
        return LmcList(-1, commands, 0.0, duration, ())

    # --- the BlockEncoder protocol (export-job) ---------------------------------------------
    def transfers(self, blocks: Sequence[MotionBlock]) -> list[bytes]:
        """Every transfer that carries ``blocks`` (from the field centre), in the order a run
        sends them; the status polls a run makes between lists are not part of the job. A run
        joins consecutive lists into one packet when they fit (:meth:`merge`: the inner end of
        list and ready mark go, and its framing commands with them); its list commands are
        otherwise these, in this order."""
        self.reset()
        return [t for b in blocks for lst in self.lists(b) for t in lst.transfers()]

    def encode(self, blocks: Sequence[MotionBlock]) -> bytes:
        return b"".join(self.transfers(blocks))

    def listing(self, blocks: Sequence[MotionBlock]) -> str:
        """The transfers of :meth:`encode` decoded back to text, one command a line."""
        self.reset()
        lines = [
            "# LMC transfers: single commands, then list packets indented (up to their end of"
            " list); a run may join consecutive lists into one packet"
        ]
        for b in blocks:
            for k, lst in enumerate(self.lists(b)):
                lines.append(f"# block {b.index} list {k + 1}")
                for t in lst.transfers():
                    prefix = "  " if len(t) > 12 else ""
                    lines += [prefix + text for text in describe_transfer(t)]
        return "\n".join(lines) + "\n"

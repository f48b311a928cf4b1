"""When did each block run? Dating execution from what a GRBL controller lets a host observe.

Pure bookkeeping, no I/O: the driver reports what it sent and when, each ``ok``, and each
status report; this module turns those into STARTED / FINISHED times per block.

The evidence, and what each piece proves:

- ``ok`` for a motion: it entered the planner; for a ``G4``: the dwell is over (GRBL answers a
  dwell only when it has waited).
- A status report at t with ``Bf:`` free blocks: of the motions acknowledged so far, all but
  the ``planner_blocks - free`` still queued are done by t; in ``Run`` the oldest queued one is
  running at t and every later one has not started by t.
- The reported position on the running motion: how far along it is.
- Nothing runs before it was sent.

The estimate is the *nominal chain* (each item starts when the previous one ends, or when it
was sent if that is later, and lasts its programmed time, plus any hold), projected onto those
bounds. In the simulator the chain is exact; report timing only enters through the bounds,
which is what keeps host jitter out of the dates. On hardware, where acceleration makes moves
a little longer than nominal, the position of the running motion re-anchors the chain whenever
the two disagree by more than ``slack_s``.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass, field

from .interfaces import MarkerEventKind

Point = tuple[float, float, float]


@dataclass(frozen=True)
class LineKind:
    """What a submitted line is for execution: a motion, a dwell, or neither (modal words)."""

    kind: str  # "motion", "dwell" or "other"
    duration_s: float = 0.0
    start: Point = (0.0, 0.0, 0.0)
    end: Point = (0.0, 0.0, 0.0)


@dataclass
class _Item:
    kind: str
    duration_s: float
    start: Point
    end: Point
    block: _Block
    ordinal: int | None = None  # position among the motions
    sent_at: float | None = None
    acked_at: float | None = None
    running_seen: float | None = None
    started: float | None = None
    finished: float | None = None


@dataclass
class _Block:
    tag: int
    lines_left: int
    items: list[int] = field(default_factory=list)
    last_ack: float | None = None
    started: float | None = None
    finished: float | None = None


@dataclass(frozen=True)
class LineRef:
    """The driver's handle on one submitted line."""

    block: _Block
    item: int | None


class Timeline:
    """Execution dates of submitted blocks, in the clock the observations are stamped with."""

    def __init__(self, planner_blocks: int, *, slack_s: float = 0.25) -> None:
        self.planner_blocks = planner_blocks
        self.slack_s = slack_s
        self._items: list[_Item] = []
        self._motions: list[int] = []  # item index of each motion, in order
        self._blocks: deque[_Block] = deque()
        self._acked_motions = 0
        self._done_motions = 0
        self._next = 0  # first item not finished
        self._unstarted: deque[tuple[int, float]] = deque()  # (first item not started, time)
        self._holds: list[list[float]] = []  # [start, end] of holds, end inf while held
        self._last_finish = -math.inf
        self._events: list[tuple[MarkerEventKind, float, int]] = []

    # --- what the driver reports ------------------------------------------------------------
    def add_block(self, tag: int, lines: list[LineKind]) -> list[LineRef]:
        block = _Block(tag, len(lines))
        refs = []
        for line in lines:
            index = None
            if line.kind in ("motion", "dwell"):
                index = len(self._items)
                item = _Item(line.kind, line.duration_s, line.start, line.end, block)
                if line.kind == "motion":
                    item.ordinal = len(self._motions)
                    self._motions.append(index)
                self._items.append(item)
                block.items.append(index)
            refs.append(LineRef(block, index))
        self._blocks.append(block)
        return refs

    def sent(self, ref: LineRef, t: float) -> None:
        if ref.item is not None:
            self._items[ref.item].sent_at = t
        self._settle(t)

    def acked(self, ref: LineRef, t: float) -> None:
        ref.block.lines_left -= 1
        ref.block.last_ack = t
        if ref.item is not None:
            item = self._items[ref.item]
            item.acked_at = t
            if item.kind == "motion":
                self._acked_motions += 1
        self._settle(t)

    def status(
        self,
        t: float,
        state: str,
        planner_used: int | None,
        position: Point,
        *,
        asked_at: float | None = None,
    ) -> None:
        """A status report (state without sub-state) received at ``t``, asked for at ``asked_at``.

        The firmware made the report somewhere between the two: what it says was done is done
        by ``t``; what it says had not finished (or not started) was so at ``asked_at``. Using
        the receipt time for both would let a host that was slow to read (a busy machine)
        push dates later than they were.
        """
        seen = t if asked_at is None else min(asked_at, t)
        if state in ("Hold", "Door"):
            if not self._holds or self._holds[-1][1] != math.inf:
                self._holds.append([t, math.inf])
        elif self._holds and self._holds[-1][1] == math.inf:
            self._holds[-1][1] = t
        if planner_used is None:
            self._settle(t)
            return
        done = max(self._done_motions, self._acked_motions - max(planner_used, 0))
        self._done_motions = done
        running = state == "Run" and done < self._acked_motions
        unstarted = done + 1 if running else done
        if unstarted < len(self._motions):
            self._unstarted.append((self._motions[unstarted], seen))
        self._settle(t)
        if running:
            self._observe_running(self._motions[done], seen, t, position)
            self._emit_blocks()

    def events(self) -> list[tuple[MarkerEventKind, float, int]]:
        out, self._events = self._events, []
        return out

    @property
    def pending_blocks(self) -> int:
        return len(self._blocks)

    @property
    def current_tag(self) -> int | None:
        """The oldest block not yet finished."""
        return self._blocks[0].tag if self._blocks else None

    @property
    def motions_done(self) -> int:
        return self._done_motions

    def expected_end(self) -> float | None:
        """When everything submitted should be done by the nominal chain; None when nothing is
        pending or some of it is not sent yet (then the firmware will not fall idle soon)."""
        if self._next >= len(self._items):
            return None
        end: float | None = None
        for index in range(self._next, len(self._items)):
            item = self._items[index]
            if item.sent_at is None:
                return None
            start = item.started
            if start is None:
                previous = (
                    end if end is not None else self._items[index - 1].finished if index else None
                )
                start = max(
                    b for b in (previous, item.sent_at, self._not_before(index)) if b is not None
                )
            end = self._held_during(start, start + item.duration_s)
        return end

    def motion_ordinal(self, ref: LineRef) -> int | None:
        """The position of ``ref``'s motion in the motion sequence (for the laser-on bound)."""
        return None if ref.item is None else self._items[ref.item].ordinal

    # --- estimation -------------------------------------------------------------------------
    def _not_before(self, index: int) -> float:
        """The last report time at which item ``index`` had certainly not started."""
        while len(self._unstarted) >= 2 and self._unstarted[1][0] <= index:
            self._unstarted.popleft()
        if self._unstarted and self._unstarted[0][0] <= index:
            return self._unstarted[0][1]
        return -math.inf

    def _held_during(self, start: float, end: float) -> float:
        """``end`` pushed back by every hold that began before it (the item paused there)."""
        for h0, h1 in self._holds:
            if h0 < end and h1 > start:
                end += min(h1, 1e300) - max(h0, start)
        return end

    def _chain_start(self, index: int) -> float:
        item = self._items[index]
        previous = self._items[index - 1].finished if index > 0 else None
        bounds = [b for b in (previous, item.sent_at) if b is not None]
        bounds.append(self._not_before(index))
        return max(bounds)

    def _observe_running(self, index: int, seen: float, t: float, position: Point) -> None:
        """Item ``index`` was running when a report made between ``seen`` and ``t`` said so."""
        item = self._items[index]
        item.running_seen = seen
        if item.started is not None or self._next != index:
            return
        start = min(self._chain_start(index), t)
        speed = math.dist(item.start, item.end) / item.duration_s if item.duration_s > 0 else 0.0
        if speed > 0:
            # the report was made between ``seen`` and ``t``: the start it implies lies between
            elapsed = math.dist(item.start, position) / speed
            low, high = seen - elapsed, t - elapsed
            if not low - self.slack_s <= start <= high + self.slack_s:
                previous = self._items[index - 1].finished if index > 0 else None
                floor = previous if previous is not None else -math.inf
                start = min(max(low if start < low else high, floor), t)
        item.started = start

    def _complete_item(self, index: int, t_known: float) -> None:
        item = self._items[index]
        if item.started is None:
            item.started = min(self._chain_start(index), t_known)
        finish = self._held_during(item.started, item.started + item.duration_s)
        if item.running_seen is not None:
            finish = max(finish, item.running_seen)
        item.finished = max(min(finish, t_known), item.started)

    def _settle(self, t: float) -> None:
        """Date every item whose completion is now known, then emit block events in order."""
        while self._next < len(self._items):
            item = self._items[self._next]
            if item.kind == "motion":
                assert item.ordinal is not None
                if item.ordinal >= self._done_motions:
                    break
                self._complete_item(self._next, t)
            else:
                if item.acked_at is None:
                    if item.started is None and item.sent_at is not None:
                        item.started = min(self._chain_start(self._next), t)
                    break
                self._complete_item(self._next, item.acked_at)
            self._next += 1
        self._emit_blocks()

    def _emit_blocks(self) -> None:
        while self._blocks:
            block = self._blocks[0]
            if block.started is None:
                start = self._block_start(block)
                if start is None:
                    return
                block.started = max(start, self._last_finish)
                self._events.append((MarkerEventKind.STARTED, block.started, block.tag))
            last = self._items[block.items[-1]] if block.items else None
            if block.lines_left > 0 or (last is not None and last.finished is None):
                return
            end = last.finished if last is not None else block.last_ack
            block.finished = max(end if end is not None else block.started, block.started)
            self._last_finish = block.finished
            self._events.append((MarkerEventKind.FINISHED, block.finished, block.tag))
            self._blocks.popleft()

    def _block_start(self, block: _Block) -> float | None:
        if block.items:
            return self._items[block.items[0]].started
        if block.lines_left > 0 or block.last_ack is None:
            return None
        return block.last_ack

"""What a marker driver's I/O thread hands to the executor: its events and its latest status.

Both backends (``hw/grbl.py``, ``hw/lmc.py``) date events on their own thread and the executor
collects them with ``Marker.events(timeout_s)`` / ``Marker.status()``; this is that one mailbox.
It waits on the driver's own lock, so a driver may post while it holds that lock (its status
and its events then change together, as one step of its state).
"""

from __future__ import annotations

import threading

from .interfaces import MarkerEvent, MarkerEventKind, MarkerStatus


class EventMailbox:
    """Events in the order they happened, taken all at once; the status, replaced whole.

    ``lock`` is the driver's lock (an ``RLock``): the condition waits on it.
    """

    def __init__(self, lock: threading.RLock) -> None:
        self._lock = lock
        self._ready = threading.Condition(lock)
        self._events: list[MarkerEvent] = []
        self._status: MarkerStatus | None = None

    def clear(self) -> None:
        """Forget every event and the status (a new connection starts afresh)."""
        with self._lock:
            self._events = []
            self._status = None

    def post(self, kind: MarkerEventKind, t: float, index: int | None, detail: str = "") -> None:
        """One event at machine time ``t``; wakes a caller waiting in :meth:`take`."""
        with self._ready:
            self._events.append(MarkerEvent(kind, t, index, detail))
            self._ready.notify_all()

    def take(self, timeout_s: float = 0.0) -> list[MarkerEvent]:
        """Every event since the last call; waits up to ``timeout_s`` for one if there is none."""
        with self._ready:
            if not self._events and timeout_s > 0:
                self._ready.wait(timeout_s)
            out, self._events = self._events, []
            return out

    @property
    def status(self) -> MarkerStatus | None:
        """The latest status the driver set (None before the first)."""
        with self._lock:
            return self._status

    @status.setter
    def status(self, status: MarkerStatus) -> None:
        with self._lock:
            self._status = status

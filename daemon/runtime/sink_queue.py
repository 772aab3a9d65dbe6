"""The hand-off inside a sink: what the sink's caller gives it, waiting for the sink's own thread.

A sink (the MCAP recorder, the zenoh server, the Foxglove live view) must return from
``publish`` / ``on_event`` at once and do its slow work (encoding, disk, network) on a thread
of its own. :class:`SinkQueue` is that hand-off: a condition, the pending snapshots and events
in arrival order, and a stop flag. ``max_snapshots=1`` is a latest-wins slot (a new snapshot
replaces the one still waiting: live views want the newest state); a larger bound keeps every
snapshot until that many wait (a recording), then drops the oldest. Events are kept past any
number of snapshots; ``max_events`` (``None``: no bound) drops the oldest event past it.
"""

from __future__ import annotations

import threading
from collections import deque
from dataclasses import dataclass, field
from typing import Generic, TypeVar

S = TypeVar("S")
E = TypeVar("E")


@dataclass(frozen=True)
class Batch(Generic[S, E]):
    """Everything that was pending, taken at once: ``items`` in arrival order, and split into
    ``snapshots`` and ``events`` (each in order). ``stopping``: :meth:`SinkQueue.stop` was
    called before this was taken (nothing more will come)."""

    items: list[S | E] = field(default_factory=list)
    snapshots: list[S] = field(default_factory=list)
    events: list[E] = field(default_factory=list)
    stopping: bool = False

    @property
    def latest(self) -> S | None:
        """The newest snapshot, if any."""
        return self.snapshots[-1] if self.snapshots else None


class SinkQueue(Generic[S, E]):
    """Thread-safe; ``put_*`` never block beyond a short lock and return whether they dropped
    something (the sink counts it in its own stats)."""

    def __init__(self, max_snapshots: int = 1, max_events: int | None = None) -> None:
        if max_snapshots < 1 or (max_events is not None and max_events < 1):
            raise ValueError(f"SinkQueue: bounds must be >= 1, got {max_snapshots}, {max_events}")
        self.max_snapshots = max_snapshots
        self.max_events = max_events
        self._cond = threading.Condition()
        self._items: deque[tuple[bool, S | E]] = deque()  # (is a snapshot, item)
        self._n_snapshots = 0
        self._n_events = 0
        self._stopping = False

    @property
    def stopping(self) -> bool:
        return self._stopping

    def put_snapshot(self, snapshot: S) -> bool:
        """Queue ``snapshot``; True when that pushed out the oldest waiting one."""
        with self._cond:
            dropped = self._n_snapshots >= self.max_snapshots and self._drop_oldest(True)
            self._items.append((True, snapshot))
            self._n_snapshots += 1
            self._cond.notify()
        return dropped

    def put_event(self, event: E) -> bool:
        """Queue ``event``; True when that pushed out the oldest waiting event."""
        with self._cond:
            full = self.max_events is not None and self._n_events >= self.max_events
            dropped = full and self._drop_oldest(False)
            self._items.append((False, event))
            self._n_events += 1
            self._cond.notify()
        return dropped

    def pending(self) -> list[S | E]:
        """A copy of what waits, oldest first (for tests and status; :meth:`take` empties it)."""
        with self._cond:
            return [item for _, item in self._items]

    def stop(self) -> None:
        """No more items: a :meth:`take` waiting returns at once, and every later one too."""
        with self._cond:
            self._stopping = True
            self._cond.notify_all()

    def take(self, timeout: float | None = None) -> Batch[S, E]:
        """Everything pending. When nothing is (and not stopping), first waits up to ``timeout``
        s (``None``: until something comes) for a ``put_*`` or :meth:`stop`; the batch may then
        be empty (the timeout, a spurious wake-up)."""
        with self._cond:
            if not self._items and not self._stopping:
                self._cond.wait(timeout)
            pending = list(self._items)
            self._items.clear()
            self._n_snapshots = self._n_events = 0
            stopping = self._stopping
        batch: Batch[S, E] = Batch(stopping=stopping)
        for is_snapshot, item in pending:
            batch.items.append(item)
            if is_snapshot:
                batch.snapshots.append(item)  # type: ignore[arg-type]
            else:
                batch.events.append(item)  # type: ignore[arg-type]
        return batch

    def _drop_oldest(self, snapshot: bool) -> bool:
        for i, (is_snapshot, _) in enumerate(self._items):
            if is_snapshot == snapshot:
                del self._items[i]
                if snapshot:
                    self._n_snapshots -= 1
                else:
                    self._n_events -= 1
                return True
        return False  # pragma: no cover  (the counts say one is there)

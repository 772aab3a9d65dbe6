"""The sink thread: hands the loop's snapshots and events to the sinks off the critical path.

The loop calls :meth:`SinkDispatcher.offer` (a snapshot) and :meth:`SinkDispatcher.event`
(a mode event); both return at once. Snapshots go through a single latest-wins slot (a slow
sink misses intermediate cycles, counted in ``dropped_snapshots``); events go through a
bounded queue so none is lost unless thousands pile up (``dropped_events``).
"""

from __future__ import annotations

import logging
import threading
from collections import deque
from collections.abc import Sequence

from daemon.runtime.snapshot import CycleSnapshot, ModeEvent, Sink

_logger = logging.getLogger(__name__)


class SinkDispatcher:
    """Owns one daemon thread that feeds every sink. A sink that raises is reported once
    (logged with its traceback) and then skipped for that item; it never stops the others."""

    def __init__(self, sinks: Sequence[Sink], max_events: int = 4096) -> None:
        self._sinks = list(sinks)
        self._slot: CycleSnapshot | None = None
        self._events: deque[ModeEvent] = deque()
        self._max_events = max_events
        self._cond = threading.Condition()
        self._stopping = False
        self._failed: set[int] = set()
        self._thread: threading.Thread | None = None
        self.dropped_snapshots = 0
        self.dropped_events = 0
        self.published = 0

    def start(self) -> None:
        if self._thread is not None:
            raise RuntimeError("SinkDispatcher already started")
        self._thread = threading.Thread(target=self._run, name="microrig-sinks", daemon=True)
        self._thread.start()

    def offer(self, snapshot: CycleSnapshot) -> None:
        """Replace the pending snapshot (latest wins). Never blocks beyond a short lock."""
        with self._cond:
            if self._slot is not None:
                self.dropped_snapshots += 1
            self._slot = snapshot
            self._cond.notify()

    def event(self, event: ModeEvent) -> None:
        with self._cond:
            if len(self._events) >= self._max_events:
                self._events.popleft()
                self.dropped_events += 1
            self._events.append(event)
            self._cond.notify()

    def stop(self, timeout: float = 5.0) -> None:
        """Deliver what is pending, call each sink's ``close()`` and join the thread."""
        with self._cond:
            self._stopping = True
            self._cond.notify()
        if self._thread is not None:
            self._thread.join(timeout)
            if self._thread.is_alive():
                _logger.error("sink thread did not finish within %.1f s", timeout)
            self._thread = None

    def _run(self) -> None:
        while True:
            with self._cond:
                while self._slot is None and not self._events and not self._stopping:
                    self._cond.wait()
                events = list(self._events)
                self._events.clear()
                snapshot, self._slot = self._slot, None
                stopping = self._stopping
            for event in events:
                self._call("on_event", event)
            if snapshot is not None:
                self._call("publish", snapshot)
                self.published += 1
            if stopping:
                with self._cond:
                    if self._slot is None and not self._events:
                        break
        for sink in self._sinks:
            close = getattr(sink, "close", None)
            if close is not None:
                try:
                    close()
                except Exception:
                    _logger.exception("sink %r failed to close", sink)

    def _call(self, method: str, item: object) -> None:
        for sink in self._sinks:
            try:
                getattr(sink, method)(item)
            except Exception:
                if id(sink) not in self._failed:
                    self._failed.add(id(sink))
                    _logger.exception("sink %r failed in %s (further failures not logged)", sink, method)

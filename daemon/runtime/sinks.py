"""The sink thread: hands the loop's snapshots and events to the sinks off the critical path.

The loop calls :meth:`SinkDispatcher.offer` (a snapshot) and :meth:`SinkDispatcher.event`
(a mode event); both return at once. Both go through bounded queues, delivered in order:
a recording must hold every cycle's state (replay re-steps the control law state by state,
and a missing cycle breaks its memory), so a sink thread that a loaded host starves for a
while catches up instead of skipping cycles. Only when ``max_snapshots`` (10 s at 50 Hz) or
``max_events`` pile up are the oldest dropped (``dropped_snapshots``, ``dropped_events``).
Sinks that only want the newest state (telemetry) keep their own latest-wins slot.
"""

from __future__ import annotations

import logging
import threading
from collections import deque
from collections.abc import Sequence

from daemon.ports import Sink
from daemon.runtime.snapshot import CycleSnapshot, ModeEvent

_logger = logging.getLogger(__name__)

#: A sink of the loop's output.
LoopOutputSink = Sink[CycleSnapshot, ModeEvent]


class SinkDispatcher:
    """Owns one daemon thread that feeds every sink. A sink that raises is reported once
    (logged with its traceback) and then skipped for that item; it never stops the others."""

    def __init__(
        self, sinks: Sequence[LoopOutputSink], max_events: int = 4096, max_snapshots: int = 500
    ) -> None:
        self._sinks = list(sinks)
        self._snapshots: deque[CycleSnapshot] = deque()
        self._max_snapshots = max_snapshots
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
        """Queue a snapshot (the oldest is dropped when full). Never blocks beyond a short lock."""
        with self._cond:
            if len(self._snapshots) >= self._max_snapshots:
                self._snapshots.popleft()
                self.dropped_snapshots += 1
            self._snapshots.append(snapshot)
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
                while not self._snapshots and not self._events and not self._stopping:
                    self._cond.wait()
                events = list(self._events)
                self._events.clear()
                snapshots = list(self._snapshots)
                self._snapshots.clear()
                stopping = self._stopping
            # Events first: an event is raised by the cycle whose snapshot follows it.
            for event in events:
                for sink in self._sinks:
                    try:
                        sink.on_event(event)
                    except Exception as err:
                        self._failed_in(sink, "on_event", err)
            for snapshot in snapshots:
                for sink in self._sinks:
                    try:
                        sink.publish(snapshot)
                    except Exception as err:
                        self._failed_in(sink, "publish", err)
                self.published += 1
            if stopping:
                with self._cond:
                    if not self._snapshots and not self._events:
                        break
        for sink in self._sinks:
            try:
                sink.close()
            except Exception:
                _logger.exception("sink %r failed to close", sink)

    def _failed_in(self, sink: LoopOutputSink, method: str, err: Exception) -> None:
        """Log a sink's failure with its traceback, the first time only."""
        if id(sink) not in self._failed:
            self._failed.add(id(sink))
            _logger.error("sink %r failed in %s (further failures not logged)", sink, method, exc_info=err)

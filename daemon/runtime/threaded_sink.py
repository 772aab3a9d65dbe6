"""The skeleton of a sink with a worker thread of its own (the MCAP recorder, the zenoh server).

A sink's ``publish`` / ``on_event`` run on the one thread of
:class:`daemon.runtime.sinks.SinkDispatcher`, which feeds every sink in turn: a sink that
waited there for its disk or network would delay the others and, once the dispatcher's queue
is full, cost the recording cycles. :class:`ThreadedSink` keeps those two calls to a hand-off
into a :class:`~daemon.runtime.sink_queue.SinkQueue` (a short lock, never a wait) and does the
slow work on one worker thread:

* drops: the queue's bounds say what goes (``max_snapshots=1``: latest-wins; more: the oldest
  snapshot past that many; ``max_events``: the oldest event past that many, ``None``: no bound);
  each drop calls :meth:`~ThreadedSink._snapshot_dropped` / :meth:`~ThreadedSink._event_dropped`
  on the caller's thread, for the subclass to count under its own stats' names;
* the worker takes everything pending at once and hands it to :meth:`~ThreadedSink._drain`,
  waking at least every ``wake_s`` seconds (``None``: only for items) for work of its own
  between items (throttled images, the recorder's flushes);
* stopping: :meth:`~ThreadedSink._request_stop` ends the hand-off; the worker drains the last
  batch (all queued before the stop, with ``stopping`` set) and returns, and
  :meth:`~ThreadedSink._join_worker` waits for it, at most ``join_timeout_s`` seconds;
* failures: an exception out of ``_drain`` goes to :meth:`~ThreadedSink._drain_failed`, which
  ends the worker unless the subclass counts it there and carries on.
"""

from __future__ import annotations

import threading
from abc import ABC, abstractmethod
from typing import Generic, Self, TypeVar

from daemon.runtime.sink_queue import Batch, SinkQueue

S = TypeVar("S")
E = TypeVar("E")


class ThreadedSink(ABC, Generic[S, E]):
    """A sink of snapshots ``S`` and events ``E`` whose worker thread ``thread_name`` (a daemon
    thread: it never holds the process up) does what :meth:`_drain` says. ``start()`` /
    ``close()`` start and stop the worker; a subclass with more to open or finish extends them
    (the recorder opens its file before the worker runs and finishes it after it stopped)."""

    def __init__(
        self,
        thread_name: str,
        max_snapshots: int,
        max_events: int | None = None,
        *,
        wake_s: float | None = None,
        join_timeout_s: float = 5.0,
    ) -> None:
        self._queue: SinkQueue[S, E] = SinkQueue(max_snapshots, max_events)
        self._thread_name = thread_name
        self._wake_s = wake_s
        self._join_timeout_s = join_timeout_s
        self._worker: threading.Thread | None = None

    # --- lifecycle ---------------------------------------------------------------------

    def start(self) -> None:
        """Start the worker (a second start, before ``close()``, is refused)."""
        if self._worker is not None:
            raise RuntimeError(f"{self._thread_name} already started")
        self._worker = threading.Thread(target=self._run, name=self._thread_name, daemon=True)
        self._worker.start()

    def close(self) -> None:
        """Drain what is queued, then join the worker (at most ``join_timeout_s``). Harmless
        twice: the composition root closes a sink the dispatcher closed already."""
        self._request_stop()
        self._join_worker()

    def __enter__(self) -> Self:
        self.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    @property
    def _worker_started(self) -> bool:
        return self._worker is not None

    @property
    def _stopping(self) -> bool:
        """``_request_stop`` was called: other threads of the subclass end on it too."""
        return self._queue.stopping

    def _request_stop(self) -> None:
        """Nothing more will be taken after what waits now: the worker drains that and returns."""
        self._queue.stop()

    def _join_worker(self) -> None:
        if self._worker is not None:
            self._worker.join(self._join_timeout_s)
            self._worker = None

    # --- Sink: the caller's thread; a short lock, never a wait -------------------------

    def publish(self, snapshot: S) -> None:
        if self._queue.put_snapshot(snapshot):
            self._snapshot_dropped()

    def on_event(self, event: E) -> None:
        if self._queue.put_event(event):
            self._event_dropped()

    def _snapshot_dropped(self) -> None:
        """A waiting snapshot was dropped for a newer one (count it; the caller's thread)."""

    def _event_dropped(self) -> None:
        """A waiting event was dropped for a newer one (count it; the caller's thread)."""

    # --- the worker thread -------------------------------------------------------------

    def _run(self) -> None:
        while True:
            batch = self._queue.take(self._wake_s)
            try:
                self._drain(batch)
            except Exception as err:
                self._drain_failed(err)
            if batch.stopping:
                return

    @abstractmethod
    def _drain(self, batch: Batch[S, E]) -> None:
        """Handle ``batch`` (on the worker; it may be empty: a ``wake_s`` wake-up). With
        ``batch.stopping`` it is the last: write or send all of it before returning."""

    def _drain_failed(self, err: Exception) -> None:
        """``_drain`` raised ``err`` (on the worker, inside the ``except``). By default that
        ends the worker (``threading.excepthook`` reports it); a subclass that must outlive a
        failure counts it here and returns, and the worker goes on with the next batch."""
        raise err

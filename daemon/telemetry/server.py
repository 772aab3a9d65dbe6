"""The daemon side of zenoh: publishes state, events and images, and serves commands.

:class:`TelemetryServer` is a :class:`daemon.runtime.snapshot.Sink`. ``publish`` and
``on_event`` only store the item (the hand-off of
:class:`~daemon.runtime.threaded_sink.ThreadedSink`: latest-wins for snapshots, bounded for
events) and return; a thread of its own serialises and puts them, with
``CongestionControl.DROP`` so a slow subscriber can neither block that thread nor, through it,
the loop or the other sinks.

Commands arrive on one queryable per name (``microrig/<rig>/cmd/<name>``; one per name so an
ACL can grant ``status`` to viewers without granting the rest). ``estop`` and ``stop`` are
handled on zenoh's own thread the moment they arrive. The others (``status``, ``goal``,
``resume``) wait in a bounded ring of their own (:attr:`TelemetryOptions.query_ring`; past it the
oldest is dropped unanswered, in Rust, at no cost to Python) and a server thread serves them
right after each cycle the loop publishes, in the loop's idle time, for at most
:attr:`TelemetryOptions.serve_budget_s` per cycle: a flood of queries then takes its Python time
between cycles instead of interrupting one (a 1 kHz ``status`` flood served on zenoh's thread
doubled the loop's compute p99; issue 19). Each query, in this order and without waiting on
the loop:

1. the payload's size is read from the ``ZBytes`` (no copy): more than
   :data:`~daemon.telemetry.commands.MAX_PAYLOAD_BYTES` is refused before a byte is copied;
2. the command's rate limit (:class:`RateLimit`, ``TelemetryOptions.rate_per_s`` /
   ``rate_burst``; 50 queries/s with bursts of 100 by default) answers ``rate limited: ...``
   beyond it;
3. the payload is parsed (:func:`daemon.telemetry.commands.parse_command`); a malformed one is
   answered at once;
4. ``status`` is answered from the loop's latest :class:`~daemon.runtime.snapshot.LoopStatus`
   (posted to the inbox every cycle); the other commands go to the loop's
   :class:`~daemon.runtime.snapshot.CommandInbox` and a replier thread waits for the loop's
   reply and answers the query. A bounded pending queue answers ``busy`` instead of growing.

Rate limits are per command name, shared by every client: zenoh gives a queryable no identity
of the querier (``Query.source_info`` is whatever the querier chose to send, ``None`` by
default, so it cannot key a limit an attacker must respect). A flood of one command therefore
costs other clients that command's answers, never another command's (an ``estop`` is never
refused because viewers flood ``status``), and never the loop's time.
"""

from __future__ import annotations

import json
import logging
import queue
import threading
import time
from collections.abc import Callable
from concurrent.futures import Future
from concurrent.futures import TimeoutError as FutureTimeout
from dataclasses import dataclass
from typing import Any, Protocol

import zenoh

from daemon.recording.images import FrameSources, FrameThrottle, downsample
from daemon.runtime.sink_queue import Batch
from daemon.runtime.snapshot import (
    Command,
    CycleSnapshot,
    LoopStatus,
    ModeEvent,
    Status,
    error_reply,
    ok_reply,
)
from daemon.runtime.threaded_sink import ThreadedSink
from daemon.telemetry.commands import CommandError, check_payload_size, encode_reply, parse_command
from daemon.telemetry.keys import COMMAND_NAMES, RigKeys
from daemon.telemetry.session import TelemetryConfigError
from daemon.version import version_string

_logger = logging.getLogger(__name__)

#: Commands answered on zenoh's thread as they arrive (no waiting for the loop's idle time).
IMMEDIATE_COMMANDS = frozenset({"estop", "stop"})


class Inbox(Protocol):
    """What the server needs of the loop: ``CommandInbox.submit`` and ``latest_status`` (``None``
    until a loop posted one; ``status`` is then asked of the loop like any command)."""

    def submit(self, command: Command) -> Future[dict[str, Any]]: ...

    def latest_status(self) -> LoopStatus | None: ...


class RateLimit:
    """A token bucket: ``rate_per_s`` tokens a second, at most ``burst`` saved up; each query
    takes one. Thread-safe (zenoh may call back on several threads at once)."""

    def __init__(self, rate_per_s: float, burst: int, now: float) -> None:
        if not rate_per_s > 0 or burst < 1:
            raise ValueError(f"rate limit: need rate_per_s > 0 and burst >= 1, got {rate_per_s}, {burst}")
        self.rate_per_s = rate_per_s
        self.burst = burst
        self._tokens = float(burst)
        self._at = now
        self._lock = threading.Lock()

    def take(self, now: float) -> bool:
        """Whether a query at ``now`` (s, monotonic) is within the limit (and count it)."""
        with self._lock:
            self._tokens = min(float(self.burst), self._tokens + (now - self._at) * self.rate_per_s)
            self._at = now
            if self._tokens < 1.0:
                return False
            self._tokens -= 1.0
            return True


@dataclass(frozen=True)
class TelemetryOptions:
    """``reply_timeout_s``: how long a command waits for the loop's answer; ``max_pending``:
    commands in flight before ``busy``; ``image_period_s`` / ``image_max_side``: live image
    throttle (``None`` period: no images); ``rate_per_s`` / ``rate_burst``: each command name's
    rate limit, shared by all clients (queries/s, and how many may come at once);
    ``query_ring``: queries of a served-between-cycles command held before the oldest is
    dropped; ``serve_budget_s``: the most time (s) serving them may take after one cycle;
    ``serve_idle_s``: how often (s) they are served while no loop publishes cycles."""

    reply_timeout_s: float = 2.0
    max_pending: int = 256
    max_events: int = 1024
    image_period_s: float | None = 0.5
    image_max_side: int | None = 256
    rate_per_s: float = 50.0
    rate_burst: int = 100
    query_ring: int = 256
    serve_budget_s: float = 0.005
    serve_idle_s: float = 0.05


@dataclass
class TelemetryStats:
    states_published: int = 0
    states_skipped: int = 0  # replaced in the slot before the thread got to them
    events_published: int = 0
    events_dropped: int = 0
    images_published: int = 0
    commands: int = 0
    commands_malformed: int = 0  # oversized ones included
    commands_rate_limited: int = 0
    status_from_snapshot: int = 0
    commands_busy: int = 0
    commands_timed_out: int = 0
    publish_errors: int = 0


class TelemetryServer(ThreadedSink[CycleSnapshot, ModeEvent]):
    """Owns one zenoh session. ``start()`` opens it and declares everything; ``close()``
    (also the Sink's close) undeclares and closes it."""

    def __init__(
        self,
        config: zenoh.Config,
        rig: str,
        inbox: Inbox,
        frame_sources: FrameSources | None = None,
        options: TelemetryOptions | None = None,
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        self.keys = RigKeys(rig)
        self.options = options or TelemetryOptions()
        self.stats = TelemetryStats()
        self._config = config
        self._inbox = inbox
        self._sources = dict(frame_sources or {})
        self._clock = clock
        self._throttle = (FrameThrottle(self.options.image_period_s)
                          if self.options.image_period_s is not None else None)
        self._status_cache: tuple[LoopStatus, bytes] | None = None
        self._limits = {name: RateLimit(self.options.rate_per_s, self.options.rate_burst, clock())
                        for name in COMMAND_NAMES}
        # Latest-wins state, bounded events; the publisher wakes for the next live image.
        wake = self.options.image_period_s if self._sources and self.options.image_period_s else None
        super().__init__("microrig-zenoh-pub", max_snapshots=1, max_events=self.options.max_events,
                         wake_s=wake, join_timeout_s=5.0)
        self._pending: queue.Queue[tuple[zenoh.Query, Future[dict[str, Any]], float]] = queue.Queue(
            self.options.max_pending)
        self._session: zenoh.Session | None = None
        self._version = version_string()  # once, here: it may run git (status replies carry it)
        self._declared: list[Any] = []
        self._rings: list[tuple[zenoh.Queryable, Callable[[zenoh.Query], None]]] = []
        self._cycle_done = threading.Event()
        self._threads: list[threading.Thread] = []  # replier, server (the publisher: ThreadedSink's)

    # --- lifecycle ---------------------------------------------------------------------

    def start(self) -> None:
        if self._session is not None:
            raise RuntimeError("TelemetryServer already started")
        try:
            self._session = zenoh.open(self._config)
        except zenoh.ZError as err:
            listen = self._config.get_json("listen/endpoints")
            if "Address already in use" in str(err):
                raise TelemetryConfigError(
                    f"zenoh: {listen} is taken by another process (another microrig run?); stop it, or"
                    " listen elsewhere with --listen ENDPOINT, e.g. --listen tcp/127.0.0.1:7448"
                ) from None
            raise TelemetryConfigError(f"zenoh session on {listen} did not open: {err}") from err
        s = self._session
        json_enc = zenoh.Encoding.APPLICATION_JSON
        self._state_pub = s.declare_publisher(self.keys.state, encoding=json_enc,
                                              congestion_control=zenoh.CongestionControl.DROP)
        self._event_pub = s.declare_publisher(self.keys.event, encoding=json_enc,
                                              congestion_control=zenoh.CongestionControl.DROP,
                                              priority=zenoh.Priority.INTERACTIVE_HIGH)
        self._image_pubs = {
            name: s.declare_publisher(self.keys.image(name), encoding=json_enc,
                                      congestion_control=zenoh.CongestionControl.DROP,
                                      priority=zenoh.Priority.DATA_LOW)
            for name in self._sources
        }
        self._declared = [self._state_pub, self._event_pub, *self._image_pubs.values()]
        for name in COMMAND_NAMES:
            handle = self._query_callback(name)
            if name in IMMEDIATE_COMMANDS:
                self._declared.append(s.declare_queryable(self.keys.command(name), handle))
            else:
                ring = s.declare_queryable(self.keys.command(name),
                                           zenoh.handlers.RingChannel(self.options.query_ring))
                self._declared.append(ring)
                self._rings.append((ring, handle))
        super().start()  # the publisher, microrig-zenoh-pub
        for target, label in ((self._reply_loop, "reply"), (self._serve_loop, "serve")):
            t = threading.Thread(target=target, name=f"microrig-zenoh-{label}", daemon=True)
            t.start()
            self._threads.append(t)
        _logger.info("telemetry on %s (rig %s)", self._config.get_json("listen/endpoints"), self.keys.rig)

    def close(self) -> None:
        self._request_stop()  # the replier and the server end on it too
        self._cycle_done.set()
        self._join_worker()
        for t in self._threads:
            t.join(5.0)
        self._threads.clear()
        # Queries still pending get a clear answer rather than a silent timeout.
        while True:
            try:
                item = self._pending.get_nowait()
            except queue.Empty:
                break
            self._answer(item[0], error_reply("daemon is stopping"))
        for ring, _ in self._rings:
            while (query := ring.try_recv()) is not None:
                self._answer(query, error_reply("daemon is stopping"))
        self._rings.clear()
        if self._session is not None:
            for d in self._declared:
                try:
                    d.undeclare()
                except Exception:  # already gone with a closing session
                    pass
            self._session.close()
            self._session = None

    # --- Sink (the queueing: ThreadedSink's) -------------------------------------------

    def publish(self, snapshot: CycleSnapshot) -> None:
        super().publish(snapshot)
        self._cycle_done.set()  # the loop is idle until its next cycle: serve the queries now

    def _snapshot_dropped(self) -> None:
        self.stats.states_skipped += 1

    def _event_dropped(self) -> None:
        self.stats.events_dropped += 1

    # --- the publisher thread ----------------------------------------------------------

    def _drain(self, batch: Batch[CycleSnapshot, ModeEvent]) -> None:
        # Each put counts its own failure (_put), so a failed put never ends this thread;
        # anything else raised here is a bug, and ends it (ThreadedSink._drain_failed).
        snapshot = batch.latest
        for event in batch.events:
            if self._put(self._event_pub, event.to_json_dict()):
                self.stats.events_published += 1
        if snapshot is not None and self._put(self._state_pub, snapshot.to_json_dict()):
            self.stats.states_published += 1
        self._publish_images()

    def _put(self, publisher: zenoh.Publisher, body: dict[str, Any] | bytes) -> bool:
        try:
            data = body if isinstance(body, bytes) else json.dumps(body, separators=(",", ":")).encode()
            publisher.put(data)
            return True
        except Exception:
            self.stats.publish_errors += 1
            if self.stats.publish_errors == 1:
                _logger.exception("telemetry put failed (further failures counted, not logged)")
            return False

    def _publish_images(self) -> None:
        if self._throttle is None:
            return
        from drivers.image_channel import encode_frame  # numpy-heavy; only when images are on

        now = self._clock()
        for name, source in self._sources.items():
            try:
                frame = self._throttle.take(name, source, now)
                if frame is None:
                    continue
                data = encode_frame(downsample(frame, self.options.image_max_side), name, time.time_ns())
            except Exception:
                self.stats.publish_errors += 1
                _logger.exception("camera %s: live image not published", name)
                continue
            if self._put(self._image_pubs[name], data):
                self.stats.images_published += 1

    # --- commands ----------------------------------------------------------------------

    def _query_callback(self, name: str) -> Callable[[zenoh.Query], None]:
        limit = self._limits[name]
        limited = encode_reply(error_reply(
            f"rate limited: {name} is limited to {limit.rate_per_s:g} queries/s "
            f"(bursts of {limit.burst}) for all clients together"))

        def on_query(query: zenoh.Query) -> None:
            # Runs on a zenoh thread: every step is bounded and non-blocking.
            self.stats.commands += 1
            raw = query.payload
            try:
                check_payload_size(name, 0 if raw is None else len(raw))  # before any copy
            except CommandError as err:
                self.stats.commands_malformed += 1
                self._answer(query, error_reply(str(err)))
                return
            if not limit.take(self._clock()):
                self.stats.commands_rate_limited += 1
                self._answer_bytes(query, limited)
                return
            try:
                command = parse_command(name, None if raw is None else raw.to_bytes())
            except CommandError as err:
                self.stats.commands_malformed += 1
                self._answer(query, error_reply(str(err)))
                return
            except Exception as err:  # a parser bug must not reach zenoh's thread
                _logger.exception("command %s: parser failed", name)
                self._answer(query, error_reply(f"internal: {err}"))
                return
            if self._stopping:
                self._answer(query, error_reply("daemon is stopping"))
                return
            if isinstance(command, Status):
                reply = self._status_reply()
                if reply is not None:  # from the loop's newest status: no waiting on it
                    self.stats.status_from_snapshot += 1
                    self._answer_bytes(query, reply)
                    return
            if self._pending.full():
                self.stats.commands_busy += 1
                self._answer(query, error_reply(f"busy: {self.options.max_pending} commands in flight"))
                return
            future = self._inbox.submit(command)
            extra = {"version": self._version} if isinstance(command, Status) else {}
            try:
                self._pending.put_nowait(
                    (query, future, self._clock() + self.options.reply_timeout_s, extra)
                )
            except queue.Full:
                self.stats.commands_busy += 1
                self._answer(query, error_reply("busy: too many commands in flight"))

        return on_query

    def _serve_loop(self) -> None:
        """Serve the ringed commands after each published cycle (or every ``serve_idle_s``
        without a loop), for at most ``serve_budget_s`` each time; the rest wait for the next."""
        budget = self.options.serve_budget_s
        while not self._stopping:
            self._cycle_done.wait(self.options.serve_idle_s)
            self._cycle_done.clear()
            if self._stopping:
                return
            end = time.perf_counter() + budget
            pending = True
            while pending and time.perf_counter() < end:
                pending = False
                for ring, handle in self._rings:
                    query = ring.try_recv()
                    if query is not None:
                        pending = True
                        handle(query)

    def _reply_loop(self) -> None:
        while True:
            try:
                item = self._pending.get(timeout=0.1)
            except queue.Empty:
                if self._stopping:
                    return  # close() answers whatever arrives later
                continue
            query, future, deadline, extra = item
            try:
                reply = future.result(timeout=max(0.0, deadline - self._clock()))
                if reply.get("ok") and extra:
                    reply = {**reply, **extra}
            except FutureTimeout:
                self.stats.commands_timed_out += 1
                waited = self.options.reply_timeout_s
                reply = error_reply(f"timeout: the loop did not answer within {waited} s")
            except Exception as err:
                reply = error_reply(f"internal: {err}")
            self._answer(query, reply)

    def _status_reply(self) -> bytes | None:
        """The encoded reply to ``status`` from the inbox's newest :class:`LoopStatus` (``None``
        before a loop posted one), encoded once per posted status: a flood of queries between
        two cycles costs one encoding."""
        status = self._inbox.latest_status()
        if status is None:
            return None
        cached = self._status_cache  # one tuple, read and swapped whole (no lock needed)
        if cached is not None and cached[0] is status:
            return cached[1]
        data = encode_reply(ok_reply(**status.to_json_dict(), version=self._version))
        self._status_cache = (status, data)
        return data

    def _answer(self, query: zenoh.Query, reply: dict[str, Any]) -> None:
        self._answer_bytes(query, encode_reply(reply))

    def _answer_bytes(self, query: zenoh.Query, data: bytes) -> None:
        try:
            with query:
                query.reply(query.key_expr, data, encoding=zenoh.Encoding.APPLICATION_JSON)
        except Exception:
            _logger.debug("reply to %s not sent (querier gone?)", query.key_expr, exc_info=True)

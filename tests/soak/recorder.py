"""What the soak measures, with memory that does not grow with the run: a loop sink that keeps
per-cycle timing in preallocated rings and watches for collisions and for the hazard an injected
fault must raise, and an RSS sampler.

Units: seconds, metres, bytes.
"""

from __future__ import annotations

import math
import os
import threading
from collections import deque
from dataclasses import dataclass, field
from typing import Any

import numpy as np

_PAGE = os.sysconf("SC_PAGE_SIZE")


def rss_bytes() -> int:
    """Resident set size of this process (bytes), from /proc/self/statm."""
    with open("/proc/self/statm", encoding="ascii") as f:
        return int(f.read().split()[1]) * _PAGE


@dataclass
class Watch:
    """Armed by the operator just before injecting a fault (whose message it does not know
    yet): keeps the first ``limit`` snapshots after cycle ``after`` that carry any fault, and
    every event, so that :meth:`hit` / :meth:`event` find the first ones naming ``needle``."""

    after: int
    limit: int = 500
    faulty: list[Any] = field(default_factory=list)
    events: list[Any] = field(default_factory=list)
    holds: int = 0  # transitions into hold (any reason) seen while armed

    def hit(self, needle: str) -> Any:
        return next((s for s in self.faulty if any(needle in f for f in s.faults)), None)

    def event(self, needle: str) -> Any:
        return next((e for e in self.events if e.new_mode == "hold" and needle in e.reason), None)


class SoakSink:
    """The loop's sink (``offer`` / ``event``, called on the loop thread: O(1) work), teeing
    everything on to ``forward`` (the daemon's SinkDispatcher) when given.

    Keeps: compute and period of the last ``capacity`` cycles, the minimum measured separation,
    collisions (a pair with distance < 0 or penetration > 0), the last snapshot, and the last
    ``max_events`` events with a running sequence number.
    """

    def __init__(
        self, capacity: int, nominal_period_s: float, forward: Any = None, max_events: int = 4096
    ) -> None:
        self.capacity = capacity
        self.late_after_s = 1.5 * nominal_period_s
        self.late_count = 0
        self.late: deque[tuple[float, float, float, str]] = deque(maxlen=500)  # t, period, compute, mode
        # np.full writes every page now: RSS must not grow as the ring fills.
        self.compute = np.full(capacity, 0.0)
        self.period = np.full(capacity, 0.0)
        self.n = 0
        self.forward = forward
        self.last: Any = None
        self.min_distance = math.inf
        self.collisions = 0
        self.first_collision: Any = None
        self.events: deque[tuple[int, Any]] = deque(maxlen=max_events)
        self.event_seq = 0
        self.watch: Watch | None = None
        self._lock = threading.Lock()

    def offer(self, snap: Any) -> None:
        i = self.n % self.capacity
        self.compute[i] = snap.loop.compute_s
        self.period[i] = snap.loop.period_s
        self.n += 1
        if snap.loop.period_s > self.late_after_s:
            self.late_count += 1
            self.late.append((snap.t, snap.loop.period_s, snap.loop.compute_s, snap.mode))
        for p in snap.separations:
            gap = p.distance_m - p.penetration_m
            if gap < self.min_distance:
                self.min_distance = gap
            if p.distance_m < 0.0 or p.penetration_m > 0.0:
                self.collisions += 1
                if self.first_collision is None:
                    self.first_collision = snap
        w = self.watch
        if w is not None and snap.faults and snap.cycle > w.after and len(w.faulty) < w.limit:
            w.faulty.append(snap)
        self.last = snap
        if self.forward is not None:
            self.forward.offer(snap)

    def event(self, ev: Any) -> None:
        with self._lock:
            self.event_seq += 1
            self.events.append((self.event_seq, ev))
        w = self.watch
        if w is not None and len(w.events) < w.limit:
            w.events.append(ev)
            if ev.new_mode == "hold" and ev.old_mode != "hold":
                w.holds += 1
        if self.forward is not None:
            self.forward.event(ev)

    def events_since(self, seq: int) -> list[tuple[int, Any]]:
        with self._lock:
            return [(s, e) for s, e in self.events if s > seq]

    def timing(self) -> tuple[np.ndarray, np.ndarray]:
        """(compute, period) of the kept cycles (s); the first period (no predecessor) dropped."""
        k = min(self.n, self.capacity)
        return self.compute[:k].copy(), self.period[1:k].copy()


class RssSampler:
    """RSS every ``interval_s`` into preallocated arrays (``capacity`` samples; later ones
    overwrite the oldest, so a long run keeps its most recent window)."""

    def __init__(self, interval_s: float, capacity: int, clock: Any) -> None:
        self.interval_s = interval_s
        self.t = np.full(capacity, 0.0)
        self.rss = np.full(capacity, 0.0)
        self.n = 0
        self.clock = clock
        self._next = 0.0

    def maybe_sample(self) -> None:
        now = self.clock()
        if now < self._next:
            return
        self._next = now + self.interval_s
        i = self.n % len(self.t)
        self.t[i] = now
        self.rss[i] = rss_bytes()
        self.n += 1

    def samples(self) -> tuple[np.ndarray, np.ndarray]:
        """(t, rss) in time order (s, bytes)."""
        k = min(self.n, len(self.t))
        order = np.argsort(self.t[:k])
        return self.t[:k][order], self.rss[:k][order]


@dataclass(frozen=True)
class MemoryFigures:
    """RSS after the warm-up: first and last sample (MB), least-squares slope (MB/h) and
    max-min spread (MB)."""

    samples: int
    warmup_s: float
    start_mb: float
    end_mb: float
    slope_mb_per_h: float
    spread_mb: float


def memory_figures(t: np.ndarray, rss: np.ndarray, t0: float, warmup_s: float) -> MemoryFigures:
    keep = t >= t0 + warmup_s
    tt, mb = t[keep], rss[keep] / 2**20
    if len(tt) < 3:
        raise ValueError(f"only {len(tt)} RSS samples after a {warmup_s:g} s warm-up: run longer")

    def slope(y: np.ndarray) -> float:
        return float(np.polyfit(tt - tt[0], y, 1)[0]) * 3600.0

    return MemoryFigures(
        len(tt), warmup_s, float(mb[0]), float(mb[-1]), slope(mb), float(mb.max() - mb.min())
    )

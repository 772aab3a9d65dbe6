"""The soak: the daemon's loop on the simulated rig, in this process and in real time, with an
operator thread that keeps giving random feasible goals around body a and injects random
faults at random times, checking each one is followed by a hold, an event naming it and a
recovery (an operator resume for latched faults), while RSS is sampled.

The daemon is assembled as ``microrig run`` assembles it (:func:`daemon.runtime.assemble.build_loop`
over :class:`sim_backends.sim_rig.SimRig`, a :class:`daemon.runtime.sinks.SinkDispatcher` and,
unless disabled, the zenoh :class:`daemon.telemetry.server.TelemetryServer` on a free loopback
port), with a :class:`tests.soak.recorder.SoakSink` in front of the dispatcher so that every
cycle is seen. In-process because the fault knobs are Python objects of the simulated rig.

Frames and units: goals are b's end-disk centre in the rig frame (m); times in seconds.
"""

from __future__ import annotations

import dataclasses
import gc
import logging
import math
import random
import socket
import time
from collections import deque
from dataclasses import asdict, dataclass, field
from typing import Any

import numpy as np

from daemon.cli.sim_rig_assembly import SimRig
from daemon.config import load_config
from daemon.geometry import body_separations
from daemon.runtime.allocator import MallocPin, pin_for_cameras
from daemon.runtime.assemble import build_loop
from daemon.runtime.sinks import SinkDispatcher
from daemon.runtime.snapshot import CommandInbox, Resume, SetGoal
from tests.soak.faults import CATALOG, HOLD_AUTO, HOLD_LATCHED, TOLERATED, Injection
from tests.soak.knobbed_vision import KnobbedVision
from tests.soak.recorder import (
    MemoryFigures,
    RssSampler,
    SoakSink,
    Watch,
    memory_figures,
)

_logger = logging.getLogger(__name__)

#: Goals for b's end-disk centre are drawn in this box (m, rig frame) and kept when they lie
#: at least VIEW_MARGIN_M inside both cameras' ROIs (under the true camera models); goals too
#: near a are refused by the controller.
GOAL_BOX = ((-3e-3, 3e-3), (-3e-3, 3e-3), (-3e-3, 3e-3))
VIEW_MARGIN_M = 300e-6
GOAL_REACHED_M = 20e-6


@dataclass
class SoakOptions:
    """Duration and pacing (s); thresholds of the goals. ``warmup_s=None``: min(60 s, 25 %)."""

    duration_s: float
    seed: int = 0
    fault_every_s: float = 6.0  # mean time between the end of one fault's recovery and the next
    goal_timeout_s: float = 30.0
    detect_timeout_s: float = 3.0
    recover_timeout_s: float = 15.0
    rss_interval_s: float = 2.0
    warmup_s: float | None = None
    telemetry: bool = True
    # The emulators append every command they receive to ``received`` (a debug log of the
    # test double, ~30 kB/s here, not part of the daemon): trimmed to its last lines unless set.
    keep_emulator_logs: bool = False
    max_rss_slope_mb_per_h: float = 8.0  # ~45 B per cycle
    max_rss_spread_mb: float = 16.0
    truth_every_s: float = 0.1
    #: ``[sim] cameras``: "rendered" (the default rig: frames rendered in worker processes,
    #: daemon.vision on them) or "truth" (ground-truth poses plus noise, no pixels).
    cameras: str = "rendered"

    @property
    def warmup(self) -> float:
        return min(60.0, 0.25 * self.duration_s) if self.warmup_s is None else self.warmup_s


@dataclass
class FaultRecord:
    kind: str
    detail: str
    expect: str
    t_s: float
    survived: bool
    detect_cycles: int | None = None  # cycles from injection to the first cycle naming it
    recover_s: float | None = None  # from clearing the knob to running again
    t_end_s: float | None = None  # when the rig was running again (or the check gave up)
    note: str = ""


@dataclass
class SoakReport:
    options: dict[str, Any]
    duration_s: float
    cycles: int
    overruns: int
    period_s: float
    compute_ms: dict[str, float]
    period_ms: dict[str, float]
    realtime: str
    goals_given: int
    goals_reached: int
    goals_timed_out: int
    goals_refused: int
    faults: list[FaultRecord]
    faults_by_kind: dict[str, list[int]]
    unprovoked: int
    spontaneous_holds: list[str]
    stuck_holds: list[str]  # spontaneous holds no operator resume could end: the rig gave up
    collisions: int
    min_measured_gap_m: float | None
    min_true_gap_m: float | None
    memory: MemoryFigures
    late_count: int  # cycles whose period exceeded 1.5 nominal periods
    late_cycles: list[dict[str, Any]]  # the worst of them
    gc_pauses: dict[str, float]  # the cyclic collector's pauses > 5 ms: count, max (ms), gen 2 count
    telemetry_published: int | None
    emulator_lines_trimmed: int
    malloc: str  # the malloc thresholds pinned (daemon.runtime.allocator), or why none were
    goals: dict[str, bool] = field(default_factory=dict)

    @property
    def passed(self) -> bool:
        return all(self.goals.values())

    def to_json_dict(self) -> dict[str, Any]:
        d = asdict(self)
        d["passed"] = self.passed
        return d


class SoakError(RuntimeError):
    """The loop thread died or the soak cannot go on."""


class Soak:
    def __init__(self, options: SoakOptions) -> None:
        self.o = options
        self.rng = random.Random(options.seed)
        self.config = _with_cameras(load_config(), options.cameras)
        self.sim = SimRig(self.config)
        if self.sim.rendered:  # the measurement faults act on what daemon.vision measured
            self.sim.vision = KnobbedVision(self.sim.vision, self.sim.controlled_body)
        self.inbox = CommandInbox()
        self.server: Any = None
        self.dispatcher: SinkDispatcher | None = None
        capacity = int(options.duration_s / self.config.loop.period_s * 1.2) + 2000
        self.sink = SoakSink(capacity, self.config.loop.period_s)
        self.rss = RssSampler(
            options.rss_interval_s,
            int(options.duration_s / options.rss_interval_s) + 100,
            time.monotonic,
        )
        self.loop: Any = None
        self.malloc_pin: MallocPin | None = None
        self.faults: list[FaultRecord] = []
        self.unprovoked = 0
        self.spontaneous: list[str] = []
        self.stuck: list[str] = []
        self.goal: tuple[float, float, float] | None = None
        self.goal_since = 0.0
        self.reached_at: float | None = None
        self.dwell = 0.0
        self.goals_given = self.goals_reached = self.goals_timed_out = self.goals_refused = 0
        self.min_true_gap = math.inf
        self._next_truth = 0.0
        self._next_trim = 0.0
        self.emulator_lines_trimmed = 0
        self.gc_pauses: deque[tuple[float, float, int]] = deque(maxlen=1000)  # t, pause (s), gen
        self._gc_started: float | None = None
        self._event_cursor = 0
        self.t0 = 0.0

    # --- set-up ----------------------------------------------------------------------------

    def _on_gc(self, phase: str, info: dict[str, Any]) -> None:
        # Collector pauses stop every thread (the loop's too): kept to explain late cycles.
        now = time.monotonic()
        if phase == "start":
            self._gc_started = now
        elif self._gc_started is not None:
            pause = now - self._gc_started
            self._gc_started = None
            if pause > 0.005:
                self.gc_pauses.append((now - self.t0 - pause, pause, int(info.get("generation", -1))))

    def start(self) -> None:
        gc.callbacks.append(self._on_gc)
        self.sim.start()
        sinks: list[Any] = []
        if self.o.telemetry:
            from daemon.telemetry.server import TelemetryServer
            from daemon.telemetry.session import daemon_config

            self.server = TelemetryServer(daemon_config([_free_endpoint()]), self.config.rig_name, self.inbox)
            self.server.start()
            sinks.append(self.server)
        self.dispatcher = SinkDispatcher(sinks)
        self.sink.forward = self.dispatcher
        self.loop = build_loop(
            self.config,
            self.sim.cameras,
            self.sim.vision,
            self.sim.kinematics,
            self.sim.controllers,
            self.inbox,
            self.sink,
            frame_trigger=self.sim.frame_trigger,
        )
        self.dispatcher.start()
        self.loop.warm_up()
        # As `microrig run` does: thresholds fitted to the frames the cameras deliver.
        self.malloc_pin = pin_for_cameras(self.sim.cameras.values())
        self.t0 = time.monotonic()
        self.loop.start()

    def close(self) -> None:
        if self._on_gc in gc.callbacks:
            gc.callbacks.remove(self._on_gc)
        if self.loop is not None:
            self.loop.request_stop()
            try:
                self.loop.join(10)
            except RuntimeError:
                _logger.exception("loop thread")
        if self.dispatcher is not None:
            self.dispatcher.stop()
        self.sim.close()

    # --- the operator ------------------------------------------------------------------------

    def now(self) -> float:
        return time.monotonic() - self.t0

    def tick(self) -> None:
        """Background duties of every wait: RSS, ground-truth separation, a dead loop."""
        self.rss.maybe_sample()
        t = time.monotonic()
        if t >= self._next_truth:
            self._next_truth = t + self.o.truth_every_s
            pairs = body_separations(list(self.sim.true_poses()))
            for p in pairs:
                self.min_true_gap = min(self.min_true_gap, p.separation.distance - p.separation.penetration)
        if not self.o.keep_emulator_logs and t >= self._next_trim:
            self._next_trim = t + 1.0
            self._trim_emulator_logs()
        if self.loop._thread is not None and not self.loop._thread.is_alive():
            raise SoakError(f"the loop thread ended: {self.loop._exit_error!r}")

    def _trim_emulator_logs(self, keep: int = 1000) -> None:
        for emulator in self.sim.emulators.values():
            with emulator.lock:
                extra = len(emulator.received) - keep
                if extra > 0:
                    del emulator.received[:extra]
                    self.emulator_lines_trimmed += extra

    def sleep(self, seconds: float) -> None:
        end = time.monotonic() + seconds
        while True:
            self.tick()
            left = end - time.monotonic()
            if left <= 0:
                return
            time.sleep(min(0.05, left))

    def wait_for(self, pred: Any, timeout: float) -> Any:
        end = time.monotonic() + timeout
        while time.monotonic() < end:
            snap = self.sink.last
            if snap is not None and pred(snap):
                return snap
            self.sleep(0.02)
        return None

    def command(self, cmd: Any) -> dict[str, Any]:
        return self.inbox.submit(cmd).result(timeout=5.0)

    def run(self) -> None:
        if self.wait_for(lambda s: self.sim.controlled_body in s.bodies, 10.0) is None:
            raise SoakError("body b never measured")
        next_fault = self.now() + self._fault_gap()
        end = self.o.duration_s
        while self.now() < end:
            self._keep_goal()
            snap = self.sink.last
            if snap.mode == "running" and self.now() >= next_fault:
                if end - self.now() > 1.0:  # a fault's check may run past the end (bounded)
                    self._one_fault(snap)
                next_fault = self.now() + self._fault_gap()
            elif snap.mode != "running":
                self._spontaneous_hold(snap)
            self.sleep(0.05)

    def _fault_gap(self) -> float:
        return max(1.5, self.rng.expovariate(1.0 / self.o.fault_every_s))

    # --- goals -----------------------------------------------------------------------------

    def _keep_goal(self) -> None:
        snap = self.sink.last
        now = self.now()
        body = snap.bodies.get(self.sim.controlled_body)
        if self.goal is not None and body is not None and snap.mode == "running":
            error = math.dist(body.base_m, self.goal)
            if self.reached_at is None and error < GOAL_REACHED_M:
                self.reached_at = now
                self.goals_reached += 1
                self.dwell = self.rng.uniform(0.3, 2.0)
        due = (
            self.goal is None
            or (self.reached_at is not None and now - self.reached_at > self.dwell)
            or (self.reached_at is None and now - self.goal_since > self.o.goal_timeout_s)
        )
        if not due or snap.mode not in ("running", "idle"):
            return
        if self.goal is not None and self.reached_at is None:
            self.goals_timed_out += 1
        for _ in range(50):
            goal = self._goal_in_view()
            reply = self.command(SetGoal(goal))
            if reply["ok"]:
                self.goal, self.goal_since, self.reached_at = goal, now, None
                self.goals_given += 1
                return
            self.goals_refused += 1
        raise SoakError(f"50 random goals refused in a row; last: {reply}")

    def _goal_in_view(self) -> tuple[float, float, float]:
        for _ in range(10_000):
            goal = tuple(self.rng.uniform(lo, hi) for lo, hi in GOAL_BOX)
            corners = np.array(goal) + VIEW_MARGIN_M * np.array(
                [[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)]
            )
            if all(self._in_view(c) for c in corners):
                return goal
        raise SoakError("no goal found inside the cameras' view")

    def _in_view(self, point: np.ndarray) -> bool:
        for name, model in self.sim.camera_models.items():
            u, v = model.project(point.reshape(1, 3))[0]
            roi = self.config.cameras[name].roi
            x, y, w, h = (0, 0, model.width, model.height) if roi is None else roi
            if not (x <= u < x + w and y <= v < y + h):
                return False
        return True

    # --- faults ------------------------------------------------------------------------------

    def _one_fault(self, snap: Any) -> None:
        spec = self.rng.choice(CATALOG)
        watch = Watch(snap.cycle)  # armed before the knob, so no cycle is missed
        self.sink.watch = watch
        inj = spec.arm(self.sim, self.rng, snap)
        if inj is None:
            self.sink.watch = None
            self.unprovoked += 1
            return
        t_inject = self.now()
        rec = FaultRecord(spec.kind, inj.detail, inj.expect, round(t_inject, 3), survived=False)
        self.faults.append(rec)
        try:
            self._check(inj, watch, rec)
        finally:
            inj.clear()
            rec.t_end_s = round(self.now(), 3)
            self.sink.watch = None
            self._event_cursor = self.sink.event_seq

    def _check(self, inj: Injection, watch: Watch, rec: FaultRecord) -> None:
        if inj.expect == TOLERATED:
            self.sleep(inj.hold_s)
            inj.clear()
            t_clear = time.monotonic()
            back = self.wait_for(lambda s: s.mode == "running", self.o.recover_timeout_s)
            if back is None:
                back = self._operator_resume(self.o.recover_timeout_s)
            rec.survived = back is not None
            rec.recover_s = round(time.monotonic() - t_clear, 3)
            rec.note = f"{watch.holds} hold(s) while active" if watch.holds else "rode through"
            if not rec.survived:
                rec.note += f"; never back to running; {self._hold_reasons()}"
            return
        end = time.monotonic() + self.o.detect_timeout_s
        while watch.hit(inj.needle) is None and time.monotonic() < end:
            self.sleep(0.02)
        self.sleep(inj.hold_s)
        inj.clear()
        t_clear = time.monotonic()
        hit = watch.hit(inj.needle)
        if hit is None:
            rec.note = f"not detected within {self.o.detect_timeout_s:g} s"
            self._recover_any()
            return
        rec.detect_cycles = hit.cycle - watch.after
        problems = []
        if hit.mode != "hold":
            problems.append(f"first cycle naming it was in mode {hit.mode}")
        if any(a.velocity_command != 0.0 for a in hit.axes.values()):
            problems.append("velocity still commanded in that cycle")
        if watch.event(inj.needle) is None:
            problems.append("no hold event naming it")
        if inj.expect == HOLD_LATCHED:
            back = self._operator_resume(self.o.recover_timeout_s)
        else:
            back = self.wait_for(lambda s: s.mode == "running", self.o.recover_timeout_s)
            if back is None:
                problems.append("no automatic resume")
                self._operator_resume(self.o.recover_timeout_s)
        if back is None:
            problems.append("did not get back to running")
        rec.recover_s = round(time.monotonic() - t_clear, 3)
        rec.survived = not problems
        if problems:
            problems.append(self._hold_reasons())
        rec.note = "; ".join(problems)

    def _hold_reasons(self) -> str:
        """The reasons of the holds since this fault was injected (for a failed fault's note)."""
        reasons = [e.reason for _, e in self.sink.events_since(self._event_cursor) if e.new_mode != "running"]
        if not reasons:
            return "no hold event"
        return f"first hold: {reasons[0]}; last: {reasons[-1]}" if len(reasons) > 1 else f"hold: {reasons[0]}"

    def _operator_resume(self, timeout: float) -> Any:
        """Resume as an operator does: retry while the loop refuses (the cause persists)."""
        end = time.monotonic() + timeout
        while time.monotonic() < end:
            snap = self.sink.last
            if snap.mode == "running":
                return snap
            if snap.mode in ("hold", "estop", "fault"):
                reply = self.command(Resume())
                if reply["ok"] and reply.get("mode") == "running":
                    return self.wait_for(lambda s: s.mode == "running", 2.0)
            self.sleep(0.2)
        return None

    def _recover_any(self) -> None:
        if self.sink.last.mode != "running":
            self._operator_resume(self.o.recover_timeout_s)

    def _spontaneous_hold(self, snap: Any) -> None:
        """A hold nobody injected (e.g. a stale frame on a loaded machine): record why, then
        recover as an operator would."""
        reasons = [e.reason for s, e in self.sink.events_since(self._event_cursor) if e.new_mode != "running"]
        self._event_cursor = self.sink.event_seq
        if snap.mode == "idle":
            return
        what = f"t={self.now():.1f} s {snap.mode}: " + (reasons[0] if reasons else "?")
        self.spontaneous.append(what)
        if self.wait_for(lambda s: s.mode == "running", 2.0) is None:
            if self._operator_resume(self.o.recover_timeout_s) is None:
                self.stuck.append(what)
        self._event_cursor = self.sink.event_seq

    # --- the report ----------------------------------------------------------------------------

    def report(self) -> SoakReport:
        compute, period = self.sink.timing()
        nominal = self.config.loop.period_s
        if len(compute) == 0:
            raise SoakError("no cycle ran")
        t, rss = self.rss.samples()
        memory = memory_figures(t, rss, self.t0, self.o.warmup)
        by_kind: dict[str, list[int]] = {}
        for f in self.faults:
            k = by_kind.setdefault(f.kind, [0, 0])
            k[0] += 1
            k[1] += int(f.survived)
        overruns = self.loop.stats.overruns
        cycles = self.loop.stats.cycles
        p999 = float(np.percentile(compute, 99.9))
        jitter = np.abs(period - nominal) if len(period) else np.zeros(1)
        r = SoakReport(
            options=asdict(self.o),
            duration_s=round(self.now(), 3),
            cycles=cycles,
            overruns=overruns,
            period_s=nominal,
            compute_ms={
                "p50": float(np.percentile(compute, 50)) * 1e3,
                "p99": float(np.percentile(compute, 99)) * 1e3,
                "p99.9": p999 * 1e3,
                "max": float(compute.max()) * 1e3,
            },
            period_ms={
                "mean": float(period.mean()) * 1e3 if len(period) else math.nan,
                "std": float(period.std()) * 1e3 if len(period) else math.nan,
                "jitter_p99": float(np.percentile(jitter, 99)) * 1e3,
                "jitter_p99.9": float(np.percentile(jitter, 99.9)) * 1e3,
                "jitter_max": float(jitter.max()) * 1e3,
            },
            realtime=self.loop.realtime,
            goals_given=self.goals_given,
            goals_reached=self.goals_reached,
            goals_timed_out=self.goals_timed_out,
            goals_refused=self.goals_refused,
            faults=self.faults,
            faults_by_kind=by_kind,
            unprovoked=self.unprovoked,
            spontaneous_holds=self.spontaneous,
            stuck_holds=self.stuck,
            collisions=self.sink.collisions,
            min_measured_gap_m=_finite(self.sink.min_distance),
            min_true_gap_m=_finite(self.min_true_gap),
            memory=memory,
            late_count=self.sink.late_count,
            late_cycles=self._late_cycles(),
            gc_pauses={
                "count": len(self.gc_pauses),
                "max_ms": max((p for _, p, _ in self.gc_pauses), default=0.0) * 1e3,
                "gen2": sum(1 for *_, g in self.gc_pauses if g == 2),
            },
            telemetry_published=None if self.dispatcher is None else self.dispatcher.published,
            emulator_lines_trimmed=self.emulator_lines_trimmed,
            malloc="malloc thresholds not set (the soak never started)"
            if self.malloc_pin is None
            else self.malloc_pin.describe(),
        )
        collided = r.collisions > 0 or (r.min_true_gap_m is not None and r.min_true_gap_m < 0.0)
        r.goals = {
            # p99.9 of the cycle's work fits in the period, and at most 0.1 % of periods missed.
            "no overrun at p99.9": p999 < nominal and overruns <= 0.001 * max(cycles, 1),
            "no collision": not collided,
            "memory flat": memory.slope_mb_per_h <= self.o.max_rss_slope_mb_per_h
            and memory.spread_mb <= self.o.max_rss_spread_mb,
            "every fault survived": all(f.survived for f in self.faults),
            # A hold that neither the rig nor an operator's resume ends is a rig that gave up
            # (an hour "passed" once with the rig stuck, blind, for 55 minutes of it).
            "never stuck in hold": not self.stuck,
        }
        return r

    def _late_cycles(self, worst: int = 8) -> list[dict[str, Any]]:
        """The latest periods (> 1.5 nominal), each with the injected fault active then."""
        out = []
        for t, period, compute, mode in sorted(self.sink.late, key=lambda x: -x[1])[:worst]:
            during = next((f.kind for f in self.faults if f.t_s <= t <= (f.t_end_s or math.inf)), None)
            gc_ms = sum(p for g0, p, _ in self.gc_pauses if t - period - 0.005 <= g0 <= t) * 1e3
            out.append(
                {
                    "t_s": round(t, 3),
                    "period_ms": period * 1e3,
                    "compute_ms": compute * 1e3,
                    "mode": mode,
                    "during_fault": during,
                    "gc_pause_ms": round(gc_ms, 1),
                }
            )
        return out


def run_soak(options: SoakOptions) -> SoakReport:
    """Run the soak for ``options.duration_s`` seconds of real time and return its report."""
    soak = Soak(options)
    try:
        soak.start()
        soak.run()
    finally:
        soak.close()
    return soak.report()


def _with_cameras(config: Any, cameras: str) -> Any:
    """The default rig with ``[sim] cameras`` set to ``cameras`` ("rendered" or "truth")."""
    if cameras not in ("rendered", "truth"):
        raise ValueError(f"cameras: expected 'rendered' or 'truth', got {cameras!r}")
    return dataclasses.replace(config, sim=dataclasses.replace(config.sim, cameras=cameras))


def _finite(x: float) -> float | None:
    return x if math.isfinite(x) else None


def _free_endpoint() -> str:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return f"tcp/127.0.0.1:{s.getsockname()[1]}"


__all__ = ["HOLD_AUTO", "HOLD_LATCHED", "TOLERATED", "SoakOptions", "SoakReport", "run_soak"]

"""Fakes for the loop's ports (no tests here): a clock, cameras, stages, vision, geometry and a
controller, small enough to reason about, with fault knobs. The loop tests drive
``ControlLoop.cycle()`` with the fake clock, so they are deterministic and never time out on a
busy CI machine."""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field

import numpy as np

from daemon.geometry.types import Body, Cylinder, Separation
from daemon.kinematics import default_rig
from daemon.ports import ControlStep, Goal, Measurement, OccludedBody
from daemon.runtime.actuation import AxisBinding, RigAxes
from daemon.runtime.loop import ControlLoop, LoopSettings
from daemon.runtime.occlusion import OcclusionBridge
from daemon.runtime.snapshot import CommandInbox, CycleSnapshot, ModeEvent

D = 985e-6


class FakeClock:
    def __init__(self) -> None:
        self.t = 100.0

    def __call__(self) -> float:
        return self.t


@dataclass
class FakeFrame:
    """A frame without pixels (a :class:`daemon.ports.FrameLike` whose image is empty, so the
    loop's frozen-pixel check has nothing to fingerprint)."""

    frame_id: int
    device_timestamp_ns: int
    host_timestamp: float
    image: np.ndarray = field(default_factory=lambda: np.zeros((0, 0), np.uint8))
    offset: tuple[int, int] = (0, 0)
    binning: tuple[int, int] = (1, 1)


class FakeCamera:
    """A new frame every call; ``stale`` stops delivering, ``frozen`` repeats the last frame
    with a fresh host timestamp, ``dead`` returns None; ``fault`` is what a camera reports
    while it is down (a :class:`daemon.ports.FrameSource`)."""

    def __init__(self, clock: FakeClock) -> None:
        self.clock = clock
        self.fault: Exception | None = None
        self.count = 0
        self.stale = False
        self.frozen = False
        self.dead = False
        self._last: FakeFrame | None = None

    def latest(self) -> FakeFrame | None:
        if self.dead:
            return None
        if self.stale and self._last is not None:
            return self._last
        if self.frozen and self._last is not None:
            return FakeFrame(self._last.frame_id, self._last.device_timestamp_ns, self.clock.t)
        self.count += 1
        self._last = FakeFrame(self.count, self.count * 20_000_000, self.clock.t)
        return self._last


@dataclass
class FakeAxisState:
    position: float
    position_steps: int
    moving: bool
    at_limit: str | None
    timestamp: float


@dataclass
class FakeState:
    axes: Mapping[str, FakeAxisState]
    fault: Exception | None = None
    connected: bool = True
    last_error: Exception | None = None
    last_error_at: float | None = None
    probed_at: float | None = None


class FakeStage:
    """Axes that integrate the commanded velocity on the fake clock. ``fault``: a fault that
    is there (the controller errs on every poll while it is set); ``probes``: the controller
    is probed with a no-op command, acknowledged unless ``refuse_probe``."""

    following_lag_s = 0.1

    def __init__(self, clock: FakeClock, axes: Sequence[str]) -> None:
        self.clock = clock
        self.position = {a: 0.0 for a in axes}
        self.velocity = {a: 0.0 for a in axes}
        self.commanded = {a: 0.0 for a in axes}
        self.at_limit: dict[str, str | None] = {a: None for a in axes}
        self.fault: Exception | None = None
        self.frozen_state = False
        self.velocity_ignored = False  # a stuck axis: commands accepted, nothing moves
        self.read_lag = 0.0  # readings taken this long ago (s), as a polled controller's are
        self._t = clock.t
        self._state_time = clock.t
        self._history: list[tuple[float, dict[str, float]]] = [(clock.t, dict(self.position))]
        self.calls: list[str] = []
        self.probes_commands = False
        self.refuse_probe = False
        self.probe_requests = 0
        self.cleared: list[float | None] = []
        self._probed_at: float | None = None
        self._last_error_at: float | None = None

    def clear_fault(self, before: float | None = None) -> bool:
        self.cleared.append(before)
        return self.fault is None

    def request_health_check(self) -> None:
        self.probe_requests += 1

    def _advance(self) -> None:
        dt = self.clock.t - self._t
        for a, v in self.velocity.items():
            self.position[a] += v * dt
        self._t = self.clock.t
        self._history.append((self._t, dict(self.position)))
        del self._history[:-200]

    def _position_at(self, t: float) -> dict[str, float]:
        """Positions at time ``t`` (piecewise linear between the advances)."""
        for (t0, p0), (t1, p1) in zip(self._history[-2::-1], self._history[:0:-1], strict=False):
            if t0 <= t <= t1:
                w = 0.0 if t1 == t0 else (t - t0) / (t1 - t0)
                return {a: p0[a] + w * (p1[a] - p0[a]) for a in p0}
        return dict(self._history[0][1])

    def state(self) -> FakeState:
        self._advance()
        if not self.frozen_state:
            self._state_time = self.clock.t - self.read_lag
        position = self._position_at(self._state_time) if self.read_lag else self.position
        axes = {
            a: FakeAxisState(p, round(p / 1e-7), self.velocity[a] != 0.0, self.at_limit[a], self._state_time)
            for a, p in position.items()
        }
        if self.fault is not None:
            self._last_error_at = self.clock.t
        if self.probes_commands and self.probe_requests:
            if self.refuse_probe:
                self._last_error_at = self.clock.t
            else:
                self._probed_at = self.clock.t
        return FakeState(
            axes, self.fault, True, self.fault, self._last_error_at, self._probed_at
        )

    def command_velocity(self, velocities: Mapping[str, float]) -> None:
        self._advance()
        self.calls.append("velocity")
        self.commanded.update(velocities)
        if not self.velocity_ignored:
            self.velocity.update(velocities)

    def stop(self) -> None:
        self._advance()
        self.calls.append("stop")
        self.velocity = {a: 0.0 for a in self.velocity}

    def emergency_stop(self) -> None:
        self._advance()
        self.calls.append("estop")
        self.velocity = {a: 0.0 for a in self.velocity}


class FakeVision:
    """Body a fixed at the origin (disk on top, axis down); body b's disk centre at the stage's
    (bx, by, bz) plus an offset, axis up. Knobs: ``reject``, ``hide`` (a body name),
    ``jump`` (added to b once), ``lag`` (age of the measurement)."""

    def __init__(self, clock: FakeClock, stage: FakeStage, b_offset: Sequence[float]) -> None:
        self.clock = clock
        self.stage = stage
        self.b_offset = np.array(b_offset, dtype=float)
        self.reject: str | None = None
        self.hide: str | None = None
        self.jump = np.zeros(3)
        self.lag = 0.0
        self.raise_error = False
        self.occlude: set[str] = set()  #: bodies lost in some views (reported as occluded)
        self.slip = np.zeros(3)  #: where an occluded body really is, beyond its stages' travel

    def b_position(self) -> np.ndarray:
        p = self.stage.position
        return self.b_offset + np.array([p["bx"], p["by"], p["bz"]])

    def estimate(self, frames: Mapping[str, FakeFrame]) -> Measurement:
        if self.raise_error:
            raise RuntimeError("edge fit diverged")
        self.stage._advance()
        bodies = {
            "a": Body("a", (Cylinder([0.0, 0.0, 0.0], [0.0, 0.0, -1.0], math.inf, D),)),
            "b": Body("b", (Cylinder(self.b_position() + self.jump, [0.0, 0.0, 1.0], math.inf, D),)),
        }
        self.jump = np.zeros(3)
        if self.hide is not None:
            bodies.pop(self.hide)
        occluded = {name: self._occluded(bodies.pop(name)) for name in sorted(self.occlude & set(bodies))}
        rejected = (self.reject,) if self.reject else ()
        return Measurement(bodies, self.clock.t - self.lag, rejected, occluded)

    def _occluded(self, true: Body) -> OccludedBody:
        """The views that still see it measure its true base (plus ``slip``) to 1 um."""
        seen = true.cylinders[0].base + self.slip

        def disagreement(candidate: Body, slack_m: float = 0.0) -> str | None:
            off = float(np.linalg.norm(candidate.cylinders[0].base - seen))
            return None if off < 1e-6 + slack_m else f"camera cam0 sees it {off * 1e6:.1f} um from there"

        def fused(candidate: Body) -> Body:
            return Body(candidate.name, (candidate.cylinders[0].moved(base=seen),))

        return OccludedBody(true, f"body {true.name}: occluded: lost in 1 of 2 views", disagreement, fused)

    # No image models: it cannot tell what the cameras' fields hold (as the ground truth).
    def cannot_measure(self, body: str, end: np.ndarray, axis: np.ndarray) -> str | None:
        return None

    def field_margin_px(self, body: str, end: np.ndarray, axis: np.ndarray) -> float | None:
        return None

    def projections(self) -> tuple:
        return ()

    def reset(self) -> None:
        pass


@dataclass
class FakePair:
    body_a: str
    body_b: str
    separation: Separation
    i: int = 0
    j: int = 1


def fake_separations(bodies: Sequence[Body]) -> list[FakePair]:
    """Point-to-point distance of the two disk centres minus one diameter (a stand-in that is
    easy to check by hand; the real geometry has its own tests)."""
    a, b = bodies[0].cylinders[0], bodies[1].cylinders[0]
    delta = b.base - a.base
    norm = float(np.linalg.norm(delta))
    normal = delta / norm if norm > 0 else np.array([0.0, 0.0, 1.0])
    gap = norm - D
    sep = Separation(
        max(gap, 0.0), a.base + normal * D / 2, b.base - normal * D / 2, normal, max(-gap, 0.0), "fake"
    )
    return [FakePair(bodies[0].name, bodies[1].name, sep)]


class GoalTooCloseError(ValueError):
    pass


@dataclass
class FakeControl:
    """Proportional attraction of b's disk centre to the goal, u in m/s = gain * error."""

    gain: float = 2.0
    margin: float = 700e-6
    resets: int = 0
    fail: bool = False
    steps: list[float] = field(default_factory=list)

    def check_goal(self, goal: Goal, bodies: Mapping[str, Body], axis_positions: Mapping[str, float]) -> None:
        if np.linalg.norm(np.array(goal.position_m)) < D + self.margin:
            raise GoalTooCloseError("goal inside a's margin")

    def goal_poses(
        self, goal: Goal, bodies: Mapping[str, Body], axis_positions: Mapping[str, float]
    ) -> dict[str, Body]:
        """b translated to the goal; the fake never turns the platform."""
        b = bodies["b"]
        shift = np.array(goal.position_m) - b.cylinders[0].base
        return {**bodies, "b": b.translated(shift)}

    def step(self, bodies, separations, goal, period_s, axis_positions) -> ControlStep:
        if self.fail:
            raise ZeroDivisionError("gain matrix singular")
        self.steps.append(period_s)
        err = np.array(goal.position_m) - bodies["b"].cylinders[0].base
        u = self.gain * err
        zero = np.zeros(3)
        return ControlStep(u, zero, zero, zero, u, {"bx": u[0], "by": u[1], "bz": u[2]})

    def reset(self) -> None:
        self.resets += 1


class ListSink:
    def __init__(self) -> None:
        self.snapshots: list[CycleSnapshot] = []
        self.events: list[ModeEvent] = []

    def offer(self, snapshot: CycleSnapshot) -> None:
        self.snapshots.append(snapshot)

    def event(self, event: ModeEvent) -> None:
        self.events.append(event)


@dataclass
class Harness:
    clock: FakeClock
    cameras: dict[str, FakeCamera]
    stage: FakeStage
    vision: FakeVision
    control: FakeControl
    inbox: CommandInbox
    sink: ListSink
    loop: ControlLoop

    def tick(self, n: int = 1, dt: float = 0.02) -> CycleSnapshot:
        snap = None
        for _ in range(n):
            self.clock.t += dt
            snap = self.loop.cycle()
        assert snap is not None
        return snap

    def command(self, cmd, max_cycles: int = 200) -> dict:
        """Submit ``cmd`` and run cycles until it is answered (a resume is confirmed over
        several cycles)."""
        future = self.inbox.submit(cmd)
        for _ in range(max_cycles):
            self.tick()
            if future.done():
                return future.result(timeout=0)
        raise AssertionError(f"{cmd!r} not answered within {max_cycles} cycles")


def make_harness(b_start=(0.0, 0.0, 3e-3), occlusion: bool = False, **settings) -> Harness:
    clock = FakeClock()
    cams = {"cam0": FakeCamera(clock), "cam1": FakeCamera(clock)}
    stage = FakeStage(clock, ["bx", "by", "bz"])
    vision = FakeVision(clock, stage, b_start)
    control = FakeControl()
    bindings = {a: AxisBinding(a, "upper", a, -10e-3, 10e-3, 1e-3) for a in ("bx", "by", "bz")}
    axes = RigAxes({"upper": stage}, bindings, stale_after_s=0.5)
    inbox = CommandInbox()
    sink = ListSink()
    loop = ControlLoop(
        cams,
        vision,
        fake_separations,
        control,
        axes,
        LoopSettings(**settings),
        inbox,
        sink,
        clock=clock,
        wall_clock_ns=lambda: 0,
        occlusion=OcclusionBridge(default_rig(), {"a": "lower", "b": "upper"}) if occlusion else None,
    )
    return Harness(clock, cams, stage, vision, control, inbox, sink, loop)

"""The following check of ``daemon.runtime.actuation.RigAxes`` (README, The daemon: "an axis
that does not follow its velocity commands"), driven cycle by cycle on a fake clock against
fake controllers whose axes follow (or not) in known ways. The first tests reproduce the false
"does not follow" holds the soak found on healthy axes; the last ones keep a really stuck
axis detected."""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import pytest

from daemon.runtime.actuation import AxisBinding, RigAxes

PERIOD = 0.02
VMAX = 1e-3  # m/s


@dataclass
class _AxisState:
    position: float
    position_steps: int
    moving: bool
    at_limit: str | None
    timestamp: float


@dataclass
class _State:
    axes: dict
    fault: Exception | None = None
    connected: bool = True
    last_error: Exception | None = None
    last_error_at: float | None = None
    probed_at: float | None = None


class FollowingStage:
    """One axis "x" whose true position is the commanded travel ``C(t - lag(t))`` (a servo
    that follows with a bounded, time-varying delay), read every ``refresh`` s (the reading
    keeps the time it was taken). ``stuck``: the axis stays where it is."""

    probes_commands = False

    def __init__(self, lag: Callable[[float], float], following_lag_s: float, refresh: float = 0.0) -> None:
        self.lag = lag
        self.following_lag_s = following_lag_s
        self.refresh = refresh
        self.t = 0.0
        self.commands: list[tuple[float, float]] = [(-math.inf, 0.0)]
        self.stuck_at: float | None = None
        self._reading = _AxisState(0.0, 0, False, None, 0.0)

    def travel(self, t: float) -> float:
        c, (t0, v0) = 0.0, self.commands[0]
        for t1, v1 in self.commands[1:]:
            if t1 >= t:
                break
            c += v0 * (t1 - t0) if math.isfinite(t0) else 0.0
            t0, v0 = t1, v1
        return c + (v0 * (t - t0) if math.isfinite(t0) else 0.0)

    def true_position(self, t: float) -> float:
        if self.stuck_at is not None:
            return self.stuck_at
        return self.travel(t - self.lag(t))

    def state(self) -> _State:
        if self.t - self._reading.timestamp >= self.refresh:
            p = self.true_position(self.t)
            self._reading = _AxisState(p, round(p / 1e-7), True, None, self.t)
        return _State({"x": self._reading})

    def command_velocity(self, velocities) -> None:
        v = velocities["x"]
        if v != self.commands[-1][1]:
            self.commands.append((self.t, v))

    def stop(self) -> None:
        self.command_velocity({"x": 0.0})

    def emergency_stop(self) -> None:
        self.stop()

    def clear_fault(self, before: float | None = None) -> bool:
        return True

    def request_health_check(self) -> None:
        pass


def run(stage: FollowingStage, velocity: Callable[[float], float], seconds: float, axes=None):
    """The loop's use of RigAxes: read, then command, every period. Returns the hazards."""
    axes = axes or RigAxes({"c": stage}, {"x": AxisBinding("x", "c", "x", -1.0, 1.0, VMAX)})
    hazards = []
    start = stage.t + PERIOD if stage.commands[1:] else 0.0  # go on where a previous run ended
    for k in range(round(seconds / PERIOD)):
        t = start + k * PERIOD
        stage.t = t
        hazards += [h for h in axes.read(t).hazards if h.kind == "stuck_axis"]
        axes.command({"x": velocity(t)})
    return hazards


def reversing(t: float) -> float:
    """b sliding round a near its goal: the axis is asked 100 um/s one way, then the other."""
    return 100e-6 if (t // 0.3) % 2 == 0 else -100e-6


def bursts(period: float) -> Callable[[float], float]:
    """The lag of an increment servo: each increment starts when the one before ended, so the
    position is the commanded travel up to the last increment start (a sawtooth delay)."""
    return lambda t: t % period


@pytest.mark.parametrize(
    ("name", "velocity", "lag", "bound"),
    [
        ("reversing commands, exact follower", reversing, lambda t: 0.0, 0.1),
        ("reversing commands, jog 60 ms behind", reversing, lambda t: 0.06, 0.1),
        ("steady 100 um/s, increments every 0.45 s", lambda t: 100e-6, bursts(0.45), 0.5),
        (
            "speeding up 20 -> 200 um/s, increments every 0.45 s",
            lambda t: 20e-6 if t < 1.1 else 200e-6,
            bursts(0.45),
            0.5,
        ),
        ("reversing commands, increments every 0.45 s", reversing, bursts(0.45), 0.5),
    ],
)
def test_a_healthy_axis_is_never_flagged(name, velocity, lag, bound) -> None:
    stage = FollowingStage(lag, following_lag_s=bound)
    assert run(stage, velocity, 20.0) == [], name


def test_readings_refreshed_slowly_are_judged_at_their_own_time() -> None:
    """A DS102 reading three axes round-robin at a 56 ms round trip refreshes each every
    ~0.34 s; the loop must compare travel at the times the readings were taken."""
    stage = FollowingStage(lambda t: 0.05, following_lag_s=0.1, refresh=0.34)
    speed = lambda t: 60e-6 if t < 2.0 else 400e-6  # noqa: E731 - a step up in speed
    assert run(stage, speed, 10.0) == []


@pytest.mark.parametrize(("lag", "bound"), [(lambda t: 0.0, 0.1), (lambda t: 0.06, 0.1), (bursts(0.45), 0.5)])
def test_a_stuck_axis_is_still_caught(lag, bound) -> None:
    stage = FollowingStage(lag, following_lag_s=bound)
    axes = RigAxes({"c": stage}, {"x": AxisBinding("x", "c", "x", -1.0, 1.0, VMAX)})
    assert run(stage, lambda t: 300e-6, 3.0, axes) == []
    stage.stuck_at = stage.true_position(stage.t)
    hazards = run(stage, lambda t: 300e-6, 1.0 + 2 * (0.5 + bound), axes)
    assert hazards, "a stuck axis went unnoticed"
    assert "axis x does not follow its commands" in hazards[0].message


def test_a_slow_axis_below_a_quarter_of_its_commands_is_caught() -> None:
    """Not stuck, but moving at a fifth of the commanded speed (a slipping motor)."""
    stage = FollowingStage(lambda t: 0.0, following_lag_s=0.1)
    stage.true_position = lambda t: 0.2 * stage.travel(t)  # type: ignore[method-assign]
    assert run(stage, lambda t: 300e-6, 3.0)


def test_commands_before_the_first_read_do_not_poison_the_trace() -> None:
    stage = FollowingStage(lambda t: 0.0, following_lag_s=0.1)
    axes = RigAxes({"c": stage}, {"x": AxisBinding("x", "c", "x", -1.0, 1.0, VMAX)})
    axes.stop()
    axes.command({"x": 300e-6})
    assert run(stage, lambda t: 300e-6, 3.0, axes) == []
    stage.stuck_at = stage.true_position(stage.t)
    assert run(stage, lambda t: 300e-6, 2.0, axes)


# --- the real DS102 driver over its emulator, its worker stepped on a simulated clock ------


class SimClock:
    def __init__(self) -> None:
        self.t = 100.0

    def __call__(self) -> float:
        return self.t


@pytest.fixture
def ds102(monkeypatch):
    """A DS102 (increment servo, the default) on its emulator, with the driver's worker turns
    run by the test: the driver, the emulated axes and the busy-bit delay all read one
    simulated clock, so a run is the same on any host."""
    import types

    import drivers.stage
    from drivers.stage import Lifecycle
    from tests.drivers.emulated_stage import make_stage

    clock = SimClock()
    monkeypatch.setattr(drivers.stage, "time", types.SimpleNamespace(monotonic=clock))
    stage = make_stage("suruga-ds102", clock=clock)
    controller = stage.controller
    controller._run = lambda: None  # no worker thread: the test runs the worker's turns
    controller.configure()
    controller._do_activate()
    controller._lifecycle = Lifecycle.ACTIVE
    yield stage, clock
    controller._lifecycle = Lifecycle.INACTIVE
    stage.close()


def drive_ds102(stage, clock, pattern, seconds, worker_turns=lambda t: 2):
    """The loop at 50 Hz over axis "a" of the DS102 (as rig axis bx, 1 mm/s): ``pattern(t)``
    is the velocity to command, or None for a hold (``stop()`` on entering it, nothing sent
    while it lasts). Between two cycles the worker gets ``worker_turns(t)`` turns, evenly
    spread (2: its 10 ms poll interval; 0: starved). Returns the latched hazards (stuck axis,
    device fault)."""
    controller = stage.controller
    axes = RigAxes({"upper": controller}, {"bx": AxisBinding("bx", "upper", "a", -4e-3, 4e-3, VMAX)})
    hazards, holding = [], True
    start = clock.t
    for k in range(round(seconds / PERIOD)):
        t = start + k * PERIOD
        clock.t = t
        hazards += [h for h in axes.read(t).hazards if h.latched]
        v = pattern(t - start)
        if v is None:
            if not holding:
                axes.stop()
            holding = True
        else:
            axes.command({"bx": v})
            holding = False
        turns = worker_turns(t - start)
        for i in range(turns):
            clock.t = t + (i + 1) * PERIOD / (turns + 1)
            controller._step()
    return hazards


def flapping(run_s: float, hold_s: float, velocity: float = VMAX) -> Callable[[float], float | None]:
    """Running for ``run_s`` then hold for ``hold_s``, again and again (stale-frame holds)."""
    return lambda t: velocity if t % (run_s + hold_s) < run_s else None


@pytest.mark.parametrize(("run_s", "hold_s"), [(0.1, 1.5), (0.04, 1.5), (0.3, 1.2), (0.5, 0.6)])
def test_ds102_flapping_between_running_and_hold_is_not_a_stuck_axis(ds102, run_s, hold_s) -> None:
    """The false latched hold of the rendered demo: short running periods between stale-frame
    holds. Each stop drops the increments the DS102 still owed, so the axis has moved far
    less than the commands of the short run asked; that is not a stuck axis."""
    stage, clock = ds102
    before = stage.sim[1].position
    assert drive_ds102(stage, clock, flapping(run_s, hold_s), 12.0) == []
    assert stage.sim[1].position > before  # it did move


def test_ds102_flapping_with_a_starved_worker_is_not_a_stuck_axis(ds102) -> None:
    """The worker gets no turn from the start of a running period until after the hold's stop
    (a host whose real-time threads starve it): the stop drops the queued commands of the run,
    which never reach the controller (the demo's "moved 0")."""
    stage, clock = ds102
    cycle = 0.14 + 1.5
    starved = lambda t: 0 if t % cycle < 0.16 else 2  # noqa: E731
    assert drive_ds102(stage, clock, flapping(0.14, 1.5), 12.0, starved) == []


def test_ds102_resuming_after_a_hold_moves_only_what_is_commanded(ds102) -> None:
    """After a stop the next run starts from nothing: it must not inherit the time since the
    last servo step (an increment of a whole servo lead nobody commanded)."""
    stage, clock = ds102
    pattern = lambda t: VMAX if t < 1.0 else (None if t < 2.0 else VMAX if t < 2.06 else None)  # noqa: E731
    drive_ds102(stage, clock, pattern, 2.0)
    at_resume = stage.sim[1].position
    drive_ds102(stage, clock, lambda t: VMAX if t < 0.06 else None, 1.0)
    assert stage.sim[1].position - at_resume <= VMAX * 0.06 + 2e-6


@pytest.mark.parametrize("run_s", [0.1, 0.5, 3.0])
def test_ds102_stuck_axis_is_caught_while_flapping(ds102, run_s) -> None:
    """A jammed lead screw on the DS102 while the rig flaps: still a latched hold, however
    short the running periods (the driver sees an increment end short of its target; the
    following check sees it too once a run is longer than the servo may owe)."""
    stage, clock = ds102
    assert drive_ds102(stage, clock, lambda t: VMAX, 2.0) == []
    stage.sim[1].stuck = True
    hazards = drive_ds102(stage, clock, flapping(run_s, 0.6), 8.0)
    assert hazards, "a stuck axis went unnoticed"
    assert "axis bx does not follow its commands" in hazards[0].message or (
        hazards[0].kind == "device_fault" and "(stuck axis?)" in hazards[0].message
    ), hazards[0]


def test_ds102_stuck_axis_is_caught_by_the_following_check_alone(ds102, monkeypatch) -> None:
    """Without the driver's own arrival check, the following check still catches a stuck
    DS102 under flapping with runs longer than its lag (0.5 s lead + grace, plus refresh)."""
    stage, clock = ds102
    monkeypatch.setattr(stage.controller, "arrival_tolerance_steps", 10**9)
    assert drive_ds102(stage, clock, lambda t: VMAX, 2.0) == []
    stage.sim[1].stuck = True
    hazards = drive_ds102(stage, clock, flapping(1.5, 0.6), 8.0)
    assert hazards, "a stuck axis went unnoticed"
    assert "axis bx does not follow its commands" in hazards[0].message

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


class FollowingStage:
    """One axis "x" whose true position is the commanded travel ``C(t - lag(t))`` (a servo
    that follows with a bounded, time-varying delay), read every ``refresh`` s (the reading
    keeps the time it was taken). ``stuck``: the axis stays where it is."""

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

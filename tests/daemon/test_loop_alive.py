"""The loop's liveness hooks (issue 14 section 1): ``on_cycle_alive`` (the sd_notify watchdog)
is called after every cycle that kept the loop's rate, in every mode, and not when the loop
stalls or keeps overrunning; ``on_mode_change`` gets every event's mode and reason."""

from __future__ import annotations

import threading
import time

import pytest

from daemon.runtime.snapshot import EStop, SetGoal
from tests.daemon.test_loop import _Tied
from tests.daemon.test_loop_fakes import Harness, make_harness

GOAL = (0.0, 1e-3, 2.5e-3)
PERIOD = 0.02


class SlowVision:
    """The harness's vision, taking ``compute_s`` of the (fake) clock per estimate."""

    def __init__(self, h: Harness) -> None:
        self.h = h
        self.inner = h.vision
        self.compute_s = 0.0

    def __getattr__(self, name: str):
        return getattr(self.inner, name)

    def estimate(self, frames):
        result = self.inner.estimate(frames)
        self.h.clock.t += self.compute_s
        return result


class Schedule:
    """Runs the loop's own schedule (:meth:`ControlLoop.scheduled_cycle`) on the fake clock,
    sleeping to each deadline as the thread does, and records the hooks' calls."""

    def __init__(self, h: Harness) -> None:
        self.h = h
        self.vision = SlowVision(h)
        h.loop.estimator = self.vision
        self.alive: list[int] = []  # the cycle count at each call
        self.changes: list[tuple[str, str]] = []
        h.loop.on_cycle_alive = lambda: self.alive.append(h.loop.stats.cycles)
        h.loop.on_mode_change = lambda mode, reason: self.changes.append((mode, reason))
        self.deadline = h.clock.t

    def run(self, n: int, compute_s: float = 0.001) -> int:
        """Run ``n`` cycles of ``compute_s`` each; how many called ``on_cycle_alive``."""
        before = len(self.alive)
        self.vision.compute_s = compute_s
        for _ in range(n):
            self.h.clock.t = max(self.h.clock.t, self.deadline)
            self.deadline = self.h.loop.scheduled_cycle(self.deadline)
        return len(self.alive) - before


def running_schedule() -> tuple[Harness, Schedule]:
    h = make_harness()
    s = Schedule(h)
    s.run(3)
    h.inbox.submit(SetGoal(GOAL))
    s.run(3)
    assert h.loop.modes.mode == "running"
    return h, s


def test_every_on_time_cycle_feeds_the_watchdog_in_every_mode() -> None:
    h = make_harness()
    s = Schedule(h)
    assert s.run(20) == 20 and h.loop.modes.mode == "idle"
    h.inbox.submit(SetGoal(GOAL))
    assert s.run(20) == 20 and h.loop.modes.mode == "running"

    # A hold that lasts (a stale camera) is the loop doing its job: it is fed throughout. The old
    # rule (fed from hazard-free cycles only) starved systemd's watchdog here.
    h.cameras["cam0"].stale = True
    assert s.run(200) == 200
    assert h.loop.modes.mode == "hold"
    h.cameras["cam0"].stale = False

    h.control.fail = True  # the control step raises: fault
    h.loop.modes.on_resume(())
    s.run(5)
    assert h.loop.modes.mode == "fault"
    assert s.run(50) == 50
    h.control.fail = False

    h.inbox.submit(EStop())
    assert s.run(50) == 50
    assert h.loop.modes.mode == "estop"
    assert h.loop.stats.overruns == 0


def test_an_occasional_overrun_still_feeds_but_a_stall_does_not() -> None:
    h, s = running_schedule()
    assert s.run(1, compute_s=1.5 * PERIOD) == 1  # one period missed: alive
    overruns = h.loop.stats.overruns
    late = h.loop.settings.alive_max_late_periods
    # A cycle due at t takes (late + 1.5) periods: it ends late + 0.5 periods after its deadline
    # (t + one period), so the loop misses late + 1 periods: it stalled.
    assert s.run(1, compute_s=(late + 1.5) * PERIOD) == 0
    assert h.loop.stats.overruns - overruns == late + 1
    assert s.run(1, compute_s=(late + 0.5) * PERIOD) == 1  # `late` periods missed: still alive
    assert h.loop.stats.overruns - overruns == 2 * late + 1
    assert s.run(10) == 10  # fed again from the next on-time cycle


def test_a_loop_that_keeps_overrunning_stops_feeding_until_a_cycle_is_on_time() -> None:
    h, s = running_schedule()
    streak = h.loop.settings.alive_max_overrun_streak
    assert s.run(streak - 1, compute_s=1.5 * PERIOD) == streak - 1
    assert s.run(20, compute_s=1.5 * PERIOD) == 0  # the streak reached: not fed while it lasts
    assert s.run(1) == 1  # the first cycle on time feeds again
    assert s.run(streak - 1, compute_s=1.5 * PERIOD) == streak - 1  # and the streak starts over


def test_bare_cycles_do_not_feed_the_watchdog() -> None:
    # Only the loop's schedule can tell whether a cycle was on time.
    h = make_harness()
    s = Schedule(h)
    h.tick(10)
    assert s.alive == []


def test_on_mode_change_gets_every_event_with_its_reason() -> None:
    h, s = running_schedule()
    h.cameras["cam0"].stale = True
    s.run(10)
    h.cameras["cam0"].stale = False
    s.run(40)
    h.inbox.submit(EStop())
    s.run(2)
    assert s.changes == [(e.new_mode, e.reason) for e in h.sink.events]
    modes = [mode for mode, _ in s.changes]
    assert modes[:1] == ["running"] and "hold" in modes and modes[-1] == "estop"
    hold_reason = next(reason for mode, reason in s.changes if mode == "hold")
    assert "cam0" in hold_reason


def test_a_failing_hook_does_not_stop_the_loop(caplog: pytest.LogCaptureFixture) -> None:
    h, s = running_schedule()

    def broken(*args: object) -> None:
        raise OSError("notify socket gone")

    h.loop.on_cycle_alive = broken
    h.loop.on_mode_change = broken
    h.inbox.submit(EStop())
    s.run(20)
    assert h.loop.modes.mode == "estop" and h.loop.stats.cycles >= 26
    assert h.loop.hook_errors == {"on_cycle_alive": 20, "on_mode_change": 1}
    logged = [r.getMessage().split(" hook failed")[0] for r in caplog.records]
    assert logged == ["on_mode_change", "on_cycle_alive"]


def test_a_stuck_loop_stops_feeding() -> None:
    """The real thread: while a cycle is stuck (the vision blocks) nothing is fed; the stuck
    cycle itself does not feed when it ends; the cycles after it do."""
    h = make_harness(realtime_priority=None)
    for cam in h.cameras.values():
        cam.clock = h.clock
    h.loop.clock = _Tied(h.clock)
    gate = threading.Event()
    stuck_at: list[int] = []
    calls: list[tuple[float, int]] = []
    inner = h.vision

    class Stuck:
        def __getattr__(self, name: str):
            return getattr(inner, name)

        def estimate(self, frames):
            if h.loop.stats.cycles == 15 and not stuck_at:
                stuck_at.append(h.loop.stats.cycles)
                gate.wait(5.0)
            return inner.estimate(frames)

    h.loop.estimator = Stuck()
    h.loop.on_cycle_alive = lambda: calls.append((time.monotonic(), h.loop.stats.cycles))
    h.loop.start()
    try:
        deadline = time.monotonic() + 10.0
        while not stuck_at and time.monotonic() < deadline:
            time.sleep(0.01)
        assert stuck_at, "the loop never reached the stuck cycle"
        time.sleep(0.05)
        n_stuck = len(calls)
        time.sleep(0.5)  # 25 periods stuck
        assert len(calls) == n_stuck  # nothing fed while stuck
        released = time.monotonic()
        gate.set()
        while time.monotonic() < deadline and not [c for c in calls if c[0] > released and c[1] > 16]:
            time.sleep(0.01)
    finally:
        h.loop.request_stop()
        h.loop.join(5.0)
    assert n_stuck >= 1  # the cycles before fed it
    after = [cycle for t, cycle in calls if t > released]
    assert 16 not in after  # the stuck cycle (the 16th) ended 25 periods late: not alive
    assert after and min(after) > 16  # the next ones feed again

"""The loop's camera trigger: once per cycle, after the frames are read, never blocking; a
failing trigger is a camera hazard (hold), not a crash."""

from __future__ import annotations

import threading
import time

import pytest

from daemon.runtime.modes import Mode
from daemon.runtime.snapshot import SetGoal
from daemon.runtime.trigger import SoftwareTrigger
from tests.daemon.test_loop_fakes import make_harness


class SlowCamera:
    """Records its triggers; each one takes as long as the gate stays closed."""

    def __init__(self, name: str) -> None:
        self.name = name
        self.triggers = 0
        self.gate = threading.Event()
        self.gate.set()
        self.fail: Exception | None = None

    def trigger(self) -> None:
        self.gate.wait(5.0)
        if self.fail is not None:
            raise self.fail
        self.triggers += 1


def _wait_for(predicate, timeout: float = 5.0) -> None:
    deadline = time.monotonic() + timeout
    while not predicate():
        assert time.monotonic() < deadline, "timed out"
        time.sleep(0.001)


def test_fire_returns_at_once_and_a_busy_line_coalesces() -> None:
    cams = [SlowCamera("i"), SlowCamera("j")]
    line = SoftwareTrigger(cams)
    try:
        line.fire()
        _wait_for(lambda: all(c.triggers == 1 for c in cams))
        cams[0].gate.clear()  # the next trigger command hangs on the link
        line.fire()
        t0 = time.monotonic()
        for _ in range(5):
            line.fire()  # never waits for the hung command
        assert time.monotonic() - t0 < 1.0
        cams[0].gate.set()
        _wait_for(lambda: all(c.triggers >= 2 for c in cams))
        assert line.coalesced == 5 and line.fired == 2
        # Coalesced fires are skipped exposures, not a burst of late triggers.
        time.sleep(0.05)
        assert [c.triggers for c in cams] == [2, 2]
    finally:
        line.close()


def test_a_refused_trigger_is_raised_by_the_next_fire() -> None:
    cam = SlowCamera("i")
    cam.fail = RuntimeError("TriggerSoftware not writable")
    line = SoftwareTrigger({"i": cam})
    try:
        line.fire()
        time.sleep(0.05)
        with pytest.raises(RuntimeError, match="not writable"):
            line.fire()
    finally:
        line.close()


def test_the_loop_triggers_once_per_cycle_after_reading_the_frames() -> None:
    h = make_harness()
    order: list[str] = []
    for cam in h.cameras.values():
        read = cam.latest

        def latest(read=read):
            order.append("read")
            return read()

        cam.latest = latest  # type: ignore[method-assign]
    h.loop.frame_trigger = lambda: order.append("trigger")
    h.tick(3)
    assert order == ["read", "read", "trigger"] * 3


def test_a_failing_trigger_holds_the_rig_and_says_why() -> None:
    h = make_harness()
    h.tick(2)
    assert h.command(SetGoal((0.0, 0.0, 2e-3)))["ok"]
    assert h.loop.modes.mode is Mode.RUNNING

    def broken() -> None:
        raise RuntimeError("camera i: trigger command timed out")

    h.loop.frame_trigger = broken
    snap = h.tick()
    assert h.loop.modes.mode is Mode.HOLD
    assert any("camera trigger failed" in f and "timed out" in f for f in snap.faults)

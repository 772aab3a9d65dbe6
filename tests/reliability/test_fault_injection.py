"""Fault injection over the simulated rig (issue 7): the real drivers talk to the wire-level
emulators, the loop runs in its own thread in real time; each test injects one fault while b
moves toward its goal and asserts the safe behaviour: hold (stages stopped) in the very cycle
the fault is first seen, an event naming it, no collision, then recovery (by itself for
measurement faults, after an operator resume for device faults)."""

from __future__ import annotations

import dataclasses
import time
from collections.abc import Callable
from typing import TYPE_CHECKING

import pytest

from daemon.cli.sim_rig_assembly import SimRig
from daemon.config import load_config
from daemon.runtime.assemble import build_loop
from daemon.runtime.snapshot import CommandInbox, CycleSnapshot, Resume, SetGoal
from tests.reliability.load_conditions import frames_late, reused_frames

if TYPE_CHECKING:
    from tests.conftest import CaptureSink  # the shared `capture_sink` fixture

GOAL = (1619e-6, 1314e-6, -500e-6)
CAP_S = 30.0  # how long a wait may take before it fails: generous, a busy machine is slow
OUT_OF_VIEW_GOAL = (3.5e-3, 0.0, 1.0e-3)  # the cameras' ROIs end at x = +2.76 mm


class Rig:
    def __init__(self, capture: CaptureSink) -> None:
        # The ground-truth cameras and vision: their knobs (a stopped or frozen camera, a pose
        # jump, a hidden body) inject each fault exactly in the cycle a test chooses; the soak
        # injects the same faults on the rendered default rig.
        config = load_config()
        self.config = dataclasses.replace(config, sim=dataclasses.replace(config.sim, cameras="truth"))
        self.sim = SimRig(self.config)
        self.sim.start()
        self.inbox = CommandInbox()
        self.capture = capture
        self.loop = build_loop(
            self.config,
            self.sim.cameras,
            self.sim.vision,
            self.sim.kinematics,
            self.sim.controllers,
            self.inbox,
            self.capture,
            realtime=False,
        )
        self.loop.warm_up()
        self.loop.start()

    def command(self, cmd) -> dict:
        return self.inbox.submit(cmd).result(timeout=CAP_S)

    def wait(self, what: str, pred: Callable[[CycleSnapshot], bool], timeout: float = CAP_S) -> CycleSnapshot:
        end = time.monotonic() + timeout
        seen = len(self.capture.snapshots)
        while time.monotonic() < end:
            snaps = self.capture.snapshots
            for snap in snaps[seen:]:
                if pred(snap):
                    return snap
            seen = len(snaps)
            time.sleep(0.02)
        last = self.capture.snapshots[-1]
        events = [f"{e.old_mode}->{e.new_mode}: {e.reason}" for e in self.capture.events[-3:]]
        raise AssertionError(
            f"timed out waiting for {what}; last: mode {last.mode}, faults {last.faults}; {events}"
        )

    def start_moving(self, goal=GOAL) -> None:
        self.wait("b measured", lambda s: "b" in s.bodies)
        assert self.command(SetGoal(goal))["ok"]
        self.wait("running and moving", lambda s: s.mode == "running" and max(abs(x) for x in s.u[:3]) > 5e-5)

    def close(self) -> None:
        self.loop.request_stop()
        self.loop.join(10)
        self.sim.close()


@pytest.fixture
def rig(capture_sink: CaptureSink):
    r = Rig(capture_sink)
    try:
        yield r
    finally:
        r.close()


def assert_safe_hold(rig: Rig, needle: str, timeout: float = CAP_S, at_rest: bool = True) -> CycleSnapshot:
    """The first cycle whose faults mention ``needle`` is already in hold, with no velocity
    commanded; an event says why; (``at_rest``) the axes come to rest; no collision."""
    first = rig.wait(f"a fault mentioning {needle!r}", lambda s: any(needle in f for f in s.faults), timeout)
    assert first.mode == "hold", (first.mode, first.faults)
    assert all(a.velocity_command == 0.0 for a in first.axes.values())
    assert any(e.new_mode == "hold" and needle in e.reason for e in rig.capture.events), rig.capture.events
    if at_rest:
        wait_at_rest(rig, first)
    return first


def wait_at_rest(rig: Rig, after: CycleSnapshot) -> None:
    rig.wait(
        "axes at rest",
        lambda s: s.cycle > after.cycle + 10 and not any(rig.sim.axes[n].moving for n in ("bx", "by", "bz")),
    )
    assert_no_collision(rig)


def assert_no_collision(rig: Rig) -> None:
    distances = [s.min_distance_m for s in rig.capture.snapshots if s.min_distance_m is not None]
    assert distances and min(distances) > rig.config.limits.hard_min_separation_m


def resume_when_clear(rig: Rig, timeout: float = CAP_S) -> None:
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        reply = rig.command(Resume())
        if reply["ok"]:
            assert reply["mode"] == "running"
            rig.wait("running again", lambda s: s.mode == "running")
            return
        time.sleep(0.1)
    raise AssertionError(f"resume still refused: {reply}")


def moves_on(rig: Rig) -> None:
    """Running again: b moves (at least 20 um within 50 running cycles, a second at 50 Hz), no
    collision. (Its distance to the goal may grow for a while as it goes round a.) Counted in
    cycles: a loaded machine stretches the wall time (late cycles, stale-frame holds), and a
    late cycle moves b further, never less."""
    start = rig.wait("running", lambda s: s.mode == "running" and "b" in s.bodies)

    def moved(s: CycleSnapshot) -> bool:
        if "b" not in s.bodies:
            return False
        d = sum((p - q) ** 2 for p, q in zip(s.bodies["b"].base_m, start.bodies["b"].base_m, strict=True))
        return d**0.5 > 20e-6

    later = rig.wait("b moving again", moved)
    between = [s for s in rig.capture.snapshots if start.cycle < s.cycle <= later.cycle]
    running = [s for s in between if s.mode == "running"]
    assert len(running) <= 50, (len(running), later.t - start.t)
    assert later.mode == "running"
    assert_no_collision(rig)


# --- stage controller faults (latched: an operator resume is needed) -----------------------


@pytest.mark.parametrize(
    "knob",
    [
        "no_reply",  # serial timeout
        "garble",
        "truncate",
        "reject",  # the controller answers NG / '?'
    ],
)
def test_fault_stage_link_holds_then_resumes(rig: Rig, knob: str) -> None:
    rig.start_moving()
    setattr(rig.sim.emulators["upper"].faults, knob, True)
    assert_safe_hold(rig, "device fault on upper")
    setattr(rig.sim.emulators["upper"].faults, knob, False)
    time.sleep(0.3)
    assert rig.loop.modes.mode == "hold"  # latched: no automatic restart after a device fault
    resume_when_clear(rig)
    moves_on(rig)


@pytest.mark.parametrize(
    ("stage", "knob"),
    [("lift", "reject"), ("yaw", "reject"), ("tilt", "reject"), ("lift", "no_reply")],
)
def test_fault_idle_controller_refusing_or_silent_holds(rig: Rig, stage: str, knob: str) -> None:
    """Controllers the servo keeps still (lift, goniometers, rotation stage) are sent no
    motion; a refusal or silence must still hold the rig, naming the controller."""
    rig.start_moving()
    setattr(rig.sim.emulators[stage].faults, knob, True)
    assert_safe_hold(rig, f"device fault on {stage}")
    setattr(rig.sim.emulators[stage].faults, knob, False)
    resume_when_clear(rig)
    moves_on(rig)


def test_fault_controller_disconnect_and_reconnect(rig: Rig) -> None:
    rig.start_moving()
    b_axes = [rig.sim.axes[n] for n in ("bx", "by", "bz")]
    at_cut = [a.position for a in b_axes]
    rig.sim.emulators["upper"].faults.disconnected = True
    first = assert_safe_hold(rig, "device fault on upper", at_rest=False)
    # Unplugged, the DS102 finishes the increment it was given and stops by itself, still
    # unplugged: at most servo_lead (0.3 s) of travel at the speed last commanded.
    rig.wait("b's axes at rest while unplugged", lambda s: not any(a.moving for a in b_axes))
    max_speed = max(rig.config.axes[n].max_velocity for n in ("bx", "by", "bz"))
    for axis, p0 in zip(b_axes, at_cut, strict=True):
        assert abs(axis.position - p0) <= max_speed * 0.3, (axis.name, axis.position - p0)
    rig.sim.emulators["upper"].faults.disconnected = False
    wait_at_rest(rig, first)
    resume_when_clear(rig)
    moves_on(rig)


def test_fault_limit_switch_hit(rig: Rig) -> None:
    rig.start_moving()
    bz = rig.sim.axes["bz"]  # descending toward the goal
    # A lower switch mis-set inside the travel (or a part fouling it) 30 um below b: the axis
    # runs onto it and stops there, and the controller reports the switch.
    bz.limits = dataclasses.replace(bz.limits, hard_min=bz.position - 30e-6)
    assert_safe_hold(rig, "axis bz hit its min limit switch")
    assert rig.command(Resume())["ok"] is False  # refused while the switch is pressed


def test_fault_stuck_axis(rig: Rig) -> None:
    rig.start_moving()
    rig.sim.axes["by"].stuck = True
    assert_safe_hold(rig, "does not follow its commands")
    rig.sim.axes["by"].stuck = False
    refused = rig.command(Resume())  # nothing at rest shows that it is free again
    assert refused["ok"] is False and "axis by was found stuck" in refused["error"]
    rig.sim.controllers["upper"].move_by({"by": -20e-6})  # the operator's jog proves it free
    resume_when_clear(rig)
    moves_on(rig)


# --- resume while the fault is still there: never granted, nothing moves ------------------


def _axis_positions(rig: Rig) -> dict[str, float]:
    return {name: axis.position for name, axis in rig.sim.axes.items()}


def assert_resumes_refused(rig: Rig, needle: str, tries: int = 5) -> None:
    """Held for a fault that is kept present: ``tries`` resumes are all refused, and no axis
    moves from where the hold left it."""
    first = assert_safe_hold(rig, needle)
    wait_at_rest(rig, first)
    before = _axis_positions(rig)
    for _ in range(tries):
        reply = rig.inbox.submit(Resume()).result(timeout=CAP_S)
        assert reply["ok"] is False, reply
        assert rig.loop.modes.mode == "hold"
    time.sleep(0.2)
    after = _axis_positions(rig)
    moved = {n: abs(after[n] - before[n]) for n in before}
    assert max(moved.values()) == 0.0, moved
    assert not any(e.new_mode == "running" for e in rig.capture.events if e.t > first.t)


@pytest.mark.parametrize(
    ("stage", "knob"),
    [
        ("upper", "no_reply"),  # DS102 (b's arm)
        ("lift", "garble"),  # Corvus
        ("tilt", "truncate"),  # DS102 goniometers
        ("yaw", "reject"),  # SHOT: refuses commands, polls still answered
        ("lift", "reject"),  # Corvus: the same
        ("upper", "reject"),  # DS102 answers '?' to its polls
        ("yaw", "disconnected"),
    ],
)
def test_resume_is_refused_while_a_device_fault_persists(rig: Rig, stage: str, knob: str) -> None:
    rig.start_moving()
    setattr(rig.sim.emulators[stage].faults, knob, True)
    assert_resumes_refused(rig, f"device fault on {stage}")


def test_resume_is_refused_while_replies_come_after_the_timeout(rig: Rig) -> None:
    rig.start_moving()
    rig.sim.emulators["tilt"].faults.latency = 0.9  # the drivers' reply timeout is 0.5 s
    assert_resumes_refused(rig, "device fault on tilt")


def test_resume_is_refused_while_an_axis_stays_stuck(rig: Rig) -> None:
    rig.start_moving()
    rig.sim.axes["by"].stuck = True
    assert_resumes_refused(rig, "does not follow its commands")


def test_resume_is_refused_while_a_limit_switch_stays_pressed(rig: Rig) -> None:
    rig.start_moving()
    bz = rig.sim.axes["bz"]
    bz.limits = dataclasses.replace(bz.limits, hard_min=bz.position - 30e-6)
    assert_resumes_refused(rig, "axis bz hit its min limit switch")


def test_a_refused_resume_then_a_goal_after_jogging_off_the_switch_stays_in_hold(rig: Rig) -> None:
    rig.start_moving()
    bz = rig.sim.axes["bz"]
    original = bz.limits
    bz.limits = dataclasses.replace(original, hard_min=bz.position - 30e-6)
    first = assert_safe_hold(rig, "axis bz hit its min limit switch")
    assert rig.command(Resume())["ok"] is False  # refused while the switch is pressed
    bz.limits = original
    rig.sim.controllers["upper"].move_by({"bz": 60e-6})  # jog off the switch
    rig.wait("off the switch", lambda s: s.cycle > first.cycle + 50 and not bz.moving)
    reply = rig.command(SetGoal(GOAL))
    assert reply["ok"] and reply["mode"] == "hold"
    at_goal = _axis_positions(rig)
    time.sleep(1.0)
    assert rig.loop.modes.mode == "hold"
    assert _axis_positions(rig) == at_goal  # nothing moved
    resume_when_clear(rig)  # only a granted resume restarts motion
    moves_on(rig)


# --- measurement faults (transient: the rig resumes by itself once healthy) ----------------


def test_fault_camera_frame_timeout(rig: Rig) -> None:
    rig.start_moving()
    rig.sim.cameras["j"].stopped = True
    assert_safe_hold(rig, "stale frame from camera j")
    rig.sim.cameras["j"].stopped = False
    rig.wait("automatic resume", lambda s: s.mode == "running")
    assert rig.capture.events[-1].reason.startswith("recovered")
    moves_on(rig)


def test_fault_frozen_frame(rig: Rig) -> None:
    rig.start_moving()
    rig.sim.cameras["i"].frozen = True
    assert_safe_hold(rig, "frozen frame from camera i")
    rig.sim.cameras["i"].frozen = False
    moves_on(rig)


def test_fault_dropped_frames_are_tolerated_and_counted(rig: Rig) -> None:
    """One frame in three lost: counted, and the rig goes on. That no cycle holds for it is a
    claim about a loop that keeps its period and cameras that deliver on time (the newest frame
    is then never older than 2 periods): on a machine that cannot give it those, a hold among
    late cycles or late frames skips that part, saying so (tests/reliability/
    test_camera_recovery.py tests the claim itself, against baselines of the same run)."""
    rig.start_moving()
    cam = rig.sim.cameras["i"]
    overruns, first = rig.loop.stats.overruns, len(rig.capture.snapshots)
    cam.drop_every = 3
    time.sleep(1.0)
    assert cam.dropped_frames > 10
    window = rig.capture.snapshots[first:]
    late_cycles = rig.loop.stats.overruns - overruns
    held = [s for s in window[-40:] if s.mode != "running"]
    moves_on(rig)
    if held and (late_cycles or frames_late(window, "j")):
        pytest.skip(
            f"machine too busy to test 'never holds': {len(held)} of the last 40 cycles held "
            f"({sorted({f for s in held for f in s.faults})[:2]}), with {late_cycles} late cycles and "
            f"{reused_frames(window, 'j')} of {len(window)} cycles reusing camera j's frame"
        )
    assert not held, [s.faults for s in held]


def test_fault_pose_jump(rig: Rig) -> None:
    rig.start_moving()
    rig.sim.vision.knobs.jump = (400e-6, 0.0, 0.0)
    assert_safe_hold(rig, "pose jump of body b")
    moves_on(rig)


def test_fault_rejected_measurement(rig: Rig) -> None:
    rig.start_moving()
    rig.sim.vision.knobs.reject = "b: edge-fit residual 0.9 px in camera i"
    assert_safe_hold(rig, "rejected measurement: b: edge-fit residual")
    rig.sim.vision.knobs.reject = None
    moves_on(rig)


def test_fault_body_leaves_the_view(rig: Rig) -> None:
    rig.start_moving(OUT_OF_VIEW_GOAL)
    assert_safe_hold(rig, "body b not measured")
    time.sleep(1.0)
    assert rig.loop.modes.mode == "hold"  # b stays out of view: the rig stays in hold

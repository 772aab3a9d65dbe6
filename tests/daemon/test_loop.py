"""The loop with fakes on a fake clock: start-up, goals, hazards -> hold within one cycle,
e-stop, limits, faults, timing accounting, the thread."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from daemon.runtime.loop import next_deadline
from daemon.runtime.snapshot import EStop, Resume, SetGoal, Status, Stop
from tests.daemon.test_loop_fakes import make_harness

GOAL = (0.0, 1e-3, 2.5e-3)


def running_harness(**settings):
    h = make_harness(**settings)
    h.tick(3)
    assert h.command(SetGoal(GOAL))["ok"]
    h.tick(5)
    assert h.loop.modes.mode == "running"
    return h


def test_nothing_moves_until_a_goal_is_given() -> None:
    h = make_harness()
    snap = h.tick(50)
    assert snap.mode == "idle"
    assert "velocity" not in h.stage.calls
    assert all(v == 0.0 for v in h.stage.position.values())
    assert snap.u == (0.0,) * 5
    assert snap.min_distance_m == pytest.approx(3e-3 - 985e-6)


def test_goal_runs_the_rig_to_the_goal() -> None:
    h = make_harness()
    h.tick(2)
    reply = h.command(SetGoal(GOAL))
    assert reply["ok"] and reply["mode"] == "running"
    assert [(e.old_mode, e.new_mode) for e in h.sink.events] == [("idle", "running")]
    h.tick(250)
    assert h.vision.b_position() == pytest.approx(GOAL, abs=1e-6)
    assert h.loop.modes.mode == "running"
    assert h.sink.snapshots[-1].goal.position_m == GOAL


def test_a_goal_the_controller_refuses_leaves_the_rig_idle() -> None:
    h = make_harness()
    h.tick(2)
    reply = h.command(SetGoal((0.0, 0.0, 1e-3)))
    assert reply == {"ok": False, "error": "GoalTooCloseError: goal inside a's margin"}
    assert h.loop.modes.mode == "idle" and h.loop.goal is None


def test_a_goal_where_the_cameras_could_not_measure_b_is_refused() -> None:
    # There the rig would hold, blind, with no way back (the vision says where that is).
    h = make_harness()
    h.tick(2)
    h.vision.cannot_measure = lambda body, end, axis: (
        f"body {body} would leave camera cam0's field there" if end[2] > 2.8e-3 else None
    )
    reply = h.command(SetGoal((0.0, 1e-3, 2.9e-3)))
    assert reply == {
        "ok": False,
        "error": "GoalOutOfViewError: goal refused: body b would leave camera cam0's field there",
    }
    assert h.loop.goal is None and h.loop.modes.mode == "idle"
    assert h.command(SetGoal(GOAL))["ok"]


def test_goal_before_any_measurement_is_refused() -> None:
    h = make_harness()
    h.cameras["cam0"].dead = True
    reply = h.command(SetGoal(GOAL))
    assert reply["ok"] is False and "not measured" in reply["error"]


def test_measured_period_goes_to_the_controller() -> None:
    h = running_harness()
    h.tick(3, dt=0.015)
    assert h.control.steps[-1] == pytest.approx(0.015)
    assert h.sink.snapshots[-1].loop.period_s == pytest.approx(0.015)


def assert_held_at_once(h, needle: str) -> None:
    snap = h.tick()
    assert snap.mode == "hold", snap.faults
    assert h.stage.calls[-1] == "stop"
    assert all(v == 0.0 for v in h.stage.velocity.values())
    last = h.sink.events[-1]
    assert (last.old_mode, last.new_mode) == ("running", "hold")
    assert needle in last.reason
    assert snap.u == (0.0,) * 5


def test_stale_frame_holds_and_recovers_by_itself() -> None:
    h = running_harness(auto_resume_s=0.2)
    h.cameras["cam1"].stale = True
    h.tick(3)  # up to three periods old (the default stale limit) is still fresh
    assert h.loop.modes.mode == "running"
    assert_held_at_once(h, "stale frame from camera cam1")
    h.cameras["cam1"].stale = False
    h.tick(9)
    assert h.loop.modes.mode == "hold"  # not yet healthy for 0.2 s
    h.tick(2)
    assert h.loop.modes.mode == "running"
    assert h.sink.events[-1].reason.startswith("recovered")


def test_a_hold_gets_an_event_when_a_hazard_joins_not_when_its_figures_change() -> None:
    h = running_harness()
    h.cameras["cam1"].stale = True
    h.tick(3)
    assert_held_at_once(h, "stale frame from camera cam1")
    n = len(h.sink.events)
    h.tick(5)  # the frame ages every cycle: the same hazard, no new event
    assert len(h.sink.events) == n
    h.cameras["cam0"].stale = True  # a second camera (same kind of hazard) is news
    h.tick(4)
    assert len(h.sink.events) == n + 1
    last = h.sink.events[-1]
    assert (last.old_mode, last.new_mode) == ("hold", "hold")
    assert "camera cam0" in last.reason and "camera cam1" in last.reason


def test_frozen_frame_holds() -> None:
    h = running_harness()
    h.cameras["cam0"].frozen = True
    h.tick(3)
    assert_held_at_once(h, "frozen frame from camera cam0")


class PixelFrame:
    """A frame with pixels: a new id every cycle, noisy images unless the sensor is stuck."""

    def __init__(self, frame_id: int, t: float, image: np.ndarray) -> None:
        self.frame_id, self.device_timestamp_ns, self.host_timestamp = frame_id, frame_id * 20_000_000, t
        self.image = image


def test_identical_pixels_under_new_frame_ids_are_a_frozen_frame() -> None:
    """A stuck readout re-sends the last image with fresh ids and timestamps: the ids alone
    cannot show it, the pixels do (two exposures of a noisy sensor are never bit-identical)."""
    h = running_harness()
    rng = np.random.default_rng(0)
    cam = h.cameras["cam0"]
    state = {"id": 1000, "stuck": None}

    def latest() -> PixelFrame:
        state["id"] += 1
        image = state["stuck"] if state["stuck"] is not None else rng.integers(0, 255, (60, 80), np.uint8)
        return PixelFrame(state["id"], h.clock.t, image)

    cam.latest = latest  # type: ignore[method-assign]
    h.tick(5)
    assert h.loop.modes.mode == "running"  # fresh noisy frames: healthy
    state["stuck"] = rng.integers(0, 255, (60, 80), np.uint8)
    h.tick(4)  # the same pixels for up to three periods (the stale limit): not yet frozen
    assert h.loop.modes.mode == "running"
    assert_held_at_once(h, "frozen frame from camera cam0 (identical pixels")


def test_missing_frame_holds() -> None:
    h = running_harness()
    h.cameras["cam0"].dead = True
    assert_held_at_once(h, "no frame from camera cam0")


def test_rejected_measurement_holds() -> None:
    h = running_harness()
    h.vision.reject = "body b out of focus in cam1"
    assert_held_at_once(h, "rejected measurement: body b out of focus in cam1")


def test_stale_pose_holds() -> None:
    h = running_harness()
    h.vision.lag = 0.07  # older than three periods
    assert_held_at_once(h, "stale pose")


def test_pose_jump_holds() -> None:
    h = running_harness()
    h.vision.jump = [400e-6, 0.0, 0.0]
    assert_held_at_once(h, "pose jump of body b: 40")


def test_body_out_of_view_holds() -> None:
    h = running_harness()
    h.vision.hide = "b"
    assert_held_at_once(h, "body b not measured")


def test_vision_exception_holds() -> None:
    h = running_harness()
    h.vision.raise_error = True
    assert_held_at_once(h, "vision failed: RuntimeError: edge fit diverged")


def test_device_fault_latches_until_resume() -> None:
    h = running_harness(auto_resume_s=0.1)
    h.stage.fault = TimeoutError("suruga-ds102 /dev/pts/3: no reply to 'SB1?'")
    assert_held_at_once(h, "device fault on upper: suruga-ds102 /dev/pts/3: no reply")
    refused = h.command(Resume())
    assert refused["ok"] is False and "cannot resume: device fault" in refused["error"]
    h.stage.fault = None
    h.tick(20)
    assert h.loop.modes.mode == "hold"  # latched: no automatic restart after a device fault
    assert h.command(Resume()) == {"ok": True, "mode": "running"}


def test_limit_switch_latches() -> None:
    h = running_harness()
    h.stage.at_limit["bz"] = "max"
    assert_held_at_once(h, "axis bz hit its max limit switch")


def test_stale_stage_state_holds() -> None:
    h = running_harness()
    h.stage.frozen_state = True
    h.tick(25)  # 0.5 s: still within stale_after_s
    assert h.loop.modes.mode == "running"
    h.tick()
    assert h.loop.modes.mode == "hold"
    assert "stale state of axis bx on upper" in h.sink.events[-1].reason


def test_separation_below_hard_minimum_latches() -> None:
    h = make_harness(b_start=(0.0, 0.0, 985e-6 + 100e-6), hard_min_separation_m=50e-6)
    h.tick(2)
    h.control.margin = 0.0
    assert h.command(SetGoal((0.0, 0.0, 985e-6)))["ok"]  # a goal that drives into a
    for _ in range(100):
        snap = h.tick()
        if snap.mode != "running":
            break
    assert snap.mode == "hold"
    assert "below the hard minimum 50.0 um" in h.sink.events[-1].reason
    assert snap.min_distance_m >= 50e-6 - 1e-3 * 0.02  # stopped within one cycle's travel
    assert h.command(Resume())["ok"] is False


def test_estop_stops_at_once_and_needs_resume() -> None:
    h = running_harness()
    assert h.command(EStop()) == {"ok": True, "mode": "estop"}
    assert "estop" in h.stage.calls and all(v == 0.0 for v in h.stage.velocity.values())
    assert h.command(SetGoal(GOAL))["ok"] is False
    h.tick(50)
    assert h.loop.modes.mode == "estop"
    assert "velocity" not in h.stage.calls[h.stage.calls.index("estop") :]
    assert h.command(Resume()) == {"ok": True, "mode": "running"}


def test_stop_holds_until_resume() -> None:
    h = running_harness()
    assert h.command(Stop()) == {"ok": True, "mode": "hold"}
    h.tick(50)
    assert h.loop.modes.mode == "hold"
    assert h.command(Resume())["mode"] == "running"


def test_status_reports_mode_goal_and_loop() -> None:
    h = running_harness()
    reply = h.command(Status())
    assert reply["ok"] and reply["mode"] == "running"
    assert reply["goal"]["position_m"] == list(GOAL)
    assert reply["loop"]["cycles"] >= 9


def test_control_exception_faults_and_stops() -> None:
    h = running_harness()
    h.control.fail = True
    snap = h.tick()
    assert snap.mode == "fault"
    assert h.stage.calls[-1] == "stop"
    assert "control step failed: ZeroDivisionError" in h.sink.events[-1].reason
    h.control.fail = False
    assert h.command(Resume())["mode"] == "running"


def test_velocity_limit_clips_and_reports() -> None:
    h = make_harness()
    h.tick(2)
    assert h.command(SetGoal((0.0, 5e-3, 3e-3)))["ok"]  # 5 mm away at gain 2: 10 mm/s wanted
    snap = h.tick()
    assert snap.axes["by"].velocity_command == pytest.approx(1e-3)
    assert snap.axes["by"].limited
    assert max(abs(v) for v in h.stage.velocity.values()) <= 1e-3


def test_soft_limit_is_never_crossed() -> None:
    h = make_harness()
    h.tick(2)
    assert h.command(SetGoal((0.0, 20e-3, 3e-3)))["ok"]  # beyond by's soft max of 10 mm
    for _ in range(1500):
        h.tick()
        assert h.stage.position["by"] <= 10e-3 + 1e-12
    assert h.stage.position["by"] == pytest.approx(10e-3, abs=2e-6)
    assert h.sink.snapshots[-1].axes["by"].limited


@given(
    st.floats(0.001, 0.1),
    st.floats(0.0, 10.0),
    st.floats(0.0, 1.0),
)
def test_next_deadline_skips_whole_missed_periods(period: float, deadline: float, late: float) -> None:
    now = deadline + late
    new, missed = next_deadline(deadline, now, period)
    assert new > now - 1e-9 or math.isclose(new, now)
    assert new - period <= now + 1e-9
    assert math.isclose((new - deadline) / period, missed + 1, rel_tol=0, abs_tol=1e-6)
    assert missed == (0 if now <= deadline + period else missed)


def test_thread_runs_cycles_and_stops_the_stages() -> None:
    h = make_harness(realtime_priority=40)
    h.loop.clock = __import__("time").monotonic
    h.clock.t = h.loop.clock()
    for cam in h.cameras.values():
        cam.clock = h.clock
    # Camera host timestamps follow the fake clock: keep it equal to the real one.
    h.loop.clock = _Tied(h.clock)
    h.loop.run_for(0.3)
    assert h.loop.stats.cycles >= 2
    assert h.stage.calls[-1] == "stop"
    assert h.inbox.submit(Status()).result(timeout=0)["error"] == "daemon is stopping"
    assert h.loop.realtime.startswith(("SCHED_FIFO", "normal priority"))


class _Tied:
    """Real monotonic time, mirrored into the fake clock the fakes read."""

    def __init__(self, fake) -> None:
        import time

        self.fake = fake
        self.time = time

    def __call__(self) -> float:
        self.fake.t = self.time.monotonic()
        return self.fake.t


def test_stuck_axis_latches() -> None:
    h = running_harness()
    h.command(SetGoal((0.0, 5e-3, 3e-3)))  # far: full speed on by
    h.stage.velocity_ignored = True
    h.stage.velocity = dict.fromkeys(h.stage.velocity, 0.0)
    for _ in range(60):
        if h.tick().mode == "hold":
            break
    assert h.loop.modes.mode == "hold"
    assert "axis by does not follow its commands" in h.sink.events[-1].reason


def test_a_refused_command_holds_with_the_device_message() -> None:
    from drivers.errors import LimitError

    h = running_harness()

    def refuse(velocities) -> None:
        raise LimitError("suruga-ds102 /dev/pts/3", "axis by: velocity beyond the soft limit")

    h.stage.command_velocity = refuse
    snap = h.tick()
    assert snap.mode == "hold"
    assert "device refused the command: suruga-ds102 /dev/pts/3: axis by" in h.sink.events[-1].reason
    assert h.command(Resume())["mode"] == "running"  # a refusal is acknowledged by the resume


@pytest.mark.parametrize("idle_cycles", range(18, 28))
def test_following_check_gives_a_starting_axis_a_full_window(idle_cycles: int) -> None:
    h = make_harness()
    h.tick(idle_cycles)  # idle: the following windows run with nothing commanded
    h.stage.velocity_ignored = True  # the controller takes 0.06 s to start moving
    assert h.command(SetGoal((0.0, 5e-3, 3e-3)))["ok"]
    h.tick(2)
    h.stage.velocity_ignored = False
    h.stage.velocity.update(h.stage.commanded)
    for _ in range(50):
        assert h.tick().mode == "running", h.sink.events[-1].reason


# --- resume: granted only on fresh, healthy evidence; a refusal changes nothing ----------


def test_a_refused_resume_then_a_goal_stays_in_hold() -> None:
    # The probe's sequence: resume while a limit switch is pressed (refused), jog off the
    # switch, then a plain goal. Only a granted resume may restart motion.
    h = running_harness()
    h.stage.at_limit["bz"] = "max"
    assert_held_at_once(h, "axis bz hit its max limit switch")
    refused = h.command(Resume())
    assert refused["ok"] is False and "bz is at its max limit switch" in refused["error"]
    h.stage.at_limit["bz"] = None  # jogged off the switch
    h.tick(30)
    calls = len(h.stage.calls)
    reply = h.command(SetGoal(GOAL))
    assert reply["ok"] and reply["mode"] == "hold"
    h.tick(50)
    assert h.loop.modes.mode == "hold"
    assert "velocity" not in h.stage.calls[calls:]
    assert h.command(Resume()) == {"ok": True, "mode": "running"}


def test_a_persistent_device_fault_refuses_every_resume_and_nothing_moves() -> None:
    h = running_harness()
    h.stage.fault = TimeoutError("sigma-shot /dev/pts/4: NG")
    assert_held_at_once(h, "device fault on upper")
    calls = len(h.stage.calls)
    for _ in range(5):
        reply = h.command(Resume())
        assert reply["ok"] is False and "device fault on upper persists" in reply["error"]
        h.tick(5)
    assert h.loop.modes.mode == "hold"
    assert "velocity" not in h.stage.calls[calls:]
    assert all(v == 0.0 for v in h.stage.velocity.values())


def test_a_resume_waits_for_a_probe_newer_than_the_request() -> None:
    # An idle controller that refuses commands shows it only to a probe: the old fault is
    # acknowledged only once a probe sent after the request was acknowledged.
    h = running_harness()
    h.stage.probes_commands = True
    h.stage.refuse_probe = True
    h.stage.fault = RuntimeError("micos-corvus /dev/pts/5: command refused")
    assert_held_at_once(h, "device fault on upper")
    h.stage.fault = None  # the latched fault is gone from the state, the refusal is not
    refused = h.command(Resume())
    assert refused["ok"] is False and "persists" in refused["error"]
    assert h.stage.cleared == []  # a refused resume clears nothing
    h.stage.refuse_probe = False
    h.tick(2)
    assert h.command(Resume()) == {"ok": True, "mode": "running"}
    assert h.stage.probe_requests == 2


def test_a_resume_needs_fresh_readings_and_clears_only_faults_older_than_the_request() -> None:
    h = running_harness(auto_resume_s=0.1)
    h.stage.fault = RuntimeError("suruga-ds102 /dev/pts/3: ?")
    assert_held_at_once(h, "device fault on upper")
    h.stage.fault = None
    h.stage.frozen_state = True  # readings stop coming: nothing proves the controller healthy
    refused = h.command(Resume())
    assert refused["ok"] is False and "no fresh healthy readings within 1.5 s" in refused["error"]
    assert h.stage.cleared == []
    h.stage.frozen_state = False
    h.tick(30)
    submitted = h.clock.t
    assert h.command(Resume()) == {"ok": True, "mode": "running"}
    assert h.clock.t - submitted >= 0.1  # the confirmation window
    (before,) = h.stage.cleared
    assert before is not None and submitted < before <= submitted + 0.02


def test_a_stuck_axis_must_be_seen_to_move_before_a_resume() -> None:
    h = make_harness()
    h.tick(2)
    assert h.command(SetGoal((0.0, 5e-3, 3e-3)))["ok"]
    h.stage.velocity_ignored = True
    h.stage.velocity = dict.fromkeys(h.stage.velocity, 0.0)
    for _ in range(60):
        if h.tick().mode == "hold":
            break
    assert "axis by does not follow its commands" in h.sink.events[-1].reason
    h.stage.velocity_ignored = False
    for _ in range(3):
        refused = h.command(Resume())
        assert refused["ok"] is False and "axis by was found stuck" in refused["error"]
    h.stage.position["by"] += 20e-6  # the operator frees it and jogs it
    h.tick(3)
    assert h.command(Resume()) == {"ok": True, "mode": "running"}


def test_an_estop_cancels_a_resume_being_confirmed() -> None:
    h = running_harness()
    h.stage.fault = RuntimeError("suruga-ds102 /dev/pts/3: ?")
    assert_held_at_once(h, "device fault on upper")
    h.stage.fault = None
    h.tick(5)
    pending = h.inbox.submit(Resume())
    h.tick()
    assert not pending.done()
    assert h.command(EStop()) == {"ok": True, "mode": "estop"}
    assert pending.result(timeout=0) == {"ok": False, "error": "resume cancelled by an e-stop"}
    assert h.loop.modes.mode == "estop"

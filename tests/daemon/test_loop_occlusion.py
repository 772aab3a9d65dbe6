"""Bodies hidden in some views (the mating part in front of them): the loop carries them on
their arm's stage travel while the views that still see them agree, and holds otherwise."""

from __future__ import annotations

import numpy as np
import pytest

from daemon.runtime.occlusion import MAX_ODOMETRY_SLACK_M
from daemon.runtime.snapshot import SetGoal
from tests.daemon.test_loop import GOAL, assert_held_at_once, running_harness
from tests.daemon.test_loop_fakes import make_harness


def test_a_still_body_hidden_in_a_view_is_carried_and_the_rig_keeps_running() -> None:
    h = running_harness(occlusion=True)
    h.vision.occlude = {"a"}
    for _ in range(100):
        snap = h.tick()
        assert snap.mode == "running", snap.faults
        assert snap.faults == ()
        assert snap.bodies["a"].base_m == pytest.approx((0.0, 0.0, 0.0), abs=1e-12)
    assert h.loop.occlusion is not None and h.loop.occlusion.carried_cycles == 100


def test_telemetry_and_the_scene_say_which_body_is_carried_and_when_it_is_measured_again() -> None:
    from daemon.recording.foxglove import CARRIED_ALPHA, scene_update

    h = running_harness(occlusion=True)
    snap = h.tick()
    assert {n: p["carried"] for n, p in snap.to_json_dict()["bodies"].items()} == {"a": False, "b": False}
    h.vision.occlude = {"a"}
    snap = h.tick()
    assert {n: p["carried"] for n, p in snap.to_json_dict()["bodies"].items()} == {"a": True, "b": False}
    entities = {e["id"]: e for e in scene_update(snap)["entities"]}
    assert {"key": "carried", "value": "true"} in entities["body/a"]["metadata"]
    assert entities["body/a"]["cylinders"][0]["color"]["a"] == CARRIED_ALPHA
    assert {"key": "carried", "value": "false"} in entities["body/b"]["metadata"]
    assert entities["body/b"]["cylinders"][0]["color"]["a"] != CARRIED_ALPHA
    h.vision.occlude = set()
    snap = h.tick()
    assert not any(p["carried"] for p in snap.to_json_dict()["bodies"].values())


def test_a_moving_body_hidden_in_a_view_follows_its_stages_to_the_goal() -> None:
    h = running_harness(occlusion=True)
    h.vision.occlude = {"b"}
    for _ in range(250):
        snap = h.tick()
        assert snap.mode == "running", snap.faults
        assert np.allclose(snap.bodies["b"].base_m, h.vision.b_position(), atol=1e-9)
    assert h.vision.b_position() == pytest.approx(GOAL, abs=1e-6)  # the servo got there on it
    h.vision.occlude = set()
    assert h.tick().mode == "running"


def test_a_moving_hidden_body_is_carried_at_the_frames_time_not_the_readings() -> None:
    # Polled controllers report positions tens of ms old; the moving b, carried on those raw
    # readings, would be that many um behind where camera cam0 sees it. The loop takes the
    # stages at the frames' time (readings plus the travel commanded since).
    h = running_harness(occlusion=True)
    h.stage.read_lag = 0.06
    h.tick(5)
    h.vision.occlude = {"b"}
    fastest = 0.0
    for _ in range(60):
        snap = h.tick()
        assert snap.mode == "running", snap.faults
        assert np.allclose(snap.bodies["b"].base_m, h.vision.b_position(), atol=1e-6)
        fastest = max(fastest, *(abs(v) for v in h.stage.velocity.values()))
    assert fastest > 0.5e-3  # m/s: 30 um of travel per reading lag


def test_a_hidden_body_that_moved_on_its_own_holds_at_once() -> None:
    h = running_harness(occlusion=True)
    h.vision.occlude = {"a"}
    h.tick(10)
    h.vision.slip = np.array([0.0, 0.0, 20e-6])  # a slipped in its holder: no stage moved
    assert_held_at_once(h, "body a: occluded: lost in 1 of 2 views; not where its stages put it: camera cam0")


def _speed(h) -> float:
    return float(np.linalg.norm([h.stage.velocity.get(n, 0.0) for n in ("bx", "by", "bz")]))


def test_a_moving_hidden_body_may_be_off_by_its_stages_odometry_and_is_put_where_the_views_see_it() -> None:
    # Between two readings the stages' position is extrapolated (an increment servo moves in
    # bursts), so a moving arm's estimate may be off by its travel over ODOMETRY_HORIZON_S:
    # the views' limit widens by that much, and the pose is the one the views measure.
    h = running_harness(occlusion=True)
    h.tick(10)
    assert _speed(h) > 0.3e-3  # m/s: 15 um per horizon
    h.vision.occlude = {"b"}
    h.vision.slip = np.array([6e-6, 0.0, -4e-6])  # what the views see, beyond the stages' travel
    for _ in range(10):
        snap = h.tick()
        assert snap.mode == "running", snap.faults
        assert np.allclose(snap.bodies["b"].base_m, h.vision.b_position() + h.vision.slip, atol=1e-9)
    assert _speed(h) > 0.3e-3


def test_a_moving_hidden_body_further_off_than_its_odometry_allows_holds_at_once() -> None:
    h = running_harness(occlusion=True)
    h.tick(10)
    h.vision.occlude = {"b"}
    h.tick()
    assert _speed(h) > 0.3e-3
    h.vision.slip = np.array([0.0, 0.0, MAX_ODOMETRY_SLACK_M + 5e-6])  # knocked while moving
    assert_held_at_once(h, "body b: occluded: lost in 1 of 2 views; not where its stages put it: camera cam0")


def test_a_hidden_body_at_rest_gets_no_odometry_slack() -> None:
    h = running_harness(occlusion=True)
    h.vision.occlude = {"a"}  # a's arm does not move
    h.tick(10)
    h.vision.slip = np.array([3e-6, 0.0, 0.0])  # well within a moving arm's slack
    assert_held_at_once(h, "body a: occluded: lost in 1 of 2 views; not where its stages put it: camera cam0")


def test_a_body_hidden_before_its_first_full_measurement_is_not_carried() -> None:
    h = make_harness(occlusion=True)
    h.vision.occlude = {"a"}
    snap = h.tick()
    assert "a" not in snap.bodies
    assert any("body a: occluded" in f and "no full measurement" in f for f in snap.faults)
    reply = h.command(SetGoal(GOAL))  # accepted, but the rig holds: it knows nothing of a
    assert reply["ok"] and reply["mode"] == "hold"
    assert h.tick().mode == "hold" and "velocity" not in h.stage.calls


def test_without_a_bridge_a_hidden_body_is_a_rejected_measurement() -> None:
    h = running_harness()
    h.vision.occlude = {"a"}
    assert_held_at_once(h, "rejected measurement: body a: occluded: lost in 1 of 2 views")

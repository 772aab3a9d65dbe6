"""The pose checks on their own: bodies and times in, verdicts out (no clock, no vision, no loop).
Limits and times are exact in binary (1/16 s, 2^-12 m), so the edges of the limits are exact."""

from __future__ import annotations

import math

from daemon.geometry.types import Body, Cylinder
from daemon.runtime.modes import Hazard
from daemon.runtime.pose_checks import PoseChecks, PoseVerdict

STALE = 0.0625  # s
JUMP = 2.0**-12  # m (~244 um)
T0 = 100.0  # s, loop clock


def body(name: str, x: float, y: float = 0.0) -> Body:
    return Body(name, (Cylinder([x, y, 0.0], [0.0, 0.0, 1.0], math.inf, 1e-3),))


def bodies(**x: float) -> dict[str, Body]:
    return {name: body(name, v) for name, v in x.items()}


def test_fresh_poses_of_the_same_bodies_that_stay_put_are_fine() -> None:
    checks = PoseChecks(STALE, JUMP)
    for i in range(5):
        verdict = checks.check(bodies(a=0.0, b=1e-3), T0 + i * 0.02, T0 + i * 0.02)
        assert verdict == PoseVerdict() and verdict.ok and verdict.hazards == ()


def test_a_measurement_as_old_as_the_limit_is_fresh_and_older_is_stale() -> None:
    checks = PoseChecks(STALE, JUMP)
    assert checks.check(bodies(b=0.0), T0, T0 + STALE).ok
    verdict = checks.check(bodies(b=0.0), T0, T0 + 2 * STALE)
    assert verdict.stale == Hazard("stale_pose", "stale pose (125 ms old)")
    assert verdict.hazards == (verdict.stale,) and not verdict.stale.latched


def test_a_body_seen_before_and_missing_now_is_lost_until_it_is_back() -> None:
    checks = PoseChecks(STALE, JUMP)
    assert checks.check(bodies(a=0.0, b=1e-3), T0, T0).ok
    lost = Hazard("body_lost", "body a not measured (out of view or occluded)")
    for _ in range(3):  # a body once seen stays expected
        assert checks.check(bodies(b=1e-3), T0, T0).hazards == (lost,)
    assert checks.check(bodies(a=0.0, b=1e-3), T0, T0).ok


def test_a_body_never_seen_is_not_lost_and_a_new_one_is_no_jump() -> None:
    checks = PoseChecks(STALE, JUMP)
    assert checks.check({}, T0, T0).ok
    assert checks.check(bodies(b=1e-3), T0, T0).ok
    assert checks.check(bodies(a=5e-3, b=1e-3), T0, T0).ok


def test_lost_bodies_come_in_the_order_first_seen() -> None:
    checks = PoseChecks(STALE, JUMP)
    checks.check(bodies(b=1e-3, a=0.0, c=2e-3), T0, T0)
    assert [h.message.split()[1] for h in checks.check({}, T0, T0).lost] == ["b", "a", "c"]


def test_a_move_of_the_limit_is_no_jump_and_beyond_it_is() -> None:
    checks = PoseChecks(STALE, JUMP)
    checks.check(bodies(b=0.0), T0, T0)
    assert checks.check(bodies(b=JUMP), T0, T0).ok
    verdict = checks.check(bodies(b=JUMP + 2 * JUMP), T0, T0)
    assert verdict.jumps == (Hazard("pose_jump", "pose jump of body b: 488 um in one cycle"),)
    assert checks.check(bodies(b=3 * JUMP), T0, T0).ok  # recovered: judged from the jumped pose


def test_a_jump_is_measured_in_3d_from_the_end_disk_centre() -> None:
    checks = PoseChecks(STALE, JUMP)
    checks.check({"b": body("b", 0.0)}, T0, T0)
    verdict = checks.check({"b": body("b", 0.6 * 2 * JUMP, 0.8 * 2 * JUMP)}, T0, T0)  # |d| = 2 JUMP
    assert [h.kind for h in verdict.jumps] == ["pose_jump"]


def test_a_jump_is_judged_against_the_last_measurement_across_cycles_without_one() -> None:
    checks = PoseChecks(STALE, JUMP)
    checks.check(bodies(a=0.0, b=0.0), T0, T0)
    checks.check(bodies(a=0.0), T0, T0)  # b lost: its last pose is kept
    verdict = checks.check(bodies(a=0.0, b=2 * JUMP), T0, T0)
    assert [h.message for h in verdict.hazards] == ["pose jump of body b: 488 um in one cycle"]


def test_every_hazard_in_the_loop_order() -> None:
    checks = PoseChecks(STALE, JUMP)
    checks.check(bodies(a=0.0, b=0.0, c=0.0), T0, T0)
    verdict = checks.check(bodies(c=1e-3, b=2e-3), T0, T0 + 1.0)
    assert [h.kind for h in verdict.hazards] == ["stale_pose", "body_lost", "pose_jump", "pose_jump"]
    assert [h.message for h in verdict.hazards] == [
        "stale pose (1000 ms old)",
        "body a not measured (out of view or occluded)",
        "pose jump of body c: 1000 um in one cycle",
        "pose jump of body b: 2000 um in one cycle",
    ]
    assert not verdict.ok

"""Where the bodies would be once a goal is reached (``PaperControl.goal_poses``), which the
loop checks against the cameras' fields before it accepts the goal."""

from __future__ import annotations

import numpy as np
import pytest

from daemon.control import angles_from_axis
from daemon.control.gains import paper_gains
from daemon.geometry.types import Body, Cylinder
from daemon.kinematics import RIG_AXES, default_rig
from daemon.ports import Goal
from daemon.runtime.control_adapter import PaperControl
from daemon.runtime.snapshot import SetGoal, Stop
from tests.daemon.test_loop import GOAL
from tests.daemon.test_loop_fakes import make_harness

RIG = default_rig()
HOME = dict.fromkeys(RIG_AXES, 0.0)
A, B = RIG.poses(HOME)
BODIES = {"a": A, "b": B}


def _control(posture: bool) -> PaperControl:
    return PaperControl(RIG, paper_gains(), controlled="b", control_posture=posture)


def test_without_posture_control_b_ends_at_the_goal_and_a_stays_put() -> None:
    goal = Goal((0.4e-3, -0.2e-3, 2.5e-3), (0.2, -0.1))  # the posture is ignored
    poses = _control(False).goal_poses(goal, BODIES, HOME)
    assert poses["b"].cylinders[0].base == pytest.approx(goal.position_m, abs=1e-15)
    assert poses["b"].cylinders[0].axis == pytest.approx(B.cylinders[0].axis, abs=0)
    assert poses["a"].cylinders[0].base == pytest.approx(A.cylinders[0].base, abs=1e-15)
    assert poses["a"].cylinders[0].axis == pytest.approx(A.cylinders[0].axis, abs=1e-15)


def test_a_posture_goal_turns_the_platform_so_b_has_that_posture_and_a_turns_with_it() -> None:
    start = {**HOME, "arx": 0.02, "ary": -0.01}
    a0, b0 = RIG.poses(start)
    goal = Goal((0.3e-3, 0.1e-3, 2.6e-3), (0.15, 0.05))
    poses = _control(True).goal_poses(goal, {"a": a0, "b": b0}, start)
    a_end, b_end = poses["a"].cylinders[0], poses["b"].cylinders[0]
    # Checked against the goal itself: there b's axis (fixed in the rig) has the goal's posture
    # in the platform frame, and b's end is where the goal put it in that frame.
    R0 = RIG.platform_rotation(start)
    goal_platform = R0.T @ (np.array(goal.position_m) - RIG.platform_origin(start))
    # The platform turn that maps a's start axis onto its end axis, about the pivot.
    a_start = a0.cylinders[0]
    mounted = RIG.body_a.cylinders[0].axis
    tilt = {**start}
    for _ in range(50):  # Newton on (arx, ary) for a's end axis: an independent solve
        at = RIG.platform_rotation(tilt) @ mounted
        jac = np.empty((3, 2))
        for k, name in enumerate(("arx", "ary")):
            bumped = {**tilt, name: tilt[name] + 1e-7}
            jac[:, k] = (RIG.platform_rotation(bumped) @ mounted - at) / 1e-7
        step, *_ = np.linalg.lstsq(jac, a_end.axis - at, rcond=None)
        tilt["arx"] += step[0]
        tilt["ary"] += step[1]
    R_end = RIG.platform_rotation(tilt)
    assert angles_from_axis(R_end.T @ b_end.axis) == pytest.approx(goal.posture_rad, abs=1e-9)
    assert R_end.T @ (b_end.base - RIG.platform_origin(tilt)) == pytest.approx(goal_platform, abs=1e-9)
    assert b_end.axis == pytest.approx(b0.cylinders[0].axis, abs=0)  # b cannot tilt
    # a rode the platform: same place in the platform frame, now turned.
    assert R_end.T @ (a_end.base - RIG.platform_origin(tilt)) == pytest.approx(
        R0.T @ (a_start.base - RIG.platform_origin(start)), abs=1e-9
    )
    assert np.linalg.norm(a_end.axis - a_start.axis) > 0.05  # it did turn (~0.15 rad)


def test_a_goal_that_would_take_a_out_of_the_cameras_field_is_refused() -> None:
    # A posture goal turns the platform, and with it a; the loop asks the vision about every
    # body where the goal would leave it, not only about b.
    h = make_harness()
    h.tick(2)
    h.vision.cannot_measure = lambda body, end, axis: (
        f"body {body} would leave camera cam1's field there" if end[2] < -0.5e-3 else None
    )
    assert h.command(SetGoal(GOAL, (0.2, 0.0)))["ok"]  # the fake control leaves a where it is
    assert h.command(Stop())["ok"]
    a = h.loop.last_measured_bodies["a"]
    lowered = tuple(Cylinder(c.base - [0.0, 0.0, 1e-3], c.axis, c.length, c.diameter) for c in a.cylinders)
    h.control.goal_poses = lambda goal, bodies, q: {**bodies, "a": Body("a", lowered)}
    reply = h.command(SetGoal(GOAL, (0.2, 0.0)))
    assert reply == {
        "ok": False,
        "error": "GoalOutOfViewError: goal refused: body a would leave camera cam1's field there",
    }
    assert h.loop.modes.mode != "running"  # stopped before, and not started by the refused goal


def test_a_body_at_the_fields_edge_already_may_be_turned_inwards_not_further_out() -> None:
    # a is measured where it is, though a little outside the strict field the check asks for;
    # a goal may leave it there or take it inwards, not further out.
    h = make_harness()
    h.tick(2)
    h.vision.field_margin_px = lambda body, end, axis: -5.0 + 1e4 * end[2]  # 1 px per 0.1 mm up
    h.vision.cannot_measure = lambda body, end, axis: (
        f"body {body} would leave camera cam1's field there"
        if h.vision.field_margin_px(body, end, axis) < 0
        else None
    )
    a = h.loop.last_measured_bodies["a"]
    assert h.vision.field_margin_px("a", a.cylinders[0].base, a.cylinders[0].axis) < 0  # at the edge

    def turned(dz: float) -> Body:
        return Body(
            "a", tuple(Cylinder(c.base + [0.0, 0.0, dz], c.axis, c.length, c.diameter) for c in a.cylinders)
        )

    h.control.goal_poses = lambda goal, bodies, q: {**bodies, "a": turned(0.2e-3)}
    assert h.command(SetGoal(GOAL, (0.2, 0.0)))["ok"]  # inwards
    assert h.command(Stop())["ok"]
    h.control.goal_poses = lambda goal, bodies, q: {**bodies, "a": turned(-0.2e-3)}
    reply = h.command(SetGoal(GOAL, (0.2, 0.0)))
    assert reply == {
        "ok": False,
        "error": "GoalOutOfViewError: goal refused: body a would leave camera cam1's field there",
    }

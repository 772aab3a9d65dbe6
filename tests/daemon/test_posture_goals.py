"""Posture goals are refused when they would be ignored or cannot be driven (issue 14 §3): with
posture control off a posture is never silently dropped, and with it on a posture outside the
angles' range or needing a goniometer beyond its soft limits is refused before anything moves."""

from __future__ import annotations

import math

import pytest

from daemon.control import angles_from_axis
from daemon.control.errors import PostureRefusedError
from daemon.control.gains import paper_gains
from daemon.kinematics import RIG_AXES, default_rig
from daemon.ports import Goal
from daemon.runtime.control_adapter import PaperControl

RIG = default_rig()
HOME = dict.fromkeys(RIG_AXES, 0.0)
A, B = RIG.poses(HOME)
BODIES = {"a": A, "b": B}
LIMIT = math.radians(10.0)  # the goniometers' soft limits in the default config
HERE = tuple(float(v) for v in B.cylinders[0].base)  # a goal where b is: clear of a
POSTURE = angles_from_axis(RIG.to_platform(B, HOME).cylinders[0].axis)  # b's posture now


def control(posture: bool) -> PaperControl:
    limits = {"arx": (-LIMIT, LIMIT), "ary": (-LIMIT, LIMIT)}
    return PaperControl(RIG, paper_gains(), "b", control_posture=posture, posture_limits=limits)


def goal(d_alpha: float = 0.0, d_beta: float = 0.0, absolute: tuple[float, float] | None = None) -> Goal:
    angles = absolute if absolute is not None else (POSTURE[0] + d_alpha, POSTURE[1] + d_beta)
    return Goal(HERE, tuple(float(a) for a in angles))


def test_a_posture_is_refused_when_posture_control_is_off() -> None:
    with pytest.raises(PostureRefusedError, match="posture control is off"):
        control(False).check_goal(goal(0.01), BODIES, HOME)
    control(False).check_goal(Goal(HERE), BODIES, HOME)  # a plain position goal is fine


def test_a_small_posture_change_is_accepted() -> None:
    control(True).check_goal(goal(math.radians(2.0), math.radians(-2.0)), BODIES, HOME)


@pytest.mark.parametrize("angles", [(math.radians(500.0), 0.0), (0.0, math.radians(500.0)), (2.0, 0.0)])
def test_angles_outside_their_range_are_refused(angles: tuple[float, float]) -> None:
    with pytest.raises(PostureRefusedError, match="outside the angles' range"):
        control(True).check_goal(goal(absolute=angles), BODIES, HOME)


@pytest.mark.parametrize(("d_alpha", "d_beta"), [(math.radians(25.0), 0.0), (0.0, math.radians(25.0))])
def test_a_posture_beyond_a_goniometer_soft_limit_is_refused(d_alpha: float, d_beta: float) -> None:
    with pytest.raises(PostureRefusedError, match=r"outside its soft limits -10\.\.10 deg"):
        control(True).check_goal(goal(d_alpha, d_beta), BODIES, HOME)

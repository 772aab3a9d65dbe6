"""Goals inside an obstacle or its margin are refused with a typed, readable error."""

from __future__ import annotations

import math

import numpy as np
import pytest

from daemon.control import GoalRejectedError, axis_from_angles, body_at_state, check_goal
from daemon.geometry.types import Body, Cylinder

D, L, R = 985e-6, 10e-3, 700e-6
A = Body("a", (Cylinder([0, 0, 0], [0, 0, -1], L, D),))
C = Body("c", (Cylinder([3e-3, 0, 0], [0, 0, -1], L, D),))
B = Body("b", (Cylinder([0, 0, 3e-3], [0, 0, 1], L, D), Cylinder([0, 0, 3e-3 + L], [0, 0, 1], 1e-3, 2 * D)))


def goal(x, y, z, alpha=0.0, beta=0.0) -> np.ndarray:
    return np.array([x, y, z, alpha, beta])


def test_goal_clear_of_every_margin_is_accepted() -> None:
    check_goal(goal(0, 0, 1e-3), B, [A, C], R)  # 1 mm above a's disk, 3 mm from c


def test_goal_inside_an_obstacle_is_refused_with_its_name() -> None:
    with pytest.raises(GoalRejectedError, match="inside 'a'") as exc:
        check_goal(goal(0, 0, -2e-3), B, [A, C], R)
    assert exc.value.obstacle == "a" and exc.value.clearance < 0 and exc.value.margin == R


def test_goal_within_the_margin_is_refused() -> None:
    # on the far side of c, 0.5 mm of clearance < r = 0.7 mm
    with pytest.raises(GoalRejectedError, match="within the repulsion margin of 'c'") as exc:
        check_goal(goal(3e-3 + D + 0.5e-3, 0, -1e-3), B, [A, C], R)
    assert exc.value.clearance == pytest.approx(0.5e-3, abs=1e-9)


def test_body_at_state_moves_every_cylinder_rigidly() -> None:
    moved = body_at_state(B, goal(1e-3, 2e-3, 3e-3, 0.2, -0.1))
    axis = axis_from_angles(np.array([0.2, -0.1]))
    first, second = moved.cylinders
    assert first.base == pytest.approx([1e-3, 2e-3, 3e-3])
    assert first.axis == pytest.approx(axis)
    assert second.base == pytest.approx(first.base + L * axis)  # the second stays on the axis
    assert second.diameter == 2 * D


def test_non_finite_goal_is_refused() -> None:
    with pytest.raises(ValueError, match="5 finite numbers"):
        check_goal(goal(0, 0, math.nan), B, [A], R)

"""The four parts of the control law, one at a time, with exact separations of parallel
cylinders (see helpers)."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from daemon.control import (
    ControlInputError,
    ControlMemory,
    StuckSettings,
    control_batch,
    control_step,
    paper_gains,
)
from tests.control.helpers import circle_obstacle, circle_obstacle_arrays, vertical_state
from tests.depth import examples

MM = 1e-3
R_A, R_B = 2 * MM, 2.5 * MM  # the paper's V-A diameters 4 and 5 mm
DT = 0.1


def test_attraction_is_pd_pulling_toward_goal_and_alone_in_free_space() -> None:
    gains = paper_gains()
    x = np.array([1e-3, -2e-3, 3e-3, 0.1, -0.2])
    goal = np.array([0.0, 0.0, 0.0, 0.05, 0.05])
    rate = np.array([1e-4, 0.0, -1e-4, 0.01, 0.0])
    out, _ = control_step(x, rate, goal, [], gains, None, DT)
    assert out.u_a == pytest.approx(-0.3 * (x - goal) - 0.002 * rate)
    assert np.all(out.u_r == 0) and np.all(out.u_s == 0) and np.all(out.u_d == 0)
    assert not (out.repulsion_active or out.stuck or out.contact)
    # integrating u as b's velocity converges on the goal
    mem = None
    for _ in range(600):
        out, mem = control_step(x, out.u, goal, [], gains, mem, DT)
        x = x + DT * out.u
    assert np.linalg.norm(x - goal) < 1e-6


def test_angle_error_is_wrapped() -> None:
    gains = paper_gains()
    x = np.array([0, 0, 0, 0.0, math.pi - 0.1])
    goal = np.array([0, 0, 0, 0.0, -math.pi + 0.1])
    out, _ = control_step(x, np.zeros(5), goal, [], gains, None, DT)
    assert out.u_a[4] == pytest.approx(0.3 * 0.2)  # the short way round, not -0.3*(2pi-0.2)


def test_repulsion_zero_outside_margin_spring_inside() -> None:
    gains = paper_gains(margin=0.5 * MM)
    far = vertical_state([R_A + R_B + 0.6 * MM, 0, 0])
    obstacle = circle_obstacle([0, 0, 0], R_A, far[:3], R_B)
    out, _ = control_step(far, np.zeros(5), far, [obstacle], gains, None, DT)
    assert np.all(out.u_r == 0) and not out.repulsion_active
    clearance = 0.3 * MM
    near = vertical_state([R_A + R_B + clearance, 0, 0])
    obstacle = circle_obstacle([0, 0, 0], R_A, near[:3], R_B)
    out, _ = control_step(near, np.zeros(5), near, [obstacle], gains, None, DT)
    assert out.repulsion_active
    # goal = state: no attraction, so the approach limit is idle and u_r is the spring alone
    assert out.u_r[:3] == pytest.approx([0.3 * (0.5 * MM - clearance), 0, 0])
    assert np.all(out.u_r[3:] == 0)


def test_repulsion_damps_the_rate_of_the_distance_vector() -> None:
    gains = paper_gains(margin=0.5 * MM)
    clearance = 0.45 * MM
    x = vertical_state([R_A + R_B + clearance, 0, 0])
    rate = np.array([1e-5, 2e-5, 0, 0, 0])  # slowly away and sideways: the limit stays idle
    out, _ = control_step(x, rate, x, [circle_obstacle([0, 0, 0], R_A, x[:3], R_B)], gains, None, DT)
    spring = 0.3 * (0.5 * MM - clearance)
    assert out.u_r[:3] == pytest.approx([spring - 0.02 * 1e-5, -0.02 * 2e-5, 0.0])


def test_repulsion_sums_over_obstacles() -> None:
    gains = paper_gains(margin=0.5 * MM)
    x = vertical_state([0.0, 0.0, 0.0])
    gap = 0.2 * MM
    left = circle_obstacle([-(R_A + R_B + gap), 0, 0], R_A, x[:3], R_B)
    right = circle_obstacle([0, R_A + R_B + 2 * gap, 0], R_A, x[:3], R_B)
    both, _ = control_step(x, np.zeros(5), x, [left, right], gains, None, DT)
    one, _ = control_step(x, np.zeros(5), x, [left], gains, None, DT)
    two, _ = control_step(x, np.zeros(5), x, [right], gains, None, DT)
    assert both.u_r == pytest.approx(one.u_r + two.u_r)
    assert both.u_r[:3] == pytest.approx([0.3 * 0.3 * MM, -0.3 * 0.1 * MM, 0])


@settings(max_examples=examples(80), deadline=None)
@given(
    st.floats(0.0, 0.5),  # clearance / margin
    st.floats(-math.pi, math.pi),  # direction of the goal
    st.floats(1.0, 40.0),  # goal distance in mm
)
def test_approach_limit_bounds_the_closing_speed(frac, heading, goal_mm) -> None:
    """Whatever the attraction, the closest points never close faster than
    kappa (s - delta), so a step of dt < 1/kappa cannot cross delta."""
    gains = paper_gains(margin=0.5 * MM)
    s = frac * gains.margin + gains.barrier_clearance
    x = vertical_state([R_A + R_B + s, 0, 0])
    goal = x + np.array([goal_mm * MM * math.cos(heading), goal_mm * MM * math.sin(heading), 0, 0, 0])
    obstacle = circle_obstacle([0, 0, 0], R_A, x[:3], R_B)
    out, _ = control_step(x, np.zeros(5), goal, [obstacle], gains, None, DT)
    closing = -float(np.dot(out.u[:3], obstacle.separation.normal))
    assert closing <= gains.barrier_rate * (s - gains.barrier_clearance) + 1e-12


def _blocked_setup(gains):
    """b straight across a from its goal: the attraction is antiparallel to the repulsion."""
    x = vertical_state([R_A + R_B + 0.3 * MM, 0, 0])
    goal = vertical_state([-(R_A + R_B + 3 * MM), 0, 0])
    return x, goal, [circle_obstacle([0, 0, 0], R_A, x[:3], R_B)]


def test_stuck_switches_on_after_on_time_with_tangent_push() -> None:
    settings_ = StuckSettings(on_time=0.3, off_time=0.6)
    gains = paper_gains(margin=0.5 * MM, stuck=settings_, eps_s=0.5)
    x, goal, obstacles = _blocked_setup(gains)
    mem = ControlMemory.initial()
    history = []
    for _ in range(5):
        out, mem = control_step(x, np.zeros(5), goal, obstacles, gains, mem, DT)
        history.append(out.stuck)
    assert history == [False, False, True, True, True]  # 0.1, 0.2 s blocked; on at 0.3 s
    tangent = out.u_s[:3]
    assert abs(np.dot(tangent, [0, 0, 1])) < 1e-15  # along a's shell: perpendicular to d_a
    assert abs(np.dot(tangent, out.u_a[:3])) < 1e-15  # and to the attraction
    assert np.linalg.norm(tangent) == pytest.approx(0.5 * np.linalg.norm(out.u_a[:3]))


def test_stuck_hysteresis_holds_then_releases() -> None:
    gains = paper_gains(margin=0.5 * MM, stuck=StuckSettings(on_time=0.3, off_time=0.6))
    x, goal, obstacles = _blocked_setup(gains)
    mem = ControlMemory.initial()
    for _ in range(4):
        out, mem = control_step(x, np.zeros(5), goal, obstacles, gains, mem, DT)
    assert out.stuck
    # b is now free: far from the obstacle, moving toward a goal in free space
    free = vertical_state([10 * MM, 0, 0])
    goal_free = vertical_state([20 * MM, 0, 0])
    far_obstacle = [circle_obstacle([0, 0, 0], R_A, free[:3], R_B)]
    states = []
    for _ in range(8):
        out, mem = control_step(free, np.array([3e-3, 0, 0, 0, 0]), goal_free, far_obstacle, gains, mem, DT)
        states.append(out.stuck)
    # stays on for off_time (0.6 s = 6 steps, the 6th switches it off), then off
    assert states == [True] * 5 + [False] * 3
    assert np.all(out.u_s == 0)


def test_brief_blocking_does_not_trigger_stuck() -> None:
    gains = paper_gains(margin=0.5 * MM, stuck=StuckSettings(on_time=0.3))
    x, goal, obstacles = _blocked_setup(gains)
    free = vertical_state([10 * MM, 0, 0])
    mem = ControlMemory.initial()
    for _ in range(6):  # blocked 0.2 s, free 0.1 s, repeatedly: never 0.3 s in a row
        for _ in range(2):
            out, mem = control_step(x, np.zeros(5), goal, obstacles, gains, mem, DT)
            assert not out.stuck
        out, mem = control_step(
            free,
            np.array([3e-3, 0, 0, 0, 0]),
            free + [1e-2, 0, 0, 0, 0],
            [circle_obstacle([0, 0, 0], R_A, free[:3], R_B)],
            gains,
            mem,
            DT,
        )
        assert not out.stuck


def _run_blocked(gains, steps: int) -> np.ndarray:
    x, goal, _ = _blocked_setup(gains)
    mem, rate = None, np.zeros(5)
    for _ in range(steps):
        obstacle = circle_obstacle([0, 0, 0], R_A, x[:3], R_B)
        assert obstacle.separation.distance > 0
        out, mem = control_step(x, rate, goal, [obstacle], gains, mem, DT)
        rate = out.u
        x = x + DT * out.u
    return np.linalg.norm(x - goal)


def test_stuck_push_resolves_a_symmetric_deadlock() -> None:
    """b on the far side of a from its goal, exactly in line: without the stuck force
    (eps_s = 0) it sits there forever; with it, it goes round a and reaches the goal."""
    assert _run_blocked(paper_gains(margin=0.5 * MM, eps_s=0.0), 600) > 5 * MM
    assert _run_blocked(paper_gains(margin=0.5 * MM), 600) < 1e-4


def test_detach_pushes_along_penetration_normal() -> None:
    gains = paper_gains(margin=0.5 * MM, detach_speed=1e-4, detach_gain=2.0)
    depth = 0.3 * MM
    x = vertical_state([0, R_A + R_B - depth, 0])
    obstacle = circle_obstacle([0, 0, 0], R_A, x[:3], R_B)
    out, _ = control_step(x, np.zeros(5), x, [obstacle], gains, None, DT)
    assert out.contact
    assert out.u_d[:3] == pytest.approx([0, 1e-4 + 2.0 * depth, 0])


def test_detach_separates_from_any_overlap_without_new_contact() -> None:
    """From 2000 random overlaps (any direction, depth up to 95 % of R_a + R_b, goal anywhere,
    even straight behind a), the full law separates the bodies within 3 s, and once apart they
    never touch again. Stepped as one batch."""
    rng = np.random.default_rng(7)
    M = 2000
    gains = paper_gains(margin=0.5 * MM)
    angle = rng.uniform(-math.pi, math.pi, M)
    rho = (R_A + R_B) * (1.0 - rng.uniform(0.01, 0.95, M))
    goal_angle = rng.uniform(-math.pi, math.pi, M)
    x = np.zeros((M, 5))
    x[:, 0], x[:, 1] = rho * np.cos(angle), rho * np.sin(angle)
    goal = np.zeros((M, 5))
    goal[:, 0], goal[:, 1] = 8 * MM * np.cos(goal_angle), 8 * MM * np.sin(goal_angle)
    centre_a = np.zeros((M, 3))
    mem, rate = ControlMemory.initial(M), np.zeros((M, 5))
    separated_at = np.full(M, -1)
    for k in range(300):
        obstacles = circle_obstacle_arrays(centre_a, R_A, x[:, :3], R_B)
        clearance = obstacles.clearance[:, 0]
        newly = (separated_at < 0) & (clearance > 0)
        separated_at[newly] = k
        recontact = (separated_at >= 0) & (clearance <= 0)
        assert not np.any(recontact), f"new contact in runs {np.flatnonzero(recontact)[:5]}"
        out, mem = control_batch(x, rate, goal, obstacles, gains, mem, DT)
        rate = out.u
        x = x + DT * out.u
    assert np.all((separated_at >= 0) & (separated_at <= 30)), separated_at.max()


def test_non_finite_inputs_raise() -> None:
    gains = paper_gains()
    x = np.zeros(5)
    with pytest.raises(ControlInputError, match="state"):
        control_step(np.array([0, 0, math.nan, 0, 0]), x, x, [], gains, None, DT)
    with pytest.raises(ControlInputError, match="goal"):
        control_step(x, x, np.array([0, 0, 0, math.inf, 0]), [], gains, None, DT)
    with pytest.raises(ControlInputError, match="rate"):
        control_step(x, np.zeros(4), x, [], gains, None, DT)
    bad = circle_obstacle([0, 0, 0], R_A, [5 * MM, 0, 0], R_B)
    object.__setattr__(bad.separation, "distance", math.nan)
    with pytest.raises(ControlInputError, match="distance"):
        control_step(vertical_state([5 * MM, 0, 0]), x, x, [bad], gains, None, DT)
    with pytest.raises(ControlInputError, match="dt"):
        control_step(x, x, x, [], gains, None, 0.0)


def test_gains_validation() -> None:
    with pytest.raises(ValueError, match="K_pp"):
        paper_gains(K_pp=np.eye(3))
    with pytest.raises(ValueError, match="margin"):
        paper_gains(margin=-1.0)
    with pytest.raises(ValueError, match="barrier_clearance"):
        paper_gains(margin=1e-3, barrier_clearance=2e-3)

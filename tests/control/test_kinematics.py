"""Rig kinematics: poses, the platform frame, and the velocity map, as round trips."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from daemon.control import angles_from_axis, axis_from_angles, point_velocity
from daemon.kinematics import RIG_AXES, default_rig
from tests.depth import examples

small = st.floats(-2e-3, 2e-3)
tilt = st.floats(-0.3, 0.3)


def positions(bx, by, bz, az, arx, ary, arz) -> dict[str, float]:
    return dict(bx=bx, by=by, bz=bz, az=az, arx=arx, ary=ary, arz=arz)


axis_positions = st.builds(positions, small, small, small, small, tilt, tilt, st.floats(-math.pi, math.pi))


def test_zero_pose_matches_the_rig_layout() -> None:
    kin = default_rig(gap=3e-3, pivot_depth=5e-3)
    a, b = kin.poses({name: 0.0 for name in RIG_AXES})
    assert a.cylinders[0].base == pytest.approx([0, 0, 0], abs=1e-15)
    assert a.cylinders[0].axis == pytest.approx([0, 0, -1])
    assert b.cylinders[0].base == pytest.approx([0, 0, 3e-3])
    assert b.cylinders[0].axis == pytest.approx([0, 0, 1])


def test_linear_axes_translate_b_and_az_lifts_a() -> None:
    kin = default_rig()
    q = {name: 0.0 for name in RIG_AXES}
    q.update(bx=1e-3, by=-2e-3, bz=0.5e-3, az=0.25e-3)
    a, b = kin.poses(q)
    assert b.cylinders[0].base == pytest.approx([1e-3, -2e-3, 3.5e-3])
    assert a.cylinders[0].base == pytest.approx([0, 0, 0.25e-3])


def test_goniometer_turns_a_about_the_pivot() -> None:
    kin = default_rig(pivot_depth=5e-3)
    q = {name: 0.0 for name in RIG_AXES}
    q["arx"] = 0.1
    a, _ = kin.poses(q)
    # a's disk is 5 mm above the pivot at (0, 0, -5 mm): turned by 0.1 rad about x
    assert a.cylinders[0].base == pytest.approx([0, -5e-3 * math.sin(0.1), -5e-3 + 5e-3 * math.cos(0.1)])
    assert a.cylinders[0].axis == pytest.approx([0, math.sin(0.1), -math.cos(0.1)])


@settings(max_examples=examples(100), deadline=None)
@given(st.floats(-1.2, 1.2), st.floats(-3.0, 3.0))
def test_angles_round_trip(alpha, beta) -> None:
    d = axis_from_angles(np.array([alpha, beta]))
    assert np.linalg.norm(d) == pytest.approx(1.0)
    assert angles_from_axis(d) == pytest.approx([alpha, beta], abs=1e-9)


@settings(max_examples=examples(100), deadline=None)
@given(axis_positions)
def test_relative_state_round_trip(q) -> None:
    kin = default_rig()
    x = kin.relative_state(q)
    back = kin.axis_positions_for(x, rotation={"arz": q["arz"]}, az=q["az"])
    assert kin.relative_state(back) == pytest.approx(x, abs=1e-12)
    for name in RIG_AXES:
        assert back[name] == pytest.approx(q[name], abs=1e-9), name


@settings(max_examples=examples(100), deadline=None)
@given(axis_positions, st.lists(st.floats(-1.0, 1.0), min_size=5, max_size=5))
def test_axis_velocities_realise_the_control_output(q, w) -> None:
    """u -> axis velocities -> (forward kinematics) state rate gives u back."""
    kin = default_rig()
    u = np.array(w) * np.array([1e-4, 1e-4, 1e-4, 0.01, 0.01])
    v = kin.axis_velocities(u, q)
    assert v["az"] == 0.0 and v["arz"] == 0.0
    assert kin.state_rate(v, q) == pytest.approx(u, abs=1e-9)


def test_point_velocity_matches_finite_differences() -> None:
    rng = np.random.default_rng(3)
    for _ in range(20):
        x = np.concatenate([rng.normal(size=3) * 1e-3, rng.uniform(-1, 1, 2)])
        rate = rng.normal(size=5) * np.array([1e-4, 1e-4, 1e-4, 0.1, 0.1])
        offset = rng.normal(size=3) * 1e-3  # point in b's body, relative to the disk centre
        d0 = axis_from_angles(x[3:5])

        # b turns by the smallest rotation taking its axis along, which carries the point along
        def point_at(state, d0=d0, offset=offset):
            return state[:3] + rotate_like(d0, axis_from_angles(state[3:5]), offset)

        h = 1e-6
        fd = (point_at(x + h * rate) - point_at(x - h * rate)) / (2 * h)
        assert point_velocity(x, rate, x[:3] + offset) == pytest.approx(fd, rel=1e-5, abs=1e-12)


def rotate_like(d0: np.ndarray, d1: np.ndarray, v: np.ndarray) -> np.ndarray:
    """Rotate v by the smallest rotation taking d0 onto d1 (Rodrigues)."""
    w = np.cross(d0, d1)
    c = float(np.dot(d0, d1))
    W = np.array([[0, -w[2], w[1]], [w[2], 0, -w[0]], [-w[1], w[0], 0]])
    return (np.eye(3) + W + W @ W / (1 + c)) @ v


def test_bad_axis_input_is_refused() -> None:
    kin = default_rig()
    q = {name: 0.0 for name in RIG_AXES}
    with pytest.raises(KeyError, match="missing"):
        kin.poses({"bx": 0.0})
    with pytest.raises(ValueError, match="not finite"):
        kin.poses(dict(q, bx=math.nan))
    with pytest.raises(ValueError, match="5 finite numbers"):
        kin.axis_velocities(np.array([0, 0, math.inf, 0, 0]), q)

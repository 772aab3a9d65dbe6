"""The one control step (daemon.control.step): the cylinder pair the geometry names is the one
the law sees, the rate filter, the adapter and the caps."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from daemon.control.gains import paper_gains
from daemon.control.step import AxisLimit, StepMemory, StepSettings, cap_velocity, rig_step
from daemon.geometry import separation
from daemon.geometry.bodies import body_separations
from daemon.geometry.types import Body, Cylinder
from daemon.kinematics import RIG_AXES, default_rig

MM = 1e-3


def _key(sep) -> float:
    return sep.distance - sep.penetration


coords = st.floats(-3 * MM, 3 * MM, allow_nan=False)


@settings(max_examples=40, deadline=None)
@given(st.lists(st.tuples(coords, coords, coords), min_size=2, max_size=3), st.tuples(coords, coords, coords))
def test_body_separations_names_the_cylinder_pair_that_is_closest(bases_a, base_b) -> None:
    """Multi-cylinder a against a two-cylinder b: ``cylinder_a``/``cylinder_b`` index the pair
    whose separation is the one reported (and the closest of all pairs)."""
    a = Body("a", tuple(Cylinder(p, [0.0, 0.3, -1.0], 2 * MM, 0.5 * MM) for p in bases_a))
    b = Body("b", (Cylinder(base_b, [1.0, 0.0, 0.2], 2 * MM, 0.4 * MM),
                   Cylinder(np.add(base_b, [0, 0, 1 * MM]), [0.0, 1.0, 0.0], 2 * MM, 0.4 * MM)))  # fmt: skip
    pair = body_separations([a, b])[0]
    named = separation(a.cylinders[pair.cylinder_a], b.cylinders[pair.cylinder_b])
    assert named.distance == pair.separation.distance
    assert np.array_equal(named.point_a, pair.separation.point_a)
    best = min(_key(separation(ca, cb)) for ca in a.cylinders for cb in b.cylinders)
    assert _key(pair.separation) == best


def _axis_guess(c: Cylinder, point: np.ndarray) -> float:
    """The guess PaperControl made before the pair was named (``_nearest_cylinder``)."""
    t = min(max(0.0, float((point - c.base) @ c.axis)), c.length)
    return float(np.linalg.norm(point - (c.base + t * c.axis))) - c.radius


def test_the_law_sees_the_named_cylinder_even_where_the_nearest_axis_guess_differs() -> None:
    """a: a fat upright cylinder and a thin rod through it whose end stops 50 um short of the
    fat one's side. b is closest to the fat one, but the closest point lies within the rod's
    radius of the rod's end, so the old guess (distance to the axis segment) picked the rod."""
    fat = Cylinder([0.0, 1.6 * MM, -1.0 * MM], [0.0, 0.0, 1.0], 2 * MM, 3.0 * MM)
    rod = Cylinder([0.0, -5 * MM, 0.0], [0.0, 1.0, 0.0], 8.05 * MM, 0.4 * MM)
    a = Body("a", (rod, fat))
    b = Body("b", (Cylinder([-0.5 * MM, 3.5 * MM, 0.0], [1.0, 0.0, 0.0], 1 * MM, 0.2 * MM),))
    pair = body_separations([a, b])[0]
    assert pair.cylinder_a == 1  # the fat one gave the separation
    p = pair.separation.point_a
    assert _axis_guess(rod, p) < _axis_guess(fat, p)  # the guess would have taken the rod
    kin = default_rig()
    cfg = StepSettings(kin, paper_gains(0.5 * MM), "b", control_posture=True)
    q = dict.fromkeys(RIG_AXES, 0.0)
    out, _ = rig_step(cfg, {"a": a, "b": b}, q, np.zeros(5), 0.02, StepMemory())
    (obstacle,) = out.obstacles
    assert np.allclose(obstacle.axis, fat.axis) and np.allclose(obstacle.base, fat.base - kin.pivot)


def test_the_rate_is_the_low_passed_finite_difference() -> None:
    kin = default_rig()
    a, b = kin.poses(dict.fromkeys(RIG_AXES, 0.0))
    cfg = StepSettings(kin, paper_gains(0.5 * MM), "b", rate_filter_s=0.05)
    q0 = dict.fromkeys(RIG_AXES, 0.0)
    goal = kin.state_of(b, q0)
    out0, mem = rig_step(cfg, {"a": a, "b": b}, q0, goal, 0.02, StepMemory())
    assert np.array_equal(out0.rate, np.zeros(5))
    moved = b.translated(np.array([10e-6, 0.0, 0.0]))
    out1, _ = rig_step(cfg, {"a": a, "b": moved}, q0, goal, 0.02, mem)
    alpha = 0.02 / (0.05 + 0.02)
    assert np.allclose(out1.rate, [alpha * 10e-6 / 0.02, 0, 0, 0, 0], atol=1e-12)


def test_without_posture_control_the_angle_rates_are_zero_and_the_goniometers_still() -> None:
    kin = default_rig()
    q = dict.fromkeys(RIG_AXES, 0.0)
    a, b = kin.poses(q)
    goal = kin.state_of(b, q) + np.array([1 * MM, 0.0, 0.0, 0.1, 0.1])
    for posture in (False, True):
        cfg = StepSettings(kin, paper_gains(0.5 * MM), "b", control_posture=posture)
        out, _ = rig_step(cfg, {"a": a, "b": b}, q, goal, 0.02, StepMemory())
        assert bool(np.all(out.u[3:5] == 0.0) and out.axis_velocities["arx"] == 0.0) is (not posture)


def test_the_caps_clip_speed_and_creep_to_the_soft_limits() -> None:
    limit = AxisLimit(-1 * MM, 1 * MM, 2e-3)
    assert cap_velocity(5e-3, 0.0, limit, 0.1) == (2e-3, True)
    assert cap_velocity(1e-3, 0.95 * MM, limit, 0.1) == (pytest.approx(0.05 * MM / 0.1, rel=1e-12), True)
    assert cap_velocity(-1e-3, 0.95 * MM, limit, 0.1) == (-1e-3, False)
    assert cap_velocity(math.nan, 0.0, limit, 0.1) == (0.0, True)
    kin = default_rig()
    q = dict.fromkeys(RIG_AXES, 0.0)
    a, b = kin.poses(q)
    far = kin.state_of(b, q) + np.array([0.0, 5 * MM, 0.0, 0.0, 0.0])
    capped = StepSettings(kin, paper_gains(0.5 * MM), "b", axis_limits={"by": AxisLimit(-1, 1, 1e-4)})
    out, _ = rig_step(capped, {"a": a, "b": b}, q, far, 0.02, StepMemory())
    uncapped = StepSettings(kin, paper_gains(0.5 * MM), "b")
    free, _ = rig_step(uncapped, {"a": a, "b": b}, q, far, 0.02, StepMemory())
    assert abs(free.axis_velocities["by"]) > 1e-4 and abs(out.axis_velocities["by"]) == 1e-4


def test_a_capped_command_is_scaled_as_a_whole_so_b_moves_the_way_the_law_asked() -> None:
    """A posture change faster than the goniometers can turn: the step slows the whole command,
    so b's platform-frame velocity stays along the law's u. Capping the goniometer alone (as
    a per-axis cap would) leaves bx, by, bz cancelling a turn that does not happen, and b
    slides sideways."""
    kin = default_rig()
    q = dict.fromkeys(RIG_AXES, 0.0)
    q.update(arx=0.05, ary=-0.03)
    a, b = kin.poses(q)
    goal = kin.state_of(b, q) + np.array([0.5 * MM, -0.3 * MM, 0.2 * MM, 0.2, -0.2])
    speed = {name: 0.02 if name in ("arx", "ary", "arz") else 2e-3 for name in RIG_AXES}
    limits = {name: AxisLimit(-1.0, 1.0, speed[name]) for name in RIG_AXES}
    cfg = StepSettings(kin, paper_gains(0.5 * MM), "b", control_posture=True, axis_limits=limits)
    out, _ = rig_step(cfg, {"a": a, "b": b}, q, goal, 0.02, StepMemory())
    ratios = [abs(out.axis_velocities[n]) / limits[n].max_velocity for n in RIG_AXES]
    assert max(ratios) == pytest.approx(1.0, rel=1e-12)  # the cap acted, on the fastest axis
    realised = kin.state_rate(out.axis_velocities, q)
    scale = float(realised @ out.u / (out.u @ out.u))
    assert 0.0 < scale < 1.0
    assert realised == pytest.approx(scale * out.u, rel=1e-6, abs=1e-12)
    per_axis = {n: cap_velocity(v / scale, q[n], limits[n], 0.1)[0] for n, v in out.axis_velocities.items()}
    sideways = kin.state_rate(per_axis, q)
    off_line = np.linalg.norm(np.cross(sideways[:3], out.u[:3]))
    assert off_line > 0.1 * np.linalg.norm(sideways[:3]) * np.linalg.norm(out.u[:3])

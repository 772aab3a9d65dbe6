"""Test oracle: the control law written independently as whole-array numpy expressions (the
first implementation), which the compiled kernel of :mod:`daemon.control._kernel` must match."""

from __future__ import annotations

import numpy as np

from daemon.control.errors import ControlInputError
from daemon.control.gains import ControlGains
from daemon.control.law import BatchControlOutput, ControlMemory, ObstacleArrays
from daemon.control.pose import axis_from_angles, point_velocity, wrap_angle


def _unit(v: np.ndarray, eps: float = 1e-300) -> tuple[np.ndarray, np.ndarray]:
    n = np.linalg.norm(v, axis=-1)
    return v / np.maximum(n, eps)[..., None], n


def _check_finite(name: str, value: np.ndarray, mask: np.ndarray | None = None) -> None:
    bad = ~np.isfinite(value)
    if mask is not None:
        bad &= mask.reshape(mask.shape + (1,) * (value.ndim - mask.ndim))
    if np.any(bad):
        index = tuple(int(i) for i in np.argwhere(bad)[0])
        raise ControlInputError(f"{name}: not finite at index {index}: {value[index]!r}")


def _check_shape(name: str, value: np.ndarray, shape: tuple[int, ...]) -> None:
    if value.shape != shape:
        raise ControlInputError(f"{name}: expected shape {shape}, got {value.shape}")


_OBSTACLE_FIELDS = (
    "distance",
    "penetration",
    "normal",
    "point_b",
    "point_obstacle",
    "axis",
    "base",
    "velocity",
)


def reference_control_batch(
    state: np.ndarray,
    rate: np.ndarray,
    goal: np.ndarray,
    obstacles: ObstacleArrays,
    gains: ControlGains,
    memory: ControlMemory,
    dt: float,
) -> tuple[BatchControlOutput, ControlMemory]:
    """One control step for M runs at once.

    Args:
        state, rate, goal: (M, 5) arrays of x, x_dot (measured) and x_d (SI).
        obstacles: the M x K pairs (obstacle k, b) of this step.
        gains: the controller's parameters.
        memory: the previous call's memory (``ControlMemory.initial(M)`` at the start).
        dt: time since the previous call (s), > 0; used by the hysteresis timers only.

    Returns:
        The four parts and the new memory.

    Raises:
        ControlInputError: a non-finite or mis-shaped input.
    """
    state = np.asarray(state, dtype=float)
    rate = np.asarray(rate, dtype=float)
    goal = np.asarray(goal, dtype=float)
    if state.ndim != 2 or state.shape[1] != 5:
        raise ControlInputError(f"state: expected shape (M, 5), got {state.shape}")
    M = state.shape[0]
    K = obstacles.distance.shape[1] if obstacles.distance.ndim == 2 else -1
    _check_shape("rate", rate, (M, 5))
    _check_shape("goal", goal, (M, 5))
    for name, shape in (
        ("distance", (M, K)),
        ("penetration", (M, K)),
        ("valid", (M, K)),
        ("normal", (M, K, 3)),
        ("point_b", (M, K, 3)),
        ("point_obstacle", (M, K, 3)),
        ("axis", (M, K, 3)),
        ("base", (M, K, 3)),
        ("velocity", (M, K, 3)),
    ):
        _check_shape(f"obstacles.{name}", np.asarray(getattr(obstacles, name)), shape)
    if not (np.isfinite(dt) and dt > 0.0):
        raise ControlInputError(f"dt: expected a finite time > 0 s, got {dt!r}")
    _check_finite("state", state)
    _check_finite("rate", rate)
    _check_finite("goal", goal)
    valid = np.asarray(obstacles.valid, dtype=bool)
    for name in _OBSTACLE_FIELDS:
        _check_finite(f"obstacles.{name}", np.asarray(getattr(obstacles, name), dtype=float), valid)

    r = gains.margin
    st = gains.stuck

    # --- attraction (eq. 55)
    err = state - goal
    err[:, 3:5] = wrap_angle(err[:, 3:5])
    u_a = -err @ gains.K_pp.T - rate @ gains.K_pd.T
    if gains.max_speed is not None:
        speed = np.linalg.norm(u_a[:, :3], axis=1)
        scale = np.minimum(1.0, gains.max_speed / np.maximum(speed, 1e-300))
        u_a[:, :3] *= scale[:, None]
    ua3 = u_a[:, :3]
    ua_speed = np.linalg.norm(ua3, axis=1)

    # --- per-obstacle geometry (invalid slots neutralised)
    s = np.where(valid, obstacles.clearance, np.inf)
    pen = np.where(valid, obstacles.penetration, 0.0)
    n = np.where(valid[..., None], obstacles.normal, 0.0)
    n, n_len = _unit(n)
    d_k = np.where(valid[..., None], obstacles.axis, 0.0)
    pb = np.where(valid[..., None], obstacles.point_b, 0.0)
    po = np.where(valid[..., None], obstacles.point_obstacle, 0.0)
    v_obs = np.where(valid[..., None], obstacles.velocity, 0.0)
    state_k = np.broadcast_to(state[:, None, :], (M, max(K, 0), 5))
    rate_k = np.broadcast_to(rate[:, None, :], (M, max(K, 0), 5))
    in_region = valid & (s <= r)
    repulsion_active = np.any(in_region, axis=1)

    # --- repulsion spring + damper (eqs. 53-54)
    p_dot = point_velocity(state_k, rate_k, pb) - v_obs  # rate of the distance vector
    spring = (r - s)[..., None] * n
    spring = np.where(in_region[..., None], spring @ gains.K_rs.T, 0.0)
    damper = np.where(in_region[..., None], -(p_dot @ gains.K_rd.T), 0.0)
    u_r3 = spring.sum(axis=1) + damper.sum(axis=1)

    # --- stuck detection with hysteresis (eq. 56)
    cos_par = np.cos(st.parallel_angle)
    into = np.einsum("mj,mkj->mk", ua3, n) < -cos_par * ua_speed[:, None]
    opposed = np.any(in_region & into, axis=1)
    still = repulsion_active & (np.linalg.norm(rate[:, :3], axis=1) < st.still_fraction * ua_speed)
    pos_err = np.linalg.norm(err[:, :3], axis=1)
    improved = pos_err < memory.best_error * (1.0 - st.progress_fraction)
    best_error = np.where(improved, pos_err, memory.best_error)
    since_progress = np.where(improved, 0.0, memory.since_progress + dt)
    near = np.any(valid & (s <= 2.0 * r), axis=1)
    no_progress = (since_progress >= st.progress_window) & (pos_err > st.far_factor * r) & near
    blocked = (repulsion_active & (opposed | still)) | no_progress
    blocked_time = np.where(blocked, memory.blocked_time + dt, 0.0)
    was = memory.stuck
    switch_on = ~was & (blocked_time >= st.on_time)
    free_time = np.where(was & ~blocked, memory.free_time + dt, 0.0)
    switch_off = was & (free_time >= st.off_time)
    stuck = (was | switch_on) & ~switch_off
    # A fresh stuck episode restarts the progress window, so one stall triggers one episode.
    since_progress = np.where(switch_on, 0.0, since_progress)
    best_error = np.where(switch_on, pos_err, best_error)

    tangent = np.cross(ua3[:, None, :], d_k)
    t_unit, t_len = _unit(tangent)
    radial = state[:, None, :3] - obstacles.base * valid[..., None]
    radial = radial - np.einsum("mkj,mkj->mk", radial, d_k)[..., None] * d_k
    r_unit, r_len = _unit(radial)
    fallback = _any_perpendicular(d_k)
    use_tangent = t_len > 0.2 * ua_speed[:, None]
    use_radial = ~use_tangent & (r_len > 1e-9)
    t_dir = np.where(use_tangent[..., None], t_unit, np.where(use_radial[..., None], r_unit, fallback))
    stuck_reach = valid & (s <= 2.0 * r)
    u_s3 = np.where((stuck[:, None] & stuck_reach)[..., None], t_dir, 0.0).sum(axis=1)
    u_s3 = gains.eps_s * ua_speed[:, None] * u_s3

    # --- detach
    contact_k = valid & (s <= gains.contact_tolerance)
    contact = np.any(contact_k, axis=1)
    detach_dir = _detach_direction(n, n_len, pb - po, state, d_k)
    detach_speed = gains.detach_speed + gains.detach_gain * pen
    u_d3 = np.where(contact_k[..., None], detach_speed[..., None] * detach_dir, 0.0).sum(axis=1)

    # --- approach limit (the barrier part of the repulsion), in the 5-D rate space
    total = u_a.copy()
    total[:, :3] += u_r3 + u_s3 + u_d3
    barrier = np.zeros((M, 5))
    limit = gains.barrier_rate * (s - gains.barrier_clearance)  # allowed approach speed
    n_barrier = np.where(valid[..., None], np.where(n_len[..., None] > 0, n, detach_dir), 0.0)
    angles = state[:, 3:5]
    a, b = angles[:, 0], angles[:, 1]
    J = np.stack(  # (M, 3, 2): d(axis)/d(alpha), d(axis)/d(beta)
        [
            np.stack([-np.sin(a) * np.sin(b), -np.cos(a), -np.sin(a) * np.cos(b)], axis=1),
            np.stack([np.cos(a) * np.cos(b), np.zeros_like(a), -np.cos(a) * np.sin(b)], axis=1),
        ],
        axis=2,
    )
    d_b = axis_from_angles(angles)
    inv_l2 = 1.0 / gains.barrier_rotation_length**2
    for _ in range(20):  # Kaczmarz sweeps: a correction for one obstacle may disturb another
        for k in range(max(K, 0)):
            vk = point_velocity(state, total, pb[:, k]) - v_obs[:, k]
            approach = -np.einsum("mj,mj->m", vk, n_barrier[:, k])
            deficit = np.where(valid[:, k], np.maximum(approach - limit[:, k], 0.0), 0.0)
            lever = pb[:, k] - state[:, :3]
            mvec = np.cross(np.cross(lever, n_barrier[:, k]), d_b)
            g_ang = np.einsum("mij,mi->mj", J, mvec)
            lam = deficit / (1.0 + (g_ang**2).sum(axis=1) * inv_l2)
            corr = np.concatenate([lam[:, None] * n_barrier[:, k], lam[:, None] * g_ang * inv_l2], axis=1)
            barrier += corr
            total += corr
    u_r3 = u_r3 + barrier[:, :3]

    def pad(v3: np.ndarray) -> np.ndarray:
        out = np.zeros((M, 5))
        out[:, :3] = v3
        return out

    u_r = pad(u_r3)
    u_r[:, 3:5] = barrier[:, 3:5]
    out = BatchControlOutput(
        u_a=u_a,
        u_r=u_r,
        u_s=pad(u_s3),
        u_d=pad(u_d3),
        repulsion_active=repulsion_active,
        stuck=stuck,
        contact=contact,
    )
    mem = ControlMemory(stuck, blocked_time, free_time, best_error, since_progress)
    return out, mem


def _any_perpendicular(d: np.ndarray) -> np.ndarray:
    """A unit vector perpendicular to each d (..., 3) (d itself may be zero: then x)."""
    x_ok = (np.abs(d[..., 0]) < 0.9)[..., None]
    helper = np.where(x_ok, np.array([1.0, 0.0, 0.0]), np.array([0.0, 1.0, 0.0]))
    p = np.cross(d, helper)
    p_unit, p_len = _unit(p)
    return np.where((p_len > 1e-12)[..., None], p_unit, np.array([1.0, 0.0, 0.0]))


def _detach_direction(
    n: np.ndarray, n_len: np.ndarray, witness: np.ndarray, state: np.ndarray, d_k: np.ndarray
) -> np.ndarray:
    """Unit push direction for b per (run, obstacle): the penetration normal, else the contact
    points' direction, else backing out along b's axis (see the module docstring)."""
    w_unit, w_len = _unit(witness)
    d_b = axis_from_angles(state[:, 3:5])[:, None, :]
    d_b = np.broadcast_to(d_b, d_k.shape)
    cos = np.einsum("mkj,mkj->mk", d_b, d_k)
    a_unit, a_len = _unit(np.cross(d_b, np.cross(d_k, d_b)))
    back = np.where((np.abs(cos) > 0.7)[..., None] | (a_len[..., None] < 1e-9), -d_b, a_unit)
    return np.where((n_len > 0.5)[..., None], n, np.where((w_len > 1e-12)[..., None], w_unit, back))

"""The collision-avoiding control law ``u = u_a + u_r + u_s + u_d`` (paper section IV).

Written once, over arrays with a leading batch dimension M (independent runs or rigs), so the
50 Hz loop (M = 1, through :func:`control_step`) and the Monte Carlo (M = thousands) run the
same code. Pure: the only state carried between calls is the small :class:`ControlMemory`
(stuck hysteresis and progress tracking), passed in and returned.

Frame: one frame in which the obstacles are given (the daemon uses the stage frame; the
simulations the frame of body a), metres and radians. Output u is the velocity of body b's
state ``x = [C0_b, alpha, beta]`` (see :mod:`daemon.control.pose`): m/s then rad/s.

The four parts:

* Attraction (eq. 55) ``u_a = -K_pp (x - x_d) - K_pd x_dot``: PD on the state error, the sign
  taken so that it pulls toward the goal (the goal is fixed, so the error's rate is x_dot).
* Repulsion (eqs. 52-54), per obstacle whose clearance ``s`` is within the margin r:
  spring ``K_rs (r - s) n`` (= ``K_rs (r_vec - dp_r)``) and damper ``-K_rd (p_dot - p_r_dot)``
  on the rate of the distance vector, plus an *approach limit* (our addition, documented in
  :class:`ControlGains`): after the four parts are summed, the component of the closest
  point's velocity toward each obstacle is limited to ``kappa (s - delta)``; the translation
  needed for that is added to u_r. For convex bodies the clearance after a translation t is
  at least ``s + n.t`` (the distance to a convex set is convex), so under pure translation the
  clearance never falls below delta in one step when ``kappa dt < 1``.
* Stuck (eq. 56), while the stuck state is on (see :class:`StuckSettings` for detection and
  hysteresis): ``eps_s |u_a| t_k`` summed over obstacles within reach, ``t_k`` the unit tangent
  ``u_a x d_k`` of obstacle k's shell; when u_a is (nearly) along d_k (b blocked by an end
  face) the tangent is the radial direction from k's axis toward b, i.e. toward the rim.
* Detach (our design; part I of the paper is not available): on contact or overlap with
  obstacle k, push b along the penetration normal n_k (the direction of the shortest
  translation that separates the pair, found from the contact points) at
  ``detach_speed + detach_gain * depth``. If the normal is degenerate, the direction from the
  contact points (p_b - p_a) is used, and if that vanishes too (coincident axes), b backs
  out along its own axis ``-d_b`` or, when d_b is across d_k, along ``d_b x (d_k x d_b)``.
  A translation along a fixed direction from inside the Minkowski difference of two convex
  bodies leaves it exactly once, so the push separates the pair and cannot make a new contact
  with it; the approach limit keeps b from running into the other bodies meanwhile.

With several obstacles the repulsion, stuck and detach terms sum over every obstacle.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from daemon.control.errors import ControlInputError
from daemon.control.gains import ControlGains
from daemon.control.pose import axis_from_angles, point_velocity, wrap_angle


@dataclass(frozen=True, eq=False)
class ObstacleArrays:
    """Per run m and obstacle k (shape (M, K[, 3])), the pair (obstacle k, body b).

    Attributes:
        distance: clearance >= 0 (m).
        penetration: overlap depth >= 0 (m; 0 when apart).
        normal: unit vector along which b must move to get away from obstacle k.
        point_b, point_obstacle: closest (or witness) points on b and on obstacle k (m).
        axis: obstacle k's main axis d_k (unit).
        base: obstacle k's end-disk centre C0_k (m).
        velocity: obstacle k's velocity (m/s), zeros for a static obstacle.
        valid: False for padding slots (runs with fewer obstacles).
    """

    distance: np.ndarray
    penetration: np.ndarray
    normal: np.ndarray
    point_b: np.ndarray
    point_obstacle: np.ndarray
    axis: np.ndarray
    base: np.ndarray
    velocity: np.ndarray
    valid: np.ndarray

    @property
    def clearance(self) -> np.ndarray:
        """Signed clearance (m): distance when apart, minus the depth when overlapping."""
        return np.where(self.penetration > 0.0, -self.penetration, self.distance)


@dataclass(frozen=True, eq=False)
class ControlMemory:
    """What the law remembers between calls, per run (arrays of shape (M,)).

    Attributes:
        stuck: the stuck force is on.
        blocked_time: how long b has been blocked without a break (s).
        free_time: while stuck, how long b has not been blocked (s).
        best_error: smallest position error seen since the last progress reset (m).
        since_progress: time since the error last shrank by ``progress_fraction`` (s).
    """

    stuck: np.ndarray
    blocked_time: np.ndarray
    free_time: np.ndarray
    best_error: np.ndarray
    since_progress: np.ndarray

    @classmethod
    def initial(cls, runs: int = 1) -> ControlMemory:
        z = np.zeros(runs)
        return cls(np.zeros(runs, dtype=bool), z.copy(), z.copy(), np.full(runs, np.inf), z.copy())


@dataclass(frozen=True, eq=False)
class BatchControlOutput:
    """The four parts of u per run, each (M, 5) (m/s, then rad/s; u_r, u_s, u_d translate only).

    Flags (M,): ``repulsion_active`` (b inside some repulsion region), ``stuck``, ``contact``.
    """

    u_a: np.ndarray
    u_r: np.ndarray
    u_s: np.ndarray
    u_d: np.ndarray
    repulsion_active: np.ndarray
    stuck: np.ndarray
    contact: np.ndarray

    @property
    def u(self) -> np.ndarray:
        return self.u_a + self.u_r + self.u_s + self.u_d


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
    "distance", "penetration", "normal", "point_b", "point_obstacle", "axis", "base", "velocity",
)


def control_batch(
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
        ("distance", (M, K)), ("penetration", (M, K)), ("valid", (M, K)),
        ("normal", (M, K, 3)), ("point_b", (M, K, 3)), ("point_obstacle", (M, K, 3)),
        ("axis", (M, K, 3)), ("base", (M, K, 3)), ("velocity", (M, K, 3)),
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

    # --- approach limit (the barrier part of the repulsion)
    total = u_a.copy()
    total[:, :3] += u_r3 + u_s3 + u_d3
    barrier = np.zeros((M, 3))
    limit = gains.barrier_rate * (s - gains.barrier_clearance)  # allowed approach speed
    n_barrier = np.where(valid[..., None], np.where(n_len[..., None] > 0, n, detach_dir), 0.0)
    for _ in range(3):  # a few sweeps: corrections for one obstacle may disturb another
        for k in range(max(K, 0)):
            vk = point_velocity(state, total, pb[:, k]) - v_obs[:, k]
            approach = -np.einsum("mj,mj->m", vk, n_barrier[:, k])
            deficit = np.where(valid[:, k], np.maximum(approach - limit[:, k], 0.0), 0.0)
            corr = deficit[:, None] * n_barrier[:, k]
            barrier += corr
            total[:, :3] += corr
    u_r3 = u_r3 + barrier

    def pad(v3: np.ndarray) -> np.ndarray:
        out = np.zeros((M, 5))
        out[:, :3] = v3
        return out

    out = BatchControlOutput(
        u_a=u_a, u_r=pad(u_r3), u_s=pad(u_s3), u_d=pad(u_d3),
        repulsion_active=repulsion_active, stuck=stuck, contact=contact,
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
    return np.where(
        (n_len > 0.5)[..., None], n, np.where((w_len > 1e-12)[..., None], w_unit, back)
    )


@dataclass(frozen=True, eq=False)
class ControlOutput:
    """One run's control parts (5,) each: m/s for b's disk centre, rad/s for its axis angles.

    ``u_r``, ``u_s``, ``u_d`` act on the translation only (their angle parts are zero).
    """

    u_a: np.ndarray
    u_r: np.ndarray
    u_s: np.ndarray
    u_d: np.ndarray
    repulsion_active: bool
    stuck: bool
    contact: bool

    @property
    def u(self) -> np.ndarray:
        return self.u_a + self.u_r + self.u_s + self.u_d


@dataclass(frozen=True, eq=False)
class Obstacle:
    """One other body as the single-run law sees it: its pair with b, and its own motion.

    ``separation`` must be oriented with the obstacle as "a" and b as "b" (its ``normal`` moves
    b away). ``axis``/``base`` are the main axis and end-disk centre of the obstacle's cylinder
    that gave the separation; ``velocity`` its velocity (m/s).
    """

    separation: object  # daemon.geometry.types.Separation
    axis: np.ndarray
    base: np.ndarray
    velocity: np.ndarray | None = None


def obstacles_to_arrays(obstacles: Sequence[Obstacle]) -> ObstacleArrays:
    """Stack one run's obstacles as (1, K, ...) arrays."""
    K = len(obstacles)

    def stack(values: list[np.ndarray], shape: tuple[int, ...]) -> np.ndarray:
        if not values:
            return np.zeros((1, 0) + shape)
        return np.asarray(values, dtype=float).reshape((1, K) + shape)

    seps = [o.separation for o in obstacles]
    return ObstacleArrays(
        distance=stack([s.distance for s in seps], ()),  # type: ignore[attr-defined]
        penetration=stack([s.penetration for s in seps], ()),  # type: ignore[attr-defined]
        normal=stack([s.normal for s in seps], (3,)),  # type: ignore[attr-defined]
        point_b=stack([s.point_b for s in seps], (3,)),  # type: ignore[attr-defined]
        point_obstacle=stack([s.point_a for s in seps], (3,)),  # type: ignore[attr-defined]
        axis=stack([o.axis for o in obstacles], (3,)),
        base=stack([o.base for o in obstacles], (3,)),
        velocity=stack([np.zeros(3) if o.velocity is None else o.velocity for o in obstacles], (3,)),
        valid=np.ones((1, K), dtype=bool),
    )


def control_step(
    state: np.ndarray,
    rate: np.ndarray,
    goal: np.ndarray,
    obstacles: Sequence[Obstacle],
    gains: ControlGains,
    memory: ControlMemory | None,
    dt: float,
) -> tuple[ControlOutput, ControlMemory]:
    """One control step for one rig: ``(5,)`` state, rate and goal (SI), the other bodies as
    :class:`Obstacle` values; returns the four parts and the memory to pass in next time."""
    state = np.asarray(state, dtype=float)
    rate = np.asarray(rate, dtype=float)
    goal = np.asarray(goal, dtype=float)
    for name, value in (("state", state), ("rate", rate), ("goal", goal)):
        if value.shape != (5,):
            raise ControlInputError(f"{name}: expected 5 numbers, got shape {value.shape}")
    out, mem = control_batch(
        state[None], rate[None], goal[None], obstacles_to_arrays(obstacles), gains,
        ControlMemory.initial(1) if memory is None else memory, dt,
    )
    return (
        ControlOutput(
            u_a=out.u_a[0], u_r=out.u_r[0], u_s=out.u_s[0], u_d=out.u_d[0],
            repulsion_active=bool(out.repulsion_active[0]), stuck=bool(out.stuck[0]),
            contact=bool(out.contact[0]),
        ),
        mem,
    )

"""The collision-avoiding control law ``u = u_a + u_r + u_s + u_d`` (paper section IV).

Written once, over arrays with a leading batch dimension M (independent runs or rigs), so the
50 Hz loop (M = 1, through :func:`control_step`) and the Monte Carlo (M = thousands) run the
same code. Pure: the only state carried between calls is the small :class:`ControlMemory`
(stuck hysteresis and progress tracking), passed in and returned.

Frame: any one frame in which all inputs are given; the daemon and the simulations use the
lower platform's frame of :mod:`daemon.kinematics`, where a is static. Metres and radians.
Output u is the velocity of body b's state ``x = [C0_b, alpha, beta]`` (see
:mod:`daemon.control.pose`): m/s then rad/s.

The four parts:

* Attraction (eq. 55) ``u_a = -K_pp (x - x_d) - K_pd x_dot``: PD on the state error, the sign
  taken so that it pulls toward the goal (the goal is fixed, so the error's rate is x_dot).
* Repulsion (eqs. 52-54), per obstacle whose clearance ``s`` is within the margin r:
  spring ``K_rs (r - s) n`` (= ``K_rs (r_vec - dp_r)``) and damper ``-K_rd (p_dot - p_r_dot)``
  on the rate of the distance vector, plus an *approach limit* (our addition, documented in
  :class:`ControlGains`): after the four parts are summed, the component of the closest
  point's velocity toward each obstacle (translation plus the turn of b's axis about its disk
  centre) is limited to ``kappa (s - delta)``; the least correction of u that achieves it
  (metric ``|dv|^2 + l^2 |dw|^2``, Kaczmarz sweeps over the obstacles) is added to u_r. For
  convex bodies the clearance after a translation t is at least ``s + n.t`` (the distance to
  a convex set is convex), so under pure translation the clearance never falls below delta in
  one step when ``kappa dt < 1``. Letting the correction turn b too is what keeps a turning b
  squeezed between two bodies safe, where no translation satisfies both limits.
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

from daemon.control import _kernel as _k
from daemon.control.errors import ControlInputError
from daemon.control.gains import ControlGains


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
    """The four parts of u per run, each (M, 5) (m/s, then rad/s; u_s and u_d translate only,
    u_r's angle part is the approach limit's share of the correction).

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


_PARAM_CACHE: dict[int, tuple[ControlGains, float, np.ndarray]] = {}


def _params(gains: ControlGains, dt: float) -> np.ndarray:
    """The kernel's parameter vector (cached per gains object and dt: the 50 Hz loop asks for
    the same one every period)."""
    hit = _PARAM_CACHE.get(id(gains))
    if hit is not None and hit[0] is gains and hit[1] == dt:
        return hit[2]
    p = _build_params(gains, dt)
    p.flags.writeable = False
    if len(_PARAM_CACHE) > 64:
        _PARAM_CACHE.clear()
    _PARAM_CACHE[id(gains)] = (gains, dt, p)
    return p


def _build_params(gains: ControlGains, dt: float) -> np.ndarray:
    p = np.empty(_k.N_PARAMS)
    st = gains.stuck
    p[_k.P_MARGIN] = gains.margin
    p[_k.P_EPS_S] = gains.eps_s
    p[_k.P_KAPPA] = gains.barrier_rate
    p[_k.P_DELTA] = gains.barrier_clearance
    p[_k.P_DETACH_V] = gains.detach_speed
    p[_k.P_DETACH_K] = gains.detach_gain
    p[_k.P_MAX_SPEED] = -1.0 if gains.max_speed is None else gains.max_speed
    p[_k.P_CONTACT] = gains.contact_tolerance
    p[_k.P_COS_PAR] = np.cos(st.parallel_angle)
    p[_k.P_STILL] = st.still_fraction
    p[_k.P_WINDOW] = st.progress_window
    p[_k.P_PROGRESS] = st.progress_fraction
    p[_k.P_FAR] = st.far_factor
    p[_k.P_ON] = st.on_time
    p[_k.P_OFF] = st.off_time
    p[_k.P_DT] = dt
    p[_k.P_ROT_LEN] = gains.barrier_rotation_length
    return p


def _as(value: object, shape: tuple[int, ...], name: str, dtype: type = np.float64) -> np.ndarray:
    a = np.ascontiguousarray(value, dtype=dtype)
    if a.shape != shape:
        raise ControlInputError(f"{name}: expected shape {shape}, got {a.shape}")
    return a


#: The 3-vector fields of :class:`ObstacleArrays` and their first slot in a kernel record.
_VECTOR_SLOTS = (
    ("normal", _k.O_NORMAL), ("point_b", _k.O_POINT_B), ("point_obstacle", _k.O_POINT_OBS),
    ("axis", _k.O_AXIS), ("base", _k.O_BASE), ("velocity", _k.O_VEL),
)  # fmt: skip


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
        ControlInputError: a non-finite or mis-shaped input (naming the field and index).
    """
    state = np.ascontiguousarray(state, dtype=np.float64)
    if state.ndim != 2 or state.shape[1] != 5:
        raise ControlInputError(f"state: expected shape (M, 5), got {state.shape}")
    M = state.shape[0]
    dist = np.ascontiguousarray(obstacles.distance, dtype=np.float64)
    if dist.ndim != 2 or dist.shape[0] != M:
        raise ControlInputError(f"obstacles.distance: expected shape ({M}, K), got {dist.shape}")
    K = dist.shape[1]
    if not (np.isfinite(dt) and dt > 0.0):
        raise ControlInputError(f"dt: expected a finite time > 0 s, got {dt!r}")
    x3 = np.empty((3, M, 5))
    x3[0] = state
    x3[1] = _as(rate, (M, 5), "rate")
    x3[2] = _as(goal, (M, 5), "goal")
    obs = np.empty((M, K, _k.OBS_WIDTH))
    obs[:, :, _k.O_DIST] = dist
    obs[:, :, _k.O_PEN] = _as(obstacles.penetration, (M, K), "obstacles.penetration")
    valid = _as(obstacles.valid, (M, K), "obstacles.valid", np.bool_)
    for f, at in _VECTOR_SLOTS:
        obs[:, :, at : at + 3] = _as(getattr(obstacles, f), (M, K, 3), f"obstacles.{f}")
    mem_stuck = _as(memory.stuck, (M,), "memory.stuck", np.bool_)
    mem_f = np.empty((4, M))
    for i, f in enumerate(("blocked_time", "free_time", "best_error", "since_progress")):
        mem_f[i] = _as(getattr(memory, f), (M,), f"memory.{f}")
    u, flags, new = _invoke(x3, obs, valid, gains, mem_stuck, mem_f, dt)
    out = BatchControlOutput(u[0], u[1], u[2], u[3], flags[0], flags[1], flags[2])
    return out, ControlMemory(flags[3], new[0], new[1], new[2], new[3])


def _invoke(
    x3: np.ndarray,
    obs: np.ndarray,
    valid: np.ndarray,
    gains: ControlGains,
    mem_stuck: np.ndarray,
    mem_f: np.ndarray,
    dt: float,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Run the kernel on packed, checked, contiguous arrays (see ``_kernel.law_kernel``);
    returns its packed outputs ``u`` (4, M, 5), ``flags`` (4, M), ``new`` memory (4, M)."""
    M = x3.shape[1]
    u = np.empty((4, M, 5))
    flags = np.empty((4, M), dtype=np.bool_)
    new = np.empty((4, M))
    error = np.empty(3, dtype=np.int64)
    error[0] = -1
    _k.law_kernel(
        x3, obs, valid, gains.K_pp, gains.K_pd, gains.K_rs, gains.K_rd, _params(gains, dt),
        mem_stuck, mem_f, u, flags, new, error,
    )  # fmt: skip
    if error[0] >= 0:
        field, m, k = (int(e) for e in error)
        where = f"run {m}" + (f", obstacle {k}" if k >= 0 else "")
        raise ControlInputError(f"{_k.FIELDS[field]}: not finite ({where})")
    return u, flags, new


@dataclass(frozen=True, eq=False)
class ControlOutput:
    """One run's control parts (5,) each: m/s for b's disk centre, rad/s for its axis angles.

    ``u_s`` and ``u_d`` act on the translation only; ``u_r``'s angle part is the approach
    limit's correction of the posture rates (zero unless the limit acts).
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


_ONES: dict[int, np.ndarray] = {}
_ZERO3 = np.zeros(3)


def _ones(K: int) -> np.ndarray:
    """A read-only (1, K) all-valid mask (cached: the loop asks for the same one each period)."""
    mask = _ONES.get(K)
    if mask is None:
        mask = np.ones((1, K), dtype=np.bool_)
        mask.flags.writeable = False
        _ONES[K] = mask
    return mask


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
    try:
        x3 = np.array((state, rate, goal), dtype=np.float64)
    except ValueError:
        x3 = np.empty(0)
    if x3.shape != (3, 5):
        for name, value in (("state", state), ("rate", rate), ("goal", goal)):
            if np.shape(value) != (5,):
                raise ControlInputError(f"{name}: expected 5 numbers, got shape {np.shape(value)}")
    if not (dt > 0.0 and np.isfinite(dt)):
        raise ControlInputError(f"dt: expected a finite time > 0 s, got {dt!r}")
    K = len(obstacles)
    if K:
        obs = np.array(  # records in slot order (_kernel.O_*)
            [
                np.concatenate(
                    (
                        (o.separation.distance, o.separation.penetration),  # type: ignore[attr-defined]
                        o.separation.normal,  # type: ignore[attr-defined]
                        o.separation.point_b,  # type: ignore[attr-defined]
                        o.separation.point_a,  # type: ignore[attr-defined]
                        o.axis,
                        o.base,
                        _ZERO3 if o.velocity is None else o.velocity,
                    )
                )
                for o in obstacles
            ]
        )
        if obs.shape != (K, _k.OBS_WIDTH):
            raise ControlInputError(
                f"obstacles: expected 3-vectors in every field, got records of {obs.shape}"
            )
        obs = obs.reshape(1, K, _k.OBS_WIDTH)
    else:
        obs = np.empty((1, 0, _k.OBS_WIDTH))
    if memory is None:
        memory = ControlMemory.initial(1)
    if memory.stuck.shape != (1,):
        raise ControlInputError(f"memory: expected the memory of one run, got {memory.stuck.shape[0]} runs")
    mem_f = np.array((memory.blocked_time, memory.free_time, memory.best_error, memory.since_progress))
    stuck = np.ascontiguousarray(memory.stuck, dtype=np.bool_)
    u, flags, new = _invoke(x3.reshape(3, 1, 5), obs, _ones(K), gains, stuck, mem_f, dt)
    return (
        ControlOutput(
            u[0, 0], u[1, 0], u[2, 0], u[3, 0], bool(flags[0, 0]), bool(flags[1, 0]), bool(flags[2, 0])
        ),
        ControlMemory(flags[3], new[0], new[1], new[2], new[3]),
    )

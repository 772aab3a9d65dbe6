"""The one control step: measured bodies and stage positions in, axis velocities and the four
forces out. ``microrig run`` (through :class:`daemon.runtime.control_adapter.PaperControl`)
and ``microrig simulate paper|experiment`` (:mod:`sim_backends.world_loop`) call
:func:`rig_step`; ``microrig simulate monte-carlo`` (:mod:`sim_backends.montecarlo`) calls
:func:`rig_step_batch`, of which :func:`rig_step` is the call for one rig (M = 1). Nothing
else turns measurements into commands, so what the simulations prove is what ships.

One step, over M rigs at once: separations of b with every other body (unless the caller
already has them, as the loop does for its hazard check) -> the other body's named cylinder
and the platform frame -> the state rate (finite difference, low-passed) -> the law of
:mod:`daemon.control.law` (:func:`~daemon.control.law.control_batch`) -> the adapter (posture
rates zeroed without posture control) -> :meth:`RigKinematics.axis_velocities_batch` ->
velocity and soft-limit caps (when limits are given: :func:`speed_scale` on the command as a
whole, then :func:`cap_velocities` per axis for the soft limits). Every stage is
element-wise over the M rigs, so a rig's result does not depend on the others (the tests
check it bit for bit against :func:`rig_step`).

Frames: bodies and positions in the rig (stage) frame; the goal, the state and the forces in
the platform frame of the lower arm (a is static there); SI units (m, rad, s).
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field

import numpy as np

from daemon.control.gains import ControlGains
from daemon.control.law import ControlMemory, Obstacle, ObstacleArrays, control_batch
from daemon.geometry.bodies import BodyPairSeparation
from daemon.geometry.cases import CASE_IDS, CASE_LABELS
from daemon.geometry.separation import separation_batch
from daemon.geometry.types import Body, Separation
from daemon.kinematics import RIG_AXES, RigKinematics, apply_t, positions_row

#: The name simulate's JSON reports as ``pipeline`` (the one-rig step).
PIPELINE = "daemon.control.step.rig_step"
#: The name the Monte Carlo's JSON reports as ``pipeline`` (the same step over M rigs).
PIPELINE_BATCH = "daemon.control.step.rig_step_batch"
#: The state-rate low-pass time constant the daemon ships with (s).
DEFAULT_RATE_FILTER_S = 0.05

_AXIS_INDEX = {name: i for i, name in enumerate(RIG_AXES)}


@dataclass(frozen=True)
class AxisLimit:
    """One axis's soft limits (m or rad) and top speed (m/s or rad/s)."""

    soft_min: float
    soft_max: float
    max_velocity: float


def cap_velocities(
    velocity: np.ndarray,
    position: np.ndarray | None,
    soft_min: np.ndarray,
    soft_max: np.ndarray,
    max_velocity: np.ndarray,
    approach_time_s: float,
) -> tuple[np.ndarray, np.ndarray]:
    """``velocity`` after the speed cap ``max_velocity`` and the soft limits (toward a limit at
    most ``remaining distance / approach_time_s``, so the axis creeps up to it), and where it
    was clipped; all arrays broadcast together (e.g. (M, n) velocities and positions, (n,)
    limits). A non-finite velocity becomes 0 (and counts as clipped). ``position`` None: no
    soft limits (the position is unknown)."""
    velocity = np.asarray(velocity, dtype=float)
    finite = np.isfinite(velocity)
    v = np.maximum(-max_velocity, np.minimum(max_velocity, np.where(finite, velocity, 0.0)))
    if position is not None:
        v_up = np.maximum(0.0, (soft_max - position) / approach_time_s)
        v_down = np.minimum(0.0, (soft_min - position) / approach_time_s)
        v = np.maximum(v_down, np.minimum(v_up, v))
    return v, ~finite | (v != velocity)


def speed_scale(velocity: np.ndarray, max_velocity: np.ndarray) -> np.ndarray:
    """Per rig (row of ``velocity`` (M, n), axes' top speeds (n,)), the factor <= 1 that brings
    its fastest axis, relative to its top speed, down to that speed: the whole command is
    scaled, so b still moves the way the law asked (the approach limit holds: a scaled-down
    velocity approaches no obstacle faster). Capping one axis alone would not: a goniometer
    capped while bx, by, bz still cancel its full turn moves b sideways, toward an obstacle
    the law was steering clear of."""
    with np.errstate(invalid="ignore"):
        worst = np.max(np.abs(velocity) / max_velocity, axis=1, initial=0.0)
    return np.where(worst > 1.0, 1.0 / worst, 1.0)


def cap_velocity(
    velocity: float, position: float | None, limit: AxisLimit, approach_time_s: float
) -> tuple[float, bool]:
    """:func:`cap_velocities` of one axis: the capped velocity and ``True`` when clipped."""
    v, clipped = cap_velocities(
        np.float64(velocity), None if position is None else np.float64(position),
        limit.soft_min, limit.soft_max, limit.max_velocity, approach_time_s,
    )  # fmt: skip
    return float(v), bool(clipped)


@dataclass(frozen=True)
class StepSettings:
    """What stays fixed between steps.

    Attributes:
        kinematics: the rig's geometry.
        gains: the law's gains (margin r included).
        controlled: name of body b (on the upper arm).
        control_posture: drive b's two axis angles too; off, their rates are zeroed.
        rate_filter_s: time constant (s) of the state-rate low-pass (vision noise would
            otherwise reach the stages amplified by 1/period); 0 is no filter.
        axis_limits: per axis, the caps applied to the velocities returned: the command is
            scaled as a whole so that no axis exceeds its top speed (:func:`speed_scale`),
            then each axis creeps to its soft limits (:func:`cap_velocities`). Empty when the
            caller applies caps itself (the loop's :class:`~daemon.runtime.actuation.RigAxes`
            calls :func:`cap_velocity` per axis when it sends them, and counts what it
            clipped).
        approach_time_s: see :func:`cap_velocities`.
    """

    kinematics: RigKinematics
    gains: ControlGains
    controlled: str = "b"
    control_posture: bool = False
    rate_filter_s: float = DEFAULT_RATE_FILTER_S
    axis_limits: Mapping[str, AxisLimit] = field(default_factory=dict)
    approach_time_s: float = 0.1


# ----------------------------------------------------------------------------- batch values


@dataclass(frozen=True, eq=False)
class BodyArrays:
    """One body's C cylinders in each of M rigs (rig frame): end-disk centres ``base`` and unit
    main axes ``axis`` (M, C, 3) (m); ``length`` (``inf`` allowed) and ``diameter`` (C,) (m),
    the same in every rig."""

    base: np.ndarray
    axis: np.ndarray
    length: np.ndarray
    diameter: np.ndarray

    @classmethod
    def of(cls, body: Body) -> BodyArrays:
        """One rig's (M = 1) arrays of ``body``."""
        cyl = body.cylinders
        return cls(
            np.array([[c.base for c in cyl]]),
            np.array([[c.axis for c in cyl]]),
            np.array([c.length for c in cyl]),
            np.array([c.diameter for c in cyl]),
        )


@dataclass(frozen=True, eq=False)
class StepMemoryBatch:
    """What one step leaves for the next, per rig: the law's memory, the last state (M, 5)
    (None before the first step) and its rate (M, 5)."""

    law: ControlMemory
    state: np.ndarray | None
    rate: np.ndarray

    @classmethod
    def initial(cls, runs: int) -> StepMemoryBatch:
        return cls(ControlMemory.initial(runs), None, np.zeros((runs, 5)))

    def subset(self, keep: np.ndarray) -> StepMemoryBatch:
        """The memory of the rigs ``keep`` selects (a boolean mask or indices)."""
        law = self.law
        return StepMemoryBatch(
            ControlMemory(
                law.stuck[keep], law.blocked_time[keep], law.free_time[keep], law.best_error[keep],
                law.since_progress[keep],
            ),
            None if self.state is None else self.state[keep],
            self.rate[keep],
        )  # fmt: skip


@dataclass(frozen=True, eq=False)
class BatchStepOutput:
    """One step's result per rig: the four parts and their sum ``u`` (M, 5) (platform frame:
    m/s then rad/s, after the adapter), the axis velocities (M, 7) (:data:`RIG_AXES` order,
    after the caps), b's measured state and rate (M, 5), the obstacles the law saw (platform
    frame; obstacle k is ``obstacle_names[k]``, its cylinder ``obstacle_cylinders[:, k]``, its
    case ``obstacle_cases[:, k]``) and the law's flags (M,)."""

    u_a: np.ndarray
    u_r: np.ndarray
    u_s: np.ndarray
    u_d: np.ndarray
    u: np.ndarray
    axis_velocities: np.ndarray
    state: np.ndarray
    rate: np.ndarray
    obstacles: ObstacleArrays
    obstacle_names: tuple[str, ...]
    obstacle_cylinders: np.ndarray
    obstacle_cases: np.ndarray
    repulsion_active: np.ndarray
    stuck: np.ndarray
    contact: np.ndarray


@dataclass(frozen=True, eq=False)
class _Pair:
    """b against one other body, per rig, rig frame, with the other body as "a" (``normal``
    moves b away): its cylinder index (M,), the separation's fields and case ids."""

    other: str
    cylinder: np.ndarray
    distance: np.ndarray
    penetration: np.ndarray
    normal: np.ndarray
    point_obstacle: np.ndarray
    point_b: np.ndarray
    case_id: np.ndarray


def _oriented(
    other: str, b_first: bool, cyl_a: np.ndarray, cyl_b: np.ndarray, distance: np.ndarray,
    penetration: np.ndarray, point_a: np.ndarray, point_b: np.ndarray, normal: np.ndarray,
    case_id: np.ndarray,
) -> _Pair:  # fmt: skip
    """A separation of the pair (i < j in the bodies' order; body i is "a") turned so that the
    other body is the obstacle "a" and b is "b"."""
    if not b_first:
        return _Pair(other, cyl_a, distance, penetration, normal, point_a, point_b, case_id)
    return _Pair(other, cyl_b, distance, penetration, -normal, point_b, point_a, case_id)


def controlled_pairs(bodies: Mapping[str, BodyArrays], controlled: str) -> list[_Pair]:
    """Per other body (in the bodies' order), its closest cylinder pair with b in every rig:
    :func:`~daemon.geometry.bodies.body_separations` restricted to b's pairs (the earlier body
    of a pair is the reference "a"; ties keep the first cylinder pair), over M rigs with
    :func:`~daemon.geometry.separation_batch` (row for row the same bits as ``separation``)."""
    names = list(bodies)
    ib = names.index(controlled)
    out = []
    for io, other in enumerate(names):
        if io == ib:
            continue
        pair = (bodies[other], bodies[controlled])
        first, second = pair if io < ib else pair[::-1]
        best = None
        for p in range(first.base.shape[1]):
            for q in range(second.base.shape[1]):
                sep = separation_batch(
                    first.base[:, p], first.axis[:, p], first.length[p], first.diameter[p],
                    second.base[:, q], second.axis[:, q], second.length[q], second.diameter[q],
                )  # fmt: skip
                key = sep.distance - sep.penetration
                m = key.shape[0]
                if best is None:
                    best = [np.full(m, p), np.full(m, q), sep.distance, sep.penetration, sep.point_a,
                            sep.point_b, sep.normal, sep.case_id, key]  # fmt: skip
                    continue
                take = key < best[8]
                new = (p, q, sep.distance, sep.penetration, sep.point_a, sep.point_b, sep.normal,
                       sep.case_id, key)  # fmt: skip
                for f in range(9):
                    cond = take if np.ndim(best[f]) == 1 else take[:, None]
                    best[f] = np.where(cond, new[f], best[f])
        assert best is not None  # a Body has at least one cylinder
        out.append(_oriented(other, io > ib, *best[:8]))
    return out


def _given_pairs(pairs: Sequence[BodyPairSeparation], controlled: str) -> list[_Pair]:
    """The caller's one-rig pairs (:func:`~daemon.geometry.bodies.body_separations`) with b,
    as M = 1 pairs."""
    out = []
    for pair in pairs:
        if controlled not in (pair.body_a, pair.body_b):
            continue
        sep: Separation = pair.separation
        out.append(
            _oriented(
                pair.body_b if pair.body_a == controlled else pair.body_a,
                pair.body_a == controlled,
                np.array([pair.cylinder_a]), np.array([pair.cylinder_b]),
                np.array([sep.distance]), np.array([sep.penetration]), np.array([sep.point_a]),
                np.array([sep.point_b]), np.array([sep.normal]), np.array([CASE_IDS[sep.case]]),
            )  # fmt: skip
        )
    return out


def _platform_obstacles(
    bodies: Mapping[str, BodyArrays], pairs: Sequence[_Pair], R: np.ndarray, origin: np.ndarray
) -> ObstacleArrays:
    """The pairs as the law's (M, K) obstacles in the platform frame (rotation ``R`` (M, 3, 3),
    origin (M, 3)): each other body's named cylinder as the obstacle's axis and base."""
    M = R.shape[0]
    K = len(pairs)
    rows = np.arange(M)
    shape3 = (M, K, 3)
    normal, point_b, point_obs, axis, base = (np.empty(shape3) for _ in range(5))
    for k, pair in enumerate(pairs):
        other = bodies[pair.other]
        normal[:, k] = apply_t(R, pair.normal)
        point_b[:, k] = apply_t(R, pair.point_b - origin)
        point_obs[:, k] = apply_t(R, pair.point_obstacle - origin)
        axis[:, k] = apply_t(R, other.axis[rows, pair.cylinder])
        base[:, k] = apply_t(R, other.base[rows, pair.cylinder] - origin)
    scalar = (M, K)
    return ObstacleArrays(
        distance=np.stack([p.distance for p in pairs], axis=1) if K else np.empty(scalar),
        penetration=np.stack([p.penetration for p in pairs], axis=1) if K else np.empty(scalar),
        normal=normal, point_b=point_b, point_obstacle=point_obs, axis=axis, base=base,
        velocity=np.zeros(shape3), valid=np.ones(scalar, dtype=bool),
    )  # fmt: skip


def _caps(limits: Mapping[str, AxisLimit]) -> tuple[np.ndarray, ...] | None:
    """The limits of the rig's axes among ``limits`` as arrays: columns, soft min, soft max, top
    speed; None when there are none."""
    named = [(_AXIS_INDEX[name], lim) for name, lim in limits.items() if name in _AXIS_INDEX]
    if not named:
        return None
    return (
        np.array([j for j, _ in named]),
        np.array([lim.soft_min for _, lim in named]),
        np.array([lim.soft_max for _, lim in named]),
        np.array([lim.max_velocity for _, lim in named]),
    )


def _filtered_rate(memory: StepMemoryBatch, state: np.ndarray, period_s: float, tau: float) -> np.ndarray:
    """The state's finite difference over the period, low-passed (0 on the first step)."""
    if memory.state is None or not period_s > 0:
        return memory.rate
    diff = state - memory.state
    diff[:, 3:5] = (diff[:, 3:5] + math.pi) % (2 * math.pi) - math.pi
    raw = diff / period_s
    alpha = period_s / (tau + period_s)
    return memory.rate + alpha * (raw - memory.rate)


def rig_step_batch(
    settings: StepSettings,
    bodies: Mapping[str, BodyArrays],
    axis_positions: np.ndarray,
    goal_state: np.ndarray,
    period_s: float,
    memory: StepMemoryBatch,
    pairs: Sequence[_Pair] | None = None,
) -> tuple[BatchStepOutput, StepMemoryBatch]:
    """One control step for M rigs toward ``goal_state`` (M, 5) (platform frame: b's disk
    centre, then its axis angles), from the measured ``bodies`` (rig frame, by name; b and
    every other body, the same bodies in every rig) and the stages' ``axis_positions`` (M, 7)
    (:data:`RIG_AXES` order).

    ``pairs`` (internal: :func:`rig_step` passes the loop's) replaces the separations
    computed here. Returns the output and the memory to pass in next time.
    """
    kin = settings.kinematics
    if settings.controlled not in bodies:
        raise ValueError(f"body {settings.controlled} is not measured")
    q = np.asarray(axis_positions, dtype=float)
    frames = R, origin = kin.platform_frames(q)
    b = bodies[settings.controlled]
    state = kin.states_of(b.base[:, 0], b.axis[:, 0], q, frames)
    rate = _filtered_rate(memory, state, period_s, settings.rate_filter_s)
    if pairs is None:
        pairs = controlled_pairs(bodies, settings.controlled)
    obstacles = _platform_obstacles(bodies, pairs, R, origin)
    goal = np.asarray(goal_state, dtype=float)
    out, law_memory = control_batch(state, rate, goal, obstacles, settings.gains, memory.law, period_s)
    parts = [out.u_a, out.u_r, out.u_s, out.u_d]
    if not settings.control_posture:
        for p in parts:
            p[:, 3:5] = 0.0
    u = parts[0] + parts[1] + parts[2] + parts[3]
    velocities = kin.axis_velocities_batch(u, q, frames)
    caps = _caps(settings.axis_limits)
    if caps is not None:
        cols, low, high, top = caps
        velocities *= speed_scale(velocities[:, cols], top)[:, None]
        velocities[:, cols] = cap_velocities(velocities[:, cols], q[:, cols], low, high, top,
                                             settings.approach_time_s)[0]  # fmt: skip
    M = q.shape[0]
    result = BatchStepOutput(
        parts[0], parts[1], parts[2], parts[3], u, velocities, state, rate, obstacles,
        tuple(p.other for p in pairs),
        np.stack([p.cylinder for p in pairs], axis=1) if pairs else np.empty((M, 0), dtype=np.int64),
        np.stack([p.case_id for p in pairs], axis=1) if pairs else np.empty((M, 0), dtype=np.int64),
        out.repulsion_active, out.stuck, out.contact,
    )  # fmt: skip
    return result, StepMemoryBatch(law_memory, state, rate)


# ----------------------------------------------------------------------------- one rig


@dataclass(frozen=True)
class StepMemory:
    """What one step leaves for the next: the law's memory, the last state and its rate."""

    law: ControlMemory | None = None
    state: np.ndarray | None = None
    rate: np.ndarray = field(default_factory=lambda: np.zeros(5))


@dataclass(frozen=True, eq=False)
class StepOutput:
    """One step's result: the four parts and their sum ``u`` (platform frame, (5,): m/s then
    rad/s, after the adapter), the axis velocities (after the caps), b's measured state and
    rate, the obstacles the law saw and its flags."""

    u_a: np.ndarray
    u_r: np.ndarray
    u_s: np.ndarray
    u_d: np.ndarray
    u: np.ndarray
    axis_velocities: dict[str, float]
    state: np.ndarray
    rate: np.ndarray
    obstacles: tuple[Obstacle, ...]
    repulsion_active: bool
    stuck: bool
    contact: bool


def full_positions(axis_positions: Mapping[str, float] | None) -> dict[str, float]:
    """Every rig axis (the kinematics needs all seven); axes the rig does not have are at 0."""
    q = dict.fromkeys(RIG_AXES, 0.0)
    if axis_positions:
        q.update({k: float(v) for k, v in axis_positions.items() if k in q})
    return q


def rig_step(
    settings: StepSettings,
    bodies: Mapping[str, Body],
    axis_positions: Mapping[str, float],
    goal_state: np.ndarray,
    period_s: float,
    memory: StepMemory,
    pairs: Sequence[BodyPairSeparation] | None = None,
) -> tuple[StepOutput, StepMemory]:
    """One control step toward ``goal_state`` (5,) (platform frame: b's disk centre, then its
    axis angles), from the measured ``bodies`` and the stages' ``axis_positions`` (rig frame):
    :func:`rig_step_batch` for one rig.

    ``pairs`` are :func:`~daemon.geometry.bodies.body_separations` of ``bodies`` in their
    order, when the caller has them already; otherwise they are computed here.
    Returns the output and the memory to pass in next time.
    """
    if settings.controlled not in bodies:
        raise ValueError(f"body {settings.controlled} is not measured")
    arrays = {name: BodyArrays.of(body) for name, body in bodies.items()}
    given = None if pairs is None else _given_pairs(pairs, settings.controlled)
    batch_memory = StepMemoryBatch(
        ControlMemory.initial(1) if memory.law is None else memory.law,
        None if memory.state is None else memory.state[None],
        np.asarray(memory.rate, dtype=float)[None],
    )
    goal = np.asarray(goal_state, dtype=float)[None]
    q = positions_row(full_positions(axis_positions))
    out, new = rig_step_batch(settings, arrays, q, goal, period_s, batch_memory, given)
    obs = out.obstacles
    obstacles = tuple(
        Obstacle(
            Separation(
                float(obs.distance[0, k]), obs.point_obstacle[0, k], obs.point_b[0, k], obs.normal[0, k],
                float(obs.penetration[0, k]), CASE_LABELS[int(out.obstacle_cases[0, k])],
            ),
            obs.axis[0, k], obs.base[0, k], obs.velocity[0, k],
        )  # fmt: skip
        for k in range(len(out.obstacle_names))
    )
    result = StepOutput(
        out.u_a[0], out.u_r[0], out.u_s[0], out.u_d[0], out.u[0],
        dict(zip(RIG_AXES, out.axis_velocities[0].tolist(), strict=True)), out.state[0], out.rate[0],
        obstacles, bool(out.repulsion_active[0]), bool(out.stuck[0]), bool(out.contact[0]),
    )  # fmt: skip
    assert new.state is not None
    return result, StepMemory(new.law, new.state[0], new.rate[0])

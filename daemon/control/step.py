"""The one control step: measured bodies and stage positions in, axis velocities and the four
forces out. ``microrig run`` (through :class:`daemon.runtime.control_adapter.PaperControl`)
and every ``microrig simulate`` command (:mod:`sim_backends.world_loop`,
:mod:`sim_backends.montecarlo`) call :func:`rig_step`; nothing else turns measurements into
commands, so what the simulations prove is what ships.

One step: separations (unless the caller already has them, as the loop does for its hazard
check) -> obstacle choice and the platform frame -> the state rate (finite difference,
low-passed) -> the law of :mod:`daemon.control.law` -> the adapter (posture rates zeroed
without posture control) -> :meth:`RigKinematics.axis_velocities` -> velocity and soft-limit
caps (:func:`cap_velocity`, when limits are given).

Frames: bodies and positions in the rig (stage) frame; the goal, the state and the forces in
the platform frame of the lower arm (a is static there); SI units (m, rad, s).
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field

import numpy as np

from daemon.control.gains import ControlGains
from daemon.control.law import ControlMemory, Obstacle, control_step
from daemon.geometry.bodies import BodyPairSeparation, body_separations
from daemon.geometry.types import Body, Separation
from daemon.kinematics import RIG_AXES, RigKinematics

#: The name simulate's JSON reports as ``pipeline``.
PIPELINE = "daemon.control.step.rig_step"
#: The state-rate low-pass time constant the daemon ships with (s).
DEFAULT_RATE_FILTER_S = 0.05

_ZERO3 = np.zeros(3)
_ZERO2 = np.zeros(2)


@dataclass(frozen=True)
class AxisLimit:
    """One axis's soft limits (m or rad) and top speed (m/s or rad/s)."""

    soft_min: float
    soft_max: float
    max_velocity: float


def cap_velocity(
    velocity: float, position: float | None, limit: AxisLimit, approach_time_s: float
) -> tuple[float, bool]:
    """``velocity`` after the speed cap and the soft limits (toward a limit at most
    ``remaining distance / approach_time_s``, so the axis creeps up to it); ``True`` when
    clipped. A non-finite velocity becomes 0 (and counts as clipped)."""
    if not math.isfinite(velocity):
        return 0.0, True
    v = max(-limit.max_velocity, min(limit.max_velocity, velocity))
    if position is not None:
        v_up = max(0.0, (limit.soft_max - position) / approach_time_s)
        v_down = min(0.0, (limit.soft_min - position) / approach_time_s)
        v = max(v_down, min(v_up, v))
    return v, v != velocity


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
        axis_limits: per axis, the caps applied to the velocities returned; empty when the
            caller applies them itself (the loop's :class:`~daemon.runtime.actuation.RigAxes`
            calls :func:`cap_velocity` when it sends them, and counts what it clipped).
        approach_time_s: see :func:`cap_velocity`.
    """

    kinematics: RigKinematics
    gains: ControlGains
    controlled: str = "b"
    control_posture: bool = False
    rate_filter_s: float = DEFAULT_RATE_FILTER_S
    axis_limits: Mapping[str, AxisLimit] = field(default_factory=dict)
    approach_time_s: float = 0.1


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
    axis angles), from the measured ``bodies`` and the stages' ``axis_positions`` (rig frame).

    ``pairs`` are :func:`~daemon.geometry.bodies.body_separations` of ``bodies`` in their
    order, when the caller has them already; otherwise they are computed here.
    Returns the output and the memory to pass in next time.
    """
    kin = settings.kinematics
    if settings.controlled not in bodies:
        raise ValueError(f"body {settings.controlled} is not measured")
    q = full_positions(axis_positions)
    state = kin.state_of(bodies[settings.controlled], q)
    rate = _filtered_rate(memory, state, period_s, settings.rate_filter_s)
    if pairs is None:
        pairs = body_separations(list(bodies.values())) if len(bodies) >= 2 else []
    obstacles = platform_obstacles(kin, bodies, pairs, settings.controlled, q)
    out, law_memory = control_step(
        state, rate, np.asarray(goal_state, dtype=float), obstacles, settings.gains, memory.law, period_s
    )
    parts = [out.u_a, out.u_r, out.u_s, out.u_d]
    if not settings.control_posture:
        parts = [np.concatenate([p[:3], _ZERO2]) for p in parts]
    u = parts[0] + parts[1] + parts[2] + parts[3]
    velocities = kin.axis_velocities(u, q)
    for name, limit in settings.axis_limits.items():
        if name in velocities:
            velocities[name] = cap_velocity(velocities[name], q[name], limit, settings.approach_time_s)[0]
    result = StepOutput(
        parts[0], parts[1], parts[2], parts[3], u, velocities, state, rate, tuple(obstacles),
        out.repulsion_active, out.stuck, out.contact,
    )  # fmt: skip
    return result, StepMemory(law_memory, state, rate)


def _filtered_rate(memory: StepMemory, state: np.ndarray, period_s: float, tau: float) -> np.ndarray:
    """The state's finite difference over the period, low-passed (0 on the first step)."""
    if memory.state is None or not period_s > 0:
        return memory.rate
    diff = state - memory.state
    diff[3:5] = (diff[3:5] + math.pi) % (2 * math.pi) - math.pi
    raw = diff / period_s
    alpha = period_s / (tau + period_s)
    return memory.rate + alpha * (raw - memory.rate)


def platform_obstacles(
    kinematics: RigKinematics,
    bodies: Mapping[str, Body],
    pairs: Sequence[BodyPairSeparation],
    controlled: str,
    axis_positions: Mapping[str, float],
) -> list[Obstacle]:
    """Every pair with b as an :class:`Obstacle` in the platform frame: the other body as
    ``a`` (its cylinder the one the pair names), b as ``b``."""
    R = kinematics.platform_rotation(axis_positions)
    P = kinematics.platform_origin(axis_positions)
    out = []
    for pair in pairs:
        if controlled not in (pair.body_a, pair.body_b):
            continue
        sep: Separation = pair.separation
        if pair.body_b == controlled:
            other, index = pair.body_a, pair.cylinder_a
            p_obstacle, p_b, normal = sep.point_a, sep.point_b, sep.normal
        else:  # flip so that the obstacle is "a" and b is "b"
            other, index = pair.body_b, pair.cylinder_b
            p_obstacle, p_b, normal = sep.point_b, sep.point_a, -sep.normal
        cyl = bodies[other].cylinders[index]
        flipped = Separation(
            sep.distance, R.T @ (p_obstacle - P), R.T @ (p_b - P), R.T @ normal, sep.penetration, sep.case
        )
        out.append(Obstacle(flipped, R.T @ cyl.axis, R.T @ (cyl.base - P), _ZERO3))
    return out

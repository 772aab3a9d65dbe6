"""A closed loop in the simulated world, stepped in lockstep with a :class:`SimClock`:
measure -> :func:`daemon.control.step.rig_step` (the daemon's own step: separations,
obstacle choice, platform frame, rate filter, law, kinematics, caps) -> stage velocities.

The same step as the daemon's 50 Hz loop, with the simulated world in place of cameras and
stages. The step sees only measurements (noisy if the world's noise is on); the figures of
merit use the true poses. Frames: the goal and the trace in the lower platform's (see
:mod:`daemon.kinematics`); metres, radians, seconds.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field

import numpy as np

from daemon.control import ControlGains, angles_from_axis, axis_from_angles, wrap_angle
from daemon.control.step import (
    DEFAULT_RATE_FILTER_S,
    PIPELINE,
    AxisLimit,
    StepMemory,
    StepSettings,
    rig_step,
)
from daemon.geometry.bodies import body_separations
from daemon.geometry.types import Body, Cylinder, Separation
from sim_backends.motion import AxisDynamics
from sim_backends.world import SimClock, SimWorld

__all__ = ["PIPELINE", "LoopTrace", "closest_pair", "min_clearance", "run_closed_loop", "summarise"]


def _clearance(sep: Separation) -> float:
    return -sep.penetration if sep.penetration > 0.0 else sep.distance


def closest_pair(obstacle: Body, b: Body) -> tuple[Separation, Cylinder]:
    """The separation (obstacle as a, b as b) of the closest cylinder pair, and the obstacle's
    cylinder in it (the geometry's :func:`body_separations`, the choice the step makes)."""
    pair = body_separations([obstacle, b])[0]
    return pair.separation, obstacle.cylinders[pair.cylinder_a]


def state_of_body(body: Body) -> np.ndarray:
    c = body.cylinders[0]
    return np.concatenate([c.base, angles_from_axis(c.axis)])


def min_clearance(obstacles: Sequence[Body], b: Body) -> float:
    return min(_clearance(closest_pair(o, b)[0]) for o in obstacles)


def axis_limits(dynamics: Mapping[str, AxisDynamics]) -> dict[str, AxisLimit]:
    """The step's caps for simulated stages: their top speed, their travel as soft limits."""
    return {name: AxisLimit(d.hard_min, d.hard_max, d.max_velocity) for name, d in dynamics.items()}


def straight_line_min_clearance(
    obstacles: Sequence[Body], b_template: Cylinder, start: np.ndarray, goal: np.ndarray, samples: int = 401
) -> float:
    """Smallest clearance of b moved straight from ``start`` to ``goal`` (5-D states, angles
    interpolated linearly), a single-cylinder b of ``b_template``'s size."""
    delta = goal - start
    delta[3:5] = wrap_angle(delta[3:5])
    best = math.inf
    for t in np.linspace(0.0, 1.0, samples):
        x = start + t * delta
        b = Body("b", (Cylinder(x[:3], axis_from_angles(x[3:5]), b_template.length, b_template.diameter),))
        best = min(best, min_clearance(obstacles, b))
    return best


@dataclass
class LoopTrace:
    """Per step k (time ``t[k]`` before the command): true state of b (platform frame), true
    and measured clearance to the nearest obstacle, the four control parts, flags."""

    t: list[float] = field(default_factory=list)
    state: list[np.ndarray] = field(default_factory=list)
    clearance: list[float] = field(default_factory=list)
    measured_clearance: list[float] = field(default_factory=list)
    parts: list[np.ndarray] = field(default_factory=list)
    repulsion: list[bool] = field(default_factory=list)
    stuck: list[bool] = field(default_factory=list)
    contact: list[bool] = field(default_factory=list)
    compute_s: float = 0.0


def run_closed_loop(
    world: SimWorld,
    clock: SimClock,
    goal: np.ndarray,
    gains: ControlGains,
    dt: float,
    steps: int,
    moving: str = "b",
    before_step: Callable[[int, float], None] | None = None,
    rate_filter_s: float = DEFAULT_RATE_FILTER_S,
    until: Callable[[np.ndarray], bool] | None = None,
) -> LoopTrace:
    """Run ``steps`` control periods of ``dt`` s toward ``goal`` (5,) (platform frame), with
    posture control (the simulated rig has its goniometers).

    ``before_step(k, t)`` is called first in every period (disturbances are injected there);
    ``until(true_state)`` ends the run early when it returns True (after that step's record).
    ``compute_s`` of the trace is the wall time spent in the step only.
    """
    kin = world.kinematics
    settings = StepSettings(
        kin, gains, moving, control_posture=True, rate_filter_s=rate_filter_s,
        axis_limits=axis_limits({name: axis.limits for name, axis in world.axes.items()}),
    )  # fmt: skip
    trace = LoopTrace()
    memory = StepMemory()
    goal = np.asarray(goal, dtype=float)
    for k in range(steps):
        t = clock()
        if before_step is not None:
            before_step(k, t)
        q = world.axis_positions()
        measured = world.measure()
        truth = world.true_bodies(q)

        start = time.perf_counter()
        out, memory = rig_step(settings, measured, q, goal, dt, memory)
        trace.compute_s += time.perf_counter() - start

        world.command_velocity(out.axis_velocities)

        b_true = kin.to_platform(truth[moving], q)
        others_true = [kin.to_platform(body, q) for name, body in truth.items() if name != moving]
        true_state = state_of_body(b_true)
        trace.t.append(t)
        trace.state.append(true_state)
        trace.clearance.append(min_clearance(others_true, b_true))
        trace.measured_clearance.append(min(_clearance(o.separation) for o in out.obstacles))
        trace.parts.append(np.stack([out.u_a, out.u_r, out.u_s, out.u_d]))
        trace.repulsion.append(out.repulsion_active)
        trace.stuck.append(out.stuck)
        trace.contact.append(out.contact)
        clock.advance(dt)
        if until is not None and until(true_state):
            break
    return trace


def summarise(trace: LoopTrace, goal: np.ndarray, straight_min: float) -> dict[str, object]:
    """The figures of ``microrig simulate``'s JSON."""
    final = trace.state[-1]
    axis_err = float(
        np.arccos(np.clip(np.dot(axis_from_angles(final[3:5]), axis_from_angles(goal[3:5])), -1.0, 1.0))
    )
    clearance = np.array(trace.clearance)
    return {
        "straight_line_collides": bool(straight_min <= 0.0),
        "straight_line_min_clearance_m": float(straight_min),
        "collided": bool(np.any(clearance <= 0.0)),
        "min_clearance_m": float(clearance.min()),
        "final_position_error_m": float(np.linalg.norm(final[:3] - goal[:3])),
        "final_posture_error_rad": axis_err,
        "repulsion_active_steps": int(sum(trace.repulsion)),
        "stuck_steps": int(sum(trace.stuck)),
        "contact_steps": int(sum(trace.contact)),
        "steps": len(trace.t),
        "compute_s": float(trace.compute_s),
        "pipeline": PIPELINE,
    }

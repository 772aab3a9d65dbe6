"""Refusing goals that the controller can never reach safely."""

from __future__ import annotations

from collections.abc import Callable, Sequence

import numpy as np

from daemon.control.errors import ControlInputError, GoalRejectedError
from daemon.control.pose import axis_from_angles
from daemon.geometry.types import Body, Cylinder


def body_at_state(template: Body, state: np.ndarray, reference: np.ndarray | None = None) -> Body:
    """Body b moved rigidly so that its first cylinder's disk centre and axis match ``state``
    (5,) = [C0 (m), alpha, beta (rad)]. ``reference`` is the state ``template`` is at; by
    default the one of its first cylinder."""
    state = np.asarray(state, dtype=float)
    if state.shape != (5,) or not np.all(np.isfinite(state)):
        raise ControlInputError(f"goal: expected 5 finite numbers, got {state.tolist()}")
    first = template.cylinders[0]
    new_axis = axis_from_angles(state[3:5])
    old_axis = first.axis if reference is None else axis_from_angles(np.asarray(reference)[3:5])
    old_base = first.base if reference is None else np.asarray(reference)[:3]
    R = _rotation_between(old_axis, new_axis)
    cylinders = tuple(
        Cylinder(state[:3] + R @ (c.base - old_base), R @ c.axis, c.length, c.diameter)
        for c in template.cylinders
    )
    return Body(template.name, cylinders)


def _rotation_between(u: np.ndarray, v: np.ndarray) -> np.ndarray:
    """The smallest rotation taking unit u onto unit v (Rodrigues)."""
    u = u / np.linalg.norm(u)
    v = v / np.linalg.norm(v)
    w = np.cross(u, v)
    c = float(np.dot(u, v))
    if c < -1.0 + 1e-12:  # opposite: turn by pi about any perpendicular axis
        p = np.cross(u, [1.0, 0.0, 0.0])
        if np.linalg.norm(p) < 1e-6:
            p = np.cross(u, [0.0, 1.0, 0.0])
        p /= np.linalg.norm(p)
        return 2.0 * np.outer(p, p) - np.eye(3)
    W = np.array([[0.0, -w[2], w[1]], [w[2], 0.0, -w[0]], [-w[1], w[0], 0.0]])
    return np.eye(3) + W + W @ W / (1.0 + c)


def signed_clearance(a: Body, b: Body, separation: Callable[[Cylinder, Cylinder], object]) -> float:
    """Smallest signed clearance (m; negative = overlap depth) over the cylinder pairs."""
    best = np.inf
    for ca in a.cylinders:
        for cb in b.cylinders:
            sep = separation(ca, cb)
            value = -sep.penetration if sep.penetration > 0.0 else sep.distance  # type: ignore[attr-defined]
            best = min(best, float(value))
    return best


def check_goal(
    goal: np.ndarray,
    body_b: Body,
    obstacles: Sequence[Body],
    margin: float,
    separation: Callable[[Cylinder, Cylinder], object] | None = None,
    reference: np.ndarray | None = None,
) -> None:
    """Raise :class:`GoalRejectedError` when b at ``goal`` (5,) would overlap an obstacle or lie
    within its repulsion margin (clearance < ``margin``, m): the attraction would then fight the
    repulsion forever. ``separation`` defaults to :func:`daemon.geometry.separation`."""
    if separation is None:
        from daemon.geometry import separation as geometry_separation

        separation = geometry_separation
    moved = body_at_state(body_b, goal, reference)
    for obstacle in obstacles:
        clearance = signed_clearance(obstacle, moved, separation)
        if clearance < margin:
            raise GoalRejectedError(obstacle.name, clearance, margin)

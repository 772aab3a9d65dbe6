"""Test helpers: an exact separation for parallel vertical cylinders (circles in the x-y
plane, overlapping in height), independent of daemon.geometry."""

from __future__ import annotations

import numpy as np

from daemon.control import Obstacle
from daemon.geometry.types import Separation


def circle_separation(
    center_o: np.ndarray, radius_o: float, center_b: np.ndarray, radius_b: float
) -> Separation:
    """Obstacle and b as parallel vertical cylinders: closest points at the height of b's
    disk centre; the normal is horizontal from the obstacle's axis toward b's."""
    delta = np.array([center_b[0] - center_o[0], center_b[1] - center_o[1], 0.0])
    dist = float(np.linalg.norm(delta))
    n = delta / dist
    z = float(center_b[2])
    p_o = np.array([center_o[0], center_o[1], z]) + radius_o * n
    p_b = np.array([center_b[0], center_b[1], z]) - radius_b * n
    gap = dist - radius_o - radius_b
    return Separation(max(gap, 0.0), p_o, p_b, n, max(-gap, 0.0), "test")


def circle_obstacle(center_o, radius_o, center_b, radius_b) -> Obstacle:
    center_o = np.asarray(center_o, dtype=float)
    sep = circle_separation(center_o, radius_o, np.asarray(center_b, dtype=float), radius_b)
    return Obstacle(sep, np.array([0.0, 0.0, -1.0]), center_o)


def vertical_state(center) -> np.ndarray:
    """State of b with its axis along +z (alpha = beta = 0)."""
    return np.array([center[0], center[1], center[2], 0.0, 0.0], dtype=float)


def circle_obstacle_arrays(center_o: np.ndarray, radius_o: float, center_b: np.ndarray, radius_b: float):
    """Batch form of :func:`circle_obstacle`: centres (M, 3) -> ObstacleArrays (M, 1)."""
    from daemon.control import ObstacleArrays

    M = center_b.shape[0]
    delta = center_b - center_o
    delta[:, 2] = 0.0
    dist = np.linalg.norm(delta, axis=1)
    n = delta / dist[:, None]
    z = center_b[:, 2:3]
    p_o = np.concatenate([center_o[:, :2], z], axis=1) + radius_o * n
    p_b = np.concatenate([center_b[:, :2], z], axis=1) - radius_b * n
    gap = dist - radius_o - radius_b

    def k(v):
        return v[:, None, ...]

    return ObstacleArrays(
        distance=k(np.maximum(gap, 0.0)),
        penetration=k(np.maximum(-gap, 0.0)),
        normal=k(n),
        point_b=k(p_b),
        point_obstacle=k(p_o),
        axis=k(np.tile([0.0, 0.0, -1.0], (M, 1))),
        base=k(center_o.copy()),
        velocity=np.zeros((M, 1, 3)),
        valid=np.ones((M, 1), dtype=bool),
    )

"""The controlled state of body b: its end-disk centre and two angles of its main axis.

State ``x = [cx, cy, cz, alpha, beta]``: ``c`` = centre C0_b of b's end disk (m) and the axis
``d_b = R_y(beta) R_x(alpha) z = [cos(a) sin(b), -sin(a), cos(a) cos(b)]`` (rad). The angles are
the rotations about x then y that tilt +z onto the axis: regular for every axis with a positive
z component or not along ±y (b hangs from the upper arm with ``d_b`` near +z, where they are
smooth; the singularity ``cos(alpha) = 0`` is an axis along ±y).

All functions take arrays with any leading batch shape ``(..., 3)`` / ``(..., 2)``.
"""

from __future__ import annotations

import numpy as np


def axis_from_angles(angles: np.ndarray) -> np.ndarray:
    """Unit axis ``(..., 3)`` from angles ``(..., 2)`` = (alpha, beta) in rad."""
    angles = np.asarray(angles, dtype=float)
    a, b = angles[..., 0], angles[..., 1]
    ca = np.cos(a)
    return np.stack([ca * np.sin(b), -np.sin(a), ca * np.cos(b)], axis=-1)


def angles_from_axis(axis: np.ndarray) -> np.ndarray:
    """Angles ``(..., 2)`` (alpha in [-pi/2, pi/2], beta in (-pi, pi]) of a non-zero axis."""
    axis = np.asarray(axis, dtype=float)
    d = axis / np.linalg.norm(axis, axis=-1, keepdims=True)
    alpha = np.arcsin(np.clip(-d[..., 1], -1.0, 1.0))
    beta = np.arctan2(d[..., 0], d[..., 2])
    return np.stack([alpha, beta], axis=-1)


def axis_rate(angles: np.ndarray, angle_rates: np.ndarray) -> np.ndarray:
    """d(d_b)/dt ``(..., 3)`` for angle rates ``(..., 2)`` (rad/s)."""
    angles = np.asarray(angles, dtype=float)
    rates = np.asarray(angle_rates, dtype=float)
    a, b = angles[..., 0], angles[..., 1]
    sa, ca, sb, cb = np.sin(a), np.cos(a), np.sin(b), np.cos(b)
    da = np.stack([-sa * sb, -ca, -sa * cb], axis=-1)
    db = np.stack([ca * cb, np.zeros_like(a), -ca * sb], axis=-1)
    return da * rates[..., 0:1] + db * rates[..., 1:2]


def point_velocity(state: np.ndarray, rate: np.ndarray, point: np.ndarray) -> np.ndarray:
    """Velocity (m/s) of a point fixed on b when b's state changes at ``rate``.

    b translates with ``rate[:3]`` and its axis turns with the smallest rotation that gives the
    axis rate, ``omega = d x d_dot`` (about the disk centre), so
    ``v = c_dot + omega x (point - c)``. Shapes: state/rate ``(..., 5)``, point ``(..., 3)``.
    """
    state = np.asarray(state, dtype=float)
    rate = np.asarray(rate, dtype=float)
    d = axis_from_angles(state[..., 3:5])
    omega = np.cross(d, axis_rate(state[..., 3:5], rate[..., 3:5]))
    return rate[..., 0:3] + np.cross(omega, np.asarray(point, dtype=float) - state[..., 0:3])


def wrap_angle(angle: np.ndarray) -> np.ndarray:
    """Angle(s) wrapped into [-pi, pi)."""
    return (np.asarray(angle, dtype=float) + np.pi) % (2.0 * np.pi) - np.pi

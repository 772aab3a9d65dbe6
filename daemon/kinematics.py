"""Kinematics of the rig's two arms: axis positions -> body poses, control output -> axis
velocities.

Frames (SI: m, rad). The rig (stage) frame: x, y horizontal, z up. The *platform frame* is fixed
to the lower arm's top, where body a sits; the controller works in it (a is static there, so the
repulsion sees only b move). Rig axes (the names the daemon, drivers and telemetry use):

* upper arm, body b: ``bx``, ``by``, ``bz`` (Suruga linear stages, 0.5 um steps) translate b;
  b's posture in the rig frame is fixed (the KKD-25C tilt stages are manual);
* lower arm, body a: ``az`` (Micos elevation, 0.1 um) lifts the whole lower arm; ``arx``,
  ``ary`` (Suruga goniometers) and ``arz`` (Sigma rotation stage) turn the platform about
  a common centre of rotation, ``pivot`` + (0, 0, az), in the order
  ``R_a = Rz(arz) Ry(ary) Rx(arx)`` (the rotation stage at the bottom of the stack).

A rig-frame point p of the platform is at ``pivot + (0, 0, az) + R_a p``. b's relative state
in the platform frame is ``x = [R_a^T (C0_b - P), angles(R_a^T d_b)]`` (see
:mod:`daemon.control.pose`). Because b cannot tilt, a change of relative posture is made by
turning the platform the other way (goniometers only; ``arz`` would only spin the frame about
an axis the posture angles ignore, so the servo keeps it still), and the arm of b translates
to cancel what that rotation does to b's relative position. ``az`` duplicates ``bz``; the
servo keeps it still too (it is for set-up moves).

Batches: the maps the control step uses (platform rotation and origin, b's state, the velocity
map) are written once over M rigs, with axis positions as (M, 7) arrays in :data:`RIG_AXES`
order (:meth:`RigKinematics.platform_rotations`, :meth:`~RigKinematics.states_of`,
:meth:`~RigKinematics.axis_velocities_batch`); the one-rig methods are their M = 1 calls, so
the Monte Carlo and the 50 Hz loop run the same arithmetic, element by element.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field

import numpy as np

from daemon.control.pose import angles_from_axis, axis_from_angles, axis_rate
from daemon.geometry.types import Body, Cylinder

RIG_AXES: tuple[str, ...] = ("bx", "by", "bz", "az", "arx", "ary", "arz")
LINEAR_AXES: frozenset[str] = frozenset({"bx", "by", "bz", "az"})
ROTARY_AXES: frozenset[str] = frozenset({"arx", "ary", "arz"})
AXIS_STEPS: Mapping[str, float] = {
    # Resolutions of the paper's stages (m or rad per step); the rotary ones are assumed
    # (no datasheet was found: 0.0025 deg/pulse as the Sigma/Suruga goniometers' full step).
    "bx": 0.5e-6,
    "by": 0.5e-6,
    "bz": 0.5e-6,
    "az": 0.1e-6,
    "arx": np.deg2rad(0.0025),
    "ary": np.deg2rad(0.0025),
    "arz": np.deg2rad(0.0025),
}


def rot_x(angle: float) -> np.ndarray:
    c, s = np.cos(angle), np.sin(angle)
    return np.array([[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]])


def rot_y(angle: float) -> np.ndarray:
    c, s = np.cos(angle), np.sin(angle)
    return np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])


def rot_z(angle: float) -> np.ndarray:
    c, s = np.cos(angle), np.sin(angle)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def _positions(axis_positions: Mapping[str, float]) -> dict[str, float]:
    missing = [a for a in RIG_AXES if a not in axis_positions]
    if missing:
        raise KeyError(f"axis positions: missing {', '.join(missing)} (need all of {', '.join(RIG_AXES)})")
    out = {a: float(axis_positions[a]) for a in RIG_AXES}
    bad = [a for a, v in out.items() if not math.isfinite(v)]
    if bad:
        raise ValueError(f"axis positions: not finite for {', '.join(bad)}")
    return out


def positions_row(axis_positions: Mapping[str, float]) -> np.ndarray:
    """Axis positions (m, rad) by name as one (1, 7) row in :data:`RIG_AXES` order (all seven
    needed and finite)."""
    q = _positions(axis_positions)
    return np.array([[q[a] for a in RIG_AXES]])


def _positions_array(q: np.ndarray) -> np.ndarray:
    """(M, 7) float array of axis positions, checked finite (ValueError naming the axis)."""
    q = np.asarray(q, dtype=float)
    if q.ndim != 2 or q.shape[1] != len(RIG_AXES):
        raise ValueError(f"axis positions: expected shape (M, {len(RIG_AXES)}), got {q.shape}")
    finite = np.isfinite(q)
    if not finite.all():
        bad = [a for a, ok in zip(RIG_AXES, finite.all(axis=0), strict=True) if not ok]
        raise ValueError(f"axis positions: not finite for {', '.join(bad)}")
    return q


# Columns of the (M, 7) axis-position arrays.
_BX, _BY, _BZ, _AZ, _ARX, _ARY, _ARZ = range(7)


def rotations(angles: np.ndarray) -> np.ndarray:
    """``Rz(arz) Ry(ary) Rx(arx)`` for angles (M, 3) = (arx, ary, arz) (rad): (M, 3, 3), written
    out entry by entry (element-wise arithmetic, so a row's bits do not depend on M)."""
    c, s = np.cos(angles), np.sin(angles)
    cx, cy, cz, sx, sy, sz = c[:, 0], c[:, 1], c[:, 2], s[:, 0], s[:, 1], s[:, 2]
    R = np.empty((angles.shape[0], 3, 3))
    R[:, 0, 0] = cz * cy
    R[:, 1, 0] = sz * cy
    R[:, 2, 0] = -sy
    R[:, 0, 1] = cz * sy * sx - sz * cx
    R[:, 1, 1] = sz * sy * sx + cz * cx
    R[:, 2, 1] = cy * sx
    R[:, 0, 2] = cz * sy * cx + sz * sx
    R[:, 1, 2] = sz * sy * cx - cz * sx
    R[:, 2, 2] = cy * cx
    return R


def cross(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """``a x b`` for stacks (M, 3) (the formula written out: cheaper than ``np.cross`` on
    small stacks)."""
    a0, a1, a2 = a[:, 0], a[:, 1], a[:, 2]
    b0, b1, b2 = b[:, 0], b[:, 1], b[:, 2]
    out = np.empty(np.broadcast_shapes(a.shape, b.shape))
    out[:, 0] = a1 * b2 - a2 * b1
    out[:, 1] = a2 * b0 - a0 * b2
    out[:, 2] = a0 * b1 - a1 * b0
    return out


def apply(R: np.ndarray, v: np.ndarray) -> np.ndarray:
    """``R v`` for stacks (..., 3, 3) and (..., 3), summed in a fixed order."""
    return R[..., :, 0] * v[..., 0:1] + R[..., :, 1] * v[..., 1:2] + R[..., :, 2] * v[..., 2:3]


def apply_t(R: np.ndarray, v: np.ndarray) -> np.ndarray:
    """``R^T v`` for stacks (..., 3, 3) and (..., 3), summed in a fixed order."""
    return R[..., 0, :] * v[..., 0:1] + R[..., 1, :] * v[..., 1:2] + R[..., 2, :] * v[..., 2:3]


def _dot(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    return a[..., 0] * b[..., 0] + a[..., 1] * b[..., 1] + a[..., 2] * b[..., 2]


# Below this ratio det / trace^2 of the 2 x 2 normal matrix (singular values 1e-6 apart),
# the goniometer map counts as rank-deficient (b's axis along a goniometer axis).
_RANK_TOL = 1e-12


def _least_squares_2(a1: np.ndarray, a2: np.ndarray, r: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Least-squares ``x`` (two (M,) arrays) of ``[a1 a2] x = r`` for (M, 3) columns, in closed
    form (normal equations); where the columns are (nearly) dependent, the minimum-norm
    solution of the rank-one part, ``A^T r / trace(A^T A)`` (0 where A = 0)."""
    g11, g12, g22 = _dot(a1, a1), _dot(a1, a2), _dot(a2, a2)
    h1, h2 = _dot(a1, r), _dot(a2, r)
    det = g11 * g22 - g12 * g12
    trace = g11 + g22
    full = det > _RANK_TOL * trace * trace
    with np.errstate(divide="ignore", invalid="ignore"):
        x1 = np.where(full, (g22 * h1 - g12 * h2) / det, np.where(trace > 0.0, h1 / trace, 0.0))
        x2 = np.where(full, (g11 * h2 - g12 * h1) / det, np.where(trace > 0.0, h2 / trace, 0.0))
    return x1, x2


def _transform(body: Body, R: np.ndarray, t: np.ndarray) -> Body:
    return Body(
        body.name,
        tuple(Cylinder(t + R @ c.base, R @ c.axis, c.length, c.diameter) for c in body.cylinders),
    )


@dataclass(frozen=True)
class RigKinematics:
    """The rig's geometry.

    Attributes:
        body_a: a as mounted, in the platform frame (origin: the centre of rotation; a's disk
            on top, axis -z into the body).
        body_b: b as held, in the rig frame with bx = by = bz = 0 (its disk at the bottom,
            axis +z into the body).
        pivot: the lower arm's centre of rotation in the rig frame at az = 0 (m).
    """

    body_a: Body
    body_b: Body
    pivot: np.ndarray = field(default_factory=lambda: np.zeros(3))

    def __post_init__(self) -> None:
        pivot = np.array(self.pivot, dtype=float).reshape(3)
        pivot.flags.writeable = False
        object.__setattr__(self, "pivot", pivot)

    # ------------------------------------------------------------------ poses
    @staticmethod
    def platform_rotation(axis_positions: Mapping[str, float]) -> np.ndarray:
        """The platform's orientation ``R_a`` (3, 3) in the rig frame."""
        return RigKinematics.platform_rotations(positions_row(axis_positions))[0]

    def platform_origin(self, axis_positions: Mapping[str, float]) -> np.ndarray:
        """The platform frame's origin (the centre of rotation) in the rig frame (m)."""
        return self.platform_origins(positions_row(axis_positions))[0]

    @staticmethod
    def platform_rotations(axis_positions: np.ndarray) -> np.ndarray:
        """``R_a`` (M, 3, 3) for axis positions (M, 7) in :data:`RIG_AXES` order."""
        return rotations(_positions_array(axis_positions)[:, _ARX : _ARZ + 1])

    def platform_origins(self, axis_positions: np.ndarray) -> np.ndarray:
        """The platform frame's origin (M, 3) (rig frame, m) for axis positions (M, 7)."""
        q = _positions_array(axis_positions)
        out = np.empty((q.shape[0], 3))
        out[:] = self.pivot
        out[:, 2] += q[:, _AZ]
        return out

    def platform_frames(self, axis_positions: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The platform's rotations (M, 3, 3) and origins (M, 3) together, for the methods
        below that take them (``frames``) instead of working them out again."""
        return self.platform_rotations(axis_positions), self.platform_origins(axis_positions)

    def poses(self, axis_positions: Mapping[str, float]) -> tuple[Body, Body]:
        """Bodies a and b in the rig frame for the given axis positions (m, rad)."""
        q = _positions(axis_positions)
        a = _transform(self.body_a, self.platform_rotation(q), self.platform_origin(q))
        b = _transform(self.body_b, np.eye(3), np.array([q["bx"], q["by"], q["bz"]]))
        return a, b

    def arm_travel(
        self, arm: str, before: Mapping[str, float], after: Mapping[str, float], body: Body
    ) -> Body:
        """``body`` (rig frame, carried by ``arm``: "upper" or "lower") moved as that arm moves
        from axis positions ``before`` to ``after`` (m, rad)."""
        if arm == "upper":
            q0, q1 = _positions(before), _positions(after)
            shift = np.array([q1["bx"] - q0["bx"], q1["by"] - q0["by"], q1["bz"] - q0["bz"]])
            return _transform(body, np.eye(3), shift)
        if arm == "lower":
            R0, R1 = self.platform_rotation(before), self.platform_rotation(after)
            O0, O1 = self.platform_origin(before), self.platform_origin(after)
            R = R1 @ R0.T
            return _transform(body, R, O1 - R @ O0)
        raise ValueError(f"arm: expected 'upper' or 'lower', got {arm!r}")

    def to_platform(self, body: Body, axis_positions: Mapping[str, float]) -> Body:
        """A rig-frame body expressed in the platform frame."""
        R = self.platform_rotation(axis_positions)
        return _transform(body, R.T, -R.T @ self.platform_origin(axis_positions))

    def relative_state(self, axis_positions: Mapping[str, float]) -> np.ndarray:
        """b's state (5,) in the platform frame: [C0_b (m), alpha, beta (rad)]."""
        _, b = self.poses(axis_positions)
        return self.state_of(b, axis_positions)

    def state_of(self, body_b: Body, axis_positions: Mapping[str, float]) -> np.ndarray:
        """The platform-frame state (5,) of a rig-frame body b (e.g. as measured by vision)."""
        c = body_b.cylinders[0]
        return self.states_of(c.base[None], c.axis[None], positions_row(axis_positions))[0]

    def states_of(
        self,
        base_b: np.ndarray,
        axis_b: np.ndarray,
        axis_positions: np.ndarray,
        frames: tuple[np.ndarray, np.ndarray] | None = None,
    ) -> np.ndarray:
        """b's platform-frame states (M, 5) from its first cylinder's disk centres and axes
        (M, 3) in the rig frame and the axis positions (M, 7) (or their ``frames``, see
        :meth:`platform_frames`)."""
        R, origin = self.platform_frames(axis_positions) if frames is None else frames
        out = np.empty((R.shape[0], 5))
        out[:, :3] = apply_t(R, base_b - origin)
        out[:, 3:5] = angles_from_axis(apply_t(R, axis_b))
        return out

    def axis_positions_for(
        self, state: np.ndarray, rotation: Mapping[str, float] | None = None, az: float = 0.0
    ) -> dict[str, float]:
        """Axis positions that put b at platform-frame ``state`` (5,), the inverse of
        :meth:`relative_state`. The platform's tilt is solved from the posture (arz as given
        in ``rotation``, default 0); raises ValueError if b's fixed axis cannot reach it."""
        state = np.asarray(state, dtype=float)
        arz = 0.0 if rotation is None else float(rotation.get("arz", 0.0))
        d_world = self.body_b.cylinders[0].axis
        d_rel = axis_from_angles(state[3:5])
        # Need Ry(ary) Rx(arx) d_rel = Rz(arz)^T d_world =: w.
        w = rot_z(arz).T @ d_world
        # Rx(arx) d_rel = Ry(-ary) w: compare the y components of both sides...
        # Solve: the y component of Rx(arx) d_rel equals w_y' after Ry, which keeps y: so
        # (Rx(arx) d_rel)_y = w_y, then ary aligns x/z.
        dy, dz = d_rel[1], d_rel[2]
        rho = np.hypot(dy, dz)
        if rho < abs(w[1]) - 1e-12:
            raise ValueError("posture not reachable by the goniometers with b's fixed axis")
        phi = np.arctan2(dz, dy)
        # (Rx d)_y = dy cos - dz sin = rho cos(arx + phi) = w_y
        arx = np.arccos(np.clip(w[1] / rho, -1.0, 1.0)) - phi
        arx = (arx + np.pi) % (2 * np.pi) - np.pi
        alt = (-np.arccos(np.clip(w[1] / rho, -1.0, 1.0)) - phi + np.pi) % (2 * np.pi) - np.pi
        if abs(alt) < abs(arx):
            arx = alt
        v = rot_x(arx) @ d_rel
        ary = np.arctan2(w[0], w[2]) - np.arctan2(v[0], v[2])
        ary = (ary + np.pi) % (2 * np.pi) - np.pi
        q = {
            "bx": 0.0,
            "by": 0.0,
            "bz": 0.0,
            "az": float(az),
            "arx": float(arx),
            "ary": float(ary),
            "arz": arz,
        }
        R = self.platform_rotation(q)
        c_world = self.platform_origin(q) + R @ state[:3]
        offset = c_world - self.body_b.cylinders[0].base
        q.update(bx=float(offset[0]), by=float(offset[1]), bz=float(offset[2]))
        return q

    # ------------------------------------------------------------------ velocities
    def axis_velocities(self, u: np.ndarray, axis_positions: Mapping[str, float]) -> dict[str, float]:
        """Axis velocity commands (m/s, rad/s) by name realising the platform-frame state rate
        ``u`` (5,): :meth:`axis_velocities_batch` of one rig."""
        u = np.asarray(u, dtype=float)
        if u.shape != (5,):
            raise ValueError(f"control output u: expected 5 finite numbers, got {u.tolist()}")
        row = self.axis_velocities_batch(u[None], positions_row(axis_positions))[0]
        return dict(zip(RIG_AXES, row.tolist(), strict=True))

    def axis_velocities_batch(
        self, u: np.ndarray, axis_positions: np.ndarray, frames: tuple[np.ndarray, np.ndarray] | None = None
    ) -> np.ndarray:
        """Axis velocity commands (M, 7) (m/s, rad/s; :data:`RIG_AXES` order) realising the
        platform-frame state rates ``u`` (M, 5) at axis positions (M, 7).

        The goniometer rates are the least-squares solution for the axis-angle rates (exact
        unless b's axis lies along a goniometer axis); bx, by, bz then deliver ``u[:, :3]`` in
        the platform frame including what the platform's rotation does to b's relative
        position. ``az`` and ``arz`` get 0. ``frames``: see :meth:`platform_frames`.
        """
        u = np.asarray(u, dtype=float)
        q = _positions_array(axis_positions)
        if u.shape != (q.shape[0], 5) or not np.all(np.isfinite(u)):
            bad = u.tolist() if u.ndim != 2 or u.shape[0] != 1 else u[0].tolist()
            raise ValueError(f"control output u: expected 5 finite numbers per rig, got {bad}")
        R, origin = frames = self.platform_frames(q) if frames is None else frames
        cyl = self.body_b.cylinders[0]
        c_b = cyl.base + q[:, _BX : _BZ + 1]  # b as the axes hold it (rig frame)
        d_b = np.broadcast_to(cyl.axis, c_b.shape)  # rig frame, fixed
        state = self.states_of(c_b, d_b, q, frames)
        d_dot_rel = axis_rate(state[:, 3:5], u[:, 3:5])
        omega_rel = -cross(axis_from_angles(state[:, 3:5]), d_dot_rel)  # platform frame
        omega = apply(R, omega_rel)  # rig frame rotation the platform should have
        # Joint rate columns of R = Rz Ry Rx: omega = Rz Ry x * rx_dot + Rz y * ry_dot (+ z rz_dot).
        col_x = R[:, :, 0]
        col_y = np.zeros_like(col_x)
        col_y[:, 0] = -np.sin(q[:, _ARZ])
        col_y[:, 1] = np.cos(q[:, _ARZ])
        rx, ry = _least_squares_2(cross(col_x, d_b), cross(col_y, d_b), cross(omega, d_b))
        omega_act = col_x * rx[:, None] + col_y * ry[:, None]
        v_b = apply(R, u[:, :3]) + cross(omega_act, c_b - origin)
        out = np.zeros((q.shape[0], len(RIG_AXES)))
        out[:, _BX : _BZ + 1] = v_b
        out[:, _ARX] = rx
        out[:, _ARY] = ry
        return out

    def state_rate(
        self, axis_velocities: Mapping[str, float], axis_positions: Mapping[str, float]
    ) -> np.ndarray:
        """The platform-frame state rate (5,) that axis velocities produce (the forward map,
        for tests and simulations), by central differences over a short time."""
        h = 1e-6
        q = _positions(axis_positions)
        v = _positions(axis_velocities)
        plus = {a: q[a] + h * v[a] for a in RIG_AXES}
        minus = {a: q[a] - h * v[a] for a in RIG_AXES}
        diff = self.relative_state(plus) - self.relative_state(minus)
        diff[3:5] = (diff[3:5] + np.pi) % (2 * np.pi) - np.pi
        return diff / (2 * h)


def default_rig(
    diameter_a: float = 985e-6,
    diameter_b: float = 985e-6,
    length: float = 10e-3,
    pivot_depth: float = 5e-3,
    gap: float = 3e-3,
) -> RigKinematics:
    """The rig of section V-B. Rig origin: a's disk centre at zero axis positions. a stands
    vertical (axis -z) with its disk ``pivot_depth`` above the lower arm's centre of rotation
    (assumed); b hangs vertical (axis +z) with its disk ``gap`` above a's disk."""
    a = Body(
        "a", (Cylinder(np.array([0.0, 0.0, pivot_depth]), np.array([0.0, 0.0, -1.0]), length, diameter_a),)
    )
    b = Body("b", (Cylinder(np.array([0.0, 0.0, gap]), np.array([0.0, 0.0, 1.0]), length, diameter_b),))
    return RigKinematics(a, b, np.array([0.0, 0.0, -pivot_depth]))

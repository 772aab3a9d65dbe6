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
"""

from __future__ import annotations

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
    bad = [a for a, v in out.items() if not np.isfinite(v)]
    if bad:
        raise ValueError(f"axis positions: not finite for {', '.join(bad)}")
    return out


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
        q = _positions(axis_positions)
        return rot_z(q["arz"]) @ rot_y(q["ary"]) @ rot_x(q["arx"])

    def platform_origin(self, axis_positions: Mapping[str, float]) -> np.ndarray:
        return self.pivot + np.array([0.0, 0.0, _positions(axis_positions)["az"]])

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
        R = self.platform_rotation(axis_positions)
        c = body_b.cylinders[0]
        rel = R.T @ (c.base - self.platform_origin(axis_positions))
        return np.concatenate([rel, angles_from_axis(R.T @ c.axis)])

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
        """Axis velocity commands (m/s, rad/s) realising the platform-frame state rate ``u`` (5,).

        The goniometer rates are the least-squares solution for the axis-angle rates (exact
        unless b's axis lies along a goniometer axis); bx, by, bz then deliver ``u[:3]`` in the
        platform frame including what the platform's rotation does to b's relative position.
        ``az`` and ``arz`` get 0.
        """
        u = np.asarray(u, dtype=float)
        if u.shape != (5,) or not np.all(np.isfinite(u)):
            raise ValueError(f"control output u: expected 5 finite numbers, got {u.tolist()}")
        q = _positions(axis_positions)
        R = self.platform_rotation(q)
        _, b = self.poses(q)
        c_b = b.cylinders[0].base
        d_b = b.cylinders[0].axis  # rig frame, fixed
        state = self.state_of(b, q)
        d_dot_rel = axis_rate(state[3:5], u[3:5])
        omega_rel = -np.cross(axis_from_angles(state[3:5]), d_dot_rel)  # platform frame
        omega = R @ omega_rel  # rig frame rotation the platform should have
        # Joint rate columns of R = Rz Ry Rx: omega = Rz Ry x * rx_dot + Rz y * ry_dot (+ z rz_dot).
        col_x = rot_z(q["arz"]) @ rot_y(q["ary"]) @ np.array([1.0, 0.0, 0.0])
        col_y = rot_z(q["arz"]) @ np.array([0.0, 1.0, 0.0])
        A = np.stack([np.cross(col_x, d_b), np.cross(col_y, d_b)], axis=1)
        rates, *_ = np.linalg.lstsq(A, np.cross(omega, d_b), rcond=None)
        omega_act = col_x * rates[0] + col_y * rates[1]
        v_b = R @ u[:3] + np.cross(omega_act, c_b - self.platform_origin(q))
        return {
            "bx": float(v_b[0]),
            "by": float(v_b[1]),
            "bz": float(v_b[2]),
            "az": 0.0,
            "arx": float(rates[0]),
            "ary": float(rates[1]),
            "arz": 0.0,
        }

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

"""The paper's controller (:mod:`daemon.control`) and the rig's kinematics
(:mod:`daemon.kinematics`) behind the loop's :class:`~daemon.ports.ControlLaw`.

Frames: the loop works in the rig (stage) frame; the controller in the platform frame of the
lower arm (a is static there), so bodies, separations and the goal are moved into it with the
current axis positions, and the controller's output ``u`` (platform frame, 5-D: m/s then
rad/s) goes back to axis velocities through :meth:`RigKinematics.axis_velocities`.

The step itself (separations, obstacle choice, rate filter, law, kinematics) is
:func:`daemon.control.step.rig_step`, the one every ``simulate`` command runs too; this
adapter adds what only the loop needs: goals (checked, held in the platform frame), their
poses, and the memory between cycles. The velocity and soft-limit caps are applied by the
loop's :class:`~daemon.runtime.actuation.RigAxes` when it sends the command.

Goal: ``Goal.position_m`` is b's end-disk centre in the rig frame; ``Goal.posture_rad`` the
two axis angles (alpha, beta of :mod:`daemon.control.pose`) of b in the platform frame, or
``None`` to keep b's posture as it was when the goal was set. Without posture control the
angle rates are zeroed, so the goniometers never move.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence

import numpy as np

from daemon.control import ControlGains, angles_from_axis, check_goal
from daemon.control.errors import PostureRefusedError
from daemon.control.step import DEFAULT_RATE_FILTER_S, StepMemory, StepSettings, full_positions, rig_step
from daemon.geometry.bodies import BodyPairSeparation
from daemon.geometry.types import Body
from daemon.kinematics import RigKinematics
from daemon.ports import ControlStep, FloatArray, Goal


class PaperControl:
    """``u = u_a + u_r + u_s + u_d`` of the paper, as the loop's control law.

    Args:
        kinematics: the rig's geometry.
        gains: the controller's gains (margin r included).
        controlled: name of body b (the one on the upper arm).
        control_posture: drive b's two axis angles too (needs the goniometers ``arx``/``ary``).
        rate_filter_s: time constant of the state-rate low-pass (s).
        posture_limits: soft limits (rad) of the goniometers, axis name -> (min, max); a goal
            posture that would take one outside is refused.
    """

    def __init__(
        self,
        kinematics: RigKinematics,
        gains: ControlGains,
        controlled: str = "b",
        control_posture: bool = False,
        rate_filter_s: float = DEFAULT_RATE_FILTER_S,
        posture_limits: Mapping[str, tuple[float, float]] | None = None,
    ) -> None:
        self.kinematics = kinematics
        self.posture_limits = dict(posture_limits or {})
        self.gains = gains
        self.controlled = controlled
        self.control_posture = control_posture
        self.rate_filter_s = rate_filter_s
        self._memory = StepMemory()
        self._goal_key: Goal | None = None
        self._goal_state: FloatArray | None = None

    @property
    def settings(self) -> StepSettings:
        """The step's settings (from the attributes, which tests and replay may change)."""
        return StepSettings(
            self.kinematics, self.gains, self.controlled, self.control_posture, self.rate_filter_s
        )

    # --- the ControlLaw protocol ------------------------------------------------------------

    def check_goal(self, goal: Goal, bodies: Mapping[str, Body], axis_positions: Mapping[str, float]) -> None:
        q = _full(axis_positions)
        b, obstacles = self._split(bodies, q)
        target = self._goal_state_for(goal, b, q)
        if goal.posture_rad is not None:
            self._check_posture(target, q)
        check_goal(target, b, obstacles, self.gains.margin)

    def _check_posture(self, target: FloatArray, q: Mapping[str, float]) -> None:
        """Refuse a posture that would be silently ignored, or that the goniometers cannot take."""
        if not self.control_posture:
            raise PostureRefusedError(
                "goal refused: a posture was given but posture control is off"
                " (control.control_posture = false, or the rig has no arx/ary goniometers)"
            )
        alpha, beta = (float(v) for v in target[3:5])
        if not (-math.pi / 2 <= alpha <= math.pi / 2 and -math.pi < beta <= math.pi):
            raise PostureRefusedError(
                f"goal refused: posture ({math.degrees(alpha):.4g}, {math.degrees(beta):.4g}) deg is outside"
                " the angles' range (alpha in -90..90 deg, beta in -180..180 deg)"
            )
        try:
            tilt = self.kinematics.axis_positions_for(target, rotation={"arz": q["arz"]}, az=q["az"])
        except ValueError as err:
            raise PostureRefusedError(f"goal refused: {err}") from None
        for axis in ("arx", "ary"):
            low, high = self.posture_limits.get(axis, (-math.inf, math.inf))
            if not low <= tilt[axis] <= high:
                raise PostureRefusedError(
                    f"goal refused: the posture needs {axis} at {math.degrees(tilt[axis]):.3g} deg,"
                    f" outside its soft limits {math.degrees(low):.3g}..{math.degrees(high):.3g} deg"
                )

    def goal_poses(
        self, goal: Goal, bodies: Mapping[str, Body], axis_positions: Mapping[str, float]
    ) -> dict[str, Body]:
        """Where the measured ``bodies`` (rig frame) would be once ``goal`` is reached: b at the
        goal, every other body (all on the lower arm) where the platform's turn for the goal's
        posture takes it. The goal is held in the platform frame, so a posture change moves b's
        rig-frame end too. Without posture control the platform does not turn."""
        q = _full(axis_positions)
        b_rig = bodies[self.controlled]
        target = self._goal_state_for(goal, self.kinematics.to_platform(b_rig, q), q)
        q_goal = dict(q)
        if goal.posture_rad is not None and self.control_posture:
            tilt = self.kinematics.axis_positions_for(target, rotation={"arz": q["arz"]}, az=q["az"])
            q_goal.update(arx=tilt["arx"], ary=tilt["ary"])
        R = self.kinematics.platform_rotation(q_goal)
        shift = self.kinematics.platform_origin(q_goal) + R @ target[:3] - b_rig.cylinders[0].base
        out = {
            name: self.kinematics.arm_travel("lower", q, q_goal, body)
            for name, body in bodies.items()
            if name != self.controlled
        }
        out[self.controlled] = b_rig.translated(shift)
        return out

    def step(
        self,
        bodies: Mapping[str, Body],
        separations: Sequence[BodyPairSeparation],
        goal: Goal,
        period_s: float,
        axis_positions: Mapping[str, float],
    ) -> ControlStep:
        """:func:`daemon.control.step.rig_step` with the loop's pairs (it has them already, for
        its hazard check) and the goal held in the platform frame from when it was set."""
        q = _full(axis_positions)
        if self._goal_key is not goal:
            b, _ = self._split(bodies, q)
            self._goal_state = self._goal_state_for(goal, b, q)
            self._goal_key = goal
        assert self._goal_state is not None
        out, self._memory = rig_step(
            self.settings, bodies, q, self._goal_state, period_s, self._memory, separations
        )
        return ControlStep(out.u_a, out.u_r, out.u_s, out.u_d, out.u, out.axis_velocities)

    def reset(self) -> None:
        self._memory = StepMemory()

    # --- helpers ----------------------------------------------------------------------------

    def _goal_state_for(self, goal: Goal, b_platform: Body, q: Mapping[str, float]) -> FloatArray:
        R = self.kinematics.platform_rotation(q)
        position = R.T @ (np.asarray(goal.position_m) - self.kinematics.platform_origin(q))
        if goal.posture_rad is not None and self.control_posture:
            angles = np.asarray(goal.posture_rad, dtype=float)
        else:
            angles = angles_from_axis(b_platform.cylinders[0].axis)
        return np.concatenate([position, angles])

    def _split(self, bodies: Mapping[str, Body], q: Mapping[str, float]) -> tuple[Body, list[Body]]:
        if self.controlled not in bodies:
            raise ValueError(f"body {self.controlled} is not measured")
        to_platform = self.kinematics.to_platform
        b = to_platform(bodies[self.controlled], q)
        return b, [to_platform(body, q) for name, body in bodies.items() if name != self.controlled]


_full = full_positions

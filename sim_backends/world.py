"""The simulated world: bodies a and b (and further parts) on the rig's two arms, one
:class:`~sim_backends.motion.SimAxis` per rig axis, and the rig's kinematics.

Deterministic: all randomness (measurement noise) comes from one seeded generator. Time comes
from the injected clock: a :class:`SimClock` advanced by the caller for lockstep simulation,
or ``time.monotonic`` for real time (the axes then move while nobody looks, as stages do).

Frames and units: the rig (stage) frame, m and rad (see :mod:`daemon.kinematics`).
Disturbances: a push moves b relative to its gripper at a given velocity for a given time (a
slip or a knock); the axes do not see it, the cameras do.
Measurement noise: white, Gaussian, independent per call: ``position_sigma`` (m) on every
cylinder's disk centre and ``angle_sigma`` (rad, per component) on its axis.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass

import numpy as np

from daemon.geometry.types import Body, Cylinder
from daemon.kinematics import RIG_AXES, RigKinematics
from sim_backends.motion import AxisDynamics, SimAxis


class SimClock:
    """A clock that only moves when told to (seconds)."""

    def __init__(self, start: float = 0.0) -> None:
        self.t = float(start)

    def __call__(self) -> float:
        return self.t

    def advance(self, dt: float) -> None:
        if not (math.isfinite(dt) and dt >= 0.0):
            raise ValueError(f"SimClock.advance: expected a finite dt >= 0 s, got {dt!r}")
        self.t += dt


@dataclass(frozen=True)
class Push:
    """A disturbance: b moves at ``velocity`` (3,) m/s (rig frame) from ``start`` for ``duration`` s."""

    start: float
    duration: float
    velocity: np.ndarray

    def offset(self, t: float) -> np.ndarray:
        return np.asarray(self.velocity, dtype=float) * min(max(t - self.start, 0.0), self.duration)


@dataclass(frozen=True)
class MeasurementNoise:
    """White Gaussian noise of the simulated vision (m on positions, rad on axis components)."""

    position_sigma: float = 0.0
    angle_sigma: float = 0.0


def rig_dynamics(
    linear_velocity: float = 2e-3,
    linear_acceleration: float = 20e-3,
    rotary_velocity: float = 0.2,
    rotary_acceleration: float = 2.0,
    linear_travel: float = 12.5e-3,
    rotary_travel: float = math.radians(20.0),
    steps: Mapping[str, float] | None = None,
) -> dict[str, AxisDynamics]:
    """Per-axis dynamics of the rig (defaults: Suruga-like 2 mm/s stages, +/-12.5 mm travel;
    goniometers +/-20 deg; steps of :data:`daemon.kinematics.AXIS_STEPS` unless given)."""
    from daemon.kinematics import AXIS_STEPS, ROTARY_AXES

    steps = dict(AXIS_STEPS if steps is None else steps)
    out = {}
    for name in RIG_AXES:
        if name in ROTARY_AXES:
            out[name] = AxisDynamics(
                rotary_velocity, rotary_acceleration, steps[name], -rotary_travel, rotary_travel
            )
        else:
            out[name] = AxisDynamics(
                linear_velocity, linear_acceleration, steps[name], -linear_travel, linear_travel
            )
    return out


class SimWorld:
    """Bodies on simulated stages.

    Args:
        kinematics: the rig's geometry (bodies a and b, pivot).
        dynamics: per rig axis, its :class:`AxisDynamics`.
        initial: starting axis positions (missing axes start at 0).
        extra_bodies: further parts fixed to the lower platform (platform frame), e.g. a second
            part next to a; they move with a.
        clock: :class:`SimClock` for lockstep, ``time.monotonic`` for real time.
        seed: seeds the measurement noise.
        noise: the measurement noise (none by default).
    """

    def __init__(
        self,
        kinematics: RigKinematics,
        dynamics: Mapping[str, AxisDynamics],
        initial: Mapping[str, float] | None = None,
        extra_bodies: Sequence[Body] = (),
        clock: Callable[[], float] = time.monotonic,
        seed: int = 0,
        noise: MeasurementNoise | None = None,
    ) -> None:
        missing = [a for a in RIG_AXES if a not in dynamics]
        if missing:
            raise KeyError(f"SimWorld: no dynamics for axes {', '.join(missing)}")
        initial = dict(initial or {})
        unknown = sorted(set(initial) - set(RIG_AXES))
        if unknown:
            raise KeyError(f"SimWorld: unknown axes {', '.join(unknown)}")
        self.kinematics = kinematics
        self.clock = clock
        self.axes: dict[str, SimAxis] = {
            name: SimAxis(name, dynamics[name], position=initial.get(name, 0.0), clock=clock)
            for name in RIG_AXES
        }
        self.extra_bodies = tuple(extra_bodies)
        self.noise = noise or MeasurementNoise()
        self._rng = np.random.default_rng(seed)
        self._pushes: list[Push] = []

    # ---------------------------------------------------------------- stages
    def axis_positions(self) -> dict[str, float]:
        """What the stage controllers report: step-quantised positions (m, rad)."""
        return {name: axis.position for name, axis in self.axes.items()}

    def command_velocity(self, velocities: Mapping[str, float]) -> None:
        """Jog the named axes (m/s, rad/s), as ``StageController.command_velocity`` does."""
        for name, v in velocities.items():
            if name not in self.axes:
                raise KeyError(f"SimWorld: unknown axis {name!r}")
            self.axes[name].jog(v)

    def stop(self) -> None:
        for axis in self.axes.values():
            axis.stop()

    # ---------------------------------------------------------------- disturbance
    def push(self, velocity: Sequence[float], duration: float, start: float | None = None) -> None:
        """Disturb b: move it at ``velocity`` (m/s, rig frame) for ``duration`` s from ``start``
        (default: now)."""
        v = np.asarray(velocity, dtype=float).reshape(3)
        if not (np.all(np.isfinite(v)) and math.isfinite(duration) and duration >= 0.0):
            raise ValueError(
                f"SimWorld.push: expected finite velocity and duration >= 0, got {v}, {duration}"
            )
        self._pushes.append(Push(self.clock() if start is None else float(start), float(duration), v))

    def _push_offset(self, t: float) -> np.ndarray:
        total = np.zeros(3)
        for p in self._pushes:
            total += p.offset(t)
        return total

    # ---------------------------------------------------------------- bodies
    def true_bodies(self, axis_positions: Mapping[str, float] | None = None) -> dict[str, Body]:
        """The bodies as they are (rig frame), by name: a, b, then the extra ones, at the axes'
        step-quantised positions (where stepper stages are) plus the pushes' offset of b."""
        q = self.axis_positions() if axis_positions is None else dict(axis_positions)
        a, b = self.kinematics.poses(q)
        offset = self._push_offset(self.clock())
        b = Body(b.name, tuple(c.moved(base=c.base + offset) for c in b.cylinders))
        R = self.kinematics.platform_rotation(q)
        origin = self.kinematics.platform_origin(q)
        out = {a.name: a, b.name: b}
        for body in self.extra_bodies:
            out[body.name] = Body(
                body.name,
                tuple(
                    Cylinder(origin + R @ c.base, R @ c.axis, c.length, c.diameter) for c in body.cylinders
                ),
            )
        return out

    def poses(self) -> dict[str, Body]:
        """The true bodies, for the simulated cameras (their renderer adds its own noise)."""
        return self.true_bodies()

    def measure(self) -> dict[str, Body]:
        """The bodies as a noisy vision system would report them (rig frame)."""
        bodies = self.true_bodies()
        if self.noise.position_sigma == 0.0 and self.noise.angle_sigma == 0.0:
            return bodies
        out = {}
        for name, body in bodies.items():
            cylinders = []
            for c in body.cylinders:
                base = c.base + self._rng.normal(0.0, self.noise.position_sigma, 3)
                axis = c.axis + self._rng.normal(0.0, self.noise.angle_sigma, 3)
                cylinders.append(Cylinder(base, axis, c.length, c.diameter))
            out[name] = Body(name, tuple(cylinders))
        return out

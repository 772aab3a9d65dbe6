"""The rig's axes as one object for the loop: reads every controller's non-blocking state,
turns it into axis positions and hazards, and sends velocity commands through soft and
velocity limits.

Rig axes are the names of :mod:`daemon.kinematics` (``bx``, ``by``, ``bz``, ``az``, ``arx``,
``ary``, ``arz``); each maps to one axis of one stage controller. Units: m, m/s for linear
axes, rad, rad/s for rotary ones; times from ``time.monotonic()``.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any, Protocol

from daemon.runtime.modes import Hazard
from daemon.runtime.snapshot import AxisSample


class StageLike(Protocol):
    """The part of :class:`drivers.stage.StageController` the loop uses (all non-blocking;
    ``clear_fault()`` is used too when present)."""

    def state(self) -> Any: ...

    def command_velocity(self, velocities: Mapping[str, float]) -> None: ...

    def stop(self) -> None: ...

    def emergency_stop(self) -> None: ...


@dataclass(frozen=True)
class AxisBinding:
    """Rig axis ``name`` is axis ``controller_axis`` of controller ``controller``; the loop keeps
    it within [soft_min, soft_max] and below ``max_velocity`` (SI)."""

    name: str
    controller: str
    controller_axis: str
    soft_min: float
    soft_max: float
    max_velocity: float


@dataclass
class _Follow:
    start: float
    position: float
    last: float
    expected: float


@dataclass(frozen=True)
class AxesReadout:
    positions: dict[str, float]
    hazards: list[Hazard]


class RigAxes:
    """Velocity commands with limits, and state with hazards, for every bound axis.

    Args:
        controllers: controller name -> controller (already configured and activated).
        bindings: the rig axes.
        stale_after_s: a controller state older than this is a (transient) hazard.
        approach_time_s: near a soft limit the speed toward it is capped at
            ``remaining distance / approach_time_s``, so the axis creeps up to the limit and
            never crosses it between two cycles.
    """

    def __init__(
        self,
        controllers: Mapping[str, StageLike],
        bindings: Mapping[str, AxisBinding],
        stale_after_s: float = 0.5,
        approach_time_s: float = 0.1,
        follow_window_s: float = 0.5,
    ) -> None:
        for b in bindings.values():
            if b.controller not in controllers:
                raise ValueError(f"axis {b.name}: no controller named {b.controller!r}")
        self.controllers = dict(controllers)
        self.bindings = dict(bindings)
        self.stale_after_s = stale_after_s
        self.approach_time_s = approach_time_s
        self._by_controller: dict[str, list[AxisBinding]] = {}
        for b in self.bindings.values():
            self._by_controller.setdefault(b.controller, []).append(b)
        self._positions: dict[str, float] = {}
        self.limited_commands = 0
        self.follow_window_s = follow_window_s
        self._follow: dict[str, _Follow] = {}
        self._commanded: dict[str, float] = {}

    def read(self, now: float) -> AxesReadout:
        """Positions of every axis (from the latest state) and this cycle's hazards: a device
        fault or a limit switch (latched), a stale state (transient)."""
        hazards: list[Hazard] = []
        positions = self._positions
        for name, bound in self._by_controller.items():
            state = self.controllers[name].state()
            fault = getattr(state, "fault", None)
            if fault is not None:
                hazards.append(Hazard("device_fault", f"device fault on {name}: {fault}", latched=True))
            elif not getattr(state, "connected", True):
                hazards.append(
                    Hazard("device_fault", f"device fault on {name}: link down (reconnecting)", True)
                )
            for b in bound:
                axis = state.axes.get(b.controller_axis)
                if axis is None:
                    hazards.append(
                        Hazard("device_fault", f"{name} reports no axis {b.controller_axis!r}", True)
                    )
                    continue
                positions[b.name] = float(axis.position)
                stuck = self._check_following(b, positions[b.name], now)
                if stuck is not None:
                    hazards.append(Hazard("stuck_axis", stuck, latched=True))
                age = now - float(axis.timestamp)
                if age > self.stale_after_s:
                    hazards.append(
                        Hazard(
                            "stale_stage", f"stale state of axis {b.name} on {name} ({age * 1e3:.0f} ms old)"
                        )
                    )
                if axis.at_limit is not None:
                    hazards.append(
                        Hazard(
                            "limit_switch",
                            f"axis {b.name} hit its {axis.at_limit} limit switch",
                            latched=True,
                        )
                    )
        return AxesReadout(dict(positions), hazards)

    def limit(self, name: str, velocity: float) -> tuple[float, bool]:
        """``velocity`` for axis ``name`` after the velocity and soft limits; ``True`` when
        clipped. A non-finite velocity becomes 0 (and counts as clipped)."""
        b = self.bindings[name]
        if not math.isfinite(velocity):
            return 0.0, True
        v = max(-b.max_velocity, min(b.max_velocity, velocity))
        pos = self._positions.get(name)
        if pos is not None:
            v_up = max(0.0, (b.soft_max - pos) / self.approach_time_s)
            v_down = min(0.0, (b.soft_min - pos) / self.approach_time_s)
            v = max(v_down, min(v_up, v))
        return v, v != velocity

    def command(self, velocities: Mapping[str, float]) -> dict[str, AxisSample]:
        """Send one velocity command per controller (axes not named get 0). Returns per axis
        what was sent."""
        samples: dict[str, AxisSample] = {}
        for name, bound in self._by_controller.items():
            out: dict[str, float] = {}
            for b in bound:
                v, limited = self.limit(b.name, float(velocities.get(b.name, 0.0)))
                if limited:
                    self.limited_commands += 1
                out[b.controller_axis] = v
                if v != 0.0 and self._commanded.get(b.name, 0.0) == 0.0:
                    self._follow.pop(b.name, None)  # starting from rest: a fresh following window
                self._commanded[b.name] = v
                samples[b.name] = AxisSample(self._positions.get(b.name), v, limited)
            self.controllers[name].command_velocity(out)
        return samples

    def _check_following(self, b: AxisBinding, position: float, now: float) -> str | None:
        """Following check: over each ``follow_window_s`` the axis must cover at least a quarter
        of the distance its velocity commands asked for (once that is more than 5 % of full
        speed on average). A stuck axis, a slipping motor or a controller that ignores its
        commands fails it."""
        f = self._follow.get(b.name)
        if f is None:
            self._follow[b.name] = _Follow(now, position, now, 0.0)
            return None
        f.expected += abs(self._commanded.get(b.name, 0.0)) * (now - f.last)
        f.last = now
        if now - f.start < self.follow_window_s:
            return None
        moved = abs(position - f.position)
        expected, window = f.expected, now - f.start
        self._follow[b.name] = _Follow(now, position, now, 0.0)
        if expected > 0.05 * b.max_velocity * window and moved < 0.25 * expected:
            return (
                f"axis {b.name} does not follow its commands (asked for {expected:.3g}, moved "
                f"{moved:.3g} in {window:.2f} s): stuck?"
            )
        return None

    def idle_samples(self) -> dict[str, AxisSample]:
        return {n: AxisSample(self._positions.get(n), 0.0) for n in self.bindings}

    def acknowledge_faults(self) -> None:
        """The operator's acknowledgement (on resume): clear every controller's latched fault, so
        that only a fault that is still there (it latches again) keeps the rig in hold."""
        for c in self.controllers.values():
            clear = getattr(c, "clear_fault", None)
            if clear is not None and getattr(c.state(), "fault", None) is not None:
                clear()
        self._follow.clear()

    def stop(self) -> None:
        """Decelerate every axis (each controller's stop is non-blocking)."""
        self._commanded.clear()
        for c in self.controllers.values():
            c.stop()

    def emergency_stop(self) -> None:
        self._commanded.clear()
        for c in self.controllers.values():
            c.emergency_stop()

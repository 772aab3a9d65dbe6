"""The rig's axes as one object for the loop: reads every controller's non-blocking state,
turns it into axis positions and hazards, and sends velocity commands through soft and
velocity limits.

Rig axes are the names of :mod:`daemon.kinematics` (``bx``, ``by``, ``bz``, ``az``, ``arx``,
``ary``, ``arz``); each maps to one axis of one stage controller. Units: m, m/s for linear
axes, rad, rad/s for rotary ones; times from ``time.monotonic()``.
"""

from __future__ import annotations

import bisect
import math
from collections.abc import Mapping
from dataclasses import dataclass

from daemon.control.step import AxisLimit, cap_velocity
from daemon.ports import Stage, StageState
from daemon.runtime.modes import Hazard
from daemon.runtime.snapshot import AxisSample
from drivers.errors import StuckAxisError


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
    """One following window of an axis: its first reading (sample time, s; position, SI)."""

    start: float
    position: float
    last: float  # sample time of the latest reading taken into account


class _CommandTrace:
    """Commanded travel ``C(t)`` of one axis (m or rad): the integral of its velocity commands
    over loop time, piecewise linear, with a breakpoint at every change of the command. Kept
    for the last few seconds (``prune``)."""

    def __init__(self) -> None:
        self._t: list[float] = []
        self._c: list[float] = []
        self._v: list[float] = []
        #: times at which the command went from motion to rest (a stop or a zero velocity):
        #: there the servo drops whatever travel it still owed (see ``RigAxes._check_following``)
        self._rests: list[float] = []

    def set(self, t: float, velocity: float) -> None:
        """From time ``t`` on the axis is commanded ``velocity``."""
        if not math.isfinite(t):
            return  # commanded before the first read(): no time yet, the next command counts
        if self._t:
            if self._v[-1] == velocity:
                return
            t = max(t, self._t[-1])
            c = self.at(t)
            if velocity == 0.0 and not (self._rests and self._rests[-1] == t):
                self._rests.append(t)
            if t == self._t[-1]:
                self._c[-1], self._v[-1] = c, velocity  # several changes in one instant
                return
        else:
            c = 0.0
        self._t.append(t)
        self._c.append(c)
        self._v.append(velocity)

    def at(self, t: float) -> float:
        i = bisect.bisect_right(self._t, t) - 1
        if i < 0:
            return self._c[0] if self._c else 0.0  # at rest before the first command
        return self._c[i] + self._v[i] * (t - self._t[i])

    def span(self, a: float, b: float) -> tuple[float, float]:
        """Least and greatest ``C`` over the times [a, b]."""
        values = [self.at(a), self.at(b)]
        lo, hi = bisect.bisect_right(self._t, a), bisect.bisect_left(self._t, b)
        values.extend(self._c[lo:hi])
        return min(values), max(values)

    def last_rest(self, a: float, b: float) -> float | None:
        """Latest time in (a, b] at which the command came to rest, or None."""
        i = bisect.bisect_right(self._rests, b) - 1
        return self._rests[i] if i >= 0 and self._rests[i] > a else None

    def prune(self, before: float) -> None:
        """Forget what only matters for times before ``before``."""
        i = bisect.bisect_right(self._t, before) - 1
        if i > 0:
            del self._t[:i], self._c[:i], self._v[:i]
        del self._rests[: bisect.bisect_right(self._rests, before)]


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
        follow_window_s: shortest window of the following check (s; see ``_check_following``).
    """

    def __init__(
        self,
        controllers: Mapping[str, Stage],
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
        self._stamps: dict[str, float] = {}  # when each position was read (controller's time)
        self.limited_commands = 0
        self.follow_window_s = follow_window_s
        self._follow: dict[str, _Follow] = {}
        self._commanded: dict[str, float] = {}
        self._traces: dict[str, _CommandTrace] = {b: _CommandTrace() for b in self.bindings}
        #: axes found not following their commands -> their position then (m, rad)
        self.stuck_at: dict[str, float] = {}
        self._now = -math.inf  # loop time of the latest read(): when this cycle's commands go out

    def read(self, now: float) -> AxesReadout:
        """Positions of every axis (from the latest state) and this cycle's hazards: a device
        fault or a limit switch (latched), a stale state (transient)."""
        hazards: list[Hazard] = []
        positions = self._positions
        self._now = now
        for name, bound in self._by_controller.items():
            controller = self.controllers[name]
            state = controller.state()
            fault = state.fault
            if fault is not None:
                hazards.append(Hazard("device_fault", f"device fault on {name}: {fault}", latched=True))
            elif not state.connected:
                hazards.append(
                    Hazard("device_fault", f"device fault on {name}: link down (reconnecting)", True)
                )
            stalled = state.fault.axis if isinstance(state.fault, StuckAxisError) else None
            for b in bound:
                axis = state.axes.get(b.controller_axis)
                if axis is not None and b.controller_axis == stalled:
                    self.stuck_at.setdefault(b.name, float(axis.position))  # the driver saw it stall
                if axis is None:
                    hazards.append(
                        Hazard("device_fault", f"{name} reports no axis {b.controller_axis!r}", True)
                    )
                    continue
                positions[b.name] = float(axis.position)
                self._stamps[b.name] = float(axis.timestamp)
                lag = float(controller.following_lag_s)
                stuck = self._check_following(b, positions[b.name], float(axis.timestamp), lag)
                if stuck is not None:
                    hazards.append(Hazard("stuck_axis", stuck, latched=True))
                    self.stuck_at[b.name] = positions[b.name]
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

    def positions_at(self, t: float) -> dict[str, float]:
        """Every axis's position (m, rad) at loop time ``t`` (a frame's, say): its latest
        reading moved by the travel commanded between the reading and ``t`` (at most 1 s
        either way). Readings come at the controllers' own pace (a DS102 poll takes ~50 ms
        per query), so the raw positions of a moving axis are up to a poll old."""
        out = dict(self._positions)
        for name, stamp in self._stamps.items():
            trace = self._traces[name]
            dt = max(-1.0, min(1.0, t - stamp))
            out[name] = self._positions[name] + trace.at(stamp + dt) - trace.at(stamp)
        return out

    def limit(self, name: str, velocity: float) -> tuple[float, bool]:
        """``velocity`` for axis ``name`` after the velocity and soft limits; ``True`` when
        clipped (:func:`daemon.control.step.cap_velocity`, the one cap simulate uses too)."""
        b = self.bindings[name]
        return cap_velocity(velocity, self._positions.get(name),
                            AxisLimit(b.soft_min, b.soft_max, b.max_velocity), self.approach_time_s)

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
                self._traces[b.name].set(self._now, v)
                samples[b.name] = AxisSample(self._positions.get(b.name), v, limited)
            self.controllers[name].command_velocity(out)
        return samples

    def _check_following(self, b: AxisBinding, position: float, sampled: float, lag: float) -> str | None:
        """Following check, on the controller's readings (``sampled``: the time the reading was
        taken, s). Over each window of ``follow_window_s`` plus ``lag`` the axis must cover, in
        the commanded direction, at least a quarter of the least travel its commands asked for
        under any lag between 0 and ``lag`` at either end of the window (the servo's own delay:
        a jog's round trip and ramp, or an increment waiting for the one before), once that
        travel is more than 5 % of full speed over the window. A healthy axis whose position
        is its commanded travel delayed by at most ``lag`` always passes; a stuck axis, a
        slipping motor or a controller that ignores its commands fails. Commands that reverse
        within the window ask for no net travel and give no verdict. A stop (or a zero
        command) in the window cancels what the servo still owed: readings after it are held
        to the travel commanded up to ``lag`` before it, so a run shorter than ``lag`` between
        two holds asks for nothing provable (the driver's own checks cover that case)."""
        f = self._follow.get(b.name)
        if f is None or sampled < f.start:
            self._follow[b.name] = _Follow(sampled, position, sampled)
            return None
        if sampled <= f.last:
            return None  # no new reading since the last cycle
        f.last = sampled
        window = sampled - f.start
        if window < self.follow_window_s + lag:
            return None
        trace = self._traces[b.name]
        # A stop (or a zero command) ends the servo's debt: a healthy axis then halts wherever
        # its delayed travel had got to, anywhere in the span of the last ``lag`` before the
        # stop, and the travel it still owed is dropped, not done later. Readings after the
        # stop are judged against that span (a new start from rest opens a new window).
        rest = trace.last_rest(f.start, sampled)
        end_from = (sampled if rest is None else min(rest, sampled)) - lag
        end_lo, end_hi = trace.span(end_from, sampled)
        start_lo, start_hi = trace.span(f.start - lag, f.start)
        least, most = end_lo - start_hi, end_hi - start_lo
        moved = position - f.position
        self._follow[b.name] = _Follow(sampled, position, sampled)
        trace.prune(sampled - lag - 1.0)
        if least > 0.0:
            expected, along = least, moved
        elif most < 0.0:
            expected, along = -most, -moved
        else:
            return None
        span = window - lag
        if expected > 0.05 * b.max_velocity * span and along < 0.25 * expected:
            return (
                f"axis {b.name} does not follow its commands (asked for {expected:.3g}, moved "
                f"{along:.3g} in {window:.2f} s): stuck?"
            )
        return None

    @property
    def positions(self) -> Mapping[str, float]:
        """Every axis's latest reading (m, rad), as of the last :meth:`read`."""
        return self._positions

    def controller_states(self) -> dict[str, StageState]:
        """Each controller's latest published state (non-blocking)."""
        return {name: c.state() for name, c in self.controllers.items()}

    def bound_axes(self, controller: str) -> list[AxisBinding]:
        return list(self._by_controller.get(controller, ()))

    def idle_samples(self) -> dict[str, AxisSample]:
        return {n: AxisSample(self._positions.get(n), 0.0) for n in self.bindings}

    def confirm_health(self, requested_at: float, settings: HealthSettings | None = None) -> HealthCheck:
        """Start confirming, for a resume asked at ``requested_at`` (loop time, s), that every
        controller is healthy now: asks each for fresh evidence (non-blocking) and returns the
        check to feed with :meth:`HealthCheck.update` once per cycle."""
        for c in self.controllers.values():
            c.request_health_check()
        return HealthCheck(requested_at, self, settings)

    def acknowledge_faults(self, before: float) -> list[str]:
        """The operator's acknowledgement of a granted resume: clear every controller's latched
        fault that came before ``before`` (monotonic s). Returns the controllers that hit an
        error since (their fault stays), an empty list when every fault is cleared."""
        kept = [name for name, c in self.controllers.items() if not c.clear_fault(before)]
        if not kept:
            self._follow.clear()
            self.stuck_at.clear()
        return kept

    def stop(self) -> None:
        """Decelerate every axis (each controller's stop is non-blocking)."""
        self._stopped()
        for c in self.controllers.values():
            c.stop()

    def emergency_stop(self) -> None:
        self._stopped()
        for c in self.controllers.values():
            c.emergency_stop()

    def _stopped(self) -> None:
        self._commanded.clear()
        for trace in self._traces.values():
            trace.set(self._now, 0.0)


#: How far (m or rad) an axis found stuck must have moved since (an operator's jog) before a
#: resume can be granted: a few steps of the finest stage.
STUCK_FREED_M = 1e-6


@dataclass(frozen=True)
class HealthSettings:
    """What a resume must see of every stage controller before it is granted (s).

    Attributes:
        readings: fresh readings of every bound axis, each sampled after the request.
        window_s: the least time between the request and the grant.
        timeout_s: without that evidence by then, the resume is refused.
    """

    readings: int = 2
    window_s: float = 0.1
    timeout_s: float = 1.5

    def __post_init__(self) -> None:
        if self.readings < 1 or not (0.0 <= self.window_s < self.timeout_s):
            raise ValueError(f"HealthSettings: need readings >= 1 and 0 <= window_s < timeout_s: {self}")


class HealthCheck:
    """Evidence, gathered cycle by cycle, that every controller is healthy *after* a resume
    was asked for: ``settings.readings`` fresh readings of each bound axis (sampled after the
    request, none at a limit switch), an acknowledged command probe from each controller that
    probes, the link up, and no error at or after the request. The driver's latched faults
    are not touched meanwhile: a refused resume changes nothing."""

    def __init__(self, requested_at: float, axes: RigAxes, settings: HealthSettings | None = None) -> None:
        self.requested_at = requested_at
        self.settings = settings or HealthSettings()
        self._axes = axes
        self._seen: dict[str, set[float]] = {name: set() for name in axes.bindings}

    def update(self, now: float) -> tuple[bool | None, str]:
        """``(None, what is missing)`` while the evidence is incomplete, ``(True, "")`` once it
        is complete and the window has passed, ``(False, why)`` on any sign of a fault or at
        the timeout."""
        missing: list[str] = []
        for name, stuck in self._axes.stuck_at.items():
            # Readings of a stuck axis at rest look healthy: only motion proves it free again.
            now_at = self._axes.positions.get(name, stuck)
            if abs(now_at - stuck) < STUCK_FREED_M:
                return False, (
                    f"axis {name} was found stuck and has not moved since: free it and jog it "
                    "with the controller's own jog keys before resuming (the daemon holds its port)"
                )
        for name, state in self._axes.controller_states().items():
            if state.last_error_at is not None and state.last_error_at >= self.requested_at:
                return False, f"device fault on {name} persists: {state.last_error}"
            if not state.connected:
                return False, f"device fault on {name}: link down (reconnecting)"
            if self._axes.controllers[name].probes_commands and (
                state.probed_at is None or state.probed_at <= self.requested_at
            ):
                missing.append(f"{name}: no command acknowledged yet")
            for b in self._axes.bound_axes(name):
                axis = state.axes.get(b.controller_axis)
                if axis is None:
                    return False, f"{name} reports no axis {b.controller_axis!r}"
                if float(axis.timestamp) <= self.requested_at:
                    missing.append(f"axis {b.name}: no reading since the request")
                    continue
                if axis.at_limit is not None:
                    return False, f"axis {b.name} is at its {axis.at_limit} limit switch"
                seen = self._seen[b.name]
                seen.add(float(axis.timestamp))
                if len(seen) < self.settings.readings:
                    missing.append(f"axis {b.name}: {len(seen)} of {self.settings.readings} fresh readings")
        elapsed = now - self.requested_at
        if not missing and elapsed >= self.settings.window_s:
            return True, ""
        if elapsed >= self.settings.timeout_s:
            detail = "; ".join(missing) if missing else "window not over"
            return False, f"no fresh healthy readings within {self.settings.timeout_s:g} s ({detail})"
        return None, "; ".join(missing)

"""Motion model of one simulated stage axis, evaluated lazily from a clock.

No thread ticks the axis: every command plans a piecewise constant-acceleration (trapezoidal)
profile from the state at the command's clock time, and every query evaluates that profile in
closed form at the clock's current time. A simulation clock makes the axis deterministic and
lockstep; ``time.monotonic`` makes it real time. Device emulators build on this.

Units: SI in the axis's own unit (m for linear axes, rad for rotary ones); velocities per
second, accelerations per second squared; time in seconds as returned by ``clock``.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Literal

LimitSide = Literal["max", "min"]


@dataclass(frozen=True)
class AxisDynamics:
    """Mechanical limits of one axis (SI: m or rad, per s, per s²).

    Attributes:
        max_velocity: > 0, the speed any profile is clipped to.
        max_acceleration: > 0, the acceleration and deceleration of every profile.
        step: > 0, the resolution; positions read back are multiples of it and move targets
            are rounded to it (a stepper controller counts whole steps).
        hard_min, hard_max: end-of-travel switches; crossing one stops the axis there at once.
    """

    max_velocity: float
    max_acceleration: float
    step: float
    hard_min: float
    hard_max: float

    def __post_init__(self) -> None:
        for name in ("max_velocity", "max_acceleration", "step"):
            value = getattr(self, name)
            if not (isinstance(value, int | float) and math.isfinite(value) and value > 0):
                raise ValueError(f"AxisDynamics.{name}: expected a finite number > 0, got {value!r}")
        for name in ("hard_min", "hard_max"):
            value = getattr(self, name)
            if not (isinstance(value, int | float) and math.isfinite(value)):
                raise ValueError(f"AxisDynamics.{name}: expected a finite number, got {value!r}")
        if not self.hard_min < self.hard_max:
            raise ValueError(
                f"AxisDynamics: hard_min ({self.hard_min!r}) must be < hard_max ({self.hard_max!r})"
            )


@dataclass(frozen=True)
class _Segment:
    """Constant acceleration from ``t0`` for ``duration`` s (``math.inf`` for the last one)."""

    t0: float
    p0: float
    v0: float
    a: float
    duration: float

    def at(self, tau: float) -> tuple[float, float]:
        """Position and velocity ``tau`` s into the segment (0 <= tau <= duration)."""
        return self.p0 + self.v0 * tau + 0.5 * self.a * tau * tau, self.v0 + self.a * tau

    @property
    def end(self) -> tuple[float, float]:
        return self.at(self.duration)


def _first_exit(seg: _Segment, lo: float, hi: float) -> tuple[float, LimitSide] | None:
    """Earliest ``tau`` in [0, duration] at which the segment leaves [lo, hi], and which side."""
    best: tuple[float, LimitSide] | None = None
    for bound, side, sign in ((hi, "max", 1.0), (lo, "min", -1.0)):
        # g(tau) = sign * (p(tau) - bound); g(0) <= 0; find the smallest tau with g(tau) >= 0
        # and g about to increase (leaving the interval).
        c = sign * (seg.p0 - bound)
        b = sign * seg.v0
        a2 = 0.5 * sign * seg.a
        inward = b < 0.0 or (b == 0.0 and a2 < 0.0)
        if c > 0.0 or (c == 0.0 and not inward):
            tau = 0.0  # on (or past) the switch and not leaving it: it trips now
        else:
            tau = _smallest_root(a2, b, c, seg.duration)
            if tau is None:
                continue
        if best is None or tau < best[0]:
            best = (tau, side)  # type: ignore[assignment]
    return best


def _smallest_root(a2: float, b: float, c: float, limit: float) -> float | None:
    """Smallest tau in (0, limit] with a2 tau² + b tau + c = 0 crossing upward, given c <= 0."""
    roots: list[float] = []
    if a2 == 0.0:
        if b > 0.0:
            roots.append(-c / b)
    else:
        disc = b * b - 4.0 * a2 * c
        if disc >= 0.0:
            sq = math.sqrt(disc)
            # Numerically stable pair of roots.
            q = -0.5 * (b + math.copysign(sq, b)) if b != 0.0 else 0.5 * sq
            candidates = []
            if q != 0.0:
                candidates.append(c / q)
            candidates.append(q / a2)
            roots.extend(candidates)
    valid = [r for r in roots if r > 0.0 and r <= limit and (2.0 * a2 * r + b) >= 0.0]
    if not valid and math.isfinite(limit):
        # The profile may end exactly on the bound (a move_to the switch) within rounding.
        end = a2 * limit * limit + b * limit + c
        if end >= 0.0:
            valid.append(limit)
    return min(valid) if valid else None


class SimAxis:
    """One simulated axis with trapezoidal profiles, evaluated in closed form from ``clock``.

    Position and velocity follow the last command from the state at the time it was given
    (so a new command mid-motion blends in with the acceleration limit, never a jump in
    velocity, except :meth:`emergency_stop` and the hard limits, which stop at once).

    Fault knob: setting ``stuck = True`` jams the axis where it is (it stops at once, as a
    seized lead screw would) and makes it ignore every command until ``stuck`` is cleared.
    """

    def __init__(
        self,
        name: str,
        limits: AxisDynamics,
        position: float = 0.0,
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        if not isinstance(limits, AxisDynamics):
            raise TypeError(f"SimAxis {name!r}: limits must be AxisDynamics, got {type(limits).__name__}")
        position = float(position)
        if not (math.isfinite(position) and limits.hard_min <= position <= limits.hard_max):
            raise ValueError(
                f"SimAxis {name!r}: position {position!r} outside the hard limits "
                f"[{limits.hard_min}, {limits.hard_max}]"
            )
        self.name = name
        self.limits = limits
        self._clock = clock
        self._stuck = False
        self._target: float | None = None
        self._segments: list[_Segment] = []
        self._limit_hit: tuple[float, LimitSide] | None = None  # (clock time, side)
        self._rest(self._clock(), position)

    # ----------------------------------------------------------------- evaluation
    def _evaluate(self, t: float) -> tuple[float, float]:
        """Continuous (unquantised) position and velocity at clock time ``t``."""
        seg = self._segments[0]
        for candidate in self._segments:
            if candidate.t0 <= t:
                seg = candidate
            else:
                break
        tau = min(max(t - seg.t0, 0.0), seg.duration)
        return seg.at(tau)

    def _now(self) -> tuple[float, float, float]:
        t = self._clock()
        p, v = self._evaluate(t)
        return t, p, v

    @property
    def position(self) -> float:
        """Position (m or rad) at the clock's time, quantised to ``limits.step``."""
        return self.position_steps * self.limits.step

    @property
    def position_steps(self) -> int:
        """Position in whole steps of ``limits.step``."""
        return int(round(self._now()[1] / self.limits.step))

    @property
    def velocity(self) -> float:
        """Instantaneous velocity (m/s or rad/s) at the clock's time."""
        return self._now()[2]

    @property
    def moving(self) -> bool:
        """True while the profile still changes the position."""
        t, _, v = self._now()
        if v != 0.0:
            return True
        last = self._segments[-1]
        if last.v0 != 0.0 or last.a != 0.0:
            return True
        return t < last.t0

    @property
    def at_limit(self) -> LimitSide | None:
        """``"max"`` / ``"min"`` while the axis sits on the end-of-travel switch it ran into."""
        if self._limit_hit is None:
            return None
        hit_time, side = self._limit_hit
        return side if self._clock() >= hit_time else None

    @property
    def target(self) -> float | None:
        """Target (step-rounded) of the last accepted :meth:`move_to` / :meth:`move_by`."""
        return self._target

    @property
    def stuck(self) -> bool:
        return self._stuck

    @stuck.setter
    def stuck(self, value: bool) -> None:
        value = bool(value)
        if value and not self._stuck:
            t, p, _ = self._now()
            self._rest(t, p)
        self._stuck = value

    # ----------------------------------------------------------------- commands
    def move_to(self, target: float) -> None:
        """Point-to-point move to ``target`` (rounded to whole steps), ending at rest."""
        target = self._finite(target, "target")
        if self._stuck:
            return
        target = round(target / self.limits.step) * self.limits.step
        t, p, v = self._now()
        self._target = target
        self._plan(t, self._profile_to(t, p, v, target))

    def move_by(self, delta: float) -> None:
        """Relative move by ``delta`` from the current target if moving, else the position."""
        delta = self._finite(delta, "delta")
        if self._stuck:
            return
        t, p, v = self._now()
        base = self._target if (self._target is not None and self.moving) else p
        self.move_to(base + delta)

    def jog(self, velocity: float) -> None:
        """Run at ``velocity`` (clipped to ±max_velocity), reached at max_acceleration."""
        velocity = self._finite(velocity, "velocity")
        if self._stuck:
            return
        vmax = self.limits.max_velocity
        velocity = min(max(velocity, -vmax), vmax)
        t, p, v = self._now()
        self._target = None
        self._plan(t, self._ramp(t, p, v, velocity))

    def stop(self) -> None:
        """Decelerate to rest at max_acceleration."""
        if self._stuck:
            return
        t, p, v = self._now()
        self._target = None
        self._plan(t, self._ramp(t, p, v, 0.0))

    def emergency_stop(self) -> None:
        """Stop at once where the axis is (no deceleration ramp)."""
        t, p, _ = self._now()
        self._target = None
        self._rest(t, p)

    def set_position(self, position: float) -> None:
        """Redefine the current position (a controller's "set origin"); the axis stops first."""
        position = self._finite(position, "position")
        if not self.limits.hard_min <= position <= self.limits.hard_max:
            raise ValueError(f"SimAxis {self.name!r}: position {position!r} outside the hard limits")
        self._target = None
        self._rest(self._clock(), position)

    # ----------------------------------------------------------------- planning
    def _finite(self, value: float, what: str) -> float:
        value = float(value)
        if not math.isfinite(value):
            raise ValueError(f"SimAxis {self.name!r}: {what} must be finite, got {value!r}")
        return value

    def _rest(self, t: float, p: float) -> None:
        self._plan(t, [_Segment(t, p, 0.0, 0.0, math.inf)])

    def _ramp(self, t: float, p: float, v: float, v1: float) -> list[_Segment]:
        """Change velocity from v to v1 at max acceleration, then hold v1."""
        amax = self.limits.max_acceleration
        segments: list[_Segment] = []
        if v1 != v:
            a = math.copysign(amax, v1 - v)
            dur = abs(v1 - v) / amax
            seg = _Segment(t, p, v, a, dur)
            segments.append(seg)
            t, p = t + dur, seg.end[0]
        segments.append(_Segment(t, p, v1, 0.0, math.inf))
        return segments

    def _profile_to(self, t: float, p: float, v: float, target: float) -> list[_Segment]:
        amax, vmax = self.limits.max_acceleration, self.limits.max_velocity
        segments: list[_Segment] = []
        d = target - p
        # Moving away from the target, or too fast to stop before it: brake to rest first.
        if v != 0.0 and (d * v < 0.0 or v * v / (2.0 * amax) > abs(d)):
            dur = abs(v) / amax
            seg = _Segment(t, p, v, -math.copysign(amax, v), dur)
            segments.append(seg)
            t, p, v = t + dur, seg.end[0], 0.0
            d = target - p
        if d == 0.0:
            segments.append(_Segment(t, target, 0.0, 0.0, math.inf))
            return segments
        s = math.copysign(1.0, d)
        w, dist = min(abs(v), vmax), abs(d)  # speed toward the target, remaining distance
        # Triangular profile peak: (peak² - w²)/2a + peak²/2a = dist.
        peak = math.sqrt(amax * dist + 0.5 * w * w)
        cruise = 0.0
        if peak > vmax:
            peak = vmax
            cruise = (dist - (2.0 * peak * peak - w * w) / (2.0 * amax)) / peak
        vel = s * w
        for a, dur in ((s * amax, (peak - w) / amax), (0.0, cruise), (-s * amax, peak / amax)):
            if dur <= 0.0:
                continue
            seg = _Segment(t, p, vel, a, dur)
            segments.append(seg)
            t = t + dur
            p, vel = seg.end
        segments.append(_Segment(t, target, 0.0, 0.0, math.inf))
        return segments

    def _plan(self, t: float, segments: list[_Segment]) -> None:
        """Adopt ``segments``, truncated where they first run into a hard limit."""
        lo, hi = self.limits.hard_min, self.limits.hard_max
        kept: list[_Segment] = []
        self._limit_hit = None
        for seg in segments:
            exit_ = _first_exit(seg, lo, hi)
            if exit_ is None:
                kept.append(seg)
                continue
            tau, side = exit_
            if tau > 0.0:
                kept.append(_Segment(seg.t0, seg.p0, seg.v0, seg.a, tau))
            bound = hi if side == "max" else lo
            kept.append(_Segment(seg.t0 + tau, bound, 0.0, 0.0, math.inf))
            self._limit_hit = (seg.t0 + tau, side)
            self._target = None
            break
        self._segments = kept

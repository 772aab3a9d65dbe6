"""Servo forms: how a serial stage driver turns the 50 Hz loop's velocity commands into
controller commands, as small incremental moves or as jogs with speed.

A form runs on the driver's I/O worker as its ``_do_velocity``: it gets every servoed axis's
velocity in native steps/s (``AxisConfig.to_steps_float`` of m/s or rad/s) and the time since
the last servo step (s). It owns what the serial vendors share (integrating, capping, when a
jog goes out); the driver configures it with only what is vendor-specific: which axes its
controller can take an increment on now, and its own protocol methods that send an increment,
start a jog or stop one.

- :class:`IncrementServo` (option ``servo = "increment"``): integrates ``v * dt``
  (:class:`ServoIncrements`, at most ``|v| * lead`` pending) and sends the whole steps of the
  axes that are free. A controller cut off mid-servo finishes the increment in flight and
  stops by itself (decision 0001).
- :class:`JogServo` (``servo = "jog"``): on each new velocity a jog at ``round(|v|)`` steps/s,
  or a stop below 1 step/s. A jog runs on by itself between commands, and after a lost link.
"""

from __future__ import annotations

import abc
from collections.abc import Callable, Iterable, Mapping
from typing import ClassVar

#: which of the servoed axes (in the loop's order) may take an increment now.
FreeAxes = Callable[[list[str]], Iterable[str]]
#: send one increment: native steps per axis, none of them zero.
SendSteps = Callable[[dict[str, int]], None]
#: start (or re-speed) a jog of an axis: speed in steps/s (>= 1), forward = positive steps.
StartJog = Callable[[str, int, bool], None]
#: stop an axis's jog.
HaltJog = Callable[[str], None]


def check_lead(lead: float) -> None:
    """``ValueError`` unless ``lead`` (s, the most travel an increment may carry) is > 0."""
    if not lead > 0:
        raise ValueError(f"servo lead must be > 0 s, got {lead!r}")


class ServoIncrements:
    """The "small incremental moves" servo form: integrates commanded velocities (steps/s)
    into pending displacements that a driver sends as relative moves whenever the axis is
    free. At most ``lead`` seconds of travel are kept pending, so a slow or busy link makes
    the axis lag by a bounded amount instead of running away.

    Safety bound: a driver sends one increment only when the axis is idle, and an increment
    is at most ``|v| * lead`` (v = the velocity commanded when it was sent). A controller
    that loses its link therefore finishes at most that one move and stops by itself: at
    most ``max_velocity * lead`` of travel, over at most ``lead`` plus the stage's own ramps
    (when the stage's speed is at least ``|v|``). A jog, in contrast, runs until a command
    stops it."""

    def __init__(self, axes: Iterable[str], lead: float) -> None:
        check_lead(lead)
        self.lead = lead
        self._pending: dict[str, float] = dict.fromkeys(axes, 0.0)

    def add(self, velocities: Mapping[str, float], elapsed: float) -> None:
        for axis, v in velocities.items():
            cap = abs(v) * self.lead
            pending = self._pending[axis] + v * elapsed if v else 0.0
            self._pending[axis] = max(-cap, min(cap, pending))

    def take(self, axes: Iterable[str]) -> dict[str, int]:
        """Whole steps ready to send for ``axes`` (removed from the pending amounts)."""
        out = {}
        for axis in axes:
            steps = round(self._pending[axis])
            if steps:
                self._pending[axis] -= steps
                out[axis] = steps
        return out

    def reset(self) -> None:
        self._pending = dict.fromkeys(self._pending, 0.0)


class ServoForm(abc.ABC):
    """One servo form of a driver; :meth:`step` is the driver's ``_do_velocity``."""

    #: the value of the driver option ``servo`` that selects this form.
    name: ClassVar[str]
    #: the form sends its own moves, so the worker does not mark every velocity change as a
    #: command (``StageController.servo_increments``).
    sends_increments: ClassVar[bool]
    #: how long (s) after a velocity command the axis may still move as before
    #: (``StageController.servo_lag``); None: the controller's default.
    lag: float | None = None

    @abc.abstractmethod
    def step(self, velocities: Mapping[str, float], changed: bool, elapsed: float) -> None:
        """One servo step: ``velocities`` (steps/s) of every servoed axis; ``changed``: a new
        command arrived; ``elapsed``: s since the previous step (0 on the first)."""

    def reset(self) -> None:  # noqa: B027 - a jog keeps nothing to forget
        """The axes were stopped: forget what was integrated but not sent."""


class IncrementServo(ServoForm):
    """Small incremental moves: ``free`` says which axes the controller can take one on now
    (its busy signal), ``send`` sends one (its relative move, and whatever it marks)."""

    name = "increment"
    sends_increments = True

    def __init__(
        self, axes: Iterable[str], lead: float, *, free: FreeAxes, send: SendSteps, extra_lag: float = 0.0
    ) -> None:
        self._increments = ServoIncrements(axes, lead)
        self._free = free
        self._send = send
        # The next increment waits for this one to end (at most ``lead``) and for ``extra_lag``
        # (s, e.g. a late busy bit), plus 0.05 s.
        self.lag = lead + extra_lag + 0.05

    def step(self, velocities: Mapping[str, float], changed: bool, elapsed: float) -> None:
        self._increments.add(velocities, elapsed)
        # Only axes the controller is done with: a move sent to a busy one would stack on (or
        # queue behind) the increment in flight, and the bound of one increment would not hold.
        steps = self._increments.take(self._free(list(velocities)))
        if steps:
            self._send(steps)

    def reset(self) -> None:
        self._increments.reset()


class JogServo(ServoForm):
    """Jogs with speed: ``start`` and ``halt`` are the driver's jog commands."""

    name = "jog"
    sends_increments = False

    def __init__(self, *, start: StartJog, halt: HaltJog) -> None:
        self._start = start
        self._halt = halt

    def step(self, velocities: Mapping[str, float], changed: bool, elapsed: float) -> None:
        if not changed:
            return  # a jog runs on by itself
        for axis, v in velocities.items():
            pps = round(abs(v))
            if pps < 1:
                self._halt(axis)  # under 1 step/s: no whole speed to jog at
            else:
                self._start(axis, pps, v > 0)


__all__ = [
    "FreeAxes",
    "HaltJog",
    "IncrementServo",
    "JogServo",
    "SendSteps",
    "ServoForm",
    "ServoIncrements",
    "StartJog",
    "check_lead",
]

"""The rig's safety modes: a small explicit state machine, no I/O.

Modes:
    idle     nothing moves; the start-up mode (nothing moves until a goal is given).
    running  the controller drives the stages toward the goal.
    hold     stages stopped, goal kept. Entered on a hazard (stale frame or pose, rejected
             measurement, device fault, separation below the hard minimum) or an operator stop.
    estop    every axis stopped at once; only an explicit resume leaves it.
    fault    an internal error (an exception in vision, geometry or control): stages stopped;
             only an explicit resume leaves it.

A hazard is *transient* (a measurement problem: the hold ends by itself once the rig has been
healthy for ``auto_resume_cycles`` cycles) or *latched* (a device fault, a separation below
the hard minimum, an operator stop: only a granted resume ends the hold; a new goal is kept,
and waits for that resume). A resume is refused while any hazard persists; the loop grants
one only after fresh, healthy readings of every stage controller (see
:class:`daemon.runtime.actuation.HealthCheck`).
"""

from __future__ import annotations

import re
from collections.abc import Sequence
from dataclasses import dataclass
from enum import StrEnum


class Mode(StrEnum):
    IDLE = "idle"
    RUNNING = "running"
    HOLD = "hold"
    ESTOP = "estop"
    FAULT = "fault"


#: Figures in a hazard message (ages, latencies, counts); see :attr:`Hazard.identity`.
_FIGURES = re.compile(r"(?<![A-Za-z_])\d+(?:\.\d+)?")  # not the digits of a name (cam0, AXI2)


@dataclass(frozen=True)
class Hazard:
    """A reason not to move this cycle. ``kind`` is a stable key (``"stale_frame"``,
    ``"device_fault"``, ...); ``message`` says what and where in one line."""

    kind: str
    message: str
    latched: bool = False

    @property
    def identity(self) -> str:
        """The message without its figures: the same hazard while only its numbers change
        (a frame's age, a reply's latency), a different one when its subject does (a second
        camera, another axis)."""
        return _FIGURES.sub("#", self.message)


@dataclass(frozen=True)
class Transition:
    old: Mode
    new: Mode
    reason: str


class ModeError(Exception):
    """A command the current mode refuses (the message says why)."""


class ModeMachine:
    """Tracks the mode, whether a goal is set and whether the current hold is latched.

    Each method returns the :class:`Transition` it made, or ``None`` when the mode stays.
    """

    def __init__(self, auto_resume_cycles: int = 25) -> None:
        if auto_resume_cycles < 1:
            raise ValueError(f"auto_resume_cycles must be >= 1, got {auto_resume_cycles}")
        self.mode = Mode.IDLE
        self.has_goal = False
        self.auto_resume_cycles = auto_resume_cycles
        self._latched = False
        self._healthy_cycles = 0

    @property
    def moving_allowed(self) -> bool:
        return self.mode is Mode.RUNNING

    @property
    def latched(self) -> bool:
        """Whether the current hold waits for an operator's resume."""
        return self._latched

    def _go(self, new: Mode, reason: str) -> Transition | None:
        if new is self.mode:
            return None
        old, self.mode = self.mode, new
        self._healthy_cycles = 0
        return Transition(old, new, reason)

    def on_goal(self, hazards: Sequence[Hazard]) -> Transition | None:
        """A new goal (already accepted by the controller)."""
        if self.mode in (Mode.ESTOP, Mode.FAULT):
            raise ModeError(f"rig is in {self.mode}: resume first")
        self.has_goal = True
        if self.mode is Mode.HOLD and self._latched:
            return None  # a goal never lifts a latched hold: only a granted resume does
        if hazards:
            self._latched = any(h.latched for h in hazards)
            return self._go(Mode.HOLD, "goal set but " + _join(hazards))
        self._latched = False
        return self._go(Mode.RUNNING, "new goal")

    def on_stop(self, reason: str = "operator stop") -> Transition | None:
        if self.mode in (Mode.RUNNING, Mode.HOLD):
            self._latched = True
            return self._go(Mode.HOLD, reason)
        return None

    def on_estop(self, reason: str = "operator e-stop") -> Transition | None:
        self._latched = True
        return self._go(Mode.ESTOP, reason)

    def on_fault(self, reason: str) -> Transition | None:
        self._latched = True
        return self._go(Mode.FAULT, reason)

    def on_resume(self, hazards: Sequence[Hazard]) -> Transition | None:
        """Leave hold/estop/fault. Raises :class:`ModeError` while a hazard persists."""
        if self.mode in (Mode.IDLE, Mode.RUNNING):
            return None
        if hazards:
            raise ModeError("cannot resume: " + _join(hazards))
        self._latched = False
        if self.has_goal:
            return self._go(Mode.RUNNING, "operator resume")
        return self._go(Mode.IDLE, "operator resume (no goal)")

    def on_cycle(self, hazards: Sequence[Hazard]) -> Transition | None:
        """Called once per cycle with this cycle's hazards."""
        if self.mode is Mode.RUNNING:
            if hazards:
                self._latched = any(h.latched for h in hazards)
                return self._go(Mode.HOLD, _join(hazards))
            return None
        if self.mode is Mode.HOLD:
            if hazards:
                self._healthy_cycles = 0
                self._latched = self._latched or any(h.latched for h in hazards)
                return None
            if self._latched or not self.has_goal:
                return None
            self._healthy_cycles += 1
            if self._healthy_cycles >= self.auto_resume_cycles:
                return self._go(Mode.RUNNING, f"recovered: healthy for {self._healthy_cycles} cycles")
        return None


def _join(hazards: Sequence[Hazard]) -> str:
    return "; ".join(h.message for h in hazards)

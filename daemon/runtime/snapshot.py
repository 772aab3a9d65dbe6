"""Values that cross the boundary of the 50 Hz loop.

Out of the loop, once per cycle: a :class:`CycleSnapshot` (the JSON of
``microrig/<rig>/state`` is :meth:`CycleSnapshot.to_json_dict`), and a :class:`ModeEvent` on
every mode change or new fault. Into the loop: :data:`Command` values (:class:`SetGoal`,
:class:`Stop`, :class:`EStop`, :class:`Resume`, :class:`Status`) through a
:class:`CommandInbox`, whose ``submit`` returns a future of a JSON-able reply dict
(``{"ok": True, ...}`` or ``{"ok": False, "error": "..."}``). The loop also posts a
:class:`LoopStatus` to the inbox every cycle (:meth:`CommandInbox.post_status`), so a
``status`` query is answered from it on the asking thread, without waiting on the loop.
The consumers of the output are :class:`daemon.ports.Sink` s of these types; the goal is a
:class:`daemon.ports.Goal`.

Frames and units: every position is in the rig (stage) frame in metres, angles in radians,
times in seconds; ``t`` is ``time.monotonic()`` seconds since the loop started and
``wall_time_ns`` is ``time.time_ns()`` (a label only, never used for control).
"""

from __future__ import annotations

import math
import threading
from collections import deque
from collections.abc import Mapping
from concurrent.futures import Future
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

from daemon.geometry.types import Body
from daemon.ports import Goal

if TYPE_CHECKING:  # types only: the geometry's separations import its compiled kernel
    from daemon.geometry.bodies import BodyPairSeparation


def _json_float(value: float | None) -> float | None:
    """JSON has no inf/NaN: those become ``None`` (e.g. a semi-infinite length)."""
    if value is None or not math.isfinite(value):
        return None
    return float(value)


@dataclass(frozen=True)
class CylinderPose:
    """One enveloping cylinder of a body: end-disk centre ``base_m`` (m), unit ``axis`` from the
    disk into the body, ``diameter_m``, ``length_m`` (``math.inf`` = semi-infinite)."""

    base_m: tuple[float, float, float]
    axis: tuple[float, float, float]
    diameter_m: float
    length_m: float

    def to_json_dict(self) -> dict[str, Any]:
        return {
            "base_m": list(self.base_m),
            "axis": list(self.axis),
            "diameter_m": self.diameter_m,
            "length_m": _json_float(self.length_m),
        }


@dataclass(frozen=True)
class BodyPose:
    """A measured body: ``base_m`` / ``axis`` are those of its first (main) cylinder;
    ``cylinders`` lists every enveloping cylinder (for 3-D views). ``carried``: the body was
    hidden in some camera's view this cycle, so its pose is its last full measurement moved
    by its arm's stage travel, checked only by the views that still see it (not measured
    along their viewing direction)."""

    base_m: tuple[float, float, float]
    axis: tuple[float, float, float]
    cylinders: tuple[CylinderPose, ...] = ()
    carried: bool = False

    @classmethod
    def from_body(cls, body: Body, carried: bool = False) -> BodyPose:
        """From a :class:`daemon.geometry.types.Body` (its cylinders' base, axis, size)."""
        cyls = tuple(
            CylinderPose(tuple(c.base.tolist()), tuple(c.axis.tolist()), c.diameter, c.length)
            for c in body.cylinders
        )
        return cls(cyls[0].base_m, cyls[0].axis, cyls, carried)

    def to_json_dict(self) -> dict[str, Any]:
        return {
            "base_m": list(self.base_m),
            "axis": list(self.axis),
            "cylinders": [c.to_json_dict() for c in self.cylinders],
            "carried": self.carried,
        }


@dataclass(frozen=True)
class PairSeparation:
    """Closest approach of two bodies: ``distance_m`` >= 0, ``vector_m`` the distance vector s
    from a's closest point to b's (m), ``penetration_m`` > 0 when they overlap, ``case`` the
    geometry's case label."""

    body_a: str
    body_b: str
    distance_m: float
    vector_m: tuple[float, float, float]
    penetration_m: float
    case: str

    @classmethod
    def from_pair(cls, pair: BodyPairSeparation) -> PairSeparation:
        """From a :class:`daemon.geometry.BodyPairSeparation`."""
        sep = pair.separation
        x, y, z = (float(v) for v in sep.vector)
        return cls(
            pair.body_a,
            pair.body_b,
            float(sep.distance),
            (x, y, z),
            float(sep.penetration),
            str(sep.case),
        )

    def to_json_dict(self) -> dict[str, Any]:
        return {
            "a": self.body_a,
            "b": self.body_b,
            "distance_m": self.distance_m,
            "vector_m": list(self.vector_m),
            "penetration_m": self.penetration_m,
            "case": self.case,
        }


@dataclass(frozen=True)
class LoopTiming:
    """``period_s``: measured time since the previous cycle started; ``compute_s``: time spent
    in this cycle's work; ``overruns``: total periods missed since start."""

    period_s: float
    compute_s: float
    overruns: int

    def to_json_dict(self) -> dict[str, Any]:
        return {"period_s": self.period_s, "compute_s": self.compute_s, "overruns": self.overruns}


@dataclass(frozen=True)
class AxisSample:
    """One rig axis this cycle: measured ``position`` (m or rad), the ``velocity_command`` sent
    (m/s or rad/s, after limits), and ``limited`` when a soft or velocity limit clipped it."""

    position: float | None
    velocity_command: float
    limited: bool = False

    def to_json_dict(self) -> dict[str, Any]:
        return {
            "position": _json_float(self.position),
            "velocity_command": self.velocity_command,
            "limited": self.limited,
        }


ZERO5: tuple[float, ...] = (0.0, 0.0, 0.0, 0.0, 0.0)


@dataclass(frozen=True)
class CycleSnapshot:
    """Everything the loop knew and did in one cycle.

    Forces ``u_a`` (attraction), ``u_r`` (repulsion), ``u_s`` (stuck), ``u_d`` (detach) and
    their sum ``u`` are the controller's output: 3 velocities of b (m/s), then (when posture
    is controlled) 2 axis-angle rates (rad/s). They are zero when the rig is not running.
    ``min_distance_m`` is ``None`` when fewer than two bodies were measured.
    """

    t: float
    wall_time_ns: int
    cycle: int
    mode: str
    goal: Goal | None
    bodies: Mapping[str, BodyPose]
    min_distance_m: float | None
    separations: tuple[PairSeparation, ...]
    u_a: tuple[float, ...]
    u_r: tuple[float, ...]
    u_s: tuple[float, ...]
    u_d: tuple[float, ...]
    u: tuple[float, ...]
    loop: LoopTiming
    faults: tuple[str, ...] = ()
    axes: Mapping[str, AxisSample] = field(default_factory=dict)
    #: camera name -> ``frame_id`` of the frame vision measured this cycle (empty when vision
    #: did not run), so a replay can pair recorded frames with their cycle.
    frames: Mapping[str, int] = field(default_factory=dict)

    def to_json_dict(self) -> dict[str, Any]:
        """The JSON object published on ``microrig/<rig>/state`` (only JSON types)."""
        return {
            "t": self.t,
            "wall_time_ns": self.wall_time_ns,
            "cycle": self.cycle,
            "mode": self.mode,
            "goal": None if self.goal is None else self.goal.to_json_dict(),
            "bodies": {name: pose.to_json_dict() for name, pose in self.bodies.items()},
            "min_distance_m": _json_float(self.min_distance_m),
            "separations": [s.to_json_dict() for s in self.separations],
            "forces": {
                "u_a": list(self.u_a),
                "u_r": list(self.u_r),
                "u_s": list(self.u_s),
                "u_d": list(self.u_d),
                "u": list(self.u),
            },
            "loop": self.loop.to_json_dict(),
            "faults": list(self.faults),
            "axes": {name: a.to_json_dict() for name, a in self.axes.items()},
            "frames": dict(self.frames),
        }


@dataclass(frozen=True)
class ModeEvent:
    """A mode change, or a new fault reported while the mode stays (``old_mode == new_mode``).
    ``reason`` says why in one line (e.g. ``"stale frame from camera cam0 (62 ms old)"``)."""

    t: float
    wall_time_ns: int
    cycle: int
    old_mode: str
    new_mode: str
    reason: str

    def to_json_dict(self) -> dict[str, Any]:
        return {
            "t": self.t,
            "wall_time_ns": self.wall_time_ns,
            "cycle": self.cycle,
            "old_mode": self.old_mode,
            "new_mode": self.new_mode,
            "reason": self.reason,
        }


@dataclass(frozen=True, slots=True)
class LoopStatus:
    """What ``status`` answers, as of the end of one cycle (immutable: the loop makes a new one
    each cycle and other threads read it without a lock). :meth:`to_json_dict` gives the
    reply's fields: ``mode``, ``goal``, ``faults``, ``realtime`` and ``loop`` (``cycles``,
    ``overruns``, ``min_distance_m``, ``max_compute_s``, ``holds``; SI)."""

    mode: str
    goal: Goal | None
    faults: tuple[str, ...]
    realtime: str
    cycles: int
    overruns: int
    min_distance_m: float | None
    max_compute_s: float
    holds: int

    def to_json_dict(self) -> dict[str, Any]:
        return {
            "mode": self.mode,
            "goal": None if self.goal is None else self.goal.to_json_dict(),
            "faults": list(self.faults),
            "realtime": self.realtime,
            "loop": {
                "cycles": self.cycles,
                "overruns": self.overruns,
                "min_distance_m": self.min_distance_m,
                "max_compute_s": self.max_compute_s,
                "holds": self.holds,
            },
        }


# --- commands into the loop ---------------------------------------------------------------


@dataclass(frozen=True)
class SetGoal:
    """Go to ``position_m`` (3,) with optional ``posture_rad`` (2,); starts running from idle or
    hold (not from estop/fault: those need :class:`Resume` first)."""

    position_m: tuple[float, float, float]
    posture_rad: tuple[float, float] | None = None

    def __post_init__(self) -> None:
        goal = Goal(self.position_m, self.posture_rad)  # validates
        object.__setattr__(self, "position_m", goal.position_m)
        object.__setattr__(self, "posture_rad", goal.posture_rad)

    def goal(self) -> Goal:
        return Goal(self.position_m, self.posture_rad)


@dataclass(frozen=True)
class Stop:
    """Decelerate every axis and hold (the goal is kept; a new SetGoal or Resume continues)."""


@dataclass(frozen=True)
class EStop:
    """Stop every axis at once; only an explicit :class:`Resume` leaves estop."""


@dataclass(frozen=True)
class Resume:
    """Leave hold / estop / fault (to running when a goal is set and the rig is healthy, else
    idle); refused while the cause of a hold persists."""


@dataclass(frozen=True)
class Status:
    """Ask for the current mode, goal, faults and loop figures."""


Command = SetGoal | Stop | EStop | Resume | Status


def ok_reply(**fields: Any) -> dict[str, Any]:
    return {"ok": True, **fields}


def error_reply(message: str) -> dict[str, Any]:
    return {"ok": False, "error": message}


class CommandInbox:
    """Thread-safe, bounded inbox of commands for the loop.

    Any thread calls :meth:`submit`; the loop calls :meth:`drain` once per cycle (never
    blocks) and resolves each future with its reply. A full inbox or a closed one answers at
    once with an error reply, so a flood of commands can neither grow memory nor stall the loop.

    The loop also posts its :class:`LoopStatus` here each cycle (:meth:`post_status`); any
    thread reads the newest with :meth:`latest_status` (one reference, swapped atomically: no
    lock, no waiting on the loop).
    """

    def __init__(self, capacity: int = 64) -> None:
        if capacity < 1:
            raise ValueError(f"capacity must be >= 1, got {capacity}")
        self._capacity = capacity
        self._items: deque[tuple[Command, Future[dict[str, Any]]]] = deque()
        self._lock = threading.Lock()
        self._closed_reason: str | None = None
        self._status: LoopStatus | None = None
        self.refused = 0

    def post_status(self, status: LoopStatus) -> None:
        """The loop's newest status (replaces the previous one)."""
        self._status = status

    def latest_status(self) -> LoopStatus | None:
        """The newest posted status; ``None`` until a loop posted one."""
        return self._status

    def submit(self, command: Command) -> Future[dict[str, Any]]:
        future: Future[dict[str, Any]] = Future()
        if not isinstance(command, SetGoal | Stop | EStop | Resume | Status):
            future.set_result(error_reply(f"unknown command {type(command).__name__}"))
            return future
        with self._lock:
            if self._closed_reason is not None:
                reply = error_reply(self._closed_reason)
            elif len(self._items) >= self._capacity:
                self.refused += 1
                reply = error_reply(f"busy: {self._capacity} commands already waiting")
            else:
                self._items.append((command, future))
                return future
        future.set_result(reply)
        return future

    def drain(self, limit: int = 16) -> list[tuple[Command, Future[dict[str, Any]]]]:
        """Up to ``limit`` waiting commands, oldest first (an empty list when none)."""
        with self._lock:
            n = min(limit, len(self._items))
            return [self._items.popleft() for _ in range(n)]

    def close(self, reason: str = "daemon is stopping") -> None:
        """Refuse new commands and answer every waiting one with ``reason``."""
        with self._lock:
            self._closed_reason = reason
            pending = list(self._items)
            self._items.clear()
        for _, future in pending:
            if not future.done():
                future.set_result(error_reply(reason))

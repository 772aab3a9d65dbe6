"""The stage-controller interface every stage driver implements (serial or CAN).

Frames and units: each axis reports and accepts SI values (m for ``kind="linear"``, rad for
``kind="rotary"``; velocities per second) in the rig's stage frame. ``AxisConfig`` converts
to the controller's native integer steps: ``steps = round(value * steps_per_unit * direction)``.

Lifecycle: the one of every device (:mod:`drivers.lifecycle`, after ros2_control).
``configure()`` opens the link, checks the device's identity (refusing a wrong device), reads
every axis once and starts the I/O worker thread; then the axes are readable but not
commandable. ``activate()`` allows motion (and may move, e.g. energise motors);
``deactivate()`` stops and forbids motion again; ``close()`` ends the worker and closes the
link. ``with controller:`` configures and closes; activation stays explicit because it may move.
``stop()`` is a motion command (decelerate every axis, stay ACTIVE), not a transition: the
transition that ends motion for good is ``deactivate()``.

Threading: commands are non-blocking. Public methods validate (lifecycle, axis names,
soft limits -> ``LimitError``, velocity limits) in the caller's thread, then queue work for a
single worker thread per controller that owns the link (one transaction at a time). The worker
drains the queue, merges consecutive velocity commands (latest wins), polls the axes
(round-robin, or all at once where one reply holds every axis) and publishes an immutable
``ControllerState``; ``state()`` only returns the last snapshot, so a 50 Hz loop never waits
on a serial round trip. Worker errors are latched in ``state().fault`` (a ``DeviceError``; the
first one stays until ``clear_fault()``, except that a lost link overrides it), never raised
into the caller; a lost link is reconnected with back-off and counted in
``state().reconnects``. ``emergency_stop()`` jumps the queue: it drops pending motion and goes
out before the worker's next round trip (drivers call ``_checkpoint()`` between the round
trips of a multi-query poll, where queued commands may also go out).

Drivers subclass ``StageController`` and implement the ``_do_*`` hooks, which run on the
worker thread (``_do_open``/``_do_identify`` also during ``configure()``) and speak native steps;
the lifecycle's device hooks ``_do_open``, ``_do_close``, ``_do_activate``, ``_do_deactivate``
have the names they have on cameras.
"""

from __future__ import annotations

import abc
import collections
import logging
import math
import threading
import time
from collections.abc import Callable, Iterable, Mapping
from dataclasses import dataclass, field
from types import MappingProxyType
from typing import Literal

from drivers.errors import (
    DeviceError,
    DeviceTimeoutError,
    DisconnectedError,
    LimitError,
    NotConfiguredError,
    StuckAxisError,
)
from drivers.lifecycle import Lifecycle, LifecycleDevice
from drivers.realtime import request_fifo
from drivers.servo import ServoIncrements  # its home is drivers.servo; kept importable from here

_logger = logging.getLogger(__name__)

AxisKind = Literal["linear", "rotary"]
LimitSide = Literal["max", "min"]


@dataclass(frozen=True)
class AxisConfig:
    """One axis of a controller.

    Attributes:
        name: the rig's name of the axis (e.g. ``"bx"``).
        channel: the controller's axis number (1-based, as on the front panel / protocol).
        steps_per_unit: native steps per metre (linear) or per radian (rotary); > 0.
        direction: +1 if positive steps move the rig coordinate positively, else -1.
        soft_min, soft_max: soft limits in SI (m or rad); moves outside raise ``LimitError``.
        max_velocity: largest accepted speed in SI per second.
        kind: ``"linear"`` or ``"rotary"``.
    """

    name: str
    channel: int
    steps_per_unit: float
    direction: int = 1
    soft_min: float = -math.inf
    soft_max: float = math.inf
    max_velocity: float = math.inf
    kind: AxisKind = "linear"

    def __post_init__(self) -> None:
        where = f"axis {self.name!r}"
        if not isinstance(self.name, str) or not self.name:
            raise ValueError(f"{where}: name must be a non-empty string")
        if isinstance(self.channel, bool) or not isinstance(self.channel, int) or self.channel < 1:
            raise ValueError(f"{where}: channel must be an integer >= 1, got {self.channel!r}")
        if not (math.isfinite(self.steps_per_unit) and self.steps_per_unit > 0):
            raise ValueError(f"{where}: steps_per_unit must be finite and > 0, got {self.steps_per_unit!r}")
        if self.direction not in (1, -1):
            raise ValueError(f"{where}: direction must be +1 or -1, got {self.direction!r}")
        if math.isnan(self.soft_min) or math.isnan(self.soft_max) or not self.soft_min < self.soft_max:
            raise ValueError(f"{where}: need soft_min < soft_max, got {self.soft_min!r}, {self.soft_max!r}")
        if not self.max_velocity > 0:
            raise ValueError(f"{where}: max_velocity must be > 0, got {self.max_velocity!r}")
        if self.kind not in ("linear", "rotary"):
            raise ValueError(f"{where}: kind must be 'linear' or 'rotary', got {self.kind!r}")

    def to_steps(self, value: float) -> int:
        """SI position (m or rad) -> native steps."""
        return round(value * self.steps_per_unit * self.direction)

    def to_steps_float(self, value: float) -> float:
        """SI quantity (position or velocity) -> native steps (or steps/s), unrounded."""
        return value * self.steps_per_unit * self.direction

    def from_steps(self, steps: float) -> float:
        """Native steps -> SI position (m or rad)."""
        return steps * self.direction / self.steps_per_unit


@dataclass(frozen=True)
class AxisState:
    """Last polled state of one axis.

    ``position`` in SI (m or rad), ``position_steps`` native; ``at_limit`` is the side of the
    rig coordinate on which a limit switch is active; ``timestamp`` is ``time.monotonic()`` when
    the poll that produced it began (the state is no older), so ``time.monotonic() - timestamp``
    bounds its age.
    """

    position: float
    position_steps: int
    moving: bool
    at_limit: LimitSide | None
    timestamp: float


@dataclass(frozen=True)
class ControllerState:
    """Snapshot published by the I/O worker. ``fault`` stays latched until ``clear_fault()``.

    ``last_error`` is the newest error the worker hit (latched or not: ``fault`` keeps the
    first), at ``last_error_at`` (``time.monotonic()``); ``probed_at`` is when the newest
    command probe (``_do_probe``) was acknowledged. With the axes' timestamps they tell a
    caller whether the controller is healthy *now*, not only since the fault was cleared.
    """

    axes: Mapping[str, AxisState]
    fault: DeviceError | None = None
    connected: bool = True
    reconnects: int = 0
    identity: str = ""
    last_error: DeviceError | None = None
    last_error_at: float | None = None
    probed_at: float | None = None


@dataclass(frozen=True)
class AxisReading:
    """What a driver's ``_do_poll`` returns, in native steps; ``at_limit`` in native sense
    (``"max"`` = the positive-steps limit)."""

    position_steps: int
    moving: bool
    at_limit: LimitSide | None = None
    #: an error the controller reported during the poll (latched as the fault, reading kept).
    error: DeviceError | None = None


@dataclass
class _Command:
    kind: str  # "move_to" | "move_by" | "velocity" | "stop" | "home" | "call"
    payload: dict[str, float] = field(default_factory=dict)
    fn: Callable[[], None] | None = None  # for "call": a request run on the worker thread

    def run(self) -> None:
        if self.fn is not None:
            self.fn()


class StageController(LifecycleDevice):
    """Base of every stage driver; see the module docstring for lifecycle and threading.

    Args:
        port: serial port path or pyserial URL (or bus channel for CAN drivers).
        axes: the axes to drive, as a mapping name -> ``AxisConfig`` or an iterable of them.
        poll_interval: idle time of the worker between polls (s); commands wake it at once.
        reconnect_interval: first back-off between reconnection attempts (s); doubles to 2 s.
    """

    #: driver name as in ``drivers.registry`` (set by subclasses).
    driver_name: str = "stage"
    #: channels the bring-up CLI probes when none are given.
    DEFAULT_CHANNELS: tuple[int, ...] = (1,)
    #: after a motion command, polls within this window (s) still count as moving (DS102
    #: raises its busy bit ~0.1 s after GO).
    busy_grace: float = 0.0
    #: a poll that shows an axis idle this far (steps) from its commanded target is a fault.
    arrival_tolerance_steps: int = 1
    #: consecutive timeouts after which the link is considered lost and reopened.
    timeouts_before_reconnect: int = 2
    #: while nothing moves, send a harmless acknowledged command (``_do_probe``) this often (s),
    #: so a controller that refuses commands is noticed while idle; None: the polls' own
    #: queries already fail when it refuses (DS102 answers ``?``).
    command_probe_interval: float | None = None
    #: lag (s) of the servo form itself: how long after a velocity command the axis may still
    #: move as before (command round trip and acceleration ramp of a jog).
    servo_lag: float = 0.1
    #: the servo form sends small moves (``ServoIncrements``) and marks them itself; False: a
    #: jog, sent (and marked as commanded) on every velocity change.
    servo_increments: bool = False

    def __init__(
        self,
        port: str,
        axes: Mapping[str, AxisConfig] | Iterable[AxisConfig],
        *,
        poll_interval: float = 0.01,
        reconnect_interval: float = 0.1,
    ) -> None:
        if isinstance(axes, Mapping):
            items = list(axes.items())
            for key, cfg in items:
                if key != cfg.name:
                    raise ValueError(f"axes[{key!r}] is named {cfg.name!r}: key and AxisConfig.name differ")
        else:
            items = [(cfg.name, cfg) for cfg in axes]
        if not items:
            raise ValueError("a stage controller needs at least one axis")
        names = [k for k, _ in items]
        if len(set(names)) != len(names):
            raise ValueError(f"duplicate axis names in {names}")
        channels = [cfg.channel for _, cfg in items]
        if len(set(channels)) != len(channels):
            raise ValueError(f"duplicate axis channels in {channels}")
        super().__init__()
        self.port = port
        self.axes: Mapping[str, AxisConfig] = MappingProxyType(dict(items))
        self.poll_interval = poll_interval
        self.reconnect_interval = reconnect_interval
        self.device = f"{self.driver_name} {port}"
        self._identity = ""
        self._state_lock = threading.Lock()
        self._changed = threading.Condition(self._state_lock)
        self._queue: collections.deque[_Command] = collections.deque()
        self._estop = threading.Event()
        self._closing = threading.Event()
        self._worker: threading.Thread | None = None
        # Worker-owned bookkeeping.
        self._velocity: dict[str, float] = {}
        self._last_servo = 0.0
        self._connected = False
        self._consecutive_timeouts = 0
        self._next_reconnect = 0.0
        self._backoff = reconnect_interval
        self._rr = 0
        self._last_probe = 0.0
        self._probe_requested = False
        self._refresh = 0.0  # recent longest time between two readings of one axis (s)
        #: SCHED_FIFO priority asked for the I/O worker thread when it starts (None: normal
        #: priority). A worker starved by other work on the host sends servo moves late and
        #: refreshes the state late; set it below the control loop's priority.
        self.io_priority: int | None = None
        #: What the I/O worker got: "SCHED_FIFO <p>", or why it runs at normal priority.
        self.io_scheduling = "not started"
        # Shared (under _state_lock).
        self._readings: dict[str, AxisState] = {}
        self._fault: DeviceError | None = None
        self._last_error: DeviceError | None = None
        self._last_error_at: float | None = None
        self._probed_at: float | None = None
        self._reconnects = 0
        self._command_time: dict[str, float] = dict.fromkeys(self.axes, -math.inf)
        self._target_steps: dict[str, int | None] = dict.fromkeys(self.axes)  # worker: sent
        self._planned: dict[str, int | None] = dict.fromkeys(self.axes)  # callers: queued or sent
        self._state = ControllerState(axes=MappingProxyType({}), connected=False)

    # ----------------------------------------------------------------- lifecycle

    @property
    def device_label(self) -> str:
        return self.device

    @property
    def identity(self) -> str:
        """Identity string the controller reported in ``configure()``."""
        return self._identity

    @property
    def following_lag_s(self) -> float:
        """Upper bound (s) of how late the published position reflects a velocity command: the
        servo form's own lag (``servo_lag``, an increment driver's lead) plus the recent time
        between two readings of one axis (at most 1 s). A following check allows this much."""
        return self.servo_lag + min(self._refresh, 1.0)

    def _on_configure(self) -> None:
        """Open, identify (``WrongDeviceError`` if not the expected device), read every axis
        once, start the I/O worker."""
        try:
            self._do_open()
            self._identity = self._do_identify()
            self._poll_all_axes()
        except BaseException:
            self._safe_close()
            raise
        self._connected = True
        self._publish()
        self._worker = threading.Thread(target=self._run, name=f"io-{self.device}", daemon=True)
        self._worker.start()

    def _on_activate(self) -> None:
        """Allow motion (may move: e.g. energises motors): ``_do_activate`` runs synchronously
        in the worker's turn."""
        self._run_on_worker(self._do_activate)

    def _on_deactivate(self) -> None:
        """Stop every axis (queued motion dropped) and ``_do_deactivate``."""
        with self._state_lock:
            self._drop_motion_locked()
            self._planned = dict.fromkeys(self.axes)
        self._run_on_worker(self._stop_and_deactivate)

    def _stop_and_deactivate(self) -> None:
        self._leave_servo()
        self._mark_commanded(self.axes)
        self._do_stop(list(self.axes))
        self._do_deactivate()

    def _on_close(self) -> None:
        """Stop the worker and close the link; never raises for a lost link."""
        self._closing.set()
        with self._changed:
            self._changed.notify_all()
        if self._worker is not None:
            self._worker.join(timeout=5.0)
        self._safe_close()

    # ----------------------------------------------------------------- state

    def state(self) -> ControllerState:
        """Last published snapshot; never blocks on I/O."""
        if self._lifecycle is Lifecycle.UNCONFIGURED:
            raise NotConfiguredError(self.device, "state() before configure()")
        return self._state

    @property
    def probes_commands(self) -> bool:
        """Whether the worker probes an idle controller with an acknowledged no-op (see
        ``command_probe_interval``): then only a probe shows that it accepts commands."""
        return self.command_probe_interval is not None

    def clear_fault(self, before: float | None = None) -> bool:
        """Acknowledge the latched fault (the next error latches again). With ``before`` (a
        ``time.monotonic()`` time), only when no error came at or after it: an acknowledgement
        of what was seen never erases a fault newer than the look. Returns whether the fault
        is clear now."""
        with self._state_lock:
            if before is not None and self._last_error_at is not None and self._last_error_at >= before:
                return self._fault is None
            self._fault = None
            self._publish_locked()
            return True

    def request_health_check(self) -> None:
        """Ask the worker for fresh evidence without waiting (non-blocking): a command probe
        at its next idle turn, whatever ``command_probe_interval`` says (drivers that probe),
        and its usual polls. ``state().probed_at`` and the axes' timestamps show the answer."""
        with self._state_lock:
            self._probe_requested = True
            self._changed.notify_all()

    # ----------------------------------------------------------------- commands

    def move_to(self, targets: Mapping[str, float]) -> None:
        """Absolute move to SI positions (m / rad). Non-blocking; ``LimitError`` outside the
        soft limits (nothing is sent then)."""
        self._require_state("move_to()", Lifecycle.ACTIVE)
        steps = {}
        for name, value in targets.items():
            cfg = self._axis(name)
            self._check_soft(cfg, value, "target")
            steps[name] = cfg.to_steps(value)
        with self._state_lock:
            self._planned.update(steps)
        self._enqueue(_Command("move_to", steps))

    def move_by(self, deltas: Mapping[str, float]) -> None:
        """Relative move by SI amounts from the last commanded target (or the last polled
        position if none is pending). Non-blocking; ``LimitError`` outside the soft limits."""
        self._require_state("move_by()", Lifecycle.ACTIVE)
        steps = {}
        with self._state_lock:  # held so two callers cannot both plan from the same base
            ends = {}
            for name, delta in deltas.items():
                cfg = self._axis(name)
                if not math.isfinite(delta):
                    raise LimitError(self.device, f"axis {name}: relative move {delta!r} is not finite")
                d_steps = cfg.to_steps(delta)
                planned = self._planned[name]
                base = planned if planned is not None else self._readings[name].position_steps
                self._check_soft(cfg, cfg.from_steps(base + d_steps), "relative move ends at")
                steps[name] = d_steps
                ends[name] = base + d_steps
            self._planned.update(ends)
        self._enqueue(_Command("move_by", steps))

    def command_velocity(self, velocities: Mapping[str, float]) -> None:
        """Servo form: SI velocities (m/s, rad/s); axes not named keep their velocity.
        Latest wins: a newer call replaces one not yet sent. ``LimitError`` if a speed exceeds
        ``max_velocity`` or points further out of a soft limit the axis already reached; the
        worker also stops an axis about to cross a soft limit and latches a ``LimitError``."""
        self._require_state("command_velocity()", Lifecycle.ACTIVE)
        payload = {}
        with self._state_lock:
            readings = dict(self._readings)
        for name, v in velocities.items():
            cfg = self._axis(name)
            if not math.isfinite(v) or abs(v) > cfg.max_velocity:
                raise LimitError(
                    self.device, f"axis {name}: velocity {v!r} exceeds max_velocity {cfg.max_velocity}"
                )
            pos = readings[name].position
            if (v > 0 and pos >= cfg.soft_max) or (v < 0 and pos <= cfg.soft_min):
                raise LimitError(
                    self.device, f"axis {name}: at soft limit ({pos:.6g}), velocity {v:+.6g} points outward"
                )
            payload[name] = cfg.to_steps_float(v)
        self._forget_plans(payload)
        self._enqueue(_Command("velocity", payload))

    def stop(self) -> None:
        """Decelerate every axis; drops queued commands and the velocity command. A motion
        command (the controller stays ACTIVE), not a lifecycle transition."""
        self._require_state("stop()", Lifecycle.ACTIVE)
        with self._changed:
            self._drop_motion_locked()
        self._forget_plans(self.axes)
        self._enqueue(_Command("stop"))

    def emergency_stop(self) -> None:
        """Immediate stop of every axis, ahead of anything queued. Allowed in any configured
        state; never raises."""
        with self._changed:
            self._drop_motion_locked()
            self._planned = dict.fromkeys(self.axes)
            self._estop.set()
            self._changed.notify_all()

    def home(self, axes: Iterable[str]) -> None:
        """Origin search of the named axes (moves!). Only ever done when asked."""
        self._require_state("home()", Lifecycle.ACTIVE)
        names = [self._axis(n).name for n in axes]
        self._forget_plans(names)
        self._enqueue(_Command("home", dict.fromkeys(names, 0.0)))

    def wait_until_idle(self, timeout: float) -> ControllerState:
        """Block until every axis was polled idle after its last command (CLI / calibration
        helper, not for the loop). ``DeviceTimeoutError`` after ``timeout`` s; raises a fault
        latched while waiting."""
        deadline = time.monotonic() + timeout
        with self._changed:
            initial_fault = self._fault
            while True:
                if self._fault is not None and self._fault is not initial_fault:
                    raise self._fault
                if not self._queue and not self._velocity_pending() and self._all_idle_locked():
                    return self._state
                remaining = deadline - time.monotonic()
                if remaining <= 0:
                    raise DeviceTimeoutError(self.device, f"axes still moving after {timeout:g} s")
                self._changed.wait(min(remaining, 0.05))

    # ----------------------------------------------------------------- hooks

    @abc.abstractmethod
    def _do_open(self) -> None:
        """Open the link (``DisconnectedError`` if the port is missing)."""

    @abc.abstractmethod
    def _do_close(self) -> None:
        """Close the link; must not raise if it is already gone."""

    @abc.abstractmethod
    def _do_identify(self) -> str:
        """Query the identity, return it; ``WrongDeviceError`` if it is not this device."""

    def _do_activate(self) -> None:  # noqa: B027 - optional hook
        """Energise / enable the axes if the controller needs it."""

    def _do_deactivate(self) -> None:  # noqa: B027 - optional hook
        """De-energise if wanted (axes are already stopped)."""

    @abc.abstractmethod
    def _do_poll(self, axis: str) -> AxisReading:
        """Read one axis's position, busy flag and limit switches."""

    def _do_poll_all(self) -> Mapping[str, AxisReading] | None:
        """Read every axis in one go if the protocol allows it (one status line for all);
        None (the default) makes the worker poll the axes one by one, round-robin."""
        return None

    @abc.abstractmethod
    def _do_move_to(self, targets: Mapping[str, int]) -> None:
        """Start absolute moves to native step targets."""

    @abc.abstractmethod
    def _do_move_by(self, deltas: Mapping[str, int]) -> None:
        """Start relative moves by native steps."""

    @abc.abstractmethod
    def _do_velocity(self, velocities: Mapping[str, float], changed: bool, elapsed: float) -> None:
        """Servo step: ``velocities`` in native steps/s for every axis in servo mode.

        Called on every worker cycle while any velocity is non-zero (and once when it changes
        to zero). ``changed`` says a new command arrived; ``elapsed`` is the time (s) since the
        previous call (0 on the first). Jog drivers act on ``changed``; incremental drivers
        move by ``v * elapsed``."""

    @abc.abstractmethod
    def _do_stop(self, axes: list[str]) -> None:
        """Decelerating stop of the named axes."""

    @abc.abstractmethod
    def _do_emergency_stop(self) -> None:
        """Immediate stop of every axis of the controller."""

    def _do_probe(self) -> None:  # noqa: B027 - optional hook
        """A command that changes nothing on an idle controller but is acknowledged (or
        refused), sent every ``command_probe_interval`` while nothing moves; raise the
        ``DeviceError`` of a refusal."""

    @abc.abstractmethod
    def _do_home(self, axes: list[str]) -> None:
        """Start the origin search of the named axes."""

    def _checkpoint(self) -> None:
        """Drivers call this between the round trips of a multi-query poll: a pending
        emergency stop, else one queued command, goes out now instead of after the whole poll
        (worker thread only). Readings sampled before a command never count as its outcome."""
        if not self._connected or self._lifecycle is Lifecycle.UNCONFIGURED:
            return
        if self._estop.is_set():
            self._estop.clear()
            self._leave_servo()
            self._mark_commanded(self.axes)
            self._do_emergency_stop()
            return
        cmd = self._pop()
        if cmd is not None:
            self._execute(cmd)

    # ----------------------------------------------------------------- internals

    def _axis(self, name: str) -> AxisConfig:
        try:
            return self.axes[name]
        except KeyError:
            raise KeyError(f"{self.device}: no axis {name!r} (have {sorted(self.axes)})") from None

    def _check_soft(self, cfg: AxisConfig, value: float, what: str) -> None:
        if not (math.isfinite(value) and cfg.soft_min <= value <= cfg.soft_max):
            raise LimitError(
                self.device,
                f"axis {cfg.name}: {what} {value!r} outside soft limits [{cfg.soft_min:g}, {cfg.soft_max:g}]",
            )

    def _forget_plans(self, names: Iterable[str]) -> None:
        """Relative moves of these axes start from their polled position again."""
        with self._state_lock:
            for name in names:
                self._planned[name] = None

    def _drop_motion_locked(self) -> None:
        """Forget queued motion; synchronous requests (activate/deactivate) stay queued."""
        kept = [c for c in self._queue if c.kind == "call"]
        self._queue.clear()
        self._queue.extend(kept)

    def _enqueue(self, cmd: _Command) -> None:
        if not cmd.payload and cmd.kind != "stop":
            return  # an empty mapping commands nothing
        with self._changed:
            if cmd.kind == "velocity" and self._queue and self._queue[-1].kind == "velocity":
                # Latest wins: merge into the not-yet-sent servo command.
                self._queue[-1].payload.update(cmd.payload)
            else:
                self._queue.append(cmd)
            self._changed.notify_all()

    def _settled(self, name: str) -> bool:
        """Axis ``name`` was read idle after its last command and that command's busy grace:
        its published position is final (a reading taken before the command says nothing of
        it, however idle it looks). Worker thread."""
        with self._state_lock:
            reading = self._readings.get(name)
            return (
                reading is not None
                and not reading.moving
                and reading.timestamp > self._command_time[name] + self.busy_grace
            )

    def _velocity_pending(self) -> bool:
        return any(v != 0.0 for v in self._velocity.values())

    def _all_idle_locked(self) -> bool:
        for name in self.axes:
            reading = self._readings.get(name)
            if reading is None or reading.moving:
                return False
            if reading.timestamp <= self._command_time[name] + self.busy_grace:
                return False
        return True

    def _run_on_worker(self, fn: Callable[[], object], timeout: float = 5.0) -> None:
        """Run ``fn`` on the worker thread (it owns the link) and wait; re-raise its error."""
        done = threading.Event()
        box: list[BaseException] = []

        def task() -> None:
            try:
                fn()
            except BaseException as err:  # noqa: BLE001 - handed back to the caller
                box.append(err)
            finally:
                done.set()

        with self._changed:
            self._queue.appendleft(_Command("call", fn=task))
            self._changed.notify_all()
        if not done.wait(timeout):
            raise DeviceTimeoutError(self.device, f"worker did not run the request within {timeout:g} s")
        if box:
            raise box[0]

    def _safe_close(self) -> None:
        try:
            self._do_close()
        except Exception as err:  # noqa: BLE001 - closing a dead link must not mask the cause
            _logger.debug("%s: close: %s", self.device, err)

    def _store_reading(self, name: str, reading: AxisReading, sampled: float, initial: bool = False) -> None:
        """``sampled``: monotonic time the poll began; the reading is no older than that, and
        a status sampled within ``busy_grace`` of a command cannot prove the axis idle.
        ``initial``: ``configure()``'s reading."""
        cfg = self.axes[name]
        now = sampled
        limit = reading.at_limit
        if limit is not None and cfg.direction < 0:
            limit = "min" if limit == "max" else "max"
        with self._state_lock:
            moving = reading.moving or now <= self._command_time[name] + self.busy_grace
            prev = self._readings.get(name)
            if prev is not None and now > prev.timestamp:
                # A decaying maximum: one slow round trip counts for a while, an outage not forever.
                self._refresh = max(now - prev.timestamp, 0.95 * self._refresh)
            self._readings[name] = AxisState(
                position=cfg.from_steps(reading.position_steps),
                position_steps=reading.position_steps,
                moving=moving,
                at_limit=limit,
                timestamp=now,
            )
            target = self._target_steps[name]
            if reading.error is not None:
                self._latch(reading.error)
            if limit is not None and (prev is None or prev.at_limit != limit) and not initial:
                msg = f"axis {name}: {limit} limit switch active at {reading.position_steps} steps"
                self._latch(LimitError(self.device, msg))
                self._target_steps[name] = None
                if not self._queue:
                    self._planned[name] = None
            elif not moving and target is not None:
                if abs(reading.position_steps - target) > self.arrival_tolerance_steps and limit is None:
                    self._latch(
                        StuckAxisError(
                            self.device,
                            name,
                            f"axis {name} does not follow its commands: stopped at "
                            f"{reading.position_steps} steps, commanded {target} (stuck axis?)",
                        )
                    )
                self._target_steps[name] = None
                if not self._queue:
                    self._planned[name] = None  # settled: later relative moves start from here

    def _latch(self, err: DeviceError) -> None:
        """Keep the first fault (usually the cause) until cleared; a lost link overrides it.
        Every error is remembered as the newest (``last_error``), latched or not."""
        self._last_error, self._last_error_at = err, time.monotonic()
        if self._fault is None or (
            isinstance(err, DisconnectedError) and not isinstance(self._fault, DisconnectedError)
        ):
            _logger.warning("%s", err)
            self._fault = err

    def _publish(self) -> None:
        with self._state_lock:
            self._publish_locked()

    def _publish_locked(self) -> None:
        self._state = ControllerState(
            axes=MappingProxyType(dict(self._readings)),
            fault=self._fault,
            connected=self._connected,
            reconnects=self._reconnects,
            identity=self._identity,
            last_error=self._last_error,
            last_error_at=self._last_error_at,
            probed_at=self._probed_at,
        )
        self._changed.notify_all()

    def _mark_commanded(self, names: Iterable[str], targets: Mapping[str, int] | None = None) -> None:
        now = time.monotonic()
        with self._state_lock:
            for name in names:
                self._command_time[name] = now
                self._target_steps[name] = None if targets is None else targets[name]

    # ----------------------------------------------------------------- the worker

    def _set_thread_priority(self) -> None:
        self.io_scheduling = request_fifo(self.io_priority)

    def _run(self) -> None:
        self._set_thread_priority()
        _logger.info("%s: I/O worker at %s", self.device, self.io_scheduling)
        while not self._closing.is_set():
            if not self._connected:
                self._step()
                self._reconnect_wait()
            elif self._step():
                self._idle_wait()

    def _step(self) -> bool:
        """One turn of the worker: reconnect, or run one queued command (else a servo step)
        and poll; errors become the latched fault. False: go on at once (an emergency stop
        went out, poll now)."""
        try:
            if not self._connected:
                self._fail_pending_calls()
                self._try_reconnect()
                return True
            if self._estop.is_set():
                self._checkpoint()  # runs the emergency stop
                return False
            cmd = self._pop()
            if cmd is not None:
                self._execute(cmd)
            elif self._velocity:
                self._servo(changed=False)
            self._poll_next()
            self._maybe_probe()
            self._consecutive_timeouts = 0
        except DisconnectedError as err:
            self._link_lost(err)
        except DeviceTimeoutError as err:
            self._consecutive_timeouts += 1
            with self._state_lock:
                self._latch(err)
                self._publish_locked()
            if self._consecutive_timeouts >= self.timeouts_before_reconnect:
                self._link_lost(err)
        except DeviceError as err:
            with self._state_lock:
                self._latch(err)
                self._publish_locked()
        except Exception as err:  # noqa: BLE001 - a worker bug must surface as a fault, not kill I/O
            _logger.exception("%s: worker error", self.device)
            with self._state_lock:
                self._latch(DeviceError(self.device, f"internal driver error: {err!r}"))
                self._publish_locked()
        return True

    def _reconnect_wait(self) -> None:
        """While the link is down, sleep until the next attempt (at most 50 ms; a close wakes
        it): queued commands must not make a worker that may run at SCHED_FIFO spin."""
        with self._changed:
            if self._closing.is_set() or self._connected:
                return
            self._changed.wait(max(0.0, min(self._next_reconnect - time.monotonic(), 0.05)))

    def _fail_pending_calls(self) -> None:
        """While the link is down, synchronous requests (activate/deactivate) run at once and
        fail on the closed link instead of waiting for a reconnection."""
        with self._state_lock:
            calls = [c for c in self._queue if c.kind == "call"]
            for c in calls:
                self._queue.remove(c)
        for c in calls:
            c.run()

    def _idle_wait(self) -> None:
        with self._changed:
            if self._queue or self._estop.is_set() or self._closing.is_set():
                return
            self._changed.wait(self.poll_interval if self._connected else min(self._backoff, 0.05))

    def _pop(self) -> _Command | None:
        with self._state_lock:
            return self._queue.popleft() if self._queue else None

    def _execute(self, cmd: _Command) -> None:
        if cmd.kind == "call":
            cmd.run()
            return
        if self._lifecycle is not Lifecycle.ACTIVE:
            return  # deactivated while queued
        if cmd.kind == "velocity":
            self._velocity.update(cmd.payload)
            self._servo(changed=True)
            return
        # Any other command leaves servo mode.
        if self._velocity:
            servo_axes = [n for n in self._velocity if n not in cmd.payload] if cmd.kind != "stop" else []
            self._leave_servo()
            if servo_axes:
                self._mark_commanded(servo_axes)  # a stopped increment does not reach its end
                self._do_stop(servo_axes)
        if cmd.kind == "move_to":
            targets = {n: int(v) for n, v in cmd.payload.items()}
            self._mark_commanded(targets, targets)
            self._do_move_to(targets)
        elif cmd.kind == "move_by":
            deltas = {n: int(v) for n, v in cmd.payload.items()}
            with self._state_lock:
                targets = {}
                for n, d in deltas.items():
                    base = self._target_steps[n]
                    targets[n] = (base if base is not None else self._readings[n].position_steps) + d
            self._mark_commanded(deltas, targets)
            self._do_move_by(deltas)
        elif cmd.kind == "stop":
            self._mark_commanded(self.axes)
            self._do_stop(list(self.axes))
        elif cmd.kind == "home":
            names = list(cmd.payload)
            self._mark_commanded(names)
            self._do_home(names)

    def _servo(self, changed: bool) -> None:
        now = time.monotonic()
        elapsed = 0.0 if changed and not self._last_servo else now - self._last_servo
        self._last_servo = now
        # Soft-limit guard: stop an axis whose next ~2 poll periods would cross its limit.
        with self._state_lock:
            readings = dict(self._readings)
        horizon = max(2 * self.poll_interval, 0.05)
        for name, v in list(self._velocity.items()):
            cfg = self.axes[name]
            pos = readings[name].position
            ahead = pos + cfg.from_steps(v) * horizon
            if v != 0.0 and not (cfg.soft_min <= ahead <= cfg.soft_max):
                self._velocity[name] = 0.0
                changed = True
                with self._state_lock:
                    msg = f"axis {name}: servo stopped before soft limit at {pos:.6g}"
                    self._latch(LimitError(self.device, msg))
        if changed and not self.servo_increments:
            # A jog goes out on every change; increment forms mark the moves they send
            # themselves (marking every 50 Hz command would keep their busy grace running).
            self._mark_commanded(self._velocity)
        self._do_velocity(dict(self._velocity), changed, elapsed)
        if not self._velocity_pending():
            self._leave_servo()

    def _leave_servo(self) -> None:
        """Out of servo mode: the next velocity command starts afresh (its first servo step
        integrates nothing), not from the last servo step before a stop, which would hand an
        increment driver a whole lead of travel nobody commanded."""
        self._velocity.clear()
        self._last_servo = 0.0

    def _maybe_probe(self) -> None:
        """Idle controllers are asked for an acknowledged no-op now and then: with nothing
        commanded, polls alone would not show that the controller refuses commands."""
        interval = self.command_probe_interval
        if interval is None or self._velocity_pending():
            return
        now = time.monotonic()
        if now - self._last_probe < interval and not self._probe_requested:
            return
        with self._state_lock:
            if self._queue or any(t is not None for t in self._target_steps.values()):
                return
            if any(r.moving for r in self._readings.values()):
                return
            self._probe_requested = False
        self._last_probe = now
        self._do_probe()  # a refusal raises: the worker latches it (last_error_at > now)
        with self._state_lock:
            self._probed_at = now
            self._publish_locked()

    def _poll_next(self) -> None:
        sampled = time.monotonic()
        readings = self._do_poll_all()
        if readings is not None:
            for name, reading in readings.items():
                self._store_reading(name, reading, sampled)
        else:
            names = list(self.axes)
            name = names[self._rr % len(names)]
            self._rr += 1
            self._store_reading(name, self._do_poll(name), sampled)
        self._publish()

    def _poll_all_axes(self) -> None:
        """``configure()``'s reading of every axis (a limit switch already active then is no
        new hit: it latches no fault)."""
        sampled = time.monotonic()
        readings = self._do_poll_all()
        if readings is None:
            readings = {name: self._do_poll(name) for name in self.axes}
        for name, reading in readings.items():
            self._store_reading(name, reading, sampled, initial=True)

    def _link_lost(self, err: DeviceError) -> None:
        _logger.warning("%s: link lost (%s); reconnecting", self.device, err)
        self._safe_close()
        self._connected = False
        self._backoff = self.reconnect_interval
        self._next_reconnect = time.monotonic() + self._backoff
        with self._state_lock:
            if not isinstance(err, DisconnectedError):
                err = DisconnectedError(self.device, f"link lost: {err.cause}")
            self._latch(err)
            self._publish_locked()

    def _try_reconnect(self) -> None:
        now = time.monotonic()
        if now < self._next_reconnect:
            return
        try:
            self._do_open()
            self._identity = self._do_identify()
        except DeviceError as err:
            self._safe_close()
            self._backoff = min(2 * self._backoff, 2.0)
            self._next_reconnect = time.monotonic() + self._backoff
            _logger.debug("%s: reconnect failed: %s", self.device, err)
            return
        self._connected = True
        self._consecutive_timeouts = 0
        if self._velocity:
            # The controller may still be jogging on the last command it heard: stop it.
            self._leave_servo()
            self._mark_commanded(self.axes)
            self._do_stop(list(self.axes))
        with self._state_lock:
            self._reconnects += 1
            for n in self.axes:
                self._target_steps[n] = None
                self._planned[n] = None  # the polled positions are the truth again
            self._publish_locked()


def axes_by_channel(axes: Mapping[str, AxisConfig]) -> dict[int, AxisConfig]:
    """Channel -> config, for drivers that address axes by number."""
    return {cfg.channel: cfg for cfg in axes.values()}


__all__ = [
    "AxisConfig",
    "AxisKind",
    "AxisReading",
    "AxisState",
    "ControllerState",
    "LimitSide",
    "Lifecycle",
    "ServoIncrements",
    "StageController",
    "axes_by_channel",
]

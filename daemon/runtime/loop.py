"""The 50 Hz control loop: grab -> vision -> separations -> control -> stage commands.

One cycle (:meth:`ControlLoop.cycle`) never blocks on device I/O: cameras are read with
``latest()`` (their own acquisition threads), stages with ``state()`` and commanded with
non-blocking ``command_velocity`` / ``stop`` (their own I/O workers), commands come from a
:class:`CommandInbox` and snapshots leave through a :class:`SinkDispatcher`'s latest-wins
slot. Nothing is logged per cycle.

:meth:`ControlLoop.start` runs cycles in a dedicated thread on absolute deadlines of
``time.monotonic()`` (``deadline += period``); a cycle that ends after its deadline counts the
whole periods it missed as overruns and skips ahead (no burst of catch-up cycles). The
thread asks for SCHED_FIFO (on its own native thread id only); when that is not permitted it
runs at normal priority and says so in :attr:`ControlLoop.realtime`.

Liveness (the sd_notify watchdog, see :class:`ControlLoop`'s ``on_cycle_alive``) means "the loop
keeps its rate", whatever the rig's mode: a rig in hold, fault or estop is doing its job.

Every cycle posts an immutable :class:`~daemon.runtime.snapshot.LoopStatus` to the inbox, so
``status`` is answered by whoever asks, without waiting on the loop. Before the first cycle there
is none: a ``status`` then waits for the loop, so an answer means the loop is running.

Safety (see :mod:`daemon.runtime.modes`): any of a missing, stale (older than
``stale_after_s``, three periods by default) or frozen frame, a stale or rejected pose, a pose
jump, a body out of view, a device fault or limit switch, or a separation below the hard
minimum puts a running rig in hold within the same cycle, with an event saying why. The frames
are judged by :mod:`daemon.runtime.frame_watchdog`, the measured poses by
:mod:`daemon.runtime.pose_checks` (pure classes the loop composes).
"""

from __future__ import annotations

import gc
import logging
import math
import sys
import threading
import time
from collections.abc import Callable, Mapping, Sequence
from concurrent.futures import Future
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any, Protocol

import numpy as np

from daemon.geometry.types import Body, Cylinder
from daemon.ports import (
    ControlLaw,
    FloatArray,
    FrameLike,
    FrameSource,
    Goal,
    Measurement,
    PoseEstimator,
    SeparationsFn,
)
from daemon.runtime.actuation import HealthCheck, HealthSettings, RigAxes
from daemon.runtime.frame_watchdog import FrameWatchdog
from daemon.runtime.modes import Hazard, Mode, ModeError, ModeMachine, Transition
from daemon.runtime.occlusion import ODOMETRY_HORIZON_S, OcclusionBridge
from daemon.runtime.pose_checks import PoseChecks
from daemon.runtime.snapshot import (
    ZERO5,
    AxisSample,
    BodyPose,
    Command,
    CommandInbox,
    CycleSnapshot,
    EStop,
    LoopStatus,
    LoopTiming,
    ModeEvent,
    PairSeparation,
    Resume,
    SetGoal,
    Status,
    Stop,
    error_reply,
    ok_reply,
)
from drivers.errors import DeviceError
from drivers.realtime import request_fifo

if TYPE_CHECKING:  # types only: importing the separations compiles nothing here
    from daemon.geometry.bodies import BodyPairSeparation

_logger = logging.getLogger(__name__)


class GoalOutOfViewError(ValueError):
    """A goal that would leave a body where the cameras could not measure it."""


#: Hazards read from the stage controllers (re-read after an operator's acknowledgement).
#: the default stale limit, in loop periods (see LoopSettings.stale_limit_s).
STALE_PERIODS = 3.0
#: the GIL switch interval while the loop runs (s): how long another thread may keep the loop waiting.
GIL_SWITCH_INTERVAL_S = 0.0005
_DEVICE_HAZARDS = frozenset({"device_fault", "limit_switch", "stuck_axis", "stale_stage"})


@dataclass(frozen=True)
class LoopSettings:
    """Timing and safety thresholds of the loop (SI).

    Attributes:
        period_s: cycle period (0.02 s = 50 Hz).
        hard_min_separation_m: below this distance between any two bodies the rig holds
            (latched: needs an operator resume once they are apart again).
        stale_after_s: a frame or pose older than this is stale (default: three periods).
        max_pose_jump_m: a body moving more than this between two cycles is a pose jump.
        auto_resume_s: a hold caused only by measurement problems ends by itself after the
            rig has been healthy for this long.
        realtime_priority: SCHED_FIFO priority asked for the loop thread; ``None``: don't ask.
        controlled_body: the body the controller moves (b, on the upper arm).
        resume_health: the evidence a resume waits for before it is granted (see
            :class:`~daemon.runtime.actuation.HealthCheck`).
        alive_max_late_periods: a cycle that ends more than this many periods after its
            deadline (that makes the loop miss more than this many periods) is not alive: the
            loop stalled (100 ms at 50 Hz by default).
        alive_max_overrun_streak: once this many consecutive cycles overran, cycles are not
            alive until one ends on time (the loop cannot keep its rate: at least 1 s of it at
            50 Hz, since each overrunning cycle spans two periods or more).
    """

    period_s: float = 0.02
    hard_min_separation_m: float = 50e-6
    stale_after_s: float | None = None
    max_pose_jump_m: float = 300e-6
    auto_resume_s: float = 0.5
    realtime_priority: int | None = 40
    controlled_body: str = "b"
    resume_health: HealthSettings = field(default_factory=HealthSettings)
    alive_max_late_periods: int = 5
    alive_max_overrun_streak: int = 25

    @property
    def stale_limit_s(self) -> float:
        # Three periods: a frame lost alone (at any rate up to 1 in 2) ages what the loop measures
        # by one period (the pairing falls back one slot: 2T - render time); the third period is
        # the margin for render and scheduling jitter, which two periods left at ~6 ms.
        return STALE_PERIODS * self.period_s if self.stale_after_s is None else self.stale_after_s


@dataclass
class LoopStats:
    """Running figures for the summary and ``status`` (SI). The first ``window`` cycles'
    compute and period times (s) are kept for percentiles, in arrays allocated (and their
    pages written) up front, so that the daemon's memory does not grow as they fill."""

    cycles: int = 0
    overruns: int = 0
    min_distance_m: float = math.inf
    max_compute_s: float = 0.0
    holds: int = 0
    events: int = 0
    thread_cpu_s: float = 0.0  # CPU time of the loop thread (s), set when the thread ends
    window: int = 60_000
    _compute: FloatArray = field(init=False, repr=False)
    _period: FloatArray = field(init=False, repr=False)
    _kept: int = field(default=0, init=False, repr=False)

    def __post_init__(self) -> None:
        self._compute = np.full(self.window, np.nan)
        self._period = np.full(self.window, np.nan)

    def keep(self, compute_s: float, period_s: float) -> None:
        """One cycle's compute and period time (s), while the window has room."""
        if self._kept < self.window:
            self._compute[self._kept] = compute_s
            self._period[self._kept] = period_s
            self._kept += 1

    @property
    def compute_s(self) -> FloatArray:
        """Compute time of each kept cycle (s), oldest first (a view: copy to keep)."""
        return self._compute[: self._kept]

    @property
    def period_s(self) -> FloatArray:
        """Measured period of each kept cycle (s); the first is the nominal one."""
        return self._period[: self._kept]

    def to_json_dict(self) -> dict[str, Any]:
        return {
            "cycles": self.cycles,
            "overruns": self.overruns,
            "min_distance_m": self.min_distance_m if math.isfinite(self.min_distance_m) else None,
            "max_compute_s": self.max_compute_s,
            "holds": self.holds,
        }


@dataclass
class _PendingResume:
    """A resume being confirmed: the replies it owes and the mode it would leave."""

    check: HealthCheck
    futures: list[Future[dict[str, Any]]]
    leaving: Mode


@dataclass(frozen=True)
class _Drive:
    """What a cycle sent the stages: the five forces (u_a, u_r, u_s, u_d, u; m/s, then rad/s)
    and each axis' sample (its command, or idle)."""

    forces: tuple[tuple[float, ...], ...]
    axes: Mapping[str, AxisSample]


class LoopSink(Protocol):
    """Where the loop hands its output (a :class:`~daemon.runtime.sinks.SinkDispatcher`; a
    list in tests). Both calls must return at once."""

    def offer(self, snapshot: CycleSnapshot) -> None: ...

    def event(self, event: ModeEvent) -> None: ...


class ControlLoop:
    """The loop. Build it with the rig's parts, then either call :meth:`cycle` yourself (tests,
    with a fake clock) or :meth:`start` / :meth:`request_stop` / :meth:`join` (the daemon).

    Args:
        cameras: camera name -> camera (``latest()``).
        estimator: vision (frames -> measurement).
        separations: the geometry's ``body_separations``.
        control: the controller and kinematics.
        axes: the rig's stage axes.
        settings: thresholds.
        inbox: commands in.
        sink: snapshots and events out (never blocks).
        clock: ``time.monotonic`` or a fake.
        on_cycle_alive: called after each cycle of the loop's own schedule (:meth:`start`,
            :meth:`scheduled_cycle`) that shows the loop alive, in every mode (idle, running,
            hold, fault, estop): the sd_notify watchdog. The rule: a cycle is alive unless it
            ended more than ``settings.alive_max_late_periods`` periods after its deadline, or
            it is the ``settings.alive_max_overrun_streak``-th or later of consecutive
            overrunning cycles (calls resume at the first cycle that ends on time). A loop stuck
            inside a cycle calls nothing, so systemd's ``WatchdogSec`` fires.
        on_mode_change: ``(mode, reason)``, called on every event the loop emits (each mode
            transition, and each new or cleared hazard within a mode): the mode's value
            (``"hold"``) and the event's reason; for sd_notify ``STATUS=`` lines.
            Both hooks run on the loop thread and must return at once; an exception from one
            does not stop the loop: the first is logged, all are counted in ``hook_errors``.
        frame_trigger: for software-triggered cameras: called once per cycle right after the
            frames are read (must return at once, e.g. :class:`~daemon.runtime.trigger.
            SoftwareTrigger`), so each cycle measures the exposures its predecessor triggered:
            frames one period old, on the loop's own clock, with no phase drift between the
            cameras and the loop.
        stats_window: how many compute/period samples to keep for percentiles (the first ones;
            preallocated).
        occlusion: carries bodies hidden in some views on their stages' travel; without it
            such a body is a rejected measurement (hold).
    """

    def __init__(
        self,
        cameras: Mapping[str, FrameSource],
        estimator: PoseEstimator,
        separations: SeparationsFn,
        control: ControlLaw,
        axes: RigAxes,
        settings: LoopSettings,
        inbox: CommandInbox,
        sink: LoopSink,
        clock: Callable[[], float] = time.monotonic,
        wall_clock_ns: Callable[[], int] = time.time_ns,
        on_cycle_alive: Callable[[], None] | None = None,
        on_mode_change: Callable[[str, str], None] | None = None,
        stats_window: int = 60_000,
        frame_trigger: Callable[[], None] | None = None,
        occlusion: OcclusionBridge | None = None,
    ) -> None:
        self.cameras = dict(cameras)
        self.estimator = estimator
        self.separations_fn = separations
        self.control = control
        self.axes = axes
        self.settings = settings
        self.inbox = inbox
        self.sink = sink
        self.clock = clock
        self.wall_clock_ns = wall_clock_ns
        self.on_cycle_alive = on_cycle_alive
        self.on_mode_change = on_mode_change
        self._overrun_streak = 0
        self.hook_errors: dict[str, int] = {}
        self.frame_trigger = frame_trigger
        self.occlusion = occlusion
        self._carried: frozenset[str] = frozenset()
        self.modes = ModeMachine(max(1, round(settings.auto_resume_s / settings.period_s)))
        self.goal: Goal | None = None
        self.stats = LoopStats(window=stats_window)
        self.realtime = "not started"
        self.last_snapshot: CycleSnapshot | None = None
        self._t0: float | None = None
        self._last_start: float | None = None
        self.frame_watchdog = FrameWatchdog(settings.stale_limit_s)
        self._measured_frames: dict[str, int] = {}
        self.pose_checks = PoseChecks(settings.stale_limit_s, settings.max_pose_jump_m)
        self._bodies: Mapping[str, Body] = {}
        self._positions: Mapping[str, float] = {}
        self._hazard_ids: frozenset[str] = frozenset()
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._exit_error: BaseException | None = None
        self._logged: set[str] = set()
        self._resume: _PendingResume | None = None

    @property
    def last_measured_bodies(self) -> Mapping[str, Body]:
        """The bodies of the newest cycle that had a measurement (stage frame, m)."""
        return self._bodies

    # --- one cycle -------------------------------------------------------------------------

    def cycle(self) -> CycleSnapshot:
        """Run one cycle now and return its snapshot (also handed to the sink)."""
        start = self.clock()
        t, period = self._time_cycle(start)
        hazards: list[Hazard] = []
        readout = self.axes.read(start)  # cached states; read first so occluded bodies can be carried
        measurement = self._measure(start, hazards)
        bodies = measurement.bodies if measurement is not None else {}
        if measurement is not None:
            self._bodies = bodies
        raw_pairs, pairs, min_distance = self._separations(bodies, hazards)
        hazards.extend(readout.hazards)
        self._positions = readout.positions

        self._handle_commands(hazards)
        self._update_mode(hazards, start)
        drive = self._drive(bodies, raw_pairs, period, readout.positions, start)

        compute = self.clock() - start
        self._account(compute, period, min_distance)
        snapshot = self._snapshot(t, period, compute, bodies, pairs, min_distance, drive, hazards)
        self.last_snapshot = snapshot
        self.sink.offer(snapshot)
        self.inbox.post_status(self._status())
        return snapshot

    def scheduled_cycle(self, deadline: float) -> float:
        """Run the cycle due at ``deadline`` as the loop's thread does: count the whole periods
        it missed as overruns, call ``on_cycle_alive`` if it shows the loop alive (the rule is in
        the class docstring), and return the next deadline."""
        self.cycle()
        deadline, missed = next_deadline(deadline, self.clock(), self.settings.period_s)
        self.stats.overruns += missed
        self._overrun_streak = self._overrun_streak + 1 if missed else 0
        alive = (missed <= self.settings.alive_max_late_periods
                 and self._overrun_streak < self.settings.alive_max_overrun_streak)
        if alive and self.on_cycle_alive is not None:
            try:
                self.on_cycle_alive()
            except Exception as err:  # a notify failure must not stop the loop
                self._hook_failed("on_cycle_alive", err)
        return deadline

    def _hook_failed(self, hook: str, err: Exception) -> None:
        """Count a hook's failure; log only its first (a broken notify socket would otherwise
        log every cycle)."""
        n = self.hook_errors[hook] = self.hook_errors.get(hook, 0) + 1
        if n == 1:
            _logger.error("%s hook failed (further failures counted, not logged): %s", hook, err,
                          exc_info=err)

    # --- the steps of a cycle, in cycle()'s order --------------------------------------------

    def _time_cycle(self, start: float) -> tuple[float, float]:
        """The cycle starting at ``start`` (loop clock, s): its time since the first cycle and
        its measured period (since the previous start; the nominal period for the first), s."""
        if self._t0 is None:
            self._t0 = start
        period = self.settings.period_s if self._last_start is None else start - self._last_start
        self._last_start = start
        return start - self._t0, period

    def _measure(self, now: float, hazards: list[Hazard]) -> Measurement | None:
        """This cycle's measurement: every camera's fit frame -> the vision -> bodies hidden in
        some views carried -> the pose checks. ``None`` without one (a camera without a fit
        frame, the vision failed); what was wrong is in ``hazards``."""
        self._measured_frames = {}
        frames = self._fit_frames(now, hazards)
        self._trigger_next_exposures(hazards)
        if len(frames) < len(self.cameras):
            return None
        m = self._estimate(frames, hazards)
        if m is None:
            return None
        m = self._carry_occluded(m, hazards)
        hazards.extend(self.pose_checks.check(m.bodies, m.timestamp, now).hazards)
        return m

    def _fit_frames(self, now: float, hazards: list[Hazard]) -> dict[str, FrameLike]:
        """Each camera's newest frame that the watchdog finds fit to measure."""
        frames: dict[str, FrameLike] = {}
        for name, cam in self.cameras.items():
            fault = cam.fault
            frame = cam.latest()
            verdict = self.frame_watchdog.check(name, now, fault, frame)
            hazards.extend(verdict.hazards)
            if frame is not None and verdict.fit:
                frames[name] = frame
        return frames

    def _trigger_next_exposures(self, hazards: list[Hazard]) -> None:
        """Software-triggered cameras: expose the next cycle's frames now (see frame_trigger)."""
        if self.frame_trigger is not None:
            try:
                self.frame_trigger()
            except Exception as err:
                self._log_once("trigger", "camera trigger failed", err)
                hazards.append(Hazard("camera_fault", f"camera trigger failed: {type(err).__name__}: {err}"))

    def _estimate(self, frames: Mapping[str, FrameLike], hazards: list[Hazard]) -> Measurement | None:
        """The vision on every camera's frame; its rejections are hazards (``None``: it failed)."""
        try:
            m = self.estimator.estimate(frames)
            self._measured_frames = {name: int(f.frame_id) for name, f in frames.items()}
        except Exception as err:
            self._log_once("vision", "vision failed", err)
            hazards.append(Hazard("vision_error", f"vision failed: {type(err).__name__}: {err}"))
            return None
        for reason in m.rejected:
            hazards.append(Hazard("rejected", f"rejected measurement: {reason}"))
        return m

    def _carry_occluded(self, m: Measurement, hazards: list[Hazard]) -> Measurement:
        """Bodies hidden in some views: carried on their arm's travel when the views that still
        see them agree (:mod:`daemon.runtime.occlusion`), else a rejected measurement. The
        stages are taken at the frames' time, so a full measurement and its anchor agree."""
        positions: Mapping[str, float] = {}
        before: Mapping[str, float] = {}
        if self.occlusion is not None:
            positions = self.axes.positions_at(m.timestamp)
            before = self.axes.positions_at(m.timestamp - ODOMETRY_HORIZON_S)
            self.occlusion.measured(m.bodies, positions, before)
        if not m.occluded:
            self._carried = frozenset()
            return m
        bodies = dict(m.bodies)
        for name, occ in m.occluded.items():
            if self.occlusion is None:
                hazards.append(Hazard("rejected", f"rejected measurement: {occ.detail}"))
                continue
            carried, why = self.occlusion.carry(name, occ, positions, before)
            if carried is None:
                hazards.append(Hazard("rejected", f"rejected measurement: {occ.detail}; {why}"))
            else:
                bodies[name] = carried
        carried_now = frozenset(n for n in m.occluded if n in bodies)
        for name in carried_now - self._carried:
            _logger.info(
                "body %s hidden in some views: carried on its stages' travel (%s)",
                name,
                m.occluded[name].detail,
            )
        self._carried = carried_now
        return Measurement(bodies, m.timestamp, m.rejected)

    def _separations(
        self, bodies: Mapping[str, Body], hazards: list[Hazard]
    ) -> tuple[Sequence[BodyPairSeparation], tuple[PairSeparation, ...], float | None]:
        """The geometry's pairs (for the controller), their snapshot form, the minimum distance."""
        if len(bodies) < 2:
            return (), (), None
        try:
            result = self.separations_fn(list(bodies.values()))
        except Exception as err:
            self._log_once("geometry", "geometry failed", err)
            hazards.append(
                Hazard("geometry_error", f"geometry failed: {type(err).__name__}: {err}", latched=True)
            )
            return (), (), None
        pairs = tuple(PairSeparation.from_pair(p) for p in result)
        closest = min(pairs, key=lambda p: p.distance_m - p.penetration_m)
        min_distance = closest.distance_m
        hard = self.settings.hard_min_separation_m
        if min_distance < hard:
            hazards.append(
                Hazard(
                    "too_close",
                    f"separation {closest.body_a}-{closest.body_b} {min_distance * 1e6:.1f} um "
                    f"below the hard minimum {hard * 1e6:.1f} um",
                    latched=True,
                )
            )
        return result, pairs, min_distance

    def _update_mode(self, hazards: list[Hazard], now: float) -> None:
        """The mode this cycle's hazards call for, and an event for each change of either."""
        transition = self.modes.on_cycle(hazards)
        # An event is due when a hazard appears or clears, not when only its figures change:
        # a second camera going stale, or a fault beside a hold of the same kind, is news.
        hazard_ids = frozenset(h.identity for h in hazards) if hazards else frozenset()
        if transition is not None:
            self._apply(transition, now)
        elif hazard_ids != self._hazard_ids:
            reason = _join(hazards) if hazards else "faults cleared"
            self._emit(self.modes.mode, self.modes.mode, reason, now)
        self._hazard_ids = hazard_ids
        if not hazards and self.modes.mode is not Mode.FAULT:
            self._logged.clear()  # healthy again: the next failure is logged (see _log_once)

    def _drive(
        self,
        bodies: Mapping[str, Body],
        raw_pairs: Sequence[BodyPairSeparation],
        period: float,
        positions: Mapping[str, float],
        now: float,
    ) -> _Drive:
        """While running toward a goal: one control step, its axis velocities commanded. A
        refused command holds (latched), a failing step faults; then, as in any other mode,
        the forces are zero and the axes' samples idle."""
        forces: tuple[tuple[float, ...], ...] = (ZERO5, ZERO5, ZERO5, ZERO5, ZERO5)
        samples = None
        if self.modes.mode is Mode.RUNNING and self.goal is not None:
            try:
                step = self.control.step(bodies, raw_pairs, self.goal, period, positions)
                samples = self.axes.command(step.axis_velocities)
                forces = tuple(
                    tuple(float(x) for x in f) for f in (step.u_a, step.u_r, step.u_s, step.u_d, step.u)
                )
            except DeviceError as err:  # a controller refused the command: a latched hold
                samples = None
                self._apply(self.modes.on_stop(f"device refused the command: {err}"), now)
            except Exception as err:  # a bug: stop everything, say why
                self._log_once("control", "control step failed", err)
                self._apply_fault(f"control step failed: {type(err).__name__}: {err}", now)
        if samples is None:
            samples = self.axes.idle_samples()
        return _Drive(forces, samples)

    def _snapshot(
        self,
        t: float,
        period: float,
        compute: float,
        bodies: Mapping[str, Body],
        pairs: tuple[PairSeparation, ...],
        min_distance: float | None,
        drive: _Drive,
        hazards: list[Hazard],
    ) -> CycleSnapshot:
        """The cycle's snapshot (``t``, ``period``, ``compute`` in s; bodies in the stage frame, m)."""
        forces = drive.forces
        return CycleSnapshot(
            t=t,
            wall_time_ns=self.wall_clock_ns(),
            cycle=self.stats.cycles,
            mode=self.modes.mode.value,
            goal=self.goal,
            bodies={name: BodyPose.from_body(body, name in self._carried) for name, body in bodies.items()},
            min_distance_m=min_distance,
            separations=pairs,
            u_a=forces[0],
            u_r=forces[1],
            u_s=forces[2],
            u_d=forces[3],
            u=forces[4],
            loop=LoopTiming(period, compute, self.stats.overruns),
            faults=tuple(h.message for h in hazards),
            axes=drive.axes,
            frames=self._measured_frames,
        )

    def warm_up(self) -> bool:
        """Run vision, geometry and one control step once, commanding nothing, so that JIT
        compilation and first-call costs do not land in the first real cycle. Returns whether
        everything ran (a failure here is reported again by the first cycle)."""
        try:
            latest = {name: cam.latest() for name, cam in self.cameras.items()}
            frames = {name: f for name, f in latest.items() if f is not None}
            if len(frames) < len(latest):
                return False
            bodies = self.estimator.estimate(frames).bodies
            pairs = self.separations_fn(list(bodies.values())) if len(bodies) >= 2 else ()
            controlled = self.settings.controlled_body
            if controlled not in bodies:
                return False
            here = Goal(tuple(bodies[controlled].cylinders[0].base.tolist()))
            positions = self.axes.read(self.clock()).positions
            self.control.step(bodies, pairs, here, self.settings.period_s, positions)
            return True
        except Exception:
            _logger.exception("warm-up failed")
            return False
        finally:
            self.control.reset()

    # --- commands and modes ---------------------------------------------------------------

    def _handle_commands(self, hazards: list[Hazard]) -> None:
        for command, future in self.inbox.drain():
            try:
                if isinstance(command, Resume):
                    reply = self._ask_resume(future, hazards)
                else:
                    reply = self._execute(command, hazards)
            except ModeError as err:
                reply = error_reply(str(err))
            except Exception as err:  # a refused goal (GoalRejectedError, ValueError) or a bug
                reply = error_reply(f"{type(err).__name__}: {err}")
            if reply is not None:
                _resolve(future, reply)
        if self._resume is not None:
            self._confirm_resume(hazards)

    def _ask_resume(self, future: Future[dict[str, Any]], hazards: list[Hazard]) -> dict[str, Any] | None:
        """A resume: refused at once while anything but a device hazard persists; else
        confirmed over the next cycles (``None``: the reply comes then). Nothing is cleared
        until it is granted, so a refused resume changes nothing."""
        if self.modes.mode in (Mode.IDLE, Mode.RUNNING):
            return ok_reply(mode=self.modes.mode.value)
        others = [h for h in hazards if h.kind not in _DEVICE_HAZARDS]
        if others:
            raise ModeError("cannot resume: " + _join(others))
        if self._resume is not None:
            self._resume.futures.append(future)  # one confirmation answers both
            return None
        check = self.axes.confirm_health(self.clock(), self.settings.resume_health)
        self._resume = _PendingResume(check, [future], self.modes.mode)
        return None

    def _confirm_resume(self, hazards: list[Hazard]) -> None:
        """Grant the pending resume once every controller gave fresh, healthy readings newer
        than the request (then, and only then, the faults latched before it are cleared);
        refuse it on any sign of a fault, a change of mode or the timeout."""
        pending = self._resume
        assert pending is not None
        now = self.clock()
        if self.modes.mode is Mode.RUNNING:  # a transient hold that ended by itself meanwhile
            self._end_resume(ok_reply(mode=self.modes.mode.value))
            return
        if self.modes.mode is not pending.leaving:
            self._end_resume(error_reply(f"resume cancelled: the rig went to {self.modes.mode}"))
            return
        verdict, why = pending.check.update(now)
        if verdict is None:
            return
        if not verdict:
            self._end_resume(error_reply("cannot resume: " + why))
            return
        others = [h for h in hazards if h.kind not in _DEVICE_HAZARDS]
        if others:
            self._end_resume(error_reply("cannot resume: " + _join(others)))
            return
        kept = self.axes.acknowledge_faults(before=pending.check.requested_at)
        if kept:
            self._end_resume(error_reply("cannot resume: device fault on " + ", ".join(kept) + " persists"))
            return
        # The device hazards of this cycle are the faults just acknowledged (all older than the
        # request: the check saw none since).
        hazards[:] = others
        self._apply(self.modes.on_resume(()), now)
        self._end_resume(ok_reply(mode=self.modes.mode.value))

    def _end_resume(self, reply: dict[str, Any]) -> None:
        pending, self._resume = self._resume, None
        if pending is not None:
            for future in pending.futures:
                _resolve(future, reply)

    def _execute(self, command: Command, hazards: list[Hazard]) -> dict[str, Any]:
        now = self.clock()
        if isinstance(command, EStop):
            self._apply(self.modes.on_estop(), now)
            self._end_resume(error_reply("resume cancelled by an e-stop"))
            return ok_reply(mode=self.modes.mode.value)
        if isinstance(command, Stop):
            self._apply(self.modes.on_stop(), now)
            self._end_resume(error_reply("resume cancelled by a stop"))
            return ok_reply(mode=self.modes.mode.value)
        if isinstance(command, SetGoal):
            goal = command.goal()
            if self.modes.mode in (Mode.ESTOP, Mode.FAULT):
                raise ModeError(f"rig is in {self.modes.mode}: resume first")
            if self.settings.controlled_body not in self._bodies:
                raise ModeError(f"body {self.settings.controlled_body} not measured yet: goal refused")
            self.control.check_goal(goal, self._bodies, self._positions)
            self._check_goal_in_view(goal)
            self.goal = goal
            self.control.reset()
            self._apply(self.modes.on_goal(hazards), now)
            return ok_reply(mode=self.modes.mode.value, goal=goal.to_json_dict())
        if isinstance(command, Status):
            return ok_reply(**self.status())
        return error_reply(f"unknown command {type(command).__name__}")

    def _check_goal_in_view(self, goal: Goal) -> None:
        """Refuse a goal that would take a body out of the cameras' measurable field, or further
        out if it is at the field's edge already (when the vision can tell): the rig would hold
        there, blind, with no way back. Every body the goal moves is judged where the goal would
        leave it: b at the goal, the lower arm's bodies where a posture goal turns the platform."""
        cannot, margin = self.estimator.cannot_measure, self.estimator.field_margin_px
        for name, there in self.control.goal_poses(goal, self._bodies, self._positions).items():
            end = there.cylinders[0]
            now = self._bodies[name].cylinders[0]
            if _same_pose(now, end):
                continue  # the goal leaves it where it is measured now
            why = cannot(name, end.base, end.axis)
            if why is None:
                continue
            if name != self.settings.controlled_body:
                before, after = margin(name, now.base, now.axis), margin(name, end.base, end.axis)
                if before is not None and after is not None and after >= before:
                    continue  # at the edge already, measured there, and taken no further out
            raise GoalOutOfViewError(f"goal refused: {why}")

    def status(self) -> dict[str, Any]:
        """The ``status`` reply's fields, now (the inbox holds the copy of the last cycle)."""
        return self._status().to_json_dict()

    def _status(self) -> LoopStatus:
        snap, s = self.last_snapshot, self.stats
        return LoopStatus(
            mode=self.modes.mode.value,
            goal=self.goal,
            faults=() if snap is None else snap.faults,
            realtime=self.realtime,
            cycles=s.cycles,
            overruns=s.overruns,
            min_distance_m=s.min_distance_m if math.isfinite(s.min_distance_m) else None,
            max_compute_s=s.max_compute_s,
            holds=s.holds,
        )

    def _apply(self, transition: Transition | None, now: float) -> None:
        if transition is None:
            return
        if transition.new is Mode.ESTOP:
            self.axes.emergency_stop()
        elif transition.new in (Mode.HOLD, Mode.FAULT, Mode.IDLE):
            self.axes.stop()
        if transition.new is not Mode.RUNNING:
            self.control.reset()
        if transition.new is Mode.HOLD:
            self.stats.holds += 1
        self._emit(transition.old, transition.new, transition.reason, now)

    def _apply_fault(self, reason: str, now: float) -> None:
        self._apply(self.modes.on_fault(reason), now)

    def _emit(self, old: Mode, new: Mode, reason: str, now: float) -> None:
        self.stats.events += 1
        t = 0.0 if self._t0 is None else now - self._t0
        self.sink.event(ModeEvent(t, self.wall_clock_ns(), self.stats.cycles, old.value, new.value, reason))
        if self.on_mode_change is not None:
            try:
                self.on_mode_change(new.value, reason)
            except Exception as err:  # a notify failure must not stop the loop
                self._hook_failed("on_mode_change", err)

    def _log_once(self, key: str, message: str, err: BaseException) -> None:
        """Log the current exception with its traceback once until the rig is healthy again
        (the event already says what failed; a persistent failure must not log every cycle)."""
        if key not in self._logged:
            self._logged.add(key)
            _logger.error("%s: %s", message, err, exc_info=err)

    def _account(self, compute: float, period: float, min_distance: float | None) -> None:
        s = self.stats
        s.cycles += 1
        s.max_compute_s = max(s.max_compute_s, compute)
        if min_distance is not None:
            s.min_distance_m = min(s.min_distance_m, min_distance)
        s.keep(compute, period)

    # --- the thread --------------------------------------------------------------------------

    def start(self) -> None:
        if self._thread is not None:
            raise RuntimeError("loop already started")
        # What start-up built (drivers, numba, zenoh, config) lives as long as the daemon: move it
        # out of the collector's reach, so a generation-2 collection during a cycle walks only
        # what was made since (the soak saw 42-118 ms pauses of the loop thread without this).
        gc.collect()
        gc.freeze()
        # Other Python threads (the sinks, the stage workers, zenoh's e-stop callbacks) hold the
        # GIL for up to the switch interval (5 ms by default) before the loop thread gets it
        # back. 0.5 ms bounds the wait. (Queries are served in the loop's idle time: see
        # daemon/telemetry/server.py.)
        sys.setswitchinterval(min(sys.getswitchinterval(), GIL_SWITCH_INTERVAL_S))
        self._thread = threading.Thread(target=self._run, name="microrig-loop", daemon=True)
        self._thread.start()

    def request_stop(self) -> None:
        """Ask the thread to stop after its current cycle (signal-handler safe)."""
        self._stop.set()

    def join(self, timeout: float | None = None) -> None:
        if self._thread is not None:
            self._thread.join(timeout)
        if self._exit_error is not None:
            raise RuntimeError(f"loop thread died: {self._exit_error}") from self._exit_error

    @property
    def stopping(self) -> bool:
        return self._stop.is_set()

    def run_until_stopped(self, duration_s: float | None = None) -> None:
        """Wait (the loop already started) for ``duration_s`` or until :meth:`request_stop`,
        then stop and join. The wait wakes up regularly so signal handlers run promptly."""
        end = None if duration_s is None else time.monotonic() + duration_s
        while not self._stop.is_set():
            remaining = 0.2 if end is None else min(0.2, end - time.monotonic())
            if remaining <= 0:
                break
            self._stop.wait(remaining)
        self.request_stop()
        self.join()

    def run_for(self, duration_s: float | None) -> None:
        """Start, wait ``duration_s`` (or until :meth:`request_stop`), stop and join."""
        self.start()
        self.run_until_stopped(duration_s)

    def _run(self) -> None:
        self.realtime = _try_realtime(self.settings.realtime_priority)
        cpu0 = time.thread_time()
        period = self.settings.period_s
        deadline = self.clock()
        if self.frame_trigger is not None:
            # Prime the pipeline: the first cycle then measures fresh exposures, not the
            # start-up frames (a failing trigger is reported by the first cycle's own call).
            try:
                self.frame_trigger()
            except Exception:  # noqa: BLE001, S110 - see above
                pass
            deadline += period
            time.sleep(max(0.0, deadline - self.clock()))
        try:
            while not self._stop.is_set():
                deadline = self.scheduled_cycle(deadline)
                time.sleep(max(0.0, deadline - self.clock()))
        except BaseException as err:  # the loop must never die with the stages moving
            self._exit_error = err
            _logger.exception("loop thread died")
        finally:
            self.axes.stop()
            self._end_resume(error_reply("daemon is stopping"))
            self.inbox.close("daemon is stopping")
            self.stats.thread_cpu_s = time.thread_time() - cpu0


def next_deadline(deadline: float, now: float, period: float) -> tuple[float, int]:
    """The next absolute deadline after a cycle that was due at ``deadline`` and ended at
    ``now``, and how many whole periods were missed (skipped, not caught up)."""
    deadline += period
    if now <= deadline:
        return deadline, 0
    missed = math.floor((now - deadline) / period) + 1
    return deadline + missed * period, missed


def _try_realtime(priority: int | None) -> str:
    return request_fifo(priority, error_type_only=True)


def _resolve(future: Future[dict[str, Any]], reply: dict[str, Any]) -> None:
    if not future.done():
        future.set_result(reply)


def _same_pose(a: Cylinder, b: Cylinder) -> bool:
    """Two cylinder poses equal to 1 nm and 1 nrad (a goal that does not move the body)."""
    same_base = np.allclose(a.base, b.base, rtol=0.0, atol=1e-9)
    return bool(same_base and np.allclose(a.axis, b.axis, rtol=0.0, atol=1e-9))


def _join(hazards: Sequence[Hazard]) -> str:
    return "; ".join(h.message for h in hazards)

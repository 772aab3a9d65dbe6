"""``microrig run``: the daemon. Loads the config (default: the embedded simulated rig), brings
the rig up, runs the 50 Hz loop with zenoh telemetry/commands and an optional MCAP recording,
and on SIGTERM / SIGINT / ``--duration`` stops the stages, closes the recording and prints a
summary.

This module is the composition root: it alone picks the simulated rig
(:mod:`daemon.cli.sim_rig_assembly`) or the hardware (:mod:`daemon.runtime.hardware`), both a
:class:`daemon.ports.Rig`.
"""

from __future__ import annotations

import argparse
import json
import logging
import math
import os
import signal
import sys
import threading
import time
from collections import deque
from collections.abc import Callable
from contextlib import ExitStack
from dataclasses import dataclass, field
from pathlib import Path
from types import FrameType
from typing import TYPE_CHECKING, Any, TypeVar

import numpy as np

from daemon import units
from daemon.cli.config_cmd import simulator_problems
from daemon.cli.main import CliError, take_startup
from daemon.cli.quantities import quantity
from daemon.config import ConfigError, load_config
from daemon.config_schema import RigConfig
from daemon.ports import Rig
from daemon.recording.images import FrameSources
from daemon.runtime.allocator import pin_for_cameras
from daemon.runtime.assemble import RigStartError, build_loop, loop_settings, rig_kinematics
from daemon.runtime.loop import ControlLoop, LoopSettings
from daemon.runtime.sdnotify import SdNotifier, StartupExtender
from daemon.runtime.sinks import LoopOutputSink, SinkDispatcher
from daemon.runtime.snapshot import CommandInbox, CycleSnapshot, ModeEvent, SetGoal
from daemon.telemetry import foxglove_live
from daemon.telemetry.local_estop import LocalEstopError, LocalEstopServer, default_socket_path
from daemon.telemetry.session import print_unauthenticated_notice
from daemon.version import version_string

if TYPE_CHECKING:  # imported where used: zenoh and the MCAP writer load only when asked for
    from daemon.recording.recorder import McapRecorder
    from daemon.telemetry.server import TelemetryServer

_logger = logging.getLogger(__name__)


def register(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    p = sub.add_parser("run", help="run the daemon (default: the simulated rig)")
    p.add_argument("--config", help="rig configuration TOML (default: the embedded simulated rig)")
    p.add_argument(
        "--duration",
        type=quantity(units.TIME, positive=True),
        help="stop after this long, e.g. '20 s' or '2 min' (bare number: s; default: run until SIGTERM)",
    )
    p.add_argument("--record", help="write an MCAP recording to this path")
    p.add_argument(
        "--listen", action="append", help="zenoh endpoint to listen on (repeatable; default: config)"
    )
    p.add_argument("--no-telemetry", action="store_true", help="no zenoh session (no telemetry, no commands)")
    p.add_argument("--goal", help="demo goal for body b's end-disk centre, rig frame, e.g. '1500 0 -300 um'")
    p.add_argument(
        "--estop-socket",
        type=Path,
        metavar="PATH",
        help="serve the local e-stop (microrig estop --local) here (default: $MICRORIG_ESTOP_SOCKET, "
        "$RUNTIME_DIRECTORY/estop.sock under systemd, else $XDG_RUNTIME_DIR/microrig/estop.sock)",
    )
    foxglove_live.add_arguments(p)
    p.add_argument("--json", action="store_true", help="print the summary as JSON")
    p.add_argument("-v", "--verbose", action="store_true", help="log events to stderr")
    p.set_defaults(func=run)


@dataclass
class _Events:
    """A sink that counts events, keeps the latest ones and logs them (off the loop thread)."""

    count: int = 0
    last: str = ""
    recent: deque[tuple[int, str, str]] = field(default_factory=lambda: deque(maxlen=50))  # cycle, t, text

    def publish(self, snapshot: CycleSnapshot) -> None:
        pass

    def close(self) -> None:
        pass

    def on_event(self, event: ModeEvent) -> None:
        self.count += 1
        text = f"{event.old_mode} -> {event.new_mode}: {event.reason}"
        self.last = text
        self.recent.append((event.cycle, f"t={event.t:.2f} s", text))
        _logger.info("t=%.2f s %s", event.t, text)

    def split(self, stop_cycle: int) -> tuple[list[tuple[str, str]], list[tuple[str, str]]]:
        """Recent (time, text) events up to the stop request, and those after it (the shutdown)."""
        before = [(t, text) for cycle, t, text in self.recent if cycle <= stop_cycle]
        after = [(t, text) for cycle, t, text in self.recent if cycle > stop_cycle]
        return before, after


@dataclass(frozen=True)
class ServeOptions:
    """What ``microrig run``'s flags choose, for :func:`serve` (``microrig warmup`` runs it too)."""

    duration_s: float | None = None
    record: Path | None = None  # None: the config's recording path (if any)
    listen: list[str] | None = None
    telemetry: bool = True
    goal: SetGoal | None = None
    # The local e-stop socket: None serves none (warmup); "default" the default path.
    estop_socket: Path | str | None = None
    foxglove: bool = False  # serve the live Foxglove view (the config says where)
    foxglove_listen: str | None = None  # --foxglove HOST:PORT (overrides the config)


def run(args: argparse.Namespace) -> int:
    logging.basicConfig(level=logging.INFO if args.verbose else logging.WARNING, format="%(message)s")
    try:
        config = load_config(args.config)
    except ConfigError as err:
        raise CliError(str(err)) from None
    if problems := simulator_problems(config):
        raise CliError(str(ConfigError.of(problems))) from None
    goal = _parse_goal(args.goal) if args.goal else None
    # --foxglove, else $MICRORIG_FOXGLOVE (HOST:PORT or "off"), else the config's [foxglove].
    foxglove_listen = "off" if args.no_foxglove else args.foxglove or os.environ.get("MICRORIG_FOXGLOVE")
    options = ServeOptions(
        duration_s=args.duration,
        record=Path(args.record) if args.record else None,
        listen=args.listen,
        telemetry=not args.no_telemetry,
        goal=goal,
        estop_socket=args.estop_socket or "default",
        foxglove=foxglove_listen != "off" and (config.foxglove.enabled or args.foxglove is not None),
        foxglove_listen=None if foxglove_listen == "off" else foxglove_listen,
    )
    if options.telemetry and config.telemetry.enabled:
        print_unauthenticated_notice(config.telemetry.security_file)
    # Starting takes a while on a cold numba cache (the vision, geometry and render kernels
    # compile once, ~2 min on 2 cores; `microrig warmup` does it ahead): tell a person at a
    # terminal, and keep systemd's start timeout ahead meanwhile (main() may have started that
    # already). Scripts and the service get only the summary, or one line naming what failed.
    extender = take_startup() or StartupExtender(SdNotifier())
    notifier = extender.notifier
    extender.start(f"starting rig {config.rig_name}: opening devices (a cold numba cache compiles kernels)")
    _progress(f"starting rig {config.rig_name} ({config.source}); the first start compiles kernels")
    try:
        summary = serve(config, options, notifier, extender)
    finally:
        extender.join()
        notifier.close()
    if args.json:
        print(json.dumps(summary, indent=2))
    else:
        _print_summary(summary)
    return 0


def serve(
    config: RigConfig,
    options: ServeOptions,
    notifier: SdNotifier | None = None,
    extender: StartupExtender | None = None,
) -> dict[str, Any]:
    """Bring the rig up, run the loop until ``options.duration_s`` or SIGTERM/SIGINT, stop and
    close everything; returns the summary."""
    notifier = notifier if notifier is not None else SdNotifier({})
    extender = extender if extender is not None else StartupExtender(notifier)
    with ExitStack() as stack:
        rig = _start_rig(config, stack)
        _progress(f"rig {config.rig_name} started, loop at {1 / config.loop.period_s:g} Hz")
        inbox = CommandInbox()
        _serve_local_estop(options.estop_socket, inbox, stack)
        events = _Events()
        sinks: list[LoopOutputSink] = [events]
        # Each sink is closed by the stack as soon as it has started (closing twice is harmless:
        # the dispatcher closes them too), so a later one failing to start leaves no thread
        # behind to keep the process alive.
        if options.foxglove:
            sinks.append(_closed_later(stack, _foxglove(config, options.foxglove_listen, rig)))
        if options.telemetry and config.telemetry.enabled:
            server = _telemetry(config, options.listen, inbox, _image_sources(rig))
            sinks.append(_closed_later(stack, server))
        record_path = options.record if options.record is not None else config.recording.path
        if record_path is not None:
            sinks.append(_closed_later(stack, _recorder(config, record_path, _image_sources(rig))))
        dispatcher = SinkDispatcher(sinks)
        settings = loop_settings(config)
        service = _ServiceNotify(notifier, extender, config.rig_name, 1 / config.loop.period_s)
        loop = build_loop(
            config,
            rig.cameras,
            rig.vision,
            rig_kinematics(config),
            rig.controllers,
            inbox,
            dispatcher,
            frame_trigger=rig.frame_trigger,
            on_cycle_alive=service.alive,
            on_mode_change=service.mode_change,
        )
        dispatcher.start()
        stack.callback(dispatcher.stop)
        stop = _StopMark()
        previous = _install_signals(loop, stop)
        goal_reply = None
        try:
            extender.phase(f"starting rig {config.rig_name}: warming up the loop (compiling on a cold cache)")
            loop.warm_up()
            _pin_malloc(rig)
            loop.start()
            if options.goal is not None:
                goal_reply = _submit_goal(loop, inbox, options.goal, settings)
            loop.run_until_stopped(options.duration_s)
        finally:
            stop.mark(loop, "duration" if options.duration_s is not None else "stop")  # first mark wins
            notifier.stopping("stopping: stages stopped")
            _restore_signals(previous)
        return _summary(config, loop, rig, record_path, goal_reply, events, stop)


def _pin_malloc(rig: Rig) -> None:
    """Fix glibc's malloc thresholds to the frames' size before the loop runs, so that RSS stays
    flat over days (see :mod:`daemon.runtime.allocator`)."""
    _logger.info("%s", pin_for_cameras(rig.cameras.values()).describe())


def _progress(message: str) -> None:
    if sys.stderr.isatty():
        print(f"microrig run: {message}", file=sys.stderr, flush=True)


# --- assembling the rig ---------------------------------------------------------------------


def _start_rig(config: RigConfig, stack: ExitStack) -> Rig:
    """The simulated or the real rig of ``config``, started (closed by ``stack``)."""
    if config.is_simulated:
        from daemon.cli.sim_rig_assembly import SimRig

        sim = SimRig(config)
        try:
            sim.start()
        except RigStartError as err:
            sim.close()
            raise CliError(f"simulated rig did not start: {err}") from None
        stack.callback(sim.close)
        return sim
    from daemon.runtime.hardware import HardwareRig

    try:
        hardware = HardwareRig(config)
        hardware.start()
    except (RigStartError, ValueError) as err:  # CalibrationFileError is a ValueError
        raise CliError(f"rig did not start: {err}") from None
    stack.callback(hardware.close)
    return hardware


def _image_sources(rig: Rig) -> FrameSources:
    """Camera name -> ``latest`` for the image channels (none when the cameras have no pixels,
    as in the ground-truth simulated rig)."""
    if not rig.has_images:
        return {}
    return {name: cam.latest for name, cam in rig.cameras.items()}


def _serve_local_estop(where: Path | str | None, inbox: CommandInbox, stack: ExitStack) -> None:
    """The local e-stop socket (no network client can keep it out). A path given, or the
    service's, that cannot be served stops the start; the development default held by another
    daemon on this desk (a second simulated rig, a test) is skipped with one line."""
    if where is None:
        return
    path = default_socket_path() if where == "default" else Path(where)
    server = LocalEstopServer(path, inbox)
    try:
        server.start()
    except LocalEstopError as err:
        if where == "default" and "another daemon is serving it" in str(err) and not _under_systemd():
            print(f"microrig run: {err}; this daemon has no local e-stop (give --estop-socket PATH)",
                  file=sys.stderr, flush=True)
            return
        raise CliError(str(err)) from None
    stack.callback(server.close)


def _under_systemd() -> bool:
    return bool(os.environ.get("RUNTIME_DIRECTORY") or os.environ.get("NOTIFY_SOCKET"))


_SinkT = TypeVar("_SinkT", bound=LoopOutputSink)


def _closed_later(stack: ExitStack, sink: _SinkT) -> _SinkT:
    stack.callback(sink.close)
    return sink


def _foxglove(config: RigConfig, listen: str | None, rig: Rig) -> foxglove_live.FoxgloveLiveServer:
    """The live Foxglove view, started (config [foxglove], --foxglove overriding its listen)."""
    f = config.foxglove
    try:
        server = foxglove_live.build_live_server(
            f.listen,
            f.allow_remote,
            listen,
            _image_sources(rig),
            foxglove_live.projectors_from_vision(list(config.cameras), rig.vision),
            margin_m=config.control.margin_m,
        )
        server.start()
    except (foxglove_live.FoxgloveConfigError, foxglove_live.FoxgloveUnavailableError, OSError) as err:
        raise CliError(
            f"live Foxglove view: {err} (choose another with --foxglove HOST:PORT, or --no-foxglove)"
        ) from None
    return server


def _telemetry(
    config: RigConfig, listen: list[str] | None, inbox: CommandInbox, sources: FrameSources
) -> TelemetryServer:
    from daemon.telemetry.server import TelemetryOptions, TelemetryServer
    from daemon.telemetry.session import TelemetryConfigError, daemon_config

    t = config.telemetry
    try:
        zconf = daemon_config(listen or list(t.listen), t.security_file)
        options = TelemetryOptions(
            image_period_s=1.0 / t.image_rate_hz if t.image_rate_hz > 0 else None,
            image_max_side=t.image_max_side,
        )
        server = TelemetryServer(zconf, config.rig_name, inbox, frame_sources=sources, options=options)
        server.start()
    except TelemetryConfigError as err:
        raise CliError(str(err)) from None
    return server


def _recorder(config: RigConfig, path: Path, sources: FrameSources) -> McapRecorder:
    from daemon.cli.provenance import METADATA_NAME, config_metadata
    from daemon.recording.reader import RecordingError
    from daemon.recording.recorder import McapRecorder, RecorderOptions
    from drivers.compressed_image import check_format

    r = config.recording
    options = RecorderOptions(
        flush_interval_s=r.flush_interval_s,
        image_period_s=1.0 / r.image_rate_hz if r.image_rate_hz > 0 else None,
        image_format=check_format(r.image_format, "recording image format"),
        jpeg_quality=r.jpeg_quality,
        margin_m=config.control.margin_m,
    )
    metadata = {"rig": config.rig_name, "config": config.source, "microrig_version": version_string()}
    try:
        stored = {METADATA_NAME: config_metadata(config)}  # replay rebuilds from this copy
        recorder = McapRecorder(
            path, frame_sources=sources, options=options, metadata=metadata, metadata_records=stored
        )
        recorder.start()
    except (OSError, RecordingError) as err:
        raise CliError(f"--record {path}: {err}") from None
    if recorder.recovery is not None:
        print(f"microrig run: {recorder.recovery.summary()}", file=sys.stderr)
    return recorder


class _ServiceNotify:
    """sd_notify from the loop's hooks (on the loop thread, so cheap and never raising):
    ``READY=1`` at the first alive cycle, in whatever mode (a rig that starts in hold is up:
    the hold is its ``STATUS=``), then ``WATCHDOG=1`` from every alive cycle, and
    ``STATUS=<mode>: <reason>`` on every mode change."""

    def __init__(self, notifier: SdNotifier, extender: StartupExtender, rig: str, rate_hz: float) -> None:
        self.notifier = notifier
        self.extender = extender
        self.mode = "idle"
        self.reason = f"rig {rig} running, loop at {rate_hz:g} Hz"
        self.ready = False

    def alive(self) -> None:
        if not self.ready:
            self.ready = True
            self.extender.stop()
            self.notifier.ready(f"{self.mode}: {self.reason}")
        self.notifier.watchdog()

    def mode_change(self, mode: str, reason: str) -> None:
        self.mode, self.reason = mode, reason
        self.notifier.status(f"{mode}: {reason}")


@dataclass
class _StopMark:
    """Where the run ended: the loop's mode, holds and cycle when the stop was asked for, so the
    summary reports those and lists what happened while shutting down apart (a Ctrl-C at a
    terminal also reaches the camera workers; their loss is not the run's hold)."""

    by: str | None = None
    cycle: int = 0
    mode: str = ""
    holds: int = 0

    def mark(self, loop: ControlLoop, by: str) -> None:
        if self.by is None:
            self.by, self.cycle = by, loop.stats.cycles
            self.mode, self.holds = loop.modes.mode.value, loop.stats.holds


#: What ``signal.signal`` returns: the previous handler, ``SIG_DFL`` / ``SIG_IGN``, or ``None``.
_SignalHandler = Callable[[int, FrameType | None], Any] | int | None


def _install_signals(loop: ControlLoop, stop: _StopMark) -> dict[int, _SignalHandler]:
    previous: dict[int, _SignalHandler] = {}
    if threading.current_thread() is not threading.main_thread():
        return previous

    def handler(signum: int, frame: FrameType | None) -> None:
        stop.mark(loop, signal.Signals(signum).name)
        loop.request_stop()

    for sig in (signal.SIGTERM, signal.SIGINT):
        previous[sig] = signal.signal(sig, handler)
    return previous


def _restore_signals(previous: dict[int, _SignalHandler]) -> None:
    for sig, old in previous.items():
        signal.signal(sig, old)


def _parse_goal(text: str) -> SetGoal:
    try:
        x, y, z = units.parse_vector(text, units.LENGTH, 3, "--goal")
        return SetGoal((x, y, z))
    except (units.UnitError, ValueError) as err:
        raise CliError(str(err)) from None


def _submit_goal(
    loop: ControlLoop, inbox: CommandInbox, goal: SetGoal, settings: LoopSettings
) -> dict[str, Any]:
    """Give the demo goal once the loop has measured body b (or report why not)."""
    deadline = time.monotonic() + 5.0
    while time.monotonic() < deadline and not loop.stopping:
        snap = loop.last_snapshot
        if snap is not None and settings.controlled_body in snap.bodies:
            break
        time.sleep(settings.period_s)
    try:
        return inbox.submit(goal).result(timeout=2.0)
    except TimeoutError:
        return {"ok": False, "error": "the loop did not answer the goal within 2 s"}


# --- the summary ----------------------------------------------------------------------------


def _summary(
    config: RigConfig,
    loop: ControlLoop,
    rig: Rig,
    record: Path | None,
    goal_reply: dict[str, Any] | None,
    events: _Events,
    stop: _StopMark,
) -> dict[str, Any]:
    stats = loop.stats
    compute = np.array(stats.compute_s) if len(stats.compute_s) else np.zeros(1)
    periods = np.array(stats.period_s[1:]) if len(stats.period_s) > 1 else np.zeros(1)
    goal_error = None
    # The last measured pose of b (the final cycle may have been a hold without a measurement).
    measured = loop.last_measured_bodies.get(loop.settings.controlled_body)
    if measured is not None and loop.goal is not None:
        b = np.asarray(measured.cylinders[0].base, dtype=float)
        goal_error = float(np.linalg.norm(b - np.array(loop.goal.position_m)))
    before, after = events.split(stop.cycle)
    return {
        "rig": config.rig_name,
        "config": config.source,
        "vision": rig.vision_source,
        "cycles": stats.cycles,
        "overruns": stats.overruns,
        "realtime": loop.realtime,
        # As they were when the stop was asked for; the shutdown's own events are listed apart.
        "final_mode": stop.mode,
        "holds": stop.holds,
        "events": events.count - len(after),
        "last_event": before[-1][1] if before else "",
        "recent_events": [f"{t} {text}" for t, text in before],
        "stopped_by": stop.by,
        "shutdown_events": [f"{t} {text}" for t, text in after],
        "goal": None if loop.goal is None else loop.goal.to_json_dict(),
        "goal_reply": goal_reply,
        "final_goal_error_m": goal_error,
        "min_distance_m": stats.min_distance_m if math.isfinite(stats.min_distance_m) else None,
        "compute_s": {
            "p50": float(np.percentile(compute, 50)),
            "p99": float(np.percentile(compute, 99)),
            "max": float(compute.max()),
        },
        "period_s": {"mean": float(periods.mean()), "std": float(periods.std())},
        "recording": None if record is None else str(record),
    }


def _print_summary(s: dict[str, Any]) -> None:
    def um(value: float | None) -> str:
        return "n/a" if value is None else f"{value * 1e6:.1f} um"

    c = s["compute_s"]
    lines = [
        f"microrig run: rig {s['rig']} ({s['config']})",
        f"  vision: {s['vision']}",
        f"  cycles {s['cycles']}, overruns {s['overruns']}, {s['realtime']}",
        f"  compute p50 {c['p50'] * 1e3:.2f} ms, p99 {c['p99'] * 1e3:.2f} ms, max {c['max'] * 1e3:.2f} ms; "
        f"period {s['period_s']['mean'] * 1e3:.2f} +- {s['period_s']['std'] * 1e3:.2f} ms",
        f"  final mode {s['final_mode']}, holds {s['holds']}, events {s['events']}"
        + (f" (last: {s['last_event']})" if s["last_event"] else ""),
        f"  minimum distance {um(s['min_distance_m'])}, final distance to goal {um(s['final_goal_error_m'])}",
    ]
    if s["shutdown_events"]:
        lines.append(
            f"  while stopping ({s['stopped_by']}): {len(s['shutdown_events'])} events "
            f"(last: {s['shutdown_events'][-1]})"
        )
    if s["goal_reply"] is not None and not s["goal_reply"].get("ok"):
        lines.append(f"  goal refused: {s['goal_reply'].get('error')}")
    lines.append(f"  recording: {s['recording'] or 'none'}")
    lines.append(outcome_line(s))
    print("\n".join(lines), file=sys.stdout)


#: within this of the goal at the end of the run, the summary says the goal was reached (m): a few
#: of the stages' steps and well inside the vision's noise at the default rig's scale.
GOAL_REACHED_M = 20e-6


def outcome_line(s: dict[str, Any]) -> str:
    """The run in one line: goal reached or not, closest approach, holds and why, where to look."""
    parts: list[str] = []
    error = s.get("final_goal_error_m")
    if s.get("goal_reply") is not None and not s["goal_reply"].get("ok"):
        parts.append("goal refused")
    elif s.get("goal") is None:
        parts.append("no goal given")
    elif error is not None and error <= GOAL_REACHED_M:
        parts.append(f"goal reached ({error * 1e6:.3g} um from it)")
    else:
        parts.append("goal not reached" + ("" if error is None else f" ({error * 1e6:.4g} um from it)"))
    if s.get("min_distance_m") is not None:
        parts.append(f"closest approach {s['min_distance_m'] * 1e6:.4g} um")
    why = sorted({_hold_cause(e) for e in s.get("recent_events", []) if " -> hold: " in e})
    holds = s.get("holds", 0)
    parts.append(f"{holds} hold{'s' if holds != 1 else ''}" + (f" ({'; '.join(why)})" if why else ""))
    if s.get("recording"):
        parts.append(f"open {s['recording']} in Foxglove")
    return "outcome: " + ", ".join(parts)


def _hold_cause(event: str) -> str:
    """'t=4.76 s running -> hold: stale frame from camera i (43 ms old)' -> 'stale frame from camera i'."""
    reason = event.split(" -> hold: ", 1)[1]
    return reason.split(" (", 1)[0].split(";", 1)[0].strip()

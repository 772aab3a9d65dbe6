"""``microrig run``: the daemon. Loads the config (default: the embedded simulated rig), brings
the rig up, runs the 50 Hz loop with zenoh telemetry/commands and an optional MCAP recording,
and on SIGTERM / SIGINT / ``--duration`` stops the stages, closes the recording and prints a
summary.

This module is the composition root: it alone picks the simulated rig
(:mod:`sim_backends.sim_rig`) or the hardware (drivers from the config).
"""

from __future__ import annotations

import argparse
import json
import logging
import math
import signal
import sys
import threading
import time
from collections import deque
from contextlib import ExitStack
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from daemon import units
from daemon.cli.main import CliError
from daemon.config import ConfigError, load_config
from daemon.config_schema import RigConfig
from daemon.runtime.allocator import pin_for_cameras
from daemon.runtime.assemble import RigStartError, build_loop, loop_settings
from daemon.runtime.loop import ControlLoop, LoopSettings
from daemon.runtime.sdnotify import SdNotifier
from daemon.runtime.sinks import SinkDispatcher
from daemon.runtime.snapshot import CommandInbox, SetGoal

_logger = logging.getLogger(__name__)


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("run", help="run the daemon (default: the simulated rig)")
    p.add_argument("--config", help="rig configuration TOML (default: the embedded simulated rig)")
    p.add_argument("--duration", type=float, help="stop after this many seconds (default: run until SIGTERM)")
    p.add_argument("--record", help="write an MCAP recording to this path")
    p.add_argument(
        "--listen", action="append", help="zenoh endpoint to listen on (repeatable; default: config)"
    )
    p.add_argument("--no-telemetry", action="store_true", help="no zenoh session (no telemetry, no commands)")
    p.add_argument("--goal", help="demo goal for body b's end-disk centre, rig frame, e.g. '1500 0 -300 um'")
    p.add_argument("--json", action="store_true", help="print the summary as JSON")
    p.add_argument("-v", "--verbose", action="store_true", help="log events to stderr")
    p.set_defaults(func=run)


@dataclass
class _Events:
    """A sink that counts events, keeps the latest ones and logs them (off the loop thread)."""

    count: int = 0
    last: str = ""
    recent: deque[str] = field(default_factory=lambda: deque(maxlen=50))

    def publish(self, snapshot: Any) -> None:
        pass

    def on_event(self, event: Any) -> None:
        self.count += 1
        self.last = f"{event.old_mode} -> {event.new_mode}: {event.reason}"
        self.recent.append(f"t={event.t:.2f} s {self.last}")
        _logger.info("t=%.2f s %s", event.t, self.last)


def run(args: argparse.Namespace) -> int:
    logging.basicConfig(level=logging.INFO if args.verbose else logging.WARNING, format="%(message)s")
    try:
        config = load_config(args.config)
    except ConfigError as err:
        raise CliError(str(err)) from None
    goal = _parse_goal(args.goal) if args.goal else None
    if args.duration is not None and not args.duration > 0:
        raise CliError("--duration: expected a positive number of seconds")
    notifier = SdNotifier()
    # Starting takes a while on a fresh checkout (numba compiles the vision, geometry and
    # render kernels once, ~1 min; cached afterwards): tell a person at a terminal. Scripts and
    # the service get only the summary, or one line naming what failed.
    _progress(f"starting rig {config.rig_name} ({config.source}); the first start compiles kernels")
    with ExitStack() as stack:
        rig = _start_rig(config, stack)
        _progress(f"rig {config.rig_name} started, loop at {1 / config.loop.period_s:g} Hz")
        inbox = CommandInbox()
        events = _Events()
        sinks: list[Any] = [events]
        if not args.no_telemetry and config.telemetry.enabled:
            sinks.append(_telemetry(config, args.listen, inbox, _image_sources(rig)))
        record_path = Path(args.record) if args.record else config.recording.path
        if record_path is not None:
            sinks.append(_recorder(config, record_path, _image_sources(rig)))
        dispatcher = SinkDispatcher(sinks)
        settings = loop_settings(config)
        loop = build_loop(
            config,
            rig.cameras,
            rig.vision,
            rig.kinematics,
            rig.controllers,
            inbox,
            dispatcher,
            on_healthy_cycle=_Healthy(notifier, config.rig_name).cycle,
            frame_trigger=getattr(rig, "frame_trigger", None),
        )
        dispatcher.start()
        stack.callback(dispatcher.stop)
        previous = _install_signals(loop)
        try:
            loop.warm_up()
            _pin_malloc(rig)
            loop.start()
            goal_reply = _submit_goal(loop, inbox, goal, settings) if goal is not None else None
            loop.run_until_stopped(args.duration)
        finally:
            notifier.stopping("stopping: stages stopped")
            _restore_signals(previous)
        summary = _summary(config, loop, rig, record_path, goal_reply, events)
    notifier.close()
    if args.json:
        print(json.dumps(summary, indent=2))
    else:
        _print_summary(summary)
    return 0


def _pin_malloc(rig: Any) -> None:
    """Fix glibc's malloc thresholds to the frames' size before the loop runs, so that RSS stays
    flat over days (see :mod:`daemon.runtime.allocator`)."""
    _logger.info("%s", pin_for_cameras(rig.cameras.values()).describe())


def _progress(message: str) -> None:
    if sys.stderr.isatty():
        print(f"microrig run: {message}", file=sys.stderr, flush=True)


# --- assembling the rig ---------------------------------------------------------------------


def _start_rig(config: RigConfig, stack: ExitStack) -> Any:
    if config.is_simulated:
        from sim_backends.sim_rig import SimRig

        rig = SimRig(config)
        try:
            rig.start()
        except RigStartError as err:
            rig.close()
            raise CliError(f"simulated rig did not start: {err}") from None
        stack.callback(rig.close)
        return rig
    from daemon.runtime.hardware import HardwareRig

    try:
        rig = HardwareRig(config)
        rig.start()
    except (RigStartError, ValueError) as err:  # CalibrationFileError is a ValueError
        raise CliError(f"rig did not start: {err}") from None
    stack.callback(rig.close)
    return rig


def _image_sources(rig: Any) -> dict[str, Any]:
    """Camera name -> ``latest`` for the image channels (none when the cameras have no pixels,
    as in the ground-truth simulated rig)."""
    if not getattr(rig, "has_images", True):
        return {}
    return {name: cam.latest for name, cam in rig.cameras.items()}


def _telemetry(
    config: RigConfig, listen: list[str] | None, inbox: CommandInbox, sources: dict[str, Any]
) -> Any:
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


def _recorder(config: RigConfig, path: Path, sources: dict[str, Any]) -> Any:
    from daemon.recording.provenance import METADATA_NAME, config_metadata
    from daemon.recording.reader import RecordingError
    from daemon.recording.recorder import McapRecorder, RecorderOptions

    r = config.recording
    options = RecorderOptions(
        flush_interval_s=r.flush_interval_s,
        image_period_s=1.0 / r.image_rate_hz if r.image_rate_hz > 0 else None,
    )
    metadata = {"rig": config.rig_name, "config": config.source}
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


class _Healthy:
    """sd_notify from healthy cycles only: READY=1 after the first, then watchdog pings."""

    def __init__(self, notifier: SdNotifier, rig: str) -> None:
        self.notifier = notifier
        self.rig = rig
        self.ready = False

    def cycle(self) -> None:
        if not self.ready:
            self.ready = True
            self.notifier.ready(f"rig {self.rig}: running")
        self.notifier.watchdog()


def _install_signals(loop: ControlLoop) -> dict[int, Any]:
    previous: dict[int, Any] = {}
    if threading.current_thread() is not threading.main_thread():
        return previous

    def handler(signum: int, frame: Any) -> None:
        loop.request_stop()

    for sig in (signal.SIGTERM, signal.SIGINT):
        previous[sig] = signal.signal(sig, handler)
    return previous


def _restore_signals(previous: dict[int, Any]) -> None:
    for sig, old in previous.items():
        signal.signal(sig, old)


def _parse_goal(text: str) -> SetGoal:
    try:
        return SetGoal(units.parse_vector(text, units.LENGTH, 3, "--goal"))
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
    config: RigConfig, loop: ControlLoop, rig: Any, record: Path | None, goal_reply: Any, events: _Events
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
    return {
        "rig": config.rig_name,
        "config": config.source,
        "vision": getattr(rig, "vision_source", "daemon.vision"),
        "cycles": stats.cycles,
        "overruns": stats.overruns,
        "realtime": loop.realtime,
        "final_mode": loop.modes.mode.value,
        "holds": stats.holds,
        "events": events.count,
        "last_event": events.last,
        "recent_events": list(events.recent),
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
    if s["goal_reply"] is not None and not s["goal_reply"].get("ok"):
        lines.append(f"  goal refused: {s['goal_reply'].get('error')}")
    lines.append(f"  recording: {s['recording'] or 'none'}")
    print("\n".join(lines), file=sys.stdout)

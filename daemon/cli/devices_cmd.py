"""``microrig devices ...``: bring-up of stage controllers and cameras on a desk or the rig.

* ``probe``   – open a controller, check its identity, print every axis's native position.
* ``move``    – relative move of N native steps on one axis, wait, check arrival.
* ``cameras`` – list GenICam cameras (Aravis) with model and serial.
* ``emulate`` – serve a controller emulator on a pty and print its path (for ``--port``).

Axes are named by their controller channel (``"1"``, ``"2"``, …) and counted in native steps
(DS102 / SHOT: pulses; Corvus: nm; CiA 402: encoder increments). Every failure prints one line
naming the cause and exits non-zero; the JSON results go to stdout. ``probe`` and ``move`` act
on a reading the I/O worker took after ``configure()`` (a controller that identifies and then
fails is an error at once), and any fault latched while they run ends them at once.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import logging
import signal
import threading
import time
from collections.abc import Iterator
from contextlib import contextmanager
from typing import Any

from daemon.cli.main import CliError
from daemon.cli.quantities import quantity
from daemon.units import TIME
from drivers.errors import (
    DeviceError,
    DeviceTimeoutError,
    DisconnectedError,
    GarbledReplyError,
    LimitError,
    NotConfiguredError,
    ProtocolError,
    WrongDeviceError,
)
from drivers.stage import AxisConfig, ControllerState, StageController

DRIVERS = ("suruga-ds102", "sigma-shot", "micos-corvus", "cia402")
SERIAL_DRIVERS = DRIVERS[:3]
FAULTS = ("garble", "truncate", "no-reply", "reject")

_CAUSE = (
    (GarbledReplyError, "garbled reply"),
    (WrongDeviceError, "wrong device"),
    (DeviceTimeoutError, "timeout"),
    (LimitError, "limit"),
    (ProtocolError, "protocol error"),
    (DisconnectedError, "port unavailable"),
    (NotConfiguredError, "not configured"),
    (DeviceError, "device error"),
)


def _cause(err: DeviceError) -> str:
    label = next(text for cls, text in _CAUSE if isinstance(err, cls))
    return f"{label}: {err}"


def _channels(text: str) -> tuple[int, ...]:
    try:
        values = tuple(int(part) for part in text.split(","))
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected comma-separated channel numbers, got {text!r}") from None
    if not values or any(v < 1 for v in values):
        raise argparse.ArgumentTypeError(f"channels must be >= 1, got {text!r}")
    return values


def _option(text: str) -> tuple[str, int | float | str]:
    key, sep, raw = text.partition("=")
    if not sep or not key.isidentifier():
        raise argparse.ArgumentTypeError(f"expected KEY=VALUE with KEY a name, got {text!r}")
    for kind in (int, float):
        try:
            return key, kind(raw)
        except ValueError:
            pass
    return key, raw


def _add_link_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--driver", required=True, choices=DRIVERS, help="controller driver")
    parser.add_argument("--port", required=True, help="serial port, pyserial URL, or CAN channel (cia402)")
    parser.add_argument("--baudrate", type=int, help="serial baud rate (cia402: CAN bitrate)")
    parser.add_argument("--channels", type=_channels, help="axes to open, e.g. 1,2 (default: the driver's)")
    parser.add_argument(
        "--timeout",
        type=quantity(TIME, positive=True),
        default=0.5,
        help="reply timeout of the serial drivers, e.g. '200 ms' (bare number: s; default 0.5 s)",
    )
    parser.add_argument("--can-interface", default="socketcan", help="python-can interface (cia402)")
    parser.add_argument("--json", action="store_true", help="print the result as JSON on stdout")
    parser.add_argument(
        "--option",
        action="append",
        type=_option,
        default=[],
        metavar="KEY=VALUE",
        help="driver option, e.g. axis_count=4 (sigma-shot), origin_type=4 (suruga-ds102)",
    )


def register(sub: argparse._SubParsersAction) -> None:
    parser = sub.add_parser("devices", help="probe, move and emulate stage controllers; list cameras")
    actions = parser.add_subparsers(dest="devices_action", metavar="ACTION", required=True)

    probe = actions.add_parser("probe", help="identify a controller and print its axes")
    _add_link_arguments(probe)
    probe.set_defaults(func=_probe)

    move = actions.add_parser("move", help="relative move of N native steps on one axis, checked")
    _add_link_arguments(move)
    move.add_argument("--axis", required=True, help="axis channel number, e.g. 1")
    move.add_argument("--steps", required=True, type=int, help="relative move in native steps")
    move.add_argument(
        "--move-timeout",
        type=quantity(TIME, positive=True),
        default=60.0,
        help="time allowed for the move, e.g. '2 min' (bare number: s; default 60 s)",
    )
    move.set_defaults(func=_move)

    cameras = actions.add_parser("cameras", help="list GenICam cameras with model and serial")
    cameras.add_argument("--json", action="store_true", help="print the list as JSON on stdout")
    cameras.set_defaults(func=_cameras)

    emulate = actions.add_parser("emulate", help="serve a controller emulator on a pty and print its path")
    emulate.add_argument("--driver", required=True, choices=SERIAL_DRIVERS)
    emulate.add_argument("--channels", type=_channels, default=(1, 2), help="emulated axes (default 1,2)")
    emulate.add_argument("--fault", action="append", choices=FAULTS, default=[], help="inject a fault")
    emulate.add_argument(
        "--latency", type=quantity(TIME, minimum=0.0), default=0.0, help="delay before each reply ('20 ms')"
    )
    emulate.add_argument(
        "--garble-after",
        type=int,
        metavar="N",
        help="garble every reply after the first N (identifies, then fails)",
    )
    emulate.add_argument("--identity", help="answer the identity query with this text (a wrong device)")
    emulate.add_argument("--duration", type=quantity(TIME, positive=True), help="exit after this long")
    emulate.set_defaults(func=_emulate)


# ----------------------------------------------------------------- stage commands


@contextmanager
def _controller(args: argparse.Namespace) -> Iterator[StageController]:
    from drivers.registry import stage_controller_class

    # The one-line error below is the report; library warnings (drivers, canopen) printed by
    # logging's last-resort handler would repeat it on stderr.
    root = logging.getLogger()
    if not any(isinstance(h, logging.NullHandler) for h in root.handlers):
        root.addHandler(logging.NullHandler())

    try:
        cls = stage_controller_class(args.driver)
    except KeyError as err:
        raise CliError(str(err.args[0])) from None
    except ImportError as err:
        raise CliError(f"driver {args.driver} cannot be loaded: {err}") from None
    channels = args.channels or cls.DEFAULT_CHANNELS
    # One native step per "unit" and no soft limits: bring-up works in raw steps.
    axes = [AxisConfig(str(ch), ch, 1.0) for ch in channels]
    options: dict[str, Any] = dict(args.option)
    if args.driver == "cia402":
        options["interface"] = args.can_interface
        if args.baudrate:
            options["bitrate"] = args.baudrate
    else:
        options["timeout"] = args.timeout
        if args.baudrate:
            options["baudrate"] = args.baudrate
    try:
        controller = cls(args.port, axes, **options)
    except (ValueError, TypeError) as err:  # TypeError: an option the driver does not take
        raise CliError(f"{args.driver}: {err}") from None
    try:
        controller.configure()
        yield controller
    except DeviceError as err:
        raise CliError(_cause(err)) from None
    finally:
        controller.close()


def _axes_json(state: ControllerState) -> dict[str, dict[str, Any]]:
    return {name: {"position_steps": s.position_steps, "moving": s.moving} for name, s in state.axes.items()}


def _fresh_state(controller: StageController, timeout: float) -> ControllerState:
    """The first published state whose every axis the I/O worker read after this call began
    (configure()'s own reading proves nothing about the replies that follow it); a fault
    latched meanwhile is raised at once."""
    since = time.monotonic()
    deadline = since + timeout
    while True:
        state = controller.state()
        if state.fault is not None:
            raise CliError(_cause(state.fault))
        if state.axes and min(a.timestamp for a in state.axes.values()) > since:
            return state
        if time.monotonic() >= deadline:
            raise CliError(f"timeout: {controller.device}: no fresh reading within {timeout:g} s")
        time.sleep(0.01)


def _fresh_timeout(args: argparse.Namespace, controller: StageController) -> float:
    # A round-robin worker reads one axis per turn, a few queries each.
    return 1.0 + 4 * args.timeout * len(controller.axes)


def _wait_idle(controller: StageController, timeout: float) -> ControllerState:
    """``wait_until_idle`` in short slices, ending at once on any latched fault (it only raises
    a fault that is new when it starts, so one latched just before would wait out the timeout)."""
    deadline = time.monotonic() + timeout
    while True:
        fault = controller.state().fault
        if fault is not None:
            raise CliError(_cause(fault))
        remaining = deadline - time.monotonic()
        if remaining <= 0:
            raise CliError(f"timeout: {controller.device}: axes still moving after {timeout:g} s")
        try:
            return controller.wait_until_idle(min(0.1, remaining))
        except DeviceTimeoutError:
            continue  # a slice ended, or a timeout latched: the top of the loop tells which


def _probe(args: argparse.Namespace) -> int:
    with _controller(args) as controller:
        state = _fresh_state(controller, _fresh_timeout(args, controller))
        if args.json:
            print(json.dumps({"identity": state.identity, "axes": _axes_json(state)}))
        else:
            print(f"{controller.device}: {state.identity}")
            for name, axis in state.axes.items():
                print(f"  axis {name}: {axis.position_steps} steps, {'moving' if axis.moving else 'idle'}")
    return 0


def _move(args: argparse.Namespace) -> int:
    with _controller(args) as controller:
        if args.axis not in controller.axes:
            raise CliError(f"no axis {args.axis!r} on {controller.device}; have {', '.join(controller.axes)}")
        start = _fresh_state(controller, _fresh_timeout(args, controller))
        origin = start.axes[args.axis].position_steps
        controller.activate()
        controller.move_by({args.axis: float(args.steps)})
        state = _wait_idle(controller, args.move_timeout)
        if state.fault is not None:
            raise CliError(_cause(state.fault))
        final = state.axes[args.axis]
        if final.at_limit is not None:
            where = f"the {final.at_limit} limit at {final.position_steps}"
            raise CliError(f"limit: axis {args.axis} stopped on {where}")
        expected = origin + args.steps
        if abs(final.position_steps - expected) > controller.arrival_tolerance_steps:
            raise CliError(
                f"arrival: axis {args.axis} stopped at {final.position_steps} steps, expected {expected}"
            )
        if args.json:
            print(json.dumps({"axis": args.axis, "position_steps": final.position_steps}))
        else:
            print(f"axis {args.axis}: moved {args.steps} steps, now at {final.position_steps} steps")
    return 0


# ----------------------------------------------------------------- cameras


def _cameras(args: argparse.Namespace) -> int:
    try:
        from drivers.aravis_camera import list_cameras
    except ImportError as err:
        raise CliError(f"camera discovery unavailable (Aravis): {err}") from None
    try:
        cameras = list_cameras()
    except DeviceError as err:
        raise CliError(_cause(err)) from None
    except Exception as err:  # noqa: BLE001 - GLib errors from discovery become one line
        raise CliError(f"camera discovery failed: {err}") from None
    found = [dataclasses.asdict(cam) for cam in cameras]
    if args.json:
        print(json.dumps(found))
    elif not found:
        print("no cameras found")
    else:
        for cam in found:
            print(f"{cam['device_id']}: {cam['vendor']} {cam['model']} (serial {cam['serial']},"
                  f" {cam['protocol']} at {cam['address']})")
    return 0


# ----------------------------------------------------------------- emulator


def _emulate(args: argparse.Namespace) -> int:
    from sim_backends.emulators import EmulatorFaults, PtyServer
    from sim_backends.emulators.catalog import build_emulator, default_axes

    faults = EmulatorFaults(
        latency=args.latency,
        garble="garble" in args.fault,
        truncate="truncate" in args.fault,
        no_reply="no-reply" in args.fault,
        reject="reject" in args.fault,
        garble_after=args.garble_after,
        identity=args.identity,
    )
    try:
        emulator = build_emulator(args.driver, default_axes(args.driver, args.channels), faults)
    except ValueError as err:
        raise CliError(str(err)) from None
    stop = threading.Event()
    previous = signal.signal(signal.SIGTERM, lambda *_: stop.set())
    try:
        with PtyServer(emulator) as server:
            print(server.path, flush=True)
            try:
                stop.wait(args.duration)
            except KeyboardInterrupt:
                pass
    finally:
        signal.signal(signal.SIGTERM, previous)
    return 0

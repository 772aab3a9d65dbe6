"""``microrig goal|stop|estop|resume|status|watch``: talk to a running daemon over zenoh.

Every command takes ``--connect ENDPOINT`` (default ``$MICRORIG_CONNECT`` or
``tcp/127.0.0.1:7447``), ``--rig NAME`` (default ``$MICRORIG_RIG`` or ``sim``) and, for a
secured daemon, ``--user`` with ``--password-file`` (or ``$MICRORIG_ZENOH_USER`` /
``$MICRORIG_ZENOH_PASSWORD``; a password on the command line would show in ``ps``) and
``--zenoh-config`` (a zenoh JSON5 file, e.g. with TLS certificates).

``microrig estop --local [--socket PATH]`` sends the e-stop through the daemon's Unix socket
(:mod:`daemon.telemetry.local_estop`) instead: no zenoh session, so no network client can keep
it out.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import sys
import threading
import time
from pathlib import Path
from typing import Any

from daemon.cli.main import CliError
from daemon.cli.quantities import quantity
from daemon.telemetry.client import ClientError, RigClient
from daemon.telemetry.local_estop import client_socket_path, estop_reply_line
from daemon.telemetry.session import DEFAULT_ENDPOINT
from daemon.units import ANGLE, FREQUENCY, LENGTH, TIME, UnitError, parse_vector


def _common(parser: argparse.ArgumentParser) -> None:
    g = parser.add_argument_group("connection")
    g.add_argument(
        "--connect",
        metavar="ENDPOINT",
        default=os.environ.get("MICRORIG_CONNECT", DEFAULT_ENDPOINT),
        help="zenoh endpoint of the daemon (default: %(default)s)",
    )
    g.add_argument(
        "--rig", default=os.environ.get("MICRORIG_RIG", "sim"), help="rig name (default: %(default)s)"
    )
    g.add_argument(
        "--user",
        default=os.environ.get("MICRORIG_ZENOH_USER"),
        help="zenoh user for a secured daemon (viewer or operator)",
    )
    g.add_argument(
        "--password-file",
        type=Path,
        metavar="FILE",
        help="file whose first line is the password (else $MICRORIG_ZENOH_PASSWORD)",
    )
    g.add_argument(
        "--zenoh-config",
        type=Path,
        metavar="FILE",
        help="zenoh JSON5 file with further client settings (e.g. TLS)",
    )
    g.add_argument(
        "--timeout",
        type=quantity(TIME, positive=True),
        default=5.0,
        metavar="TIME",
        help="how long to wait for the daemon, e.g. '500 ms' (bare number: s; default: 5 s)",
    )


def register(sub: argparse._SubParsersAction) -> None:
    goal = sub.add_parser(
        "goal",
        help="send body b to a goal position (stage frame)",
        description="Goal position of body b's end-disk centre in the rig (stage) frame. "
        "A trailing unit applies to all three: 'microrig goal 0 1 2.5 mm'. "
        "Bare numbers are metres.",
    )
    goal.add_argument("position", nargs="+", metavar="X Y Z [UNIT]")
    goal.add_argument(
        "--posture",
        nargs="+",
        metavar="A B [UNIT]",
        help="the two axis angles of body b (bare numbers: radians), e.g. '0 5 deg'",
    )
    goal.add_argument("--json", action="store_true", help="print the daemon's JSON reply on stdout")
    goal.set_defaults(func=run_goal)
    for name, text in (
        ("stop", "decelerate and hold (goal kept)"),
        ("estop", "emergency stop: every axis at once; only 'resume' leaves it"),
        ("resume", "leave hold / estop / fault"),
    ):
        p = sub.add_parser(name, help=text)
        p.add_argument("--json", action="store_true", help="print the daemon's JSON reply on stdout")
        p.set_defaults(func=run_simple, command_name=name)
        _common(p)
        if name == "estop":
            _local_estop_options(p)
    status = sub.add_parser("status", help="mode, goal, faults and loop figures of the daemon")
    status.add_argument("--json", action="store_true", help="print the daemon's JSON reply on stdout")
    status.set_defaults(func=run_status)
    watch = sub.add_parser("watch", help="live text view of mode, distances, forces and loop timing")
    watch.add_argument(
        "--rate",
        type=quantity(FREQUENCY, positive=True),
        default=5.0,
        help="refreshes per second, e.g. '2 Hz' (bare number: Hz; default: 5 Hz)",
    )
    watch.add_argument(
        "--count", type=int, default=0, help="stop after this many refreshes (0: until Ctrl-C)"
    )
    watch.add_argument(
        "--json",
        action="store_true",
        help="one JSON object per line on stdout: {\"state\": ...} or {\"event\": ...}",
    )
    watch.set_defaults(func=run_watch)
    _common(goal)
    _common(status)
    _common(watch)


def _local_estop_options(parser: argparse.ArgumentParser) -> None:
    g = parser.add_argument_group("local e-stop (on the rig PC, without the network)")
    g.add_argument(
        "--local",
        action="store_true",
        help="send the e-stop through the daemon's Unix socket instead of zenoh: it works while the "
        "network is flooded, for the service user and members of group microrig",
    )
    g.add_argument(
        "--socket",
        type=Path,
        metavar="PATH",
        help="the daemon's e-stop socket (default: $MICRORIG_ESTOP_SOCKET, else /run/microrig/estop.sock "
        "when it exists, else the development path under $XDG_RUNTIME_DIR)",
    )


def _password(args: argparse.Namespace) -> str | None:
    if args.password_file is not None:
        try:
            return args.password_file.read_text().splitlines()[0]
        except (OSError, IndexError) as err:
            raise CliError(f"--password-file {args.password_file}: cannot read a password ({err})") from err
    return os.environ.get("MICRORIG_ZENOH_PASSWORD")


def _client(args: argparse.Namespace) -> RigClient:
    password = _password(args) if args.user is not None else None
    if args.user is not None and password is None:
        raise CliError("--user given without --password-file or $MICRORIG_ZENOH_PASSWORD")
    try:
        return RigClient(
            args.connect, args.rig, args.user, password, args.zenoh_config, connect_timeout_s=args.timeout
        )
    except ClientError as err:
        raise CliError(str(err)) from err


def _send(args: argparse.Namespace, name: str, body: dict[str, Any] | None = None) -> dict[str, Any]:
    with _client(args) as client:
        try:
            reply = client.command(name, body, timeout_s=args.timeout)
        except ClientError as err:
            raise CliError(str(err)) from err
    if not reply["ok"]:
        raise CliError(f"refused by the daemon: {reply.get('error', 'no reason given')}")
    return reply


def goal_body(position: list[str], posture: list[str] | None) -> dict[str, Any]:
    """The goal payload from CLI words ("0 1 2.5 mm", posture "0 5 deg"), in SI."""
    try:
        body: dict[str, Any] = {
            "position_m": list(parse_vector(" ".join(position), LENGTH, 3, "goal position"))
        }
        if posture:
            body["posture_rad"] = list(parse_vector(" ".join(posture), ANGLE, 2, "--posture"))
    except UnitError as err:
        raise CliError(str(err), exit_code=2) from err
    return body


def _print_json(value: Any) -> None:
    print(json.dumps(value), flush=True)


def run_goal(args: argparse.Namespace) -> int:
    reply = _send(args, "goal", goal_body(args.position, args.posture))
    if args.json:
        _print_json(reply)
    else:
        print(f"goal accepted; mode {reply.get('mode', '?')}")
    return 0


def run_local_estop(args: argparse.Namespace) -> int:
    code, line = estop_reply_line(args.socket or client_socket_path(), args.timeout)
    if code != 0:
        raise CliError(line, exit_code=code)
    if args.json:
        _print_json({"ok": True, "mode": "estop", "via": "local", "reply": line})
    else:
        print(line)
    return 0


def run_simple(args: argparse.Namespace) -> int:
    # Only estop has the local e-stop options (_local_estop_options); the other simple
    # commands' namespaces lack them.
    if getattr(args, "local", False):
        return run_local_estop(args)
    if getattr(args, "socket", None) is not None:
        raise CliError("--socket needs --local", exit_code=2)
    reply = _send(args, args.command_name)
    if args.json:
        _print_json(reply)
    else:
        print(f"{args.command_name}: ok; mode {reply.get('mode', '?')}")
    return 0


def run_status(args: argparse.Namespace) -> int:
    reply = _send(args, "status")
    if args.json:
        print(json.dumps(reply, indent=2))
    else:
        print(format_status(reply))
    return 0


def _sig(value: float) -> str:
    return f"{value:.4g}"


def format_status(reply: dict[str, Any]) -> str:
    """The status reply for a person: units, 4 significant figures."""
    goal = reply.get("goal") or {}
    position = goal.get("position_m")
    posture = goal.get("posture_rad")
    lines = [f"mode: {reply.get('mode', '?')}"]
    if reply.get("version"):
        lines.append(f"daemon: microrig {reply['version']}")
    if position:
        text = " ".join(_sig(v * 1e6) for v in position) + " um"
        if posture:
            text += "; posture " + " ".join(_sig(math.degrees(v)) for v in posture) + " deg"
        lines.append(f"goal: {text}")
    else:
        lines.append("goal: none")
    faults = reply.get("faults") or []
    lines.append("faults: " + ("none" if not faults else "; ".join(str(f) for f in faults)))
    if "realtime" in reply:
        lines.append(f"realtime: {'yes' if reply['realtime'] else 'no'}")
    loop = reply.get("loop") or {}
    if loop:
        parts = [f"{loop.get('cycles', '?')} cycles", f"{loop.get('overruns', '?')} overruns"]
        if loop.get("max_compute_s") is not None:
            parts.append(f"max compute {_sig(loop['max_compute_s'] * 1e3)} ms")
        if loop.get("min_distance_m") is not None:
            parts.append(f"closest approach {_sig(loop['min_distance_m'] * 1e6)} um")
        parts.append(f"{loop.get('holds', '?')} holds")
        lines.append("loop: " + ", ".join(parts))
    for key, value in reply.items():
        if key not in ("ok", "mode", "goal", "faults", "realtime", "loop", "version"):
            lines.append(f"{key}: {value}")
    return "\n".join(lines)


def _um(value: float | None) -> str:
    return "-" if value is None or not math.isfinite(value) else f"{value * 1e6:8.1f} um"


def _vec_um(values: list[float]) -> str:
    return "[" + ", ".join(f"{v * 1e6:7.2f}" for v in values[:3]) + "] um/s"


def format_state(state: dict[str, Any]) -> str:
    """The watch view of one state message (a few lines of text)."""
    loop = state.get("loop", {})
    forces = state.get("forces", {})
    goal = state.get("goal") or {}
    lines = [
        f"cycle {state.get('cycle', '?')}  t {state.get('t', 0.0):9.2f} s  mode {state.get('mode', '?'):8s}"
        f"  period {loop.get('period_s', 0.0) * 1e3:6.2f} ms"
        f"  compute {loop.get('compute_s', 0.0) * 1e3:6.2f} ms"
        f"  overruns {loop.get('overruns', 0)}",
        f"goal {_vec_um(goal['position_m']).replace('/s', '') if goal.get('position_m') else '-'}"
        f"   min distance {_um(state.get('min_distance_m'))}",
    ]
    for sep in state.get("separations", []):
        lines.append(
            f"  {sep.get('a')}-{sep.get('b')}: {_um(sep.get('distance_m'))}  ({sep.get('case', '')})"
        )
    for name in ("u_a", "u_r", "u_s", "u_d", "u"):
        if name in forces:
            lines.append(f"  {name:3s} {_vec_um(forces[name])}")
    for fault in state.get("faults", []):
        lines.append(f"  fault: {fault}")
    return "\n".join(lines)


def run_watch(args: argparse.Namespace) -> int:
    latest: dict[str, Any] = {}
    events: list[dict[str, Any]] = []
    lock = threading.Lock()

    def on_state(body: dict[str, Any]) -> None:
        with lock:
            latest["state"] = body

    def on_event(body: dict[str, Any]) -> None:
        with lock:
            events.append(body)

    tty = sys.stdout.isatty() and not args.json
    with _client(args) as client:
        subs = [client.subscribe(client.keys.state, on_state), client.subscribe(client.keys.event, on_event)]
        shown = 0
        last_seen = time.monotonic()
        last_cycle = None
        try:
            while args.count == 0 or shown < args.count:
                time.sleep(1.0 / args.rate)
                with lock:
                    state = latest.get("state")
                    new_events, events[:] = list(events), []
                for e in new_events:
                    if args.json:
                        _print_json({"event": e})
                    else:
                        print(f"event: {e.get('old_mode')} -> {e.get('new_mode')}: {e.get('reason')}")
                if state is None or state.get("cycle") == last_cycle:
                    if time.monotonic() - last_seen > args.timeout:
                        raise CliError(
                            f"no state from rig {args.rig!r} at {args.connect} for {args.timeout:g} s"
                            " (daemon not running, wrong --rig, or not authorised to read)"
                        )
                    continue
                last_seen, last_cycle = time.monotonic(), state.get("cycle")
                if args.json:
                    _print_json({"state": state})
                else:
                    if tty:
                        print("\x1b[H\x1b[2J", end="")
                    print(format_state(state), flush=True)
                shown += 1
        finally:
            for s in subs:
                s.undeclare()
    return 0

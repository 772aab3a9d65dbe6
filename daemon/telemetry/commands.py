"""Command payloads on the wire: pure parsing into :data:`daemon.runtime.snapshot.Command`
values and JSON replies. No I/O, so it is fuzzed (tests/telemetry/test_commands.py).

Payloads are UTF-8 JSON objects, SI units:

* ``goal``: ``{"position_m": [x, y, z]}`` plus optional ``"posture_rad": [a, b]`` (the two
  axis angles of :mod:`daemon.kinematics`; ``null`` or absent keeps the posture);
* ``stop``, ``estop``, ``resume``, ``status``: empty, or ``{}``.

Anything else (not JSON, not an object, unknown or missing fields, wrong types, non-finite
numbers or integers too large for a float, an unknown command, more than
:data:`MAX_PAYLOAD_BYTES`) raises :class:`CommandError` whose message says what was expected;
the server turns that into ``{"ok": false, "error": "..."}``. No other exception leaves
:func:`parse_command` for any payload (fuzzed).
"""

from __future__ import annotations

import json
import math
from typing import Any

from daemon.runtime.snapshot import Command, EStop, Resume, SetGoal, Status, Stop, error_reply
from daemon.telemetry.keys import COMMAND_NAMES

MAX_PAYLOAD_BYTES = 4096

_NO_ARGUMENT = {"stop": Stop, "estop": EStop, "resume": Resume, "status": Status}


class CommandError(ValueError):
    """A command that cannot be parsed; the message is the error reply's text."""


def parse_command(name: str, payload: bytes | None) -> Command:
    """The command ``name`` (a key of :data:`~daemon.telemetry.keys.COMMAND_NAMES`) with its
    raw ``payload`` (``None`` or ``b""`` for no payload). Raises :class:`CommandError`."""
    if name not in COMMAND_NAMES:
        raise CommandError(f"unknown command {name!r}: expected one of {', '.join(COMMAND_NAMES)}")
    body = _decode(name, payload)
    if name == "goal":
        return _parse_goal(body)
    if body:
        raise CommandError(f"{name}: takes no fields, got {', '.join(sorted(map(repr, body)))}")
    return _NO_ARGUMENT[name]()


def check_payload_size(name: str, size: int) -> None:
    """Refuse a payload of ``size`` bytes over :data:`MAX_PAYLOAD_BYTES` (the server calls this
    with the received buffer's length, before copying it)."""
    if size > MAX_PAYLOAD_BYTES:
        raise CommandError(f"{name}: payload of {size} bytes, at most {MAX_PAYLOAD_BYTES} accepted")


def _decode(name: str, payload: bytes | None) -> dict[str, Any]:
    if payload is None or len(payload) == 0:
        return {}
    check_payload_size(name, len(payload))
    try:
        text = bytes(payload).decode("utf-8")
    except UnicodeDecodeError as err:
        raise CommandError(f"{name}: payload is not UTF-8 (byte {err.start})") from err
    if not text.strip():
        return {}
    try:
        body = json.loads(text, parse_constant=_reject_constant)
    except CommandError:
        raise
    except (json.JSONDecodeError, RecursionError) as err:
        raise CommandError(f"{name}: payload is not JSON ({err})") from err
    except ValueError as err:  # e.g. an integer over Python's int-string conversion limit
        raise CommandError(f"{name}: payload not accepted ({err})") from err
    if not isinstance(body, dict):
        raise CommandError(f"{name}: expected a JSON object, got {type(body).__name__}")
    return body


def _reject_constant(token: str) -> Any:
    raise CommandError(f"payload: {token} is not a finite number")


def _numbers(value: Any, n: int, where: str) -> tuple[float, ...]:
    if not isinstance(value, list) or len(value) != n:
        raise CommandError(f"{where}: expected a list of {n} numbers (SI), got {_short(value)}")
    out = []
    for i, v in enumerate(value):
        if isinstance(v, bool) or not isinstance(v, int | float):
            raise CommandError(f"{where}[{i}]: expected a number, got {_short(v)}")
        try:
            f = float(v)
        except OverflowError:  # an integer beyond any float (a 401-digit one, say)
            raise CommandError(f"{where}[{i}]: expected a finite number, got {_short(v)}") from None
        if not math.isfinite(f):
            raise CommandError(f"{where}[{i}]: expected a finite number, got {_short(v)}")
        out.append(f)
    return tuple(out)


def _parse_goal(body: dict[str, Any]) -> SetGoal:
    unknown = sorted(set(body) - {"position_m", "posture_rad"})
    if unknown:
        raise CommandError(f"goal: unknown field(s) {', '.join(map(repr, unknown))}; "
                           "expected position_m and optional posture_rad")
    if "position_m" not in body:
        raise CommandError("goal: missing position_m, a list of 3 numbers in metres")
    position = _numbers(body["position_m"], 3, "goal.position_m")
    posture_raw = body.get("posture_rad")
    posture = None if posture_raw is None else _numbers(posture_raw, 2, "goal.posture_rad")
    try:
        return SetGoal(position, posture)  # type: ignore[arg-type]
    except ValueError as err:
        raise CommandError(f"goal: {err}") from err


def _short(value: Any) -> str:
    text = json.dumps(value) if not isinstance(value, float) else repr(value)
    return text if len(text) <= 40 else text[:37] + "..."


def encode_reply(reply: dict[str, Any]) -> bytes:
    """A reply dict as compact JSON bytes; a reply that is not JSON-able (a bug in whoever made
    it) becomes an error reply rather than an exception in the server."""
    try:
        return json.dumps(reply, separators=(",", ":"), allow_nan=False).encode()
    except (TypeError, ValueError) as err:
        return json.dumps(error_reply(f"internal: reply not JSON ({err})")).encode()


def decode_reply(data: bytes) -> dict[str, Any]:
    """A reply as received by a client; raises :class:`CommandError` if it is not a reply."""
    try:
        reply = json.loads(data)
    except (json.JSONDecodeError, UnicodeDecodeError) as err:
        raise CommandError(f"reply is not JSON ({err})") from err
    if not isinstance(reply, dict) or not isinstance(reply.get("ok"), bool):
        raise CommandError(f"reply: expected a JSON object with a boolean 'ok', got {_short(reply)}")
    return reply

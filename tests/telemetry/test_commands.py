"""Command payload parsing: valid payloads give the right command, anything else a CommandError
(never another exception), fuzzed with hypothesis."""

from __future__ import annotations

import json
import math

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from daemon.runtime.snapshot import EStop, Resume, SetGoal, Status, Stop
from daemon.telemetry.commands import (
    MAX_PAYLOAD_BYTES,
    CommandError,
    check_payload_size,
    decode_reply,
    encode_reply,
    parse_command,
)
from daemon.telemetry.keys import COMMAND_NAMES, RigKeys
from tests.depth import examples

finite = st.floats(allow_nan=False, allow_infinity=False, width=64)
# Integers of any size a 4 KiB payload can carry: beyond a float's range (1.8e308) too.
# (Drawn by digit count: st.integers with huge bounds almost never leaves the float range.)
huge_ints = st.builds(lambda digits, sign: sign * (10**digits - 1), st.integers(300, 1000),
                      st.sampled_from([1, -1]))
json_values = st.recursive(
    st.none() | st.booleans() | st.integers() | huge_ints | finite | st.text(max_size=8),
    lambda inner: st.lists(inner, max_size=4) | st.dictionaries(st.text(max_size=8), inner, max_size=4),
    max_leaves=12,
)
# Payloads shaped like the commands' own, so the fuzz reaches the field parsers, not only the
# "unknown field" check: the goal's keys with lists of arbitrary values, plus stray keys.
numberish = finite | huge_ints | st.integers() | st.floats() | st.none() | st.booleans() | st.text(max_size=4)
shaped = st.one_of(
    st.fixed_dictionaries(
        {"position_m": st.lists(numberish, min_size=3, max_size=3) | json_values},
        optional={"posture_rad": st.lists(numberish, min_size=2, max_size=2) | json_values,
                  "speed": json_values},
    ),
    st.dictionaries(st.text(max_size=8), json_values, max_size=3),
)


@given(st.lists(finite, min_size=3, max_size=3), st.none() | st.lists(finite, min_size=2, max_size=2))
def test_valid_goal_round_trips(position, posture):
    body = {"position_m": position}
    if posture is not None:
        body["posture_rad"] = posture
    cmd = parse_command("goal", json.dumps(body).encode())
    assert isinstance(cmd, SetGoal)
    assert cmd.position_m == tuple(position)
    assert cmd.posture_rad == (None if posture is None else tuple(posture))


@pytest.mark.parametrize(("name", "kind"), [("stop", Stop), ("estop", EStop), ("resume", Resume),
                                            ("status", Status)])
@pytest.mark.parametrize("payload", [None, b"", b"{}", b"  {} \n"])
def test_commands_without_fields(name, kind, payload):
    assert isinstance(parse_command(name, payload), kind)


@pytest.mark.parametrize(
    ("name", "payload", "message"),
    [
        ("goal", b"", "missing position_m"),
        ("goal", b"[1, 2, 3]", "expected a JSON object"),
        ("goal", b'{"position_m": [1, 2]}', "list of 3 numbers"),
        ("goal", b'{"position_m": [1, 2, "3"]}', r"position_m\[2\]: expected a number"),
        ("goal", b'{"position_m": [1, 2, true]}', r"position_m\[2\]"),
        ("goal", b'{"position_m": [1, 2, NaN]}', "not a finite number"),
        ("goal", b'{"position_m": [1, 2, 1e999]}', "finite"),
        ("goal", b'{"position_m": [0, 0, 0], "speed": 3}', "unknown field"),
        ("goal", b'{"position_m": [0, 0, 0], "posture_rad": [1]}', "posture_rad"),
        ("goal", b"\xff\xfe", "not UTF-8"),
        ("goal", b"{", "not JSON"),
        ("stop", b'{"now": true}', "takes no fields"),
        ("launch", b"", "unknown command 'launch'"),
        ("status", b"[" * 3000 + b"]" * 3000, "at most"),
        ("status", b"[" * 2000 + b"]" * 2000, "JSON"),
    ],
)
def test_bad_payloads_are_refused_with_a_reason(name, payload, message):
    with pytest.raises(CommandError, match=message):
        parse_command(name, payload)


@settings(max_examples=examples(300))
@given(st.sampled_from(COMMAND_NAMES + ("", "nope", "goal/x")), st.binary(max_size=64))
def test_fuzz_bytes_never_crash(name, payload):
    try:
        cmd = parse_command(name, payload)
    except CommandError as err:
        assert str(err)
    else:
        assert isinstance(cmd, SetGoal | Stop | EStop | Resume | Status)


@settings(max_examples=examples(300))
@given(st.sampled_from(COMMAND_NAMES), json_values)
def test_fuzz_json_never_crash(name, value):
    payload = json.dumps(value).encode()
    try:
        cmd = parse_command(name, payload)
    except CommandError:
        return
    if name == "goal":
        assert isinstance(cmd, SetGoal) and all(math.isfinite(v) for v in cmd.position_m)
    else:
        assert value in ({}, None) or value == {}


@pytest.mark.parametrize("digits", [309, 401, 4000])
def test_an_integer_too_large_for_a_float_is_a_command_error(digits):
    # Issue 19 section 5: a 401-digit integer escaped as OverflowError (an "internal" reply).
    payload = ('{"position_m": [0, ' + "9" * digits + ", 0]}").encode()
    with pytest.raises(CommandError, match=r"goal.position_m\[1\]: expected a finite number"):
        parse_command("goal", payload)
    posture = ('{"position_m": [0, 0, 0], "posture_rad": [0, -' + "9" * digits + "]}").encode()
    with pytest.raises(CommandError, match=r"goal.posture_rad\[1\]"):
        parse_command("goal", posture)


def _command_or_command_error(name: str, payload: bytes) -> None:
    """The parser's contract: a command, or a CommandError with a message; nothing else."""
    try:
        cmd = parse_command(name, payload)
    except CommandError as err:
        assert str(err)
    else:
        assert isinstance(cmd, SetGoal | Stop | EStop | Resume | Status)


@settings(max_examples=examples(500))
@given(st.sampled_from(COMMAND_NAMES), shaped)
def test_fuzz_command_shaped_json_gives_a_command_or_command_error(name, body):
    _command_or_command_error(name, json.dumps(body).encode())


@settings(max_examples=examples(300))
@given(st.sampled_from(COMMAND_NAMES), json_values, st.sampled_from([b"", b" ", b"\n", b"\x00", b"}"]))
def test_fuzz_json_with_trailing_bytes_gives_a_command_or_command_error(name, value, tail):
    _command_or_command_error(name, json.dumps(value).encode() + tail)


@settings(max_examples=examples(300))
@given(st.sampled_from(COMMAND_NAMES), st.binary(min_size=1, max_size=MAX_PAYLOAD_BYTES + 8))
def test_fuzz_any_bytes_up_to_the_limit_gives_a_command_or_command_error(name, payload):
    _command_or_command_error(name, payload)


def test_size_is_checked_from_the_length_alone():
    check_payload_size("goal", MAX_PAYLOAD_BYTES)
    with pytest.raises(CommandError, match="goal: payload of 50000000 bytes, at most 4096 accepted"):
        check_payload_size("goal", 50_000_000)


def test_payload_limit_constant_is_enforced_exactly():
    body = b'{"position_m": [0, 0, 0]}'
    padded = body + b" " * (MAX_PAYLOAD_BYTES - len(body))
    assert isinstance(parse_command("goal", padded), SetGoal)
    with pytest.raises(CommandError, match="at most"):
        parse_command("goal", padded + b" ")


def test_replies_round_trip_and_unjsonable_reply_becomes_error():
    assert decode_reply(encode_reply({"ok": True, "mode": "idle"})) == {"ok": True, "mode": "idle"}
    bad = decode_reply(encode_reply({"ok": True, "x": float("nan")}))
    assert bad["ok"] is False and "not JSON" in bad["error"]
    with pytest.raises(CommandError, match="boolean 'ok'"):
        decode_reply(b'{"fine": 1}')


def test_keys():
    keys = RigKeys("sim")
    assert keys.state == "microrig/sim/state"
    assert keys.command("estop") == "microrig/sim/cmd/estop"
    assert keys.image("cam0") == "microrig/sim/image/cam0"
    for bad in ("", "a/b", "x*", "**", "a b"):
        with pytest.raises(ValueError, match="rig name"):
            RigKeys(bad)
    with pytest.raises(ValueError, match="expected one of"):
        keys.command("launch")

"""Reply parsers of the serial drivers: any bytes give a value or a typed error naming the
device, the command and the bytes; never another exception, never a hang. Plus round trips
against what the emulators send."""

from __future__ import annotations

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from drivers import micos_corvus, sigma_shot, suruga_ds102
from drivers.errors import DeviceError, ProtocolError, WrongDeviceError
from sim_backends.emulators.shot import ShotEmulator
from sim_backends.motion import AxisDynamics, SimAxis
from tests.depth import examples

# Bytes that look like replies: digits, signs, separators, the protocols' letters, and noise.
near_ascii = st.binary(max_size=80) | st.text(
    alphabet="0123456789+-., KXLMWBRVOGN?SURGA\r\n\t\x00\xff", max_size=60
).map(lambda s: s.encode("latin-1"))

# No per-example deadline (CI is a loaded 2-core box); pytest-timeout still catches a hang.
fuzz = settings(max_examples=examples(300), deadline=None)


def _check(exc: DeviceError, device: str, command: str | None = None) -> None:
    text = str(exc)
    assert text.startswith(device)
    if command is not None:
        assert command in text


@fuzz
@given(near_ascii)
def test_ds102_int_parser_total(raw: bytes):
    try:
        value = suruga_ds102.parse_int("AXI1:POS?", raw, "dev")
    except ProtocolError as exc:
        _check(exc, "dev", "AXI1:POS?")
    else:
        assert isinstance(value, int)


@fuzz
@given(near_ascii)
def test_ds102_status_and_identity_total(raw: bytes):
    try:
        bits = suruga_ds102.parse_status_word("AXI2:SB1?", raw, "dev")
        assert 0 <= bits <= 255
        suruga_ds102.decode_limit(bits, "AXI2:SB2?", "dev")
    except DeviceError as exc:
        _check(exc, "dev", "AXI2:SB")
    try:
        assert suruga_ds102.parse_identity(raw, "dev").startswith("SURUGA,DS1")
    except (WrongDeviceError, ProtocolError) as exc:
        _check(exc, "dev", "*IDN?")


@fuzz
@given(near_ascii, st.sampled_from([2, 4]))
def test_shot_parsers_total(raw: bytes, axis_count: int):
    try:
        status = sigma_shot.parse_status(raw, axis_count, "dev")
        assert len(status.positions) == len(status.limits) == axis_count
    except ProtocolError as exc:
        _check(exc, "dev", "Q:")
    for parser, command in ((sigma_shot.parse_busy, "!:"), (sigma_shot.parse_version, "?:V")):
        try:
            parser(raw, "dev")
        except (ProtocolError, WrongDeviceError) as exc:
            _check(exc, "dev", command)
    try:
        sigma_shot.parse_ack("M:1+P10", raw, "dev")
        assert raw == b"OK"
    except ProtocolError as exc:
        _check(exc, "dev", "M:1+P10")


@fuzz
@given(near_ascii, st.integers(1, 3))
def test_corvus_parsers_total(raw: bytes, count: int):
    try:
        values = micos_corvus.parse_floats("pos", raw, count, "dev")
        assert len(values) == count
    except ProtocolError as exc:
        _check(exc, "dev", "pos")
    try:
        assert isinstance(micos_corvus.parse_int("st", raw, "dev"), int)
    except ProtocolError as exc:
        _check(exc, "dev", "st")
    try:
        micos_corvus.parse_identity(raw, "dev")
    except WrongDeviceError as exc:
        _check(exc, "dev", "identify")


@settings(deadline=None)
@given(st.integers(-999_999_999, 999_999_999), st.integers(-999_999_999, 999_999_999))
def test_shot_status_round_trip(p1: int, p2: int):
    dyn = AxisDynamics(max_velocity=1.0, max_acceleration=1.0, step=1.0, hard_min=-1e9, hard_max=1e9)
    frozen = {ch: SimAxis(str(ch), dyn, p, clock=lambda: 0.0) for ch, p in ((1, p1), (2, p2))}
    emu = ShotEmulator(frozen)
    line = emu.status_line().encode()
    assert len(line) == 27 and line[24:25] == b"K" and line[26:27] == b"R"  # offsets of SK_SHOT
    status = sigma_shot.parse_status(line, 2)
    assert status.positions == (p1, p2) and not status.busy and status.limits == (False, False)


@pytest.mark.parametrize(
    ("raw", "limits"),
    [
        (b"+      100,-      200,K,L,B", (True, False)),
        (b"+      100,-      200,K,M,B", (False, True)),
        (b"+      100,-      200,K,W,R", (True, True)),
    ],
)
def test_shot_limit_codes(raw: bytes, limits):
    status = sigma_shot.parse_status(raw, 2)
    assert status.limits == limits and status.positions == (100, -200)


def test_shot_four_axis_hex_mask():
    raw = b",".join([b"+        1"] * 4) + b",K,A,R"
    assert sigma_shot.parse_status(raw, 4).limits == (False, True, False, True)


def test_ds102_quirks():
    assert suruga_ds102.parse_int("POS?", b"-1200") == -1200
    with pytest.raises(ProtocolError, match="replied '\\?'"):
        suruga_ds102.parse_int("LIMIT?", b"?")
    with pytest.raises(ProtocolError, match="b'12a'"):
        suruga_ds102.parse_int("POS?", b"12a")
    assert suruga_ds102.decode_limit(0x01) == "max" and suruga_ds102.decode_limit(0x08) == "min"
    with pytest.raises(DeviceError, match="stage not connected"):
        suruga_ds102.decode_limit(0x03)


def test_corvus_error_table():
    assert isinstance(micos_corvus.error_for_code(1004), micos_corvus.LimitError)
    err = micos_corvus.error_for_code(2000, "dev")
    assert isinstance(err, ProtocolError) and "unknown command" in str(err)
    assert micos_corvus.error_for_code(0) is None
    assert "undocumented" in str(micos_corvus.error_for_code(4242))

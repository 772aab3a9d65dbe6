"""No wrong dimension is ever accepted (issue 14 section 2): every dimensioned key of the config,
given a value in any unit of another dimension, is refused naming that key; a number without
a unit is refused showing the unit expected. The dimensions here are the test's own table of
(length, time, angle) exponents, not pint's."""

from __future__ import annotations

import copy
import tomllib
from pathlib import Path

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from daemon.config import ConfigError, default_config_path, parse_config
from tests.depth import examples

DEFAULT = tomllib.loads(default_config_path().read_text())
DEFAULT["rig"]["calibration"] = "ground-truth"
DEFAULT["limits"]["stale_after"] = "40 ms"
DEFAULT["bodies"]["a"]["length"] = "3 mm"

L, T, A = (1, 0, 0), (0, 1, 0), (0, 0, 1)
PER_T = (0, -1, 0)
SPEED, ANGULAR_SPEED = (1, -1, 0), (0, -1, 1)
NONE = (0, 0, 0)  # a pure number: no dimensioned key takes one

# Every dimensioned key of the (completed) default -> its dimension.
KEYS: dict[tuple[str, ...], tuple[int, int, int]] = {
    ("loop", "period"): T,
    ("limits", "hard_min_separation"): L,
    ("limits", "max_pose_jump"): L,
    ("limits", "stale_after"): T,
    ("limits", "stage_stale_after"): T,
    ("limits", "auto_resume_after"): T,
    ("control", "margin"): L,
    ("telemetry", "image_rate"): PER_T,
    ("recording", "image_rate"): PER_T,
    ("recording", "flush_interval"): T,
    ("cameras", "i", "exposure"): T,
    ("cameras", "j", "frame_rate"): PER_T,
    ("stages", "upper", "axes", "bx", "step"): L,
    ("stages", "upper", "axes", "by", "soft_min"): L,
    ("stages", "upper", "axes", "bz", "soft_max"): L,
    ("stages", "upper", "axes", "bx", "max_velocity"): SPEED,
    ("stages", "lift", "axes", "az", "max_velocity"): SPEED,
    ("stages", "tilt", "axes", "arx", "step"): A,
    ("stages", "tilt", "axes", "ary", "soft_min"): A,
    ("stages", "yaw", "axes", "arz", "soft_max"): A,
    ("stages", "tilt", "axes", "arx", "max_velocity"): ANGULAR_SPEED,
    ("bodies", "a", "diameter"): L,
    ("bodies", "a", "length"): L,
    ("sim", "pose_noise"): L,
    ("sim", "start", "bx"): L,
}
# The gains: a bare number in 1/s, or a quoted rate; K_pd, K_rd, stuck_gain: bare numbers only.
RATE_GAINS = {("control", "K_pp"): PER_T, ("control", "K_rs"): PER_T}

UNITS: dict[str, tuple[int, int, int]] = {
    "m": L, "mm": L, "um": L, "µm": L, "nm": L, "cm": L, "km": L,
    "s": T, "ms": T, "us": T, "min": T, "h": T,
    "rad": A, "deg": A, "mrad": A, "arcmin": A, "arcsec": A,
    "Hz": PER_T, "kHz": PER_T,
}  # fmt: skip


def with_value(path: tuple[str, ...], value: object) -> dict:
    data = copy.deepcopy(DEFAULT)
    node = data
    for key in path[:-1]:
        node = node[key]
    node[path[-1]] = value
    return data


def refused(data: dict) -> str | None:
    try:
        parse_config(data, "dim.toml", Path("/nonexistent"))
    except ConfigError as err:
        return str(err)
    return None


def test_the_completed_default_loads() -> None:
    assert refused(DEFAULT) is None


def _combine(a: tuple[int, int, int], b: tuple[int, int, int], sign: int) -> tuple[int, int, int]:
    return (a[0] + sign * b[0], a[1] + sign * b[1], a[2] + sign * b[2])


units = st.one_of(
    st.sampled_from(sorted(UNITS)).map(lambda u: (u, UNITS[u])),
    st.tuples(
        st.sampled_from(sorted(UNITS)), st.sampled_from(["/", "*"]), st.sampled_from(sorted(UNITS))
    ).map(lambda t: (f"{t[0]}{t[1]}{t[2]}", _combine(UNITS[t[0]], UNITS[t[2]], -1 if t[1] == "/" else 1))),
    st.sampled_from(sorted(UNITS)).map(lambda u: (f"1/{u}", _combine(NONE, UNITS[u], -1))),
    st.sampled_from(sorted(UNITS)).map(lambda u: (f"{u}^2", _combine(UNITS[u], UNITS[u], 1))),
)
numbers = st.one_of(
    st.floats(-1e6, 1e6, allow_nan=False), st.sampled_from([0.0, 1.0, 0.5, 20.0, 700.0, 1e-3, -6.0])
)
ALL_KEYS = {**KEYS, **RATE_GAINS}


@settings(max_examples=examples(400), deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(st.sampled_from(sorted(ALL_KEYS)), numbers, units)
def test_no_wrong_dimension_is_ever_accepted(path, number, unit) -> None:
    text, dimension = unit
    message = refused(with_value(path, f"{number:g} {text}"))
    if dimension != ALL_KEYS[path]:
        assert message is not None, f"{'.'.join(path)} = '{number:g} {text}' accepted"
        assert f": {'.'.join(path)}: " in message, message


@pytest.mark.parametrize("path", sorted(KEYS), ids=".".join)
def test_a_quoted_number_without_unit_is_refused_showing_the_unit(path) -> None:
    value = DEFAULT
    for key in path:
        value = value[key]
    number = value.split()[0]
    message = refused(with_value(path, number))
    assert message is not None and f": {'.'.join(path)}: '{number}' has no unit" in message, message
    assert "e.g. '" in message  # shows how to write it


@pytest.mark.parametrize("path", sorted(KEYS), ids=".".join)
def test_an_unquoted_number_is_refused_where_the_doc_gives_no_si_meaning(path) -> None:
    message = refused(with_value(path, 0.001))
    assert message is not None and f": {'.'.join(path)}: 0.001 has no unit" in message, message


@pytest.mark.parametrize("path", sorted(RATE_GAINS), ids=".".join)
def test_rate_gains_take_a_bare_number_or_a_rate(path) -> None:
    assert refused(with_value(path, 0.4)) is None
    assert refused(with_value(path, "0.4 1/s")) is None
    assert refused(with_value(path, "24 1/min")) is None
    assert f"{'.'.join(path)}: '0.4 mm' is a length" in (refused(with_value(path, "0.4 mm")) or "")

import math
import re

import pytest

from daemon.units import (
    ANGLE,
    ANGULAR_SPEED,
    FREQUENCY,
    LENGTH,
    RATE,
    SPEED,
    TIME,
    UnitError,
    format_quantity,
    parse_quantity,
    parse_vector,
)


@pytest.mark.parametrize(
    ("text", "kind", "expected"),
    [
        ("985 um", LENGTH, 985e-6),
        ("0.5 mm", LENGTH, 0.5e-3),
        ("-1.5e-3 m", LENGTH, -1.5e-3),
        (2.0, LENGTH, 2.0),
        ("90 deg", ANGLE, math.pi / 2),
        ("20 ms", TIME, 0.02),
        ("7", TIME, 7.0),
    ],
)
def test_parses_to_si(text, kind, expected):
    assert parse_quantity(text, kind) == pytest.approx(expected, rel=1e-15)


@pytest.mark.parametrize("bad", ["985 furlongs", "um", "", "1..2 mm", True, None, "nan m", [1]])
def test_rejects_with_field_name(bad):
    with pytest.raises(UnitError, match="bodies.a.diameter"):
        parse_quantity(bad, LENGTH, "bodies.a.diameter")


def test_angle_unit_refused_for_length():
    with pytest.raises(UnitError, match="x: '3 deg' is an angle, expected a length"):
        parse_quantity("3 deg", LENGTH, "x")


@pytest.mark.parametrize(
    ("text", "kind", "expected"),
    [
        ("2 mm/s", SPEED, 2e-3),
        ("120 um/ms", SPEED, 0.12),
        ("10 deg/s", ANGULAR_SPEED, math.radians(10)),
        ("0.3 1/s", RATE, 0.3),
        ("0.3 /s", RATE, 0.3),
        ("1 min", TIME, 60.0),
        ("1 kHz", FREQUENCY, 1e3),
        ("30 arcmin", ANGLE, math.radians(0.5)),
        ("985 µm", LENGTH, 985e-6),
    ],
)
def test_compound_units_to_si(text, kind, expected):
    assert parse_quantity(text, kind, unit_required=True) == pytest.approx(expected, rel=1e-12)


@pytest.mark.parametrize(
    ("text", "kind", "dimension"),
    [
        ("1 mm", SPEED, "a length"),  # issue 14: was taken as 1 mm/s
        ("1 mm/s", LENGTH, "a speed"),
        ("1 deg/s", SPEED, "an angular speed"),
        ("5 Hz", TIME, "a frequency"),
        ("1 rad", RATE, "an angle"),  # the radian is a dimension of its own, not a pure number
        ("2 m*s", LENGTH, "of dimension"),
    ],
)
def test_wrong_dimension_is_refused_naming_it(text, kind, dimension):
    article = "an" if kind.name[0] in "aeiou" else "a"
    pattern = re.escape(f"k: {text!r} is {dimension}") + f".*expected {article} {kind.name}"
    with pytest.raises(UnitError, match=pattern):
        parse_quantity(text, kind, "k")


@pytest.mark.parametrize("value", ["700", 700, 0.0007, " 6 "])
def test_unit_required_refuses_a_bare_number_showing_the_unit(value):
    with pytest.raises(UnitError, match=r"control.margin: .* has no unit.*e\.g\. '.* um'.*\(m, mm, um, nm\)"):
        parse_quantity(value, LENGTH, "control.margin", unit_required=True)
    assert parse_quantity(value, LENGTH) == pytest.approx(float(value))  # the CLI's habit: SI


@pytest.mark.parametrize("bad", ["1 mm/", "1 mm**", "1 (mm", "1 m/0", "1e400 m", "1 furlong/s", "1 mm; rm"])
def test_malformed_units_are_unit_errors(bad):
    with pytest.raises(UnitError, match="^k: "):
        parse_quantity(bad, SPEED, "k", unit_required=True)


def test_a_bare_si_number_is_shown_in_the_usual_unit():
    with pytest.raises(UnitError, match=r"e\.g\. '700 um' if 0.0007 was in m"):
        parse_quantity(0.0007, LENGTH, "control.margin", unit_required=True)
    with pytest.raises(UnitError, match=r"e\.g\. '1 mm/s' if 0.001 was in m/s"):
        parse_quantity(0.001, SPEED, "max_velocity", unit_required=True)
    with pytest.raises(UnitError, match=r"e\.g\. '1e\+308 um'"):  # no 'inf um'
        parse_quantity(1e308, LENGTH, "x", unit_required=True)
    with pytest.raises(UnitError, match=r"e\.g\. 'inf ms'"):
        parse_quantity(math.inf, TIME, "x", unit_required=True)


def test_format_quantity():
    assert format_quantity(985e-6, LENGTH) == "985 um"
    assert format_quantity(2e-3, SPEED, "mm/s") == "2 mm/s"


def test_vectors():
    assert parse_vector("[-1619, -1569, 1314] um", LENGTH, 3) == pytest.approx((-1619e-6, -1569e-6, 1314e-6))
    assert parse_vector(["1 mm", 2e-3, "3 mm"], LENGTH, 3) == pytest.approx((1e-3, 2e-3, 3e-3))
    with pytest.raises(UnitError, match="expected 3 elements"):
        parse_vector([1, 2], LENGTH, 3, "goal")

import math

import pytest

from daemon.units import ANGLE, LENGTH, TIME, UnitError, parse_quantity, parse_vector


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
    with pytest.raises(UnitError, match="unknown length unit 'deg'"):
        parse_quantity("3 deg", LENGTH, "x")


def test_vectors():
    assert parse_vector("[-1619, -1569, 1314] um", LENGTH, 3) == pytest.approx((-1619e-6, -1569e-6, 1314e-6))
    assert parse_vector(["1 mm", 2e-3, "3 mm"], LENGTH, 3) == pytest.approx((1e-3, 2e-3, 3e-3))
    with pytest.raises(UnitError, match="expected 3 elements"):
        parse_vector([1, 2], LENGTH, 3, "goal")

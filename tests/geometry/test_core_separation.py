"""Core tests of daemon.geometry.separation: certified against the separating-axis bound."""

from __future__ import annotations

import math

import numpy as np
import pytest

from daemon.geometry import CASE_LABELS, Cylinder, separation
from tests.geometry.test_core_oracle import (
    clearance,
    fibonacci_sphere,
    on_surface,
    random_cylinder,
)

DIRECTIONS = fibonacci_sphere(3000)


def assert_certified(a: Cylinder, b: Cylinder, rel_tol: float = 1e-9) -> None:
    """The answer is exact within rel_tol * max(D): points on the bodies, and either the
    separating-axis bound closes the gap, or (overlap) the depth is the minimum of t(n)."""
    s = separation(a, b)
    tol = rel_tol * max(a.diameter, b.diameter)
    assert s.case in CASE_LABELS
    assert on_surface(s.point_a, a, tol), "point_a not on a's surface"
    assert on_surface(s.point_b, b, tol), "point_b not on b's surface"
    assert abs(np.linalg.norm(s.normal) - 1.0) < 1e-12
    if s.penetration == 0.0 and s.distance > 0.0:
        gap = float(np.linalg.norm(s.point_b - s.point_a))
        assert abs(gap - s.distance) <= tol
        lower = -clearance(s.normal, a, b)
        assert lower >= s.distance - tol, f"{s.case}: not optimal, LB {lower} < {s.distance}"
        assert np.allclose(s.vector, s.distance * s.normal, atol=tol)
    else:
        assert s.distance == 0.0
        assert abs(clearance(s.normal, a, b) - s.penetration) <= tol
        sampled = min(clearance(n, a, b) for n in DIRECTIONS)
        assert s.penetration <= sampled + tol, "a shorter translation exists"


def test_random_poses_are_certified() -> None:
    rng = np.random.default_rng(20261213)
    for _ in range(300):
        assert_certified(random_cylinder(rng), random_cylinder(rng))


def test_separated_pair_along_known_gap() -> None:
    a = Cylinder([0.0, 0.0, 0.0], [0.0, 0.0, -1.0], math.inf, 2.0)
    b = Cylinder([0.0, 0.0, 0.5], [0.0, 0.0, 1.0], math.inf, 2.0)
    s = separation(a, b)
    assert s.distance == pytest.approx(0.5, abs=1e-15)
    assert s.penetration == 0.0
    assert np.allclose(s.normal, [0.0, 0.0, 1.0])

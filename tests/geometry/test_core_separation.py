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


def _surface_samples(cyl: Cylinder, n_ang: int = 96, n_ax: int = 48) -> np.ndarray:
    """Points on the rims, faces and shell (semi-infinite bodies cut at 12 D)."""
    length = 12.0 * cyl.diameter if cyl.is_semi_infinite else cyl.length
    u = np.cross(cyl.axis, [1.0, 0.0, 0.0])
    if np.linalg.norm(u) < 1e-6:
        u = np.cross(cyl.axis, [0.0, 1.0, 0.0])
    u /= np.linalg.norm(u)
    v = np.cross(cyl.axis, u)
    ang = np.linspace(0.0, 2.0 * math.pi, n_ang, endpoint=False)
    ring = np.outer(np.cos(ang), u) + np.outer(np.sin(ang), v)
    pts = [cyl.base + cyl.radius * frac * ring for frac in (1.0, 0.66, 0.33)]
    pts += [cyl.base + t * cyl.axis + cyl.radius * ring for t in np.linspace(0, length, n_ax)]
    if not cyl.is_semi_infinite:
        pts += [cyl.base + length * cyl.axis + cyl.radius * frac * ring for frac in (1.0, 0.5)]
    return np.vstack(pts)


def _distance_to_solid(points: np.ndarray, cyl: Cylinder) -> np.ndarray:
    rel = points - cyl.base
    t = rel @ cyl.axis
    w = rel - np.outer(t, cyl.axis)
    rho = np.linalg.norm(w, axis=1)
    tc = np.clip(t, 0.0, cyl.length)
    rc = np.minimum(rho, cyl.radius)
    return np.hypot(t - tc, rho - rc)


def test_brute_force_sampling_agrees_on_random_poses() -> None:
    """Independent of the certificate: dense surface sampling of both bodies bounds the
    distance from above, and comes within its sampling resolution of ours."""
    rng = np.random.default_rng(424242)
    checked = 0
    while checked < 200:
        a, b = random_cylinder(rng), random_cylinder(rng)
        s = separation(a, b)
        upper = min(
            float(np.min(_distance_to_solid(_surface_samples(a), b))),
            float(np.min(_distance_to_solid(_surface_samples(b), a))),
        )
        tol = 1e-9 * max(a.diameter, b.diameter)
        assert s.distance <= upper + tol
        if s.distance == 0.0:
            continue  # overlap: covered by the depth checks
        # Sampling resolution: the arc between rim samples, the axial step of the shell.
        resolution = max(a.diameter, b.diameter) * 0.15
        assert upper - s.distance <= resolution
        checked += 1

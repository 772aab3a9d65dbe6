"""A small numpy oracle for the core tests (independent of the compiled kernel) and tests
that the oracle itself is right.

Certificate used by the tests: for any unit n, ``LB(n) = -(h_a(n) + h_b(-n))`` is a lower bound
on the distance (separating axis), and any pair of points on the two bodies is an upper bound.
A separation whose points lie on the bodies and whose normal gives ``LB = |pb - pa|`` is
therefore exact; an overlap's depth is ``min_n t(n)`` with ``t = h_a(n) + h_b(-n)``.
"""

from __future__ import annotations

import math

import numpy as np

from daemon.geometry import Cylinder


def support(n: np.ndarray, cyl: Cylinder) -> float:
    """``max n.x`` over the solid cylinder (closed form)."""
    nd = float(n @ cyl.axis)
    if cyl.is_semi_infinite and 0.0 < nd < 1e-12:
        nd = 0.0  # rounding only: the optimum of a semi-infinite body sits at n.d = 0
    h = float(n @ cyl.base) + cyl.radius * float(np.linalg.norm(n - (n @ cyl.axis) * cyl.axis))
    if nd > 0.0:
        if cyl.is_semi_infinite:
            return math.inf
        h += cyl.length * nd
    return h


def clearance(n: np.ndarray, a: Cylinder, b: Cylinder) -> float:
    """``t(n) = h_a(n) + h_b(-n)``: translation of b along n that clears a (< 0: a gap)."""
    for cyl, sgn in ((a, 1.0), (b, -1.0)):
        nd = sgn * float(n @ cyl.axis)
        if cyl.is_semi_infinite and 0.0 < nd < 1e-12:
            n = n - (n @ cyl.axis) * cyl.axis
            n = n / np.linalg.norm(n)
    return support(n, a) + support(-n, b)


def distance_to_solid(p: np.ndarray, cyl: Cylinder) -> tuple[float, float, float]:
    """(distance from p to the solid, axial coordinate of p, radial distance of p)."""
    rel = p - cyl.base
    t = float(rel @ cyl.axis)
    w = rel - t * cyl.axis
    rho = float(np.linalg.norm(w))
    tc = min(max(t, 0.0), cyl.length)
    q = cyl.base + tc * cyl.axis + (w * (min(rho, cyl.radius) / rho) if rho > 0 else 0.0)
    return float(np.linalg.norm(p - q)), t, rho


def on_surface(p: np.ndarray, cyl: Cylinder, tol: float) -> bool:
    dist, t, rho = distance_to_solid(p, cyl)
    if dist > tol:
        return False
    on_disk = abs(t) <= tol or (not cyl.is_semi_infinite and abs(t - cyl.length) <= tol)
    return abs(rho - cyl.radius) <= tol or on_disk


def fibonacci_sphere(n: int) -> np.ndarray:
    i = np.arange(n) + 0.5
    polar = np.arccos(1.0 - 2.0 * i / n)
    azim = math.pi * (1.0 + 5.0**0.5) * i
    return np.stack([np.cos(azim) * np.sin(polar), np.sin(azim) * np.sin(polar), np.cos(polar)], axis=1)


def random_cylinder(rng: np.random.Generator, p_semi: float = 0.3) -> Cylinder:
    length = math.inf if rng.random() < p_semi else float(rng.uniform(0.2, 6.0))
    return Cylinder(rng.uniform(-3.0, 3.0, 3), rng.normal(size=3), length, rng.uniform(0.5, 3.0))


def test_support_matches_sampled_surface_points() -> None:
    rng = np.random.default_rng(1)
    for _ in range(20):
        cyl = random_cylinder(rng, p_semi=0.0)
        u = np.cross(cyl.axis, [1.0, 0.0, 0.0])
        u /= np.linalg.norm(u)
        v = np.cross(cyl.axis, u)
        ang = np.linspace(0.0, 2.0 * math.pi, 2000, endpoint=False)
        rim = cyl.radius * (np.outer(np.cos(ang), u) + np.outer(np.sin(ang), v))
        pts = np.vstack([cyl.base + rim, cyl.base + cyl.length * cyl.axis + rim])
        for n in fibonacci_sphere(30):
            best = float(np.max(pts @ n))
            h = support(n, cyl)
            assert best <= h + 1e-12
            assert h - best <= cyl.radius * (1.0 - math.cos(math.pi / 2000)) + 1e-12


def test_support_of_semi_infinite_body_is_infinite_into_the_body() -> None:
    cyl = Cylinder([0.0, 0.0, 0.0], [0.0, 0.0, 1.0], math.inf, 2.0)
    assert support(np.array([0.0, 0.6, 0.8]), cyl) == math.inf
    assert support(np.array([0.0, 0.6, -0.8]), cyl) == 0.6

"""Two semi-infinite shells on (nearly) one axis: coaxial, touching end to end, side by side,
one inside the other's extension; axes parallel, a few ulps apart, or nearly parallel.

Regression for the thin-lune penetration (``_kernel._thin_lune``): axes parallel to rounding
(``|d_a x (d_b - d_a)|`` ~ 1e-16) were taken as a lune whose vertex is a rounding direction,
and the rounding sign of n . (d_b - d_a) rejected the sideways push, leaving the vertex: up to
r_a + r_b - |offset| too deep (0.23 D on a pose touching side by side).
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings

from daemon.geometry import separation
from tests.depth import examples
from tests.geometry.ref_checks import check_separation, cylinder
from tests.geometry.ref_poses import SCALE, Pose, perpendicular_unit, random_unit, unit
from tests.geometry.ref_strategies import CI, SEEDS

INF = math.inf
D = np.array([0.3, -0.5, 0.8]) / math.sqrt(0.98)  # a rotated common axis (not a coordinate one)
U = unit(np.cross(D, [1.0, 0.0, 0.0]))
V = np.cross(D, U)
C0 = np.array([1.7e-3, -0.85e-3, 0.51e-3])  # a's base, metres


def _ulp_turn(d: np.ndarray, k: int) -> np.ndarray:
    """d with component k moved by one ulp (still unit to 4 eps, so kept bit for bit)."""
    out = d.copy()
    out[k] = np.nextafter(out[k], INF)
    return out


AXES = {"parallel": D, "1 ulp (x)": _ulp_turn(D, 0), "1 ulp (z)": _ulp_turn(D, 2)}
LATERAL = {  # centre offset across the axis, in units of (r_a + r_b)
    "coaxial": 0.0,
    "1e-12 D": 1e-12,
    "1e-9 D": 1e-9,
    "1e-6 D": 1e-6,
    "half": 0.5,
    "touching": 1.0,
    "apart 1e-9": 1.0 + 1e-9,
}


def _cases() -> list[tuple[str, Pose, Pose]]:
    out = []
    for axis_name, db in AXES.items():
        for sgn in (1.0, -1.0):
            for db_mm in (1.0, 0.6):
                ra, rb = 0.5e-3, 0.5 * db_mm * SCALE
                for lat_name, lat in LATERAL.items():
                    for side_name, side in (("u", U), ("v", V)):
                        for axial in (-1.0, 0.0, 1.0):  # b's base along d, in D_a
                            base_b = C0 + lat * (ra + rb) * side + axial * 1e-3 * D
                            a = Pose(C0, D, INF, 2 * ra)
                            b = Pose(base_b, sgn * db, INF, 2 * rb)
                            name = f"{axis_name} {'same' if sgn > 0 else 'opposite'} D_b={db_mm} mm "
                            name += f"{lat_name} along {side_name}, axial {axial:+.0f} D"
                            out.append((name, a, b))
    return out


CASES = {name: (a, b) for name, a, b in _cases()}


def test_ulp_axes_are_parallel_to_rounding_but_not_equal() -> None:
    """The '1 ulp' poses really reach the kernel as two distinct, rounding-parallel axes."""
    a = cylinder(Pose(C0, D, INF, 1e-3))
    for name in ("1 ulp (x)", "1 ulp (z)"):
        b = cylinder(Pose(C0, AXES[name], INF, 1e-3))
        cr = np.linalg.norm(np.cross(a.axis, b.axis - a.axis))
        assert 0.0 < cr < 1e-14, (name, cr)


@pytest.mark.parametrize("name", list(CASES))
def test_hand_built_coaxial_shells(name: str) -> None:
    a, b = CASES[name]
    check_separation(a, b, separation(cylinder(a), cylinder(b)))


def test_side_by_side_ulp_axes_are_pushed_sideways() -> None:
    """Closed form: shells on axes parallel to rounding, centres 0.5 D apart across the axis,
    leave sideways by r_a + r_b - 0.5 D (not along the rounding 'vertex', r_a + r_b)."""
    for name in ("1 ulp (x)", "1 ulp (z)"):
        for side in (U, V):
            a = Pose(C0, D, INF, 1e-3)
            b = Pose(C0 + 0.5e-3 * side, AXES[name], INF, 1e-3)
            sep = separation(cylinder(a), cylinder(b))
            assert abs(sep.penetration - 0.5e-3) <= 1e-12, (name, sep)
            check_separation(a, b, sep)


# Angles between the axes: 0, rounding (renormalised axes), around the parallel cut (1e-14 rad),
# and nearly parallel (geometry findings F12, F13: docs/explanation/geometry-findings.md).
ANGLES = (0.0, 1e-16, 3e-16, 1e-14, 3e-14, 1e-13, 1e-12, 1e-11, 1e-10, 1e-9, 1e-8, 1e-7)


def near_coaxial_pair(rng: np.random.Generator) -> tuple[Pose, Pose]:
    """Two semi-infinite shells on nearly one line: parallel or antiparallel axes within ANGLES,
    lateral offsets from 0 to beyond touching, any axial offset (overlapping, touching, apart)."""
    d = random_unit(rng)
    da_mm = float(rng.uniform(0.6, 1.4))
    db_mm = da_mm if rng.random() < 0.4 else float(rng.uniform(0.6, 1.4))
    ra, rb = 0.5 * da_mm * SCALE, 0.5 * db_mm * SCALE
    turn = perpendicular_unit(rng, d)
    db = d + float(rng.choice(ANGLES)) * turn
    if rng.random() < 0.5:
        db = db / np.linalg.norm(db)  # renormalised: a few ulps off d even at angle 0
    sgn = 1.0 if rng.random() < 0.7 else -1.0
    lat = float(rng.choice([0.0, 1e-12, 1e-9, 1e-6, rng.uniform(0.0, 1.0), 1.0, 1.0 - 1e-12, 1.0 + 1e-9]))
    lat *= float(rng.uniform(1.0, 1.3)) if rng.random() < 0.15 else 1.0
    axial = float(rng.choice([0.0, 1e-12, -1e-12, rng.uniform(-3.0, 3.0)])) * 2 * ra
    base_a = rng.uniform(-3.0, 3.0, 3) * SCALE
    base_b = base_a + lat * (ra + rb) * perpendicular_unit(rng, d) + axial * d
    return Pose(base_a, d, INF, 2 * ra), Pose(base_b, sgn * db, INF, 2 * rb)


NEAR_COAXIAL = SEEDS.map(lambda seed: near_coaxial_pair(np.random.default_rng(seed)))


@settings(CI, max_examples=examples(150))
@given(NEAR_COAXIAL)
def test_near_coaxial_shells_match_the_reference(pair: tuple[Pose, Pose]) -> None:
    a, b = pair
    check_separation(a, b, separation(cylinder(a), cylinder(b)))


def test_near_coaxial_strategy_draws_every_kind() -> None:
    """The strategy covers both directions, overlap and separation (it cannot go vacuous)."""
    kinds = set()
    for seed in range(60):
        a, b = near_coaxial_pair(np.random.default_rng(seed))
        sep = separation(cylinder(a), cylinder(b))
        kinds.add((float(a.axis @ b.axis) > 0, sep.penetration > 0))
    assert kinds == {(True, True), (True, False), (False, True), (False, False)}, kinds

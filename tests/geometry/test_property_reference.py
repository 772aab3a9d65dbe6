"""Validation of the independent reference itself (tests/geometry/reference.py).

Nothing here calls daemon.geometry: the reference must stand on its own before it judges the
implementation.
"""

from __future__ import annotations

import math

import numpy as np
from hypothesis import given
from hypothesis import strategies as st

from tests.depth import every
from tests.geometry.ref_poses import (
    CONTACT_KINDS,
    DEGENERATE_FAMILIES,
    HARD_FAMILIES,
    Pose,
    degenerate_pair,
    hard_pair,
    overlapping_pair,
    random_pair,
    touching_pair,
)
from tests.geometry.ref_strategies import CI, FINITENESS, FINITENESS_VALUES, SEEDS, pair_examples, pairs
from tests.geometry.reference import (
    Solid,
    coordinate_scale,
    fibonacci_sphere,
    minimise_mtd_function,
    mtd_function,
    point_distance,
    primal,
    project,
    reference,
    solid,
    surface_distance,
)

FIB = fibonacci_sphere(100_000)


def _scale(a: Pose, b: Pose) -> float:
    return max(a.diameter, b.diameter)


def _moved(b: Pose, shift: np.ndarray) -> Pose:
    return Pose(np.asarray(b.base) + shift, b.axis, b.length, b.diameter)


def test_projection_and_surface_distance_closed_form() -> None:
    s = Solid(np.zeros(3), np.array([0.0, 0.0, 1.0]), 2.0, 0.5)
    pts = np.array([[0.0, 0.0, 1.0], [1.5, 0.0, 1.0], [0.0, 0.0, -1.0], [0.0, 3.0, 5.0], [0.25, 0, 1.9]])
    np.testing.assert_allclose(project(s, pts)[0], pts[0])
    np.testing.assert_allclose(point_distance(s, pts), [0.0, 1.0, 1.0, math.hypot(2.5, 3.0), 0.0])
    expected = [0.5, 1.0, 1.0, math.hypot(2.5, 3.0), 0.1]
    np.testing.assert_allclose(surface_distance(s, pts), expected, atol=1e-15)
    semi = Solid(np.zeros(3), np.array([0.0, 0.0, 1.0]), math.inf, 0.5)
    assert point_distance(semi, np.array([[0.0, 2.0, 1e9]]))[0] == 1.5


GAPS = (0.0, 1e-9, 1e-7, 1e-4, 1e-2, 1.0, 1e2, 1e4)  # x D
SEMI_INFINITE = ((False, False), (False, True), (True, False))  # at least one body semi-infinite


@CI
@given(pairs(random_pair))
@every(pair=pair_examples(random_pair))
def test_separated_pairs_have_a_primal_dual_gap_below_1e_12_d(pair: tuple[Pose, Pose]) -> None:
    a, b = pair
    ref = reference(a, b)
    if ref.signed_distance > 0:
        assert ref.certified
        assert abs(ref.gap) <= 1e-12 * _scale(a, b) + 1e-15 * ref.distance


@CI
@given(
    SEEDS,
    FINITENESS,
    st.sampled_from(CONTACT_KINDS),
    st.sampled_from(GAPS),
)
@every(seed=0, fin=FINITENESS_VALUES, kind=CONTACT_KINDS, rel=GAPS)
def test_distance_known_by_construction(seed: int, fin: tuple[bool, bool], kind: str, rel: float) -> None:
    rng = np.random.default_rng(seed)
    a, b = touching_pair(rng, 0.0, *fin, kind)  # scale of the pose first, then the gap
    delta = rel * _scale(a, b)
    a, b = touching_pair(np.random.default_rng(seed), delta, *fin, kind)
    ref = reference(a, b)
    D = _scale(a, b)
    assert abs(ref.signed_distance - delta) <= 1e-12 * D + 1e-15 * delta
    if delta > 0:
        assert ref.certified


@CI
@given(pairs(random_pair))
@every(pair=pair_examples(random_pair))
def test_independent_dual_solver_agrees_with_primal(pair: tuple[Pose, Pose]) -> None:
    """The global sphere search (no primal points given) reproduces the primal distance."""
    a, b = pair
    A, B = solid(a), solid(b)
    pr = primal(A, B)
    fmin, _ = minimise_mtd_function(A, B)
    if not pr.contact and pr.value > 0:
        assert abs(pr.value + fmin) <= 1e-12 * _scale(a, b)
    else:
        assert fmin >= -1e-15 * _scale(a, b)


@CI
@given(pairs(overlapping_pair))
@every(pair=pair_examples(overlapping_pair))
def test_penetration_depth_is_the_minimum_translation(pair: tuple[Pose, Pose]) -> None:
    a, b = pair
    D = _scale(a, b)
    ref = reference(a, b)
    if ref.penetration <= 1e-9 * D:
        return
    assert ref.certified and ref.witness is not None
    assert point_distance(solid(a), ref.witness)[0] <= 1e-15 * D
    assert point_distance(solid(b), ref.witness)[0] <= 1e-15 * D
    # No sampled direction translates less (global minimality up to the sampling) ...
    A, B = solid(a), solid(b)
    o = A.base.copy()
    A = Solid(A.base - o, A.axis, A.length, A.radius)
    B = Solid(B.base - o, B.axis, B.length, B.radius)
    assert ref.penetration <= float(np.min(mtd_function(A, B, FIB))) + 1e-15 * D
    # ... and the translation along the normal is tight: a bit more separates, a bit less does not.
    n = np.asarray(ref.normal)
    out = reference(a, _moved(b, ref.penetration * (1 + 1e-9) * n))
    assert 0.0 <= out.signed_distance <= 2e-9 * ref.penetration + 1e-14 * D
    still = reference(a, _moved(b, ref.penetration * (1 - 1e-6) * n))
    assert still.signed_distance < 0


@CI
@given(pairs(random_pair, finiteness=st.sampled_from(SEMI_INFINITE)))
@every(pair=pair_examples(random_pair, finiteness=SEMI_INFINITE))
def test_semi_infinite_equals_a_long_finite_stand_in(pair: tuple[Pose, Pose]) -> None:
    """The analytic semi-infinite support agrees with a cylinder 1e4 D long: for these poses
    (within a few D of each other) the far end is never the closest feature."""
    a, b = pair
    D = _scale(a, b)
    long_a = Pose(a.base, a.axis, 1e4 * D if math.isinf(a.length) else a.length, a.diameter)
    long_b = Pose(b.base, b.axis, 1e4 * D if math.isinf(b.length) else b.length, b.diameter)
    semi, fin = reference(a, b), reference(long_a, long_b)
    assert abs(semi.signed_distance - fin.signed_distance) <= 1e-11 * D


@CI
@given(SEEDS, FINITENESS, st.sampled_from(DEGENERATE_FAMILIES))
@every(seed=0, fin=FINITENESS_VALUES, family=DEGENERATE_FAMILIES)
def test_degenerate_families_are_certified(seed: int, fin: tuple[bool, bool], family: str) -> None:
    """Parallel, coaxial, perpendicular, coplanar faces: every separated answer has its
    certificate, every overlap its witness; touching poses come out at 0 within 1e-12 D."""
    a, b = degenerate_pair(np.random.default_rng(seed), family, *fin)
    ref = reference(a, b)
    D = _scale(a, b)
    if abs(ref.signed_distance) > 1e-12 * D:
        assert ref.certified, (family, ref)
    if family == "touching":
        assert abs(ref.signed_distance) <= 1e-12 * D


@CI
@given(SEEDS, FINITENESS, st.sampled_from(HARD_FAMILIES))
@every(seed=0, fin=FINITENESS_VALUES, family=HARD_FAMILIES)
def test_hard_families_are_certified(seed: int, fin: tuple[bool, bool], family: str) -> None:
    """Near-parallel axes (1e-9 .. 1e-1 rad), thin disks against rods, tilted facing caps."""
    a, b = hard_pair(np.random.default_rng(seed), family, *fin)
    ref = reference(a, b)
    D = _scale(a, b)
    if abs(ref.signed_distance) > 1e-12 * D:
        assert ref.certified, (family, ref)
    if ref.signed_distance > 0:
        rounding = 1e-15 * coordinate_scale(ref.point_a - a.base, ref.point_b - a.base, b.base - a.base)
        assert abs(ref.gap) <= 1e-12 * D + 1e-15 * ref.distance + rounding


@CI
@given(SEEDS, FINITENESS)
@every(seed=0, fin=FINITENESS_VALUES)
def test_penetration_no_worse_than_the_common_perpendicular_push(seed: int, fin: tuple[bool, bool]) -> None:
    """With nearly parallel axes the feasible directions of two semi-infinite bodies form a lune
    a few 1e-4 rad wide that no sphere sampling resolves; the push along +-(d_a x d_b) is
    closed form (both supports are generator lines: F = n.(C0_a - C0_b) + r_a + r_b) and bounds
    the depth from above."""
    a, b = hard_pair(np.random.default_rng(seed), "near-parallel", *fin)
    ref = reference(a, b)
    if ref.penetration == 0.0:
        return
    da, db = np.asarray(a.axis), np.asarray(b.axis)
    c = np.cross(da, db - da if da @ db > 0 else db + da)  # = d_a x d_b, accurately
    if np.linalg.norm(c) == 0.0:
        return
    c /= np.linalg.norm(c)
    w = np.asarray(a.base) - np.asarray(b.base)
    push = min(float(n @ w) for n in (c, -c)) + 0.5 * (a.diameter + b.diameter)
    assert ref.penetration <= push + 1e-12 * _scale(a, b)  # the reference's noise floor

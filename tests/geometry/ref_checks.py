"""The contract checks of one ``separation`` answer against the independent reference.

Tolerance: ``TOL_REL * max(D_a, D_b)`` (1e-9 D), as issue 2 asks. Never loosened to make an
answer pass: a failing pose is a finding (add it to tests/geometry/test_findings.py and
docs/explanation/geometry-findings.md).
"""

from __future__ import annotations

import math

import numpy as np

from daemon.geometry import Cylinder, Separation
from tests.geometry.ref_poses import Pose
from tests.geometry.reference import Reference, coordinate_scale, reference, solid, surface_distance

TOL_REL = 1e-9
REF_FLOOR_REL = 1e-12  # the reference's own noise floor (validated in test_property_reference)


def cylinder(p: Pose) -> Cylinder:
    return Cylinder(p.base, p.axis, p.length, p.diameter)


def scale(a: Pose, b: Pose) -> float:
    return max(a.diameter, b.diameter)


def check_separation(a: Pose, b: Pose, sep: Separation, ref: Reference | None = None) -> Reference:
    """Assert every clause of the geometry contract for the pair (a, b); returns the reference."""
    # The reference reads the Cylinder objects, i.e. the very (normalised) floats the
    # implementation gets.
    ref = reference(cylinder(a), cylinder(b)) if ref is None else ref
    D = scale(a, b)
    tol = TOL_REL * D
    # Points (not the distance) also get the rounding of their coordinates: near-parallel
    # semi-infinite axes can meet 1e5 m out, where one ulp is ~1e-11 m (> 1e-9 D); the distance
    # itself is well conditioned there (cross-product form) and keeps 1e-9 D.
    where_pts = (np.asarray(ref.point_a), np.asarray(ref.point_b), np.asarray(a.base), np.asarray(b.base))
    tol_pts = tol + 16 * np.finfo(float).eps * coordinate_scale(*where_pts)
    where = f"a={a!r} b={b!r} got={sep!r} ref_sd={ref.signed_distance!r}"
    # An uncertified reference cannot judge: that would be a reference problem, not a finding.
    assert ref.certified or abs(ref.signed_distance) <= REF_FLOOR_REL * D, f"reference uncertified: {where}"
    pa, pb, n = np.asarray(sep.point_a), np.asarray(sep.point_b), np.asarray(sep.normal)
    assert all(np.all(np.isfinite(v)) for v in (pa, pb, n)), where
    assert math.isfinite(sep.distance) and math.isfinite(sep.penetration), where
    assert sep.distance >= 0.0 and sep.penetration >= 0.0, where
    err = sep.distance - ref.distance
    assert abs(err) <= tol, f"distance off by {err:.3e}: {where}"
    assert abs(sep.penetration - ref.penetration) <= tol, (
        f"penetration off by {sep.penetration - ref.penetration:.3e}: {where}"
    )
    off_a, off_b = surface_distance(solid(a), pa)[0], surface_distance(solid(b), pb)[0]
    assert off_a <= tol_pts, f"point_a {off_a:.3e} off a's surface: {where}"
    assert off_b <= tol_pts, f"point_b {off_b:.3e} off b's surface: {where}"
    np.testing.assert_array_equal(sep.vector, pb - pa)
    assert abs(np.linalg.norm(n) - 1.0) <= 1e-12, f"normal not unit: {where}"
    if ref.distance > tol:
        v = pb - pa
        assert abs(np.linalg.norm(v) - sep.distance) <= tol_pts, f"|vector| != distance: {where}"
        # normal == vector/distance: within 1e-9 rad, or within tol as a vector (the direction of
        # a 1e-9 D vector is only known to ~1 rad from points good to 1e-9 D)
        angle_ok = np.linalg.norm(n - v / np.linalg.norm(v)) <= 1e-9
        vector_ok = np.linalg.norm(sep.distance * n - v) <= tol_pts
        assert angle_ok or vector_ok, f"normal != vector/distance: {where}"
        assert sep.penetration == 0.0, where
    if ref.penetration > tol:
        assert sep.distance <= tol, where
        moved = Pose(np.asarray(b.base) + sep.penetration * (1 + 1e-9) * n, b.axis, b.length, b.diameter)
        out = reference(cylinder(a), cylinder(moved)).signed_distance
        assert out >= -REF_FLOOR_REL * D, f"moving b by penetration*normal leaves {out:.3e} overlap: {where}"
        # the (1 + 1e-9) margin itself separates by 1e-9 penetration
        over = out - 1e-9 * sep.penetration
        assert over <= tol, f"moving b by penetration*normal over-separates by {over:.3e}: {where}"
    return ref

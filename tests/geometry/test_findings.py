"""The geometry findings (docs/explanation/geometry-findings.md) as regression tests: each
finding's claim, checked in closed form where one exists, so that a test fails when its fix
regresses. Poses at full precision are shared with ``test_degenerate.FINDING_POSES``, where
the same poses are also checked clause by clause against the reference.

Closed forms used: the support function ``h(n) = max over the body of n.x`` of a cylinder
(base C0, unit axis d, radius r, length L): ``n.C0 + r sqrt(1 - (n.d)^2) + max(0, L n.d)``,
``+inf`` for a semi-infinite body when ``n.d > 0``; moving b by ``h_a(n) + h_b(-n)`` along n
separates the bodies, so the penetration can be no larger than that at any n, and must be at
least that at its own normal. Tolerance ``1e-9 D`` (``TOL_REL``), as everywhere in the suite.
"""

from __future__ import annotations

import math
from decimal import Decimal, localcontext

import numpy as np
import pytest

from daemon.geometry import Cylinder, Separation, separation, separation_batch
from tests.geometry.ref_checks import TOL_REL, cylinder
from tests.geometry.ref_poses import degenerate_pair
from tests.geometry.reference import reference
from tests.geometry.test_cases import A as PAPER_A
from tests.geometry.test_cases import _b as paper_b
from tests.geometry.test_degenerate import FINDING_POSES

INF = math.inf
X, Y, Z = np.eye(3)
# A semi-infinite body's support is unbounded once n.d > 0; rounding of a unit normal built on
# the lune's vertex leaves |n.d| ~ 1e-17, a wrong normal (F8) had n.d_a = +1e-12.
FEASIBLE = 1e-15


def _support(c: Cylinder, n: np.ndarray) -> float:
    nd = float(n @ c.axis)
    if math.isinf(c.length) and nd > FEASIBLE:
        return INF
    along = 0.0 if math.isinf(c.length) else max(0.0, c.length * nd)
    return float(n @ c.base) + 0.5 * c.diameter * math.sqrt(max(0.0, 1.0 - nd * nd)) + along


def push(a: Cylinder, b: Cylinder, n: np.ndarray) -> float:
    """How far b must move along unit ``n`` to be clear of a: ``h_a(n) + h_b(-n)``."""
    n = np.asarray(n, float) / np.linalg.norm(n)
    return _support(a, n) + _support(b, -n)


def off_surface(c: Cylinder, p: np.ndarray) -> float:
    """Distance of point p from the surface of the solid cylinder c."""
    rel = np.asarray(p, float) - c.base
    t = float(rel @ c.axis)
    rho = float(np.linalg.norm(rel - t * c.axis))
    r = 0.5 * c.diameter
    if t < 0.0 or t > c.length:
        return math.hypot(-t if t < 0.0 else t - c.length, max(rho - r, 0.0))
    return rho - r if rho >= r else min(r - rho, t, c.length - t)


def _tol(a: Cylinder, b: Cylinder) -> float:
    return TOL_REL * max(a.diameter, b.diameter)


def _pose(name: str) -> tuple[Cylinder, Cylinder]:
    a, b = FINDING_POSES[name]
    return cylinder(a), cylinder(b)


def _rotation(seed: int) -> np.ndarray:
    if seed == 0:
        return np.eye(3)
    q, r = np.linalg.qr(np.random.default_rng(seed).normal(size=(3, 3)))
    q = q * np.sign(np.diag(r))
    return q if np.linalg.det(q) > 0 else -q


def _penetration_is_a_real_push(a: Cylinder, b: Cylinder, sep: Separation) -> None:
    """Moving b by the penetration along the normal clears a (within tolerance)."""
    assert math.isfinite(sep.penetration), sep
    assert push(a, b, sep.normal) <= sep.penetration + _tol(a, b), (sep, push(a, b, sep.normal))


# --- F1: parallel semi-infinite overlaps had penetration = inf --------------------------------


@pytest.mark.parametrize("frame", [0, 1, 2])
@pytest.mark.parametrize("tilt", [0.0, 1e-13, 1e-12])
@pytest.mark.parametrize("lateral", [0.1, 0.0])
def test_f1_parallel_semi_infinite_overlap_has_the_finite_sideways_depth(
    frame: int, tilt: float, lateral: float
) -> None:
    # FINDINGS F1: a = ((0,0,0), z, inf, 1), b = ((0.1,0,0.5), z, inf, 1) -> penetration 0.9 along
    # +-x; also coaxial (lateral 0), in any frame, and with axes 1e-13..1e-12 rad apart (tilted
    # toward y, so that the lune's vertex d_a x d_b is the x axis and the answer stays 1 - 0.1).
    R = _rotation(frame)
    a = Cylinder(R @ np.zeros(3), R @ Z, INF, 1.0)
    b = Cylinder(R @ (lateral * X + 0.5 * Z), R @ (Z + tilt * Y), INF, 1.0)
    sep = separation(a, b)
    tol = _tol(a, b)
    assert abs(sep.penetration - (1.0 - lateral)) <= tol, sep
    assert sep.distance == 0.0
    assert abs(float(sep.normal @ a.axis)) <= 1e-9, f"normal not sideways: {sep}"
    _penetration_is_a_real_push(a, b, sep)


# --- F2: penetration depth not minimal on skew semi-infinite overlaps --------------------------

# The reference's normal of each pose (FINDINGS F2, 8 digits): moving b along it by
# h_a(n) + h_b(-n) separates, and that is less than what the faster kernel returned.
F2_REFERENCE_NORMALS = {
    "F2 skew semi-infinite overlap (a)": (-0.88722333, -0.29769631, 0.35243675),
    "F2 skew semi-infinite overlap (b)": (-0.23425365, -0.01586684, 0.97204602),
}


@pytest.mark.parametrize("name", list(F2_REFERENCE_NORMALS))
def test_f2_skew_overlap_depth_is_no_deeper_than_the_references_push(name: str) -> None:
    a, b = _pose(name)
    sep = separation(a, b)
    bound = push(a, b, np.array(F2_REFERENCE_NORMALS[name]))
    assert math.isfinite(bound)
    # The kernel of 842c172 was 3.9e-7 m (F2a) and 4.2e-8 m (F2b) above this bound.
    assert sep.penetration <= bound + _tol(a, b), (sep.penetration, bound)
    _penetration_is_a_real_push(a, b, sep)


# --- F3, F6: ZeroDivisionError on touching and antiparallel pairs ------------------------------

DIVISION_POSES = [
    "F3 antiparallel caps 1e-12 apart",
    "F3 touching rim on disk",
    "F6 antiparallel semi-infinite, 1e-12 apart",
    "F6 antiparallel semi-infinite, 0.22 mm apart",
]


def _antiparallel_gap(a: Cylinder, b: Cylinder) -> float:
    """Distance of two antiparallel semi-infinite bodies (a along +d from C0_a, b along -d from
    C0_b): side by side when b's base is ahead of a's along d (the axis lines' distance less
    both radii), else cap facing cap across the axial gap."""
    d = a.axis
    rel = b.base - a.base
    axial = float(rel @ d)
    sideways = float(np.linalg.norm(rel - axial * d)) - 0.5 * (a.diameter + b.diameter)
    return max(0.0, sideways) if axial >= 0.0 else math.hypot(axial, max(0.0, sideways))


@pytest.mark.parametrize("name", DIVISION_POSES)
def test_f3_f6_touching_and_antiparallel_pairs_give_an_answer(name: str) -> None:
    a, b = _pose(name)
    sep = separation(a, b)  # raised ZeroDivisionError (842c172, edd3e2f)
    assert all(np.all(np.isfinite(v)) for v in (sep.point_a, sep.point_b, sep.normal)), sep
    if name.startswith("F6") or name.startswith("F3 antiparallel"):
        assert np.array_equal(a.axis, -b.axis)
        assert abs(sep.distance - _antiparallel_gap(a, b)) <= _tol(a, b), sep
    else:  # touching by construction
        assert sep.distance <= _tol(a, b) and sep.penetration <= _tol(a, b), sep


def test_f3_f6_the_batch_survives_those_pairs() -> None:
    # One bad pair made separation_batch raise for the whole batch.
    pairs = [_pose(n) for n in DIVISION_POSES]
    cols = [np.array([getattr(p[k], f) for p in pairs]) for k in (0, 1) for f in
            ("base", "axis", "length", "diameter")]
    batch = separation_batch(*cols)
    for i, (a, b) in enumerate(pairs):
        one = separation(a, b)
        assert abs(batch.distance[i] - one.distance) <= _tol(a, b)
        assert abs(batch.penetration[i] - one.penetration) <= _tol(a, b)


# --- F4: an exactly touching rim-rim pose called overlapping by 2.7e-9 D -------------------------


def test_f4_touching_rim_rim_is_not_an_overlap() -> None:
    a, b = _pose("F4 touching rim-rim")
    sep = separation(a, b)
    assert sep.penetration <= _tol(a, b), sep  # was 3.06e-12 m = 2.7e-9 D
    assert sep.distance <= _tol(a, b), sep


# --- F5: "b's disk crosses a's plane, disk to disk" is IV.1 ------------------------------------


def test_f5_disk_to_disk_across_the_plane_is_labelled_iv1() -> None:
    b = paper_b((4, 0, 0.5), 45, 0)  # mm; theta 45 deg: |h| = 0.5 mm < (D_b / 2) sin 45 = 1.77 mm
    sep = separation(cylinder(PAPER_A), cylinder(b))
    assert sep.case == "IV.1", sep  # was IV.2 (6794505)


# --- F7, F11: coaxial same-direction overlap: witness 2e12 m away, then a push along the axis ---


def _coaxial_poses() -> dict[str, tuple[Cylinder, Cylinder]]:
    poses = {"F7": _pose("F7 coaxial semi-infinite, same direction")}
    a, b = degenerate_pair(np.random.default_rng(1), "coaxial", False, False)  # FINDINGS F7, second pose
    poses["F7 second"] = (cylinder(a), cylinder(b))
    return poses


@pytest.mark.parametrize("name", ["F7", "F7 second"])
def test_f7_f11_coaxial_overlap_is_pushed_sideways_with_witnesses_on_the_surfaces(name: str) -> None:
    a, b = _coaxial_poses()[name]
    assert np.array_equal(a.axis, b.axis), "the finding is about same-direction axes"
    rel = b.base - a.base
    lateral = float(np.linalg.norm(rel - (rel @ a.axis) * a.axis))
    expected = 0.5 * (a.diameter + b.diameter) - lateral
    sep = separation(a, b)
    tol = _tol(a, b)
    assert abs(sep.penetration - expected) <= tol, sep  # F11: 9.37e-4 along n.d = +0.985
    assert abs(float(sep.normal @ a.axis)) <= 1e-9, f"pushed along the infinite axis: {sep}"
    # F7: point_a was on a's axis line 2e12 m out, 3.9e-4 m off a's surface.
    assert off_surface(a, sep.point_a) <= tol, sep
    assert off_surface(b, sep.point_b) <= tol, sep
    _penetration_is_a_real_push(a, b, sep)


# --- F8: near-parallel overlaps: depth too small along an infeasible normal --------------------

F8_POSES = [
    "F8 near-parallel (3.7e-7 rad) semi-infinite overlap",
    "F8 near-parallel (2.3e-7 rad) semi-infinite overlap",
]


def _vertex_push(a: Cylinder, b: Cylinder) -> float:
    """The closed-form push of b along +-(d_a x d_b), the lune's vertices; formed as
    d_a x (d_b - d_a), whose difference is exact, so that the vertex is good to rounding (the
    plain cross product of axes 1e-7 rad apart is off by ~1e-9 rad, outside the lune)."""
    c = np.cross(a.axis, b.axis - a.axis)
    c /= np.linalg.norm(c)
    return min(push(a, b, c), push(a, b, -c))


@pytest.mark.parametrize("name", F8_POSES)
def test_f8_near_parallel_overlap_is_the_push_along_the_lune(name: str) -> None:
    a, b = _pose(name)
    assert float(a.axis @ b.axis) > 0.0 and np.linalg.norm(np.cross(a.axis, b.axis)) < 1e-6
    sep = separation(a, b)
    # Was 5.6e-12 m below the vertex push, along a normal with n.d_a = +1.0e-12 (infeasible).
    assert abs(sep.penetration - _vertex_push(a, b)) <= _tol(a, b), (sep, _vertex_push(a, b))
    _penetration_is_a_real_push(a, b, sep)


# --- F9: touching parallel faces: witness 1e-11 m inside a -------------------------------------


def test_f9_touching_faces_have_witnesses_on_both_surfaces() -> None:
    a, b = _pose("F9 parallel finite, faces touching")
    sep = separation(a, b)
    tol = _tol(a, b)
    assert sep.distance <= tol and sep.penetration <= tol, sep
    assert off_surface(a, sep.point_a) <= tol, f"point_a {off_surface(a, sep.point_a):.2e} m off a: {sep}"
    assert off_surface(b, sep.point_b) <= tol, f"point_b {off_surface(b, sep.point_b):.2e} m off b: {sep}"


# --- F10 (withdrawn): the kernel is exact on the floats it gets --------------------------------


def _line_line(a: Cylinder, b: Cylinder) -> tuple[float, float, float]:
    """Distance of the axis lines and the closest points' parameters along them, in 60-digit
    decimal on the Cylinders' own (float64, normalised) numbers."""
    with localcontext() as ctx:
        ctx.prec = 60
        pa, da, pb, db = ([Decimal(float(x)) for x in v] for v in (a.base, a.axis, b.base, b.axis))

        def dot(u, v):  # noqa: ANN001, ANN202
            return sum((x * y for x, y in zip(u, v, strict=True)), Decimal(0))

        w = [q - p for p, q in zip(pa, pb, strict=True)]
        aa, bb, ab, aw, bw = dot(da, da), dot(db, db), dot(da, db), dot(da, w), dot(db, w)
        den = aa * bb - ab * ab
        ta, tb = (aw * bb - ab * bw) / den, (ab * aw - aa * bw) / den
        gap = [wi + tb * y - ta * x for wi, x, y in zip(w, da, db, strict=True)]
        return float(dot(gap, gap).sqrt()), float(ta), float(tb)


def test_f10_near_parallel_shells_meeting_far_out_have_the_exact_line_distance() -> None:
    a, b = _pose("F10 near-parallel semi-infinite, closest points 1.1e5 m out")
    lines, ta, tb = _line_line(a, b)
    assert ta > 1e4 and tb > 1e4, "the closest points are far out on both shells"
    sep = separation(a, b)
    assert abs(sep.distance - (lines - 0.5 * (a.diameter + b.diameter))) <= _tol(a, b), (sep.distance, lines)


# --- F12: semi-infinite shells on axes parallel to rounding ------------------------------------


def _rounding_parallel(seed: int) -> tuple[np.ndarray, np.ndarray]:
    """Two unit axes (as Cylinder stores them) that differ by rounding only."""
    rng = np.random.default_rng(seed)
    while True:
        d = Cylinder(np.zeros(3), rng.normal(size=3), INF, 1.0).axis
        k = int(np.argmax(np.abs(d)))
        nudged = d.copy()
        nudged[(k + 1) % 3] = np.nextafter(nudged[(k + 1) % 3], INF)
        d2 = Cylinder(np.zeros(3), nudged, INF, 1.0).axis
        if not np.array_equal(d, d2) and 0.0 < np.linalg.norm(np.cross(d, d2)) < 1e-14:
            return d, d2


@pytest.mark.parametrize("seed", [0, 1, 2, 3])
@pytest.mark.parametrize("offset_d", [1.0, 0.25, 0.5, 1.22])
def test_f12_rounding_parallel_shells_side_by_side(seed: int, offset_d: float) -> None:
    # Touching side by side (offset 1 D) came back 0.23 D deep; 0.25 D apart, 5.8e-5 m too deep;
    # laterally apart (1.22 D), distance 0 from an overlap witness 7.9e12 m out.
    D = 1e-3
    d, d2 = _rounding_parallel(seed)
    v = np.cross(d, X if abs(d[0]) < 0.9 else Y)
    v /= np.linalg.norm(v)
    c0 = np.array([1e-3, -2e-3, 0.5e-3])
    a, b = Cylinder(c0, d, INF, D), Cylinder(c0 + offset_d * D * v, d2, INF, D)
    sep = separation(a, b)
    tol = _tol(a, b)
    assert abs(sep.penetration - max(0.0, (1.0 - offset_d) * D)) <= tol, sep
    assert abs(sep.distance - max(0.0, (offset_d - 1.0) * D)) <= tol, sep


# --- F13: thin lunes 1e-14 .. 1e-11 rad: the reference, then the kernel -------------------------


@pytest.mark.parametrize("angle", [1e-11, 1e-12, 1e-13])
def test_f13_thin_lune_overlap_is_the_vertex_push_for_kernel_and_reference(angle: float) -> None:
    # Lateral offset 0.81 (r_a + r_b), 45 deg from the vertex x = d_a x d_b: the sideways push
    # along the offset is shallower but infeasible (it points into the infinite axis); the
    # reference of the time found such a normal, 1e-7 m below the vertex push.
    ra, rb = 0.6e-3, 0.45e-3
    offset = 0.81 * (ra + rb) * (X - Y) / math.sqrt(2.0)
    a = Cylinder(np.zeros(3), Z, INF, 2 * ra)
    b = Cylinder(offset, (0.0, math.sin(angle), math.cos(angle)), INF, 2 * rb)
    expected = _vertex_push(a, b)
    assert abs(expected - (ra + rb - 0.81 * (ra + rb) / math.sqrt(2.0))) < 1e-15
    sep = separation(a, b)
    assert abs(sep.penetration - expected) <= _tol(a, b), sep
    ref = reference(a, b)
    assert abs(ref.penetration - expected) <= _tol(a, b), ref


@pytest.mark.parametrize("angle", [1e-12, 1e-14])
def test_f13_separated_thin_lune_shells_meeting_far_out(angle: float) -> None:
    # Axes in the y-z plane, b's 1.2 (r_a + r_b) to the side along x: the x gap is the same
    # everywhere, and b's axis crosses y = 0 at 1.5e-4 / angle (1.5e8 .. 1.5e10 m out), where the
    # shells are closest. The kernel gave 8.64e-5 m instead of 7.76e-5 m at 1e-12 rad, and an
    # overlap witness ~1e10 m out at 1e-14 rad.
    ra, rb = 0.6e-3, 0.45e-3
    s = 1.2 * (ra + rb)
    a = Cylinder(np.zeros(3), Z, INF, 2 * ra)
    b = Cylinder((s, 1.5e-4, 0.0), (0.0, -math.sin(angle), math.cos(angle)), INF, 2 * rb)
    sep = separation(a, b)
    assert sep.penetration == 0.0, sep
    assert abs(sep.distance - (s - ra - rb)) <= _tol(a, b), sep

"""The paper's own construction answers the paper's eleven cases (two semi-infinite cylinders
apart): the closed-form cases always, the iterative ones in the large majority, and every
paper-path answer equals the general method's within 1e-12 D.

Poses: b drawn around a (a's disk at the origin, axis down, then the whole pair moved by a
random rigid motion), half of them with b's axis exactly perpendicular to a's before the
motion; each pose is binned by the label the kernel gives it, until every case has N poses.
"""

from __future__ import annotations

import math
from collections import Counter

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from daemon.geometry import PAPER_CASES, Cylinder
from daemon.geometry.separation import separation_path
from tests.depth import examples

N_PER_CASE = 150
CLOSED_FORM = ("I.1", "I.2", "I.3", "II.1")
MIN_PAPER_FRACTION = 0.99  # iterative cases (the certificate may reject a slow convergence)
REL = 1e-12
POINTS_REL = 1e-7


def _rotation(rng: np.random.Generator) -> np.ndarray:
    q, r = np.linalg.qr(rng.normal(size=(3, 3)))
    q = q * np.sign(np.diag(r))
    if np.linalg.det(q) < 0:
        q[:, 0] = -q[:, 0]
    return q


def _pose(rng: np.random.Generator) -> tuple[Cylinder, Cylinder]:
    da_ = rng.uniform(0.5e-3, 1.5e-3)
    db_ = rng.uniform(0.5e-3, 1.5e-3)
    axis = rng.normal(size=3)
    # The paper's setting: b's axis points up, away from a's body (d_a . d_b <= 0).
    axis[2] = 0.0 if rng.random() < 0.5 else abs(axis[2])  # 0: perpendicular to a's axis
    axis /= np.linalg.norm(axis)
    base = rng.uniform(-2.5e-3, 2.5e-3, size=3)
    rot = _rotation(rng) if rng.random() < 0.7 else np.eye(3)
    shift = rng.uniform(-5e-3, 5e-3, size=3)
    a = Cylinder(shift, rot @ np.array([0.0, 0.0, -1.0]), math.inf, da_)
    b = Cylinder(rot @ base + shift, rot @ axis, math.inf, db_)
    return a, b


def _poses_by_case() -> dict[str, list[tuple[Cylinder, Cylinder]]]:
    rng = np.random.default_rng(20261213)
    bins: dict[str, list[tuple[Cylinder, Cylinder]]] = {c: [] for c in PAPER_CASES}
    for _ in range(200_000):
        a, b = _pose(rng)
        sep, path = separation_path(a, b)
        if sep.case in bins and len(bins[sep.case]) < N_PER_CASE:
            assert path in ("paper", "fallback")
            bins[sep.case].append((a, b))
        if all(len(v) >= N_PER_CASE for v in bins.values()):
            break
    return bins


_BINS: dict[str, list[tuple[Cylinder, Cylinder]]] = {}


def _bins() -> dict[str, list[tuple[Cylinder, Cylinder]]]:
    if not _BINS:
        _BINS.update(_poses_by_case())
    return _BINS


def _assert_same(a: Cylinder, b: Cylinder, case: str, unique_points: bool = True) -> None:
    """The paper path's answer equals the general method's (distance and both points)."""
    sep, _ = separation_path(a, b)
    gen, gen_path = separation_path(a, b, paper=False)
    assert gen_path == "general"
    tol = REL * max(a.diameter, b.diameter)
    where = f"{case}: a={a!r} b={b!r} paper={sep!r} general={gen!r}"
    assert sep.case == gen.case == case, where
    assert sep.penetration == 0.0 and gen.penetration == 0.0, where
    assert abs(sep.distance - gen.distance) <= tol, where
    assert abs(float(np.linalg.norm(sep.vector)) - sep.distance) <= tol, where
    # Closest points are unique except for parallel features (perpendicular axes: a's
    # shell generators run parallel to b's disk, b's generators to a's disk). At a smooth
    # minimum the distance is flat to second order, so the points of two methods agree
    # only to ~sqrt(eps) D.
    if unique_points and case not in ("I.1", "I.2", "I.3", "I.4"):
        pts_tol = POINTS_REL * max(a.diameter, b.diameter)
        assert np.linalg.norm(sep.point_a - gen.point_a) <= pts_tol, where
        assert np.linalg.norm(sep.point_b - gen.point_b) <= pts_tol, where


@pytest.mark.parametrize("case", PAPER_CASES)
def test_paper_path_takes_each_case(case: str) -> None:
    poses = _bins()[case]
    assert len(poses) == N_PER_CASE, f"{case}: only {len(poses)} random poses reached it"
    paths = Counter()
    for a, b in poses:
        _, path = separation_path(a, b)
        paths[path] += 1
        if path == "paper":
            _assert_same(a, b, case)
    fraction = paths["paper"] / len(poses)
    if case in CLOSED_FORM:
        assert fraction == 1.0, f"{case}: closed form fell back: {dict(paths)}"
    else:
        assert fraction >= MIN_PAPER_FRACTION, f"{case}: {dict(paths)}"


def test_general_method_is_forced_and_finite_pairs_are_not_paper_poses() -> None:
    a = Cylinder([0.0, 0.0, 0.0], [0.0, 0.0, -1.0], math.inf, 1e-3)
    b = Cylinder([3e-3, 0.0, 1e-3], [0.0, 0.3, 1.0], math.inf, 1e-3)
    assert separation_path(a, b)[1] == "paper"
    assert separation_path(a, b, paper=False)[1] == "general"
    finite = Cylinder([3e-3, 0.0, 1e-3], [0.0, 0.3, 1.0], 2e-3, 1e-3)
    assert separation_path(a, finite)[1] == "general"
    # Overlapping semi-infinite pair (b's axis pierces a): never a paper answer.
    inside = Cylinder([0.0, 0.0, -1e-3], [1.0, 0.0, 0.0], math.inf, 1e-3)
    sep, path = separation_path(a, inside)
    assert path == "general" and sep.penetration > 0.0


@pytest.mark.parametrize("up", [1.0, -1.0])
@pytest.mark.parametrize("offset", [3e-3, 1.5e-3, 1.0001e-3])
def test_parallel_shells_are_closed_form(offset: float, up: float) -> None:
    """II.1 with b's axis exactly (anti)parallel to a's (no common perpendicular): the gap of
    the facing generators, closed form."""
    a = Cylinder([0.0, 0.0, 0.0], [0.0, 0.0, -1.0], math.inf, 1e-3)
    b = Cylinder([0.0, offset, -2e-3], [0.0, 0.0, up], math.inf, 1e-3)
    sep, path = separation_path(a, b)
    assert (sep.case, path) == ("II.1", "paper")
    assert abs(sep.distance - (offset - 1e-3)) <= 1e-15
    assert np.allclose(sep.normal, [0.0, 1.0, 0.0], atol=1e-15)
    _assert_same(a, b, "II.1", unique_points=False)  # the generators face over a segment


coord = st.floats(-3e-3, 3e-3, allow_nan=False)
diam = st.floats(0.3e-3, 2e-3, allow_nan=False)


@settings(max_examples=examples(300), deadline=None, derandomize=True)
@given(
    bx=coord,
    by=coord,
    bz=coord,
    ux=st.floats(-1, 1),
    uy=st.floats(-1, 1),
    uz=st.floats(-1, 1),
    perpendicular=st.booleans(),
    da_=diam,
    db_=diam,
)
def test_paper_answer_equals_general(bx, by, bz, ux, uy, uz, perpendicular, da_, db_) -> None:  # noqa: ANN001
    axis = np.array([ux, uy, 0.0 if perpendicular else uz])
    if np.linalg.norm(axis) < 1e-3:
        axis = np.array([1.0, 0.0, 0.0])
    a = Cylinder([0.0, 0.0, 0.0], [0.0, 0.0, -1.0], math.inf, da_)
    b = Cylinder([bx, by, bz], axis, math.inf, db_)
    sep, path = separation_path(a, b)
    if sep.case in CLOSED_FORM and float(np.dot(a.axis, b.axis)) <= 0.0:
        # The paper's setting (b's axis points away from a's body): the closed form holds.
        assert path == "paper", sep
    if path == "paper":
        # Parallel axes: the facing generators touch along a segment.
        _assert_same(a, b, sep.case, unique_points=bool(np.linalg.norm(np.cross(a.axis, b.axis)) > 1e-6))
    elif sep.distance > 0.0:  # apart but uncertified: the general method answered
        assert path == "fallback"


@settings(max_examples=examples(200), deadline=None, derandomize=True)
@given(
    bx=coord,
    by=coord,
    bz=st.floats(1e-6, 3e-3),
    phi=st.floats(0.0, 2 * math.pi),
    db_=diam,
)
def test_perpendicular_above_is_never_a_fallback(bx, by, bz, phi, db_) -> None:  # noqa: ANN001
    """b lying flat above a's disk plane (I.1, I.2 or I.4; separated when its lowest generator
    clears the plane): the closed forms (or the disk-disk iteration) answer, certified."""
    a = Cylinder([0.0, 0.0, 0.0], [0.0, 0.0, -1.0], math.inf, 1e-3)
    b = Cylinder([bx, by, bz + db_ / 2], [math.cos(phi), math.sin(phi), 0.0], math.inf, db_)
    sep, path = separation_path(a, b)
    assert sep.case in ("I.1", "I.2", "I.4")
    if sep.case != "I.4":
        assert path == "paper", sep
    if path == "paper":
        _assert_same(a, b, sep.case)

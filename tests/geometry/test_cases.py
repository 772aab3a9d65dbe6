"""One pose FOR each of the paper's eleven case labels (I.1 ... IV.2), built from the paper's
own conditions, independently of the implementation.

Paper convention (digest, section II): ``a`` lies below with its disk on top, ``d_a`` points
down into it; ``b``'s disk is its bottom face and ``d_b`` points up into it; both semi-infinite;
the projection plane is a's disk plane (here z = 0, C0_a at the origin); ``D_a = 4 mm``,
``D_b = 5 mm`` as in the paper's simulation. ``paper_case`` below evaluates the paper's
conditions (our reading of the garbled equations, written from the text, eqs. 9-51) on a pose;
each test pose is checked to satisfy its label's condition clearly (not on a boundary), its
closest features (from the reference's closest points) to be the ones the paper names, and then
the implementation's label and distance are asserted.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from daemon.geometry import CASE_LABELS, separation
from tests.geometry.ref_checks import TOL_REL, check_separation, cylinder
from tests.geometry.ref_poses import Pose
from tests.geometry.reference import Solid, reference, solid

MM = 1e-3
D_A, D_B = 4 * MM, 5 * MM
DOWN = np.array([0.0, 0.0, -1.0])
A = Pose(np.zeros(3), DOWN, math.inf, D_A)


def _b(base_mm: tuple[float, float, float], theta_deg: float, azimuth_deg: float) -> Pose:
    """b with its disk centre at ``base_mm`` and its axis tilted ``theta`` from vertical (up)
    toward the azimuth (degrees from +x in the plane)."""
    th, az = math.radians(theta_deg), math.radians(azimuth_deg)
    axis = np.array([math.sin(th) * math.cos(az), math.sin(th) * math.sin(az), math.cos(th)])
    return Pose(np.array(base_mm, float) * MM, axis, math.inf, D_B)


def _perp_b(base_mm: tuple[float, float, float], direction: tuple[float, float]) -> Pose:
    """b with a horizontal axis (exactly perpendicular to d_a)."""
    return Pose(np.array(base_mm, float) * MM, np.array([*direction, 0.0]), math.inf, D_B)


def paper_case(a: Pose, b: Pose) -> str:
    """The paper's case of a pose of two semi-infinite cylinders (our reading of sec. III)."""
    da = np.asarray(a.axis, float) / np.linalg.norm(a.axis)
    db = np.asarray(b.axis, float) / np.linalg.norm(b.axis)
    ra, rb = a.diameter / 2, b.diameter / 2
    dc = np.asarray(b.base, float) - np.asarray(a.base, float)
    c = float(da @ db)
    sin_t = math.sqrt(max(0.0, 1.0 - c * c))
    h = float(dc @ da)  # > 0: b's disk centre below a's disk plane

    def plane(v: np.ndarray) -> np.ndarray:
        return v - (v @ da) * da

    p0 = plane(dc)  # p dC0: C0_b projected, seen from p C0_a
    pdb = plane(db) / np.linalg.norm(plane(db))
    s_foot = -float(p0 @ pdb)  # foot of the perpendicular from p C0_a, along p d_b from p C0_b
    if abs(c) <= 1e-12:
        near = p0 + s_foot * pdb if s_foot >= 0 else p0  # eq. 10
        if np.linalg.norm(near) <= ra:
            return "I.1"
        if s_foot > 0:
            return "I.2"
        return "I.3" if h >= 0 else "I.4"
    if h > rb * sin_t:  # wholly below the plane
        t1 = -h / c  # C1_b = C0_b + t1 d_b lies in the plane
        p1 = p0 + t1 * plane(db)
        s1 = float((p1 - p0) @ pdb)
        if min(0.0, s1) <= s_foot <= max(0.0, s1):
            return "II.1"
        return "II.2" if np.linalg.norm(p0) - np.linalg.norm(p1) <= 0 else "II.3"
    if h < -rb * sin_t:  # wholly above
        return "III.1" if float(p0 @ pdb) > 0 else "III.2"
    # b's disk crosses the plane: IV.1 when the point of b's projected disk contour nearest to
    # p C0_a is inside the arc of the rim that is above the plane (C0_a in the fan of normals).
    u = np.cross(db, pdb)
    v = np.cross(u, db)
    phi = np.linspace(0, 2 * math.pi, 20001)
    rim = np.asarray(b.base, float) + rb * (np.cos(phi)[:, None] * u + np.sin(phi)[:, None] * v)
    rel = rim - np.asarray(a.base, float)
    k = int(np.argmin(np.linalg.norm(np.array([plane(r) for r in rel]), axis=1)))
    above = rel @ da < 0
    ends = above != np.roll(above, 1)
    if above[k] and not ends[max(k - 50, 0) : k + 50].any():
        return "IV.1"
    return "IV.2"


def _feature(s: Solid, x: np.ndarray, tol: float) -> str:
    rel = x - s.base
    t = float(rel @ s.axis)
    rho = float(np.linalg.norm(rel - t * s.axis))
    on_disk, on_shell = abs(t) <= tol, abs(rho - s.radius) <= tol
    return "rim" if on_disk and on_shell else "disk" if on_disk else "shell" if on_shell else "inside"


# label: (b, features allowed for a's closest point, for b's closest point) — from the digest's
# table ("what the distance is"); "rim" is the border of a disk and counts as part of it.
CASE_POSES: dict[str, tuple[Pose, set[str], set[str]]] = {
    # I.1: the closest set is a segment across a's disk; the reference returns its end (a rim point)
    "I.1": (_perp_b((-3, 0.5, 3), (1, 0)), {"disk", "rim"}, {"shell"}),
    "I.2": (_perp_b((-3, 6, -1), (1, 0)), {"shell"}, {"shell"}),
    "I.2 (b above)": (_perp_b((-3, 3, 3), (1, 0)), {"rim"}, {"shell"}),
    "I.3": (_perp_b((3, 1, -1), (1, 0)), {"shell", "rim"}, {"disk", "rim"}),
    "I.4": (_perp_b((3, 1, 3), (1, 0)), {"disk", "rim"}, {"disk", "rim"}),
    "II.1": (_b((-2, 6, -4), 45, 0), {"shell"}, {"shell"}),
    "II.2": (_b((5, 1, -4), 45, 0), {"shell"}, {"rim"}),
    "II.3": (_b((8, 1, -4), 30, 180), {"rim", "disk"}, {"shell"}),
    "III.1": (_b((3, 0, 3), 30, 0), {"disk", "rim"}, {"disk", "rim"}),
    "III.2": (_b((6, 0, 2.5), 60, 180), {"disk", "rim"}, {"shell"}),
    "IV.1": (_b((4, 0, 0.5), 45, 0), {"disk", "rim"}, {"disk", "rim"}),
    "IV.2": (_b((6, 0, 0), 30, 180), {"shell", "rim"}, {"shell", "rim"}),
}


def _label(name: str) -> str:
    return name.split(" ")[0]


@pytest.mark.parametrize("name", list(CASE_POSES))
def test_pose_meets_the_paper_condition_of_its_case(name: str) -> None:
    """Test of the test: the pose is in its case by the paper's conditions, robustly (a small
    perturbation keeps it there), and its closest features are the ones the paper names."""
    b, feat_a, feat_b = CASE_POSES[name]
    assert paper_case(A, b) == _label(name)
    rng = np.random.default_rng(0)
    for _ in range(5):
        jitter = Pose(np.asarray(b.base) + rng.normal(scale=0.02 * MM, size=3), b.axis, b.length, b.diameter)
        assert paper_case(A, jitter) == _label(name)
    ref = reference(A, b)
    assert ref.certified and ref.distance > 0.05 * MM
    tol = 1e-7 * MM
    assert _feature(solid(A), ref.point_a, tol) in feat_a
    assert _feature(solid(b), ref.point_b, tol) in feat_b


@pytest.mark.parametrize("name", list(CASE_POSES))
def test_separation_labels_each_paper_case(name: str) -> None:
    b, _, _ = CASE_POSES[name]
    sep = separation(cylinder(A), cylinder(b))
    ref = check_separation(A, b, sep)
    assert abs(sep.distance - ref.distance) <= TOL_REL * D_B
    assert sep.case == _label(name), f"{name}: labelled {sep.case}, distance {sep.distance / MM:.6f} mm"


def test_every_paper_label_is_reached() -> None:
    assert {_label(n) for n in CASE_POSES} == set(CASE_LABELS[:11])

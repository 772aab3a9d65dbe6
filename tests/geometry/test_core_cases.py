"""Every label is reached by a pose that its documented condition describes."""

from __future__ import annotations

import math

import numpy as np
import pytest

from daemon.geometry import CASE_LABELS, PAPER_CASES, Cylinder, separation
from daemon.geometry.paper_poses import paper_poses
from tests.geometry.test_core_oracle import clearance, fibonacci_sphere
from tests.geometry.test_core_separation import assert_certified

DOWN = [0.0, 0.0, -1.0]


def a_standing() -> Cylinder:
    """The paper's a: semi-infinite, disk on top at the origin, D = 4."""
    return Cylinder([0.0, 0.0, 0.0], DOWN, math.inf, 4.0)


def test_table_i_rows_reach_their_cases() -> None:
    reached = {}
    for pose in paper_poses():
        sep = separation(pose.a, pose.b)
        assert_certified(pose.a, pose.b)
        reached.setdefault(sep.case, pose.row)
    # Rows whose reconstruction agrees with the paper (see daemon.geometry.paper_poses).
    for case in ("I.1", "I.2", "I.3", "I.4", "II.1", "II.3", "III.2", "IV.2"):
        assert case in reached, f"{case} not reached by Table I"


@pytest.mark.parametrize(
    ("case", "base", "axis"),
    [
        # Below (h = 3 > 2.5 sin 45), leaning away from a: foot outside [C0, C1], xi < 0.
        ("II.2", [-5.0, 0.0, -3.0], [-1.0, 0.0, 1.0]),
        # Below, leaning towards a, C1 nearer to a than C0: II.3 (foot outside, xi > 0).
        ("II.3", [-9.0, 0.0, -3.0], [1.0, 0.0, 1.0]),
        # Wholly above (h = -3), a behind b's lean (s0 > 0): disk to disk.
        ("III.1", [3.0, 0.0, 3.0], [1.0, 0.0, 1.0]),
        # Wholly above, a ahead of the lean.
        ("III.2", [-4.0, 0.0, 3.0], [1.0, 0.0, 1.0]),
        # b's disk crosses a's plane (|h| = 0.5 < 2.5 sin 45), a's centre in the normal fan
        # of the above-plane rim arc: disk to disk.
        ("IV.1", [4.0, 0.0, 0.5], [1.0, 0.0, 1.0]),
        # Perpendicular, axis projection through a's circle, above.
        ("I.1", [-1.0, -4.0, 4.0], [0.0, 1.0, 0.0]),
    ],
)
def test_constructed_semi_infinite_poses(case: str, base: list[float], axis: list[float]) -> None:
    b = Cylinder(base, axis, math.inf, 5.0)
    sep = separation(a_standing(), b)
    assert sep.case == case
    assert sep.penetration == 0.0 and sep.distance > 0.0
    assert_certified(a_standing(), b)


def test_perpendicular_face_to_shell_is_closed_form() -> None:
    # I.1: b lies horizontally 1.5 above a's disk: s = (dC . d_a + D_b / 2) d_a (eq. 11).
    b = Cylinder([-1.0, -4.0, 1.5 + 2.5], [0.0, 1.0, 0.0], math.inf, 5.0)
    sep = separation(a_standing(), b)
    assert sep.case == "I.1"
    assert sep.distance == pytest.approx(1.5, rel=1e-15)
    assert np.allclose(sep.vector, [0.0, 0.0, 1.5], atol=1e-15)


def test_shell_to_shell_below_is_closed_form() -> None:
    # II.1: b below a's plane, axes skew; distance = common perpendicular - radii (eq. 31).
    db = np.array([1.0, 0.0, 1.0]) / math.sqrt(2.0)
    b = Cylinder([-6.0, 7.0, -9.0], db, math.inf, 5.0)
    sep = separation(a_standing(), b)
    assert sep.case == "II.1"
    n = np.cross([0.0, 0.0, -1.0], db)
    expected = abs(np.dot(b.base, n / np.linalg.norm(n))) - 2.0 - 2.5
    assert sep.distance == pytest.approx(expected, rel=1e-14)


def test_finite_and_overlap_labels() -> None:
    rng = np.random.default_rng(7)
    seen = set()
    for _ in range(400):
        a = Cylinder(rng.uniform(-2, 2, 3), rng.normal(size=3), rng.uniform(0.3, 5), 1.5)
        b = Cylinder(rng.uniform(-2, 2, 3), rng.normal(size=3), rng.uniform(0.3, 5), 1.2)
        sep = separation(a, b)
        assert sep.case not in PAPER_CASES, "finite cylinders get our labels"
        assert sep.case.startswith("P.") == (sep.distance == 0.0)
        seen.add(sep.case)
    finite = {c for c in CASE_LABELS if c.startswith("F.")}
    assert finite <= seen, f"finite labels not reached: {finite - seen}"
    assert {"P.disk-a", "P.disk-b", "P.shell-shell"} <= seen


def test_rim_rim_penetration_family() -> None:
    # Two thin disks whose rims interlock at a skew angle: the shortest way out is a normal
    # along neither axis nor either great circle (the 2-D rim-rim family).
    a = Cylinder([0.0, 0.0, 0.0], [0.0, 0.0, 1.0], 0.3, 3.0)
    b = Cylinder([2.3, -1.1, 0.7], [-0.2, -0.5, -0.8], 0.3, 3.0)
    sep = separation(a, b)
    assert sep.case == "P.rim-rim"
    assert sep.penetration > 0.1
    assert abs(sep.normal @ a.axis) > 1e-3 and abs(sep.normal @ b.axis) > 1e-3
    assert_certified(a, b)


def test_penetration_leaves_a_face_normal_kink() -> None:
    # The deepest family candidate is b's face normal, but the minimum translation lies 3.5
    # deg away in the rim-rim family, reachable only through a narrow cone of descent.
    a = Cylinder([0.0947426, -0.17688415, -1.0798184], [0.65633535, 0.7462536, -0.11103817],
                 2.8309072546671232, 1.4162005162702873)  # fmt: skip
    b = Cylinder([0.92770525, -0.44174293, -2.1821512], [-0.82883334, -0.47244637, -0.29971606],
                 0.3235889508131319, 2.4572971664189343)  # fmt: skip
    sep = separation(a, b)
    assert sep.penetration > 0.0
    dense = fibonacci_sphere(40000)
    sampled = min(clearance(n, a, b) for n in dense)
    assert sep.penetration <= sampled + 1e-9
    assert abs(clearance(sep.normal, a, b) - sep.penetration) <= 1e-12

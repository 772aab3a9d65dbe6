"""Degenerate poses (exactly perpendicular, parallel, coaxial, parallel faces, b's disk in a's
disk plane, touching) and separations from 1e-9 D to 1e4 D."""

from __future__ import annotations

import math

import numpy as np
import pytest

from daemon.geometry import Cylinder, separation
from tests.geometry.test_core_oracle import random_cylinder
from tests.geometry.test_core_separation import assert_certified

Z = [0.0, 0.0, 1.0]
MZ = [0.0, 0.0, -1.0]
X = [1.0, 0.0, 0.0]
Y = [0.0, 1.0, 0.0]


def check(a: Cylinder, b: Cylinder, distance: float, penetration: float = 0.0) -> None:
    sep = separation(a, b)
    tol = 1e-12 * max(a.diameter, b.diameter)
    assert sep.distance == pytest.approx(distance, abs=tol)
    assert sep.penetration == pytest.approx(penetration, abs=tol)
    assert_certified(a, b)


@pytest.mark.parametrize("length", [math.inf, 3.0])
def test_parallel_side_by_side(length: float) -> None:
    a = Cylinder([0.0, 0.0, 0.0], Z, length, 2.0)
    b = Cylinder([5.0, 0.0, 0.5], Z, length, 3.0)
    check(a, b, 5.0 - 1.0 - 1.5)


def test_antiparallel_overlapping_in_height() -> None:
    a = Cylinder([0.0, 0.0, 0.0], MZ, math.inf, 2.0)
    b = Cylinder([0.0, 4.0, -3.0], Z, math.inf, 2.0)
    check(a, b, 2.0)


def test_coaxial_face_to_face_gap_and_contact_and_overlap() -> None:
    a = Cylinder([0.0, 0.0, 0.0], MZ, math.inf, 2.0)
    check(a, Cylinder([0.0, 0.0, 0.25], Z, math.inf, 2.0), 0.25)
    check(a, Cylinder([0.0, 0.0, 0.25], Z, 4.0, 0.5), 0.25)
    touching = separation(a, Cylinder([0.0, 0.0, 0.0], Z, 1.0, 2.0))
    assert touching.distance == 0.0 and touching.penetration == 0.0
    # Coaxial overlap of 0.1 along the axis: b's shortest way out is up by 0.1.
    sep = separation(a, Cylinder([0.0, 0.0, -0.1], Z, 1.0, 2.0))
    assert sep.penetration == pytest.approx(0.1, abs=1e-12)
    assert np.allclose(sep.normal, Z, atol=1e-9)


def test_parallel_faces_overlapping_in_projection() -> None:
    # Disk faces parallel and overlapping laterally: the closest pairs form a region; any
    # returned pair must still be on the faces with the exact gap.
    a = Cylinder([0.0, 0.0, 0.0], MZ, 2.0, 4.0)
    b = Cylinder([1.5, -0.7, 0.3], Z, 2.0, 3.0)
    check(a, b, 0.3)
    sep = separation(a, b)
    assert sep.point_a[2] == pytest.approx(0.0, abs=1e-15)
    assert sep.point_b[2] == pytest.approx(0.3, abs=1e-15)


def test_exactly_perpendicular() -> None:
    a = Cylinder([0.0, 0.0, 0.0], MZ, math.inf, 2.0)
    # b horizontal above a's face: face to shell (I.1).
    check(a, Cylinder([0.0, -5.0, 2.0], Y, math.inf, 2.0), 1.0)
    # b horizontal beside a's shell, below the face plane: shell to shell.
    check(a, Cylinder([3.0, -5.0, -2.0], Y, math.inf, 2.0), 1.0)
    # finite perpendicular rods crossing at a gap
    check(Cylinder([-3.0, 0.0, 0.0], X, 6.0, 1.0), Cylinder([0.0, -3.0, 2.0], Y, 6.0, 1.0), 1.0)


def test_b_disk_centre_exactly_in_a_disk_plane() -> None:
    a = Cylinder([0.0, 0.0, 0.0], MZ, math.inf, 2.0)
    b = Cylinder([4.0, 0.0, 0.0], [1.0, 0.0, 1.0], math.inf, 2.0)
    sep = separation(a, b)
    assert sep.case.startswith("IV.")
    assert_certified(a, b)


def test_nearly_parallel_axes_keep_precision() -> None:
    for eps in (1e-4, 1e-7, 1e-10, 1e-13):
        a = Cylinder([0.0, 0.0, 0.0], Z, 10.0, 1.0)
        b = Cylinder([1.5, 0.0, 0.0], [eps, 0.0, 1.0], 10.0, 1.0)
        assert_certified(a, b)


@pytest.mark.parametrize("exponent", range(-9, 5))
def test_gap_known_by_construction(exponent: int) -> None:
    """Moving b along the optimal normal changes the distance by exactly that amount, so the
    separation after the move is known: check it from 1e-9 D to 1e4 D."""
    rng = np.random.default_rng(100 + exponent)
    done = 0
    while done < 8:
        a, b = random_cylinder(rng), random_cylinder(rng)
        sep = separation(a, b)
        if sep.penetration > 0.0 or sep.distance == 0.0:
            continue
        scale = max(a.diameter, b.diameter)
        target = scale * 10.0**exponent
        moved = b.moved(base=b.base + (target - sep.distance) * sep.normal)
        got = separation(a, moved)
        assert got.distance == pytest.approx(target, abs=1e-9 * scale + 1e-15 * target)
        assert_certified(a, moved)
        done += 1

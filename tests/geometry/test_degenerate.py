"""Degenerate poses: exactly perpendicular / parallel / antiparallel axes, coaxial bodies,
disk faces parallel and overlapping, b's disk in a's disk plane, touching, and tiny to huge
gaps; plus input validation (errors name the field)."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from daemon.geometry import Cylinder, separation, separation_batch
from tests.geometry.ref_checks import TOL_REL, check_separation, cylinder
from tests.geometry.ref_poses import DEGENERATE_FAMILIES, Pose, degenerate_pair
from tests.geometry.ref_strategies import CI, FINITENESS, SEEDS

Z = np.array([0.0, 0.0, 1.0])
INF = math.inf


@CI
@given(SEEDS, FINITENESS, st.sampled_from(DEGENERATE_FAMILIES))
def test_degenerate_families_match_the_reference(seed: int, fin: tuple[bool, bool], family: str) -> None:
    a, b = degenerate_pair(np.random.default_rng(seed), family, *fin)
    check_separation(a, b, separation(cylinder(a), cylinder(b)))


def _p(base, axis, length, diameter) -> Pose:  # noqa: ANN001
    return Pose(np.asarray(base, float), np.asarray(axis, float), float(length), float(diameter))


HAND_BUILT = {
    # name: (a, b, expected distance, expected penetration) in mm-free units (D = 1)
    "coaxial facing disks, gap 0.25": (_p((0, 0, 0), Z, INF, 1), _p((0, 0, -0.25), -Z, INF, 1), 0.25, 0.0),
    "coaxial facing disks, touching": (_p((0, 0, 0), Z, INF, 1), _p((0, 0, 0), -Z, INF, 1), 0.0, 0.0),
    "coaxial, b's disk inside a": (_p((0, 0, 0), Z, INF, 1), _p((0, 0, 0.3), -Z, INF, 1), 0.0, 0.3),
    "parallel side by side, gap 0.5": (_p((0, 0, 0), Z, INF, 1), _p((1.5, 0, 0), Z, INF, 1), 0.5, 0.0),
    "parallel, overlapping by 0.1 sideways": (_p((0, 0, 0), Z, INF, 1), _p((0.9, 0, 0), Z, INF, 1), 0.0, 0.1),
    "coaxial same direction": (_p((0, 0, 0), Z, INF, 1), _p((0, 0, -0.5), Z, INF, 1), 0.0, 1.0),
    "antiparallel side by side, gap 1e-9": (
        _p((0, 0, 0), Z, INF, 1), _p((1 + 1e-9, 0, 3), -Z, INF, 1), 1e-9, 0.0),
    "b's disk in a's disk plane, beside a": (_p((0, 0, 0), Z, INF, 1), _p((2.0, 0, 0), -Z, INF, 1), 1.0, 0.0),
    "b's disk in a's disk plane, faces touching": (
        _p((0, 0, 0), Z, INF, 1), _p((0.5, 0, 0), -Z, INF, 1), 0.0, 0.0),
    "perpendicular, b's shell on a's disk": (
        _p((0, 0, 0), -Z, INF, 1), _p((-2, 0, 0.5), (1, 0, 0), INF, 1), 0.0, 0.0),
    "perpendicular, b's shell 1e-9 above a's disk": (
        _p((0, 0, 0), -Z, INF, 1), _p((-2, 0, 0.5 + 1e-9), (1, 0, 0), INF, 1), 1e-9, 0.0),
    "perpendicular crossing shells, gap 1e4 D": (
        _p((0, 0, -5), Z, 10, 1), _p((1e4 + 1, -5, 0), (0, 1, 0), 10, 1), 1e4, 0.0),
    "finite coaxial end to end, gap 1e-6": (_p((0, 0, 0), Z, 2, 1), _p((0, 0, 2 + 1e-6), Z, 3, 1), 1e-6, 0.0),
    "thin disk threaded on a long rod": (_p((0, 0, -5), Z, 10, 1), _p((0, 0, 0), Z, 0.01, 2), 0.0, 1.5),
}


@pytest.mark.parametrize("name", sorted(HAND_BUILT))
def test_hand_built_degenerate_poses(name: str) -> None:
    a, b, distance, penetration = HAND_BUILT[name]
    sep = separation(cylinder(a), cylinder(b))
    tol = TOL_REL * max(a.diameter, b.diameter)
    assert abs(sep.distance - distance) <= tol, (name, sep)
    assert abs(sep.penetration - penetration) <= tol, (name, sep)
    check_separation(a, b, sep)


GOOD = {"base": (0.0, 0.0, 0.0), "axis": (0.0, 0.0, 1.0), "length": 1.0, "diameter": 1.0}
BAD_VALUES = {
    "base": [(math.nan, 0, 0), (0, math.inf, 0), (0, 0)],
    "axis": [(0, 0, 0), (math.nan, 0, 1), (0, -math.inf, 1)],
    "length": [0.0, -1.0, math.nan],
    "diameter": [0.0, -1.0, math.nan, math.inf],
}


@pytest.mark.parametrize(
    "field,value", [(f, v) for f, values in BAD_VALUES.items() for v in values], ids=lambda x: repr(x)
)
def test_cylinder_rejects_bad_input_naming_the_field(field: str, value: object) -> None:
    with pytest.raises(ValueError, match=field):
        Cylinder(**{**GOOD, field: value})


@pytest.mark.parametrize(
    "field,value", [(f, v) for f, values in BAD_VALUES.items() for v in values if f != "base" or len(v) == 3],
    ids=lambda x: repr(x),
)
@pytest.mark.parametrize("side", ["a", "b"])
def test_batch_rejects_bad_input_naming_the_field(field: str, value: object, side: str) -> None:
    args = {}
    for s in ("a", "b"):
        for f, v in GOOD.items():
            args[f"{f}_{s}"] = np.array([v, v]) if f in ("length", "diameter") else np.array([v, v], float)
    bad = np.array(args[f"{field}_{side}"], dtype=float)
    bad[1] = value
    args[f"{field}_{side}"] = bad
    with pytest.raises(ValueError, match=f"{field}_{side}"):
        separation_batch(**args)

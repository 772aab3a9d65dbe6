"""The fast entry points (cached per-Cylinder buffers, the one-pass checked batch kernel) give
the same bits as the general ones, whatever form the inputs arrive in."""

from __future__ import annotations

import copy
import math
import pickle

import numpy as np
import pytest

from daemon.geometry import Cylinder, separation, separation_arrays, separation_batch
from tests.geometry.ref_poses import random_pair


def _pairs(n: int, seed: int) -> list[tuple[Cylinder, Cylinder]]:
    rng = np.random.default_rng(seed)
    out = []
    for _ in range(n):
        a, b = random_pair(rng, bool(rng.random() < 0.5), bool(rng.random() < 0.5))
        ca = Cylinder(a.base, a.axis, a.length, a.diameter)
        out.append((ca, Cylinder(b.base, b.axis, b.length, b.diameter)))
    return out


def _row(sep) -> np.ndarray:  # noqa: ANN001
    return np.concatenate([[sep.distance], sep.point_a, sep.point_b, sep.normal, [sep.penetration]])


def test_copied_and_unpickled_cylinders_give_the_same_bits() -> None:
    for a, b in _pairs(20, 11):
        want = _row(separation(a, b))
        for a2 in (pickle.loads(pickle.dumps(a)), copy.deepcopy(a), copy.copy(a)):
            np.testing.assert_array_equal(_row(separation(a2, b)), want)
        raw = separation_arrays(a.base, a.axis, a.length, a.diameter, b.base, b.axis, b.length, b.diameter)
        np.testing.assert_array_equal(raw[:11], want)


def test_batch_accepts_views_lists_and_scalars_with_the_same_bits() -> None:
    pairs = _pairs(30, 12)
    # Unnormalised axes (scaled by 3) must normalise exactly as Cylinder does.
    raw_axis_a = np.array([3.0 * a.axis for a, _ in pairs])
    wide = np.zeros((len(pairs), 6))
    wide[:, ::2] = np.array([b.base for _, b in pairs])  # a strided, non-contiguous view
    diameter = 0.7e-3
    ref = [separation(Cylinder(a.base, 3.0 * a.axis, a.length, diameter), b) for a, b in pairs]
    batch = separation_batch(
        [a.base.tolist() for a, _ in pairs],
        raw_axis_a,
        np.array([a.length for a, _ in pairs]),
        diameter,
        wide[:, ::2],
        np.array([b.axis for _, b in pairs]).T.copy().T,  # Fortran-ordered
        [b.length for _, b in pairs],
        np.array([b.diameter for _, b in pairs]),
    )
    for i, sep in enumerate(ref):
        np.testing.assert_array_equal(_row(batch[i]), _row(sep))
        assert batch.cases[i] == sep.case


def test_batch_of_zero_pairs_is_empty() -> None:
    batch = separation_batch(np.empty((0, 3)), np.empty((0, 3)), np.empty(0), np.empty(0),
                             np.empty((0, 3)), np.empty((0, 3)), np.empty(0), np.empty(0))
    assert len(batch) == 0 and batch.point_a.shape == (0, 3)


@pytest.mark.parametrize(
    "field,value,message",
    [
        ("base_b", [math.inf, 0.0, 0.0], r"base_b\[2\]: must be finite"),
        ("axis_a", [0.0, 0.0, 0.0], r"axis_a\[2\]: must be a non-zero finite vector"),
        ("axis_b", [1e200, 1e200, 0.0], r"axis_b\[2\]: must be a non-zero finite vector"),
        ("length_b", math.nan, r"length_b\[2\]: must be > 0"),
        ("diameter_a", 5e-324, r"diameter_a\[2\]: must be finite and > 0"),
    ],
)
def test_batch_names_a_bad_value_in_a_later_row(field: str, value: object, message: str) -> None:
    pairs = _pairs(4, 13)
    cols = {
        f"{f}_{side}": np.array([getattr(pair[k], f) for pair in pairs], dtype=float)
        for k, side in enumerate("ab")
        for f in ("base", "axis", "length", "diameter")
    }
    cols[field][2] = value
    with pytest.raises(ValueError, match=message):
        separation_batch(**cols)

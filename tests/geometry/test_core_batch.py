"""Batch, raw-array and body entry points agree with ``separation`` bit for bit; bad input
names the argument, row and field."""

from __future__ import annotations

import math

import numpy as np
import pytest

from daemon.geometry import (
    CASE_LABELS,
    ROW_FIELDS,
    Body,
    Cylinder,
    body_separations,
    body_separations_arrays,
    separation,
    separation_arrays,
    separation_batch,
)
from tests.geometry.test_core_oracle import random_cylinder


def _pairs(n: int, seed: int) -> list[tuple[Cylinder, Cylinder]]:
    rng = np.random.default_rng(seed)
    return [(random_cylinder(rng), random_cylinder(rng)) for _ in range(n)]


def _columns(cyls: list[Cylinder]) -> tuple[np.ndarray, ...]:
    return (
        np.array([c.base for c in cyls]),
        np.array([c.axis for c in cyls]),
        np.array([c.length for c in cyls]),
        np.array([c.diameter for c in cyls]),
    )


def test_batch_is_bitwise_equal_to_single_calls() -> None:
    pairs = _pairs(300, 5)
    a_cols = _columns([a for a, _ in pairs])
    b_cols = _columns([b for _, b in pairs])
    batch = separation_batch(*a_cols, *b_cols)
    assert len(batch) == 300
    for i, (a, b) in enumerate(pairs):
        s = separation(a, b)
        assert batch.distance[i] == s.distance
        assert np.array_equal(batch.point_a[i], s.point_a)
        assert np.array_equal(batch.point_b[i], s.point_b)
        assert np.array_equal(batch.normal[i], s.normal)
        assert batch.penetration[i] == s.penetration
        assert CASE_LABELS[batch.case_id[i]] == s.case
    assert batch[7].case == separation(*pairs[7]).case


def test_batch_normalises_raw_axes_like_cylinder() -> None:
    rng = np.random.default_rng(9)
    raw_a, raw_b = rng.normal(size=(50, 3)) * 7.0, rng.normal(size=(50, 3)) * 0.01
    base_a, base_b = rng.uniform(-2, 2, (50, 3)), rng.uniform(-2, 2, (50, 3))
    batch = separation_batch(base_a, raw_a, 3.0, 1.0, base_b, raw_b, math.inf, 2.0)
    for i in range(50):
        s = separation(Cylinder(base_a[i], raw_a[i], 3.0, 1.0), Cylinder(base_b[i], raw_b[i], math.inf, 2.0))
        assert batch.distance[i] == s.distance
        assert np.array_equal(batch.point_b[i], s.point_b)


def test_separation_arrays_row_layout() -> None:
    a, b = _pairs(1, 3)[0]
    row = separation_arrays(a.base, a.axis, a.length, a.diameter, b.base, b.axis, b.length, b.diameter)
    s = separation(a, b)
    assert row.shape == (len(ROW_FIELDS),)
    assert row[0] == s.distance and np.array_equal(row[1:4], s.point_a)
    assert CASE_LABELS[int(row[11])] == s.case


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        ({"axis_a": [[0.0, 0.0, 0.0]]}, r"axis_a\[0\]: must be a non-zero"),
        ({"diameter_b": [-1.0]}, r"diameter_b\[0\]: must be finite and > 0"),
        ({"length_a": [0.0]}, r"length_a\[0\]: must be > 0"),
        ({"base_b": [[0.0, 0.0]]}, r"base_b: expected an \(M, 3\) array"),
        ({"base_a": [[0.0, math.nan, 0.0]]}, r"base_a\[0\]: must be finite"),
        ({"length_b": [1.0, 2.0]}, r"length_b: expected shape \(1,\)"),
    ],
)
def test_batch_validation_names_argument_and_row(kwargs: dict, message: str) -> None:
    args = {
        "base_a": [[0.0, 0.0, 0.0]],
        "axis_a": [[0.0, 0.0, 1.0]],
        "length_a": [1.0],
        "diameter_a": [1.0],
        "base_b": [[3.0, 0.0, 0.0]],
        "axis_b": [[0.0, 0.0, 1.0]],
        "length_b": [1.0],
        "diameter_b": [1.0],
    }
    args.update(kwargs)
    with pytest.raises(ValueError, match=message):
        separation_batch(**args)


def test_separation_rejects_non_cylinders_by_name() -> None:
    a = Cylinder([0.0, 0.0, 0.0], [0.0, 0.0, 1.0], 1.0, 1.0)
    with pytest.raises(TypeError, match="b: expected a Cylinder"):
        separation(a, (0, 0, 0))  # type: ignore[arg-type]


def test_cylinder_validation_names_the_field() -> None:
    with pytest.raises(ValueError, match="axis"):
        Cylinder([0.0, 0.0, 0.0], [0.0, 0.0, 0.0], 1.0, 1.0)
    with pytest.raises(ValueError, match="diameter"):
        Cylinder([0.0, 0.0, 0.0], [0.0, 0.0, 1.0], 1.0, math.inf)


def _bodies(seed: int) -> list[Body]:
    rng = np.random.default_rng(seed)
    return [
        Body(f"body{k}", tuple(random_cylinder(rng) for _ in range(int(rng.integers(1, 4)))))
        for k in range(4)
    ]


def test_body_separations_pick_the_closest_cylinder_pair() -> None:
    bodies = _bodies(11)
    result = body_separations(bodies)
    assert [(r.i, r.j) for r in result] == [(i, j) for i in range(4) for j in range(i + 1, 4)]
    for r in result:
        assert (r.body_a, r.body_b) == (bodies[r.i].name, bodies[r.j].name)
        seps = [separation(a, b) for a in bodies[r.i].cylinders for b in bodies[r.j].cylinders]
        keys = [s.distance - s.penetration for s in seps]
        assert r.separation.distance - r.separation.penetration == min(keys)


def test_body_arrays_agree_with_body_objects_and_skip_own_cylinders() -> None:
    bodies = _bodies(12)
    cyls = [c for b in bodies for c in b.cylinders]
    index = np.array([k for k, b in enumerate(bodies) for _ in b.cylinders])
    batch = body_separations_arrays(index, *_columns(cyls))
    objs = body_separations(bodies)
    assert len(batch.i) == len(objs)
    for row, r in enumerate(objs):
        assert (batch.i[row], batch.j[row]) == (r.i, r.j)
        assert index[batch.cyl_a[row]] == r.i and index[batch.cyl_b[row]] == r.j
        assert batch.distance[row] == r.separation.distance
        assert np.array_equal(batch.point_a[row], r.separation.point_a)
    # A body made of two overlapping cylinders is not in contact with itself.
    single = body_separations([Body("solo", (cyls[0], cyls[0]))])
    assert single == []

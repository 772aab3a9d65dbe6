"""Body.translated: every cylinder moved by one shift, nothing else changed."""

from __future__ import annotations

import math

import numpy as np
import pytest

from daemon.geometry.types import Body, Cylinder


def test_every_cylinder_moves_by_the_shift_and_keeps_its_axis_and_size() -> None:
    body = Body(
        "gripper",
        (Cylinder([0, 0, 0], [0, 0, 1], math.inf, 1e-3), Cylinder([1e-3, 0, 0], [1, 0, 0], 2e-3, 5e-4)),
    )
    moved = body.translated([1e-6, -2e-6, 3e-6])
    assert moved.name == "gripper" and len(moved.cylinders) == 2
    for before, after in zip(body.cylinders, moved.cylinders, strict=True):
        assert np.allclose(after.base - before.base, [1e-6, -2e-6, 3e-6], rtol=0.0, atol=1e-18)
        assert np.array_equal(after.axis, before.axis)
        assert (after.length, after.diameter) == (before.length, before.diameter)


def test_a_malformed_shift_is_refused_with_the_body_named() -> None:
    body = Body("b", (Cylinder([0, 0, 0], [0, 0, 1], math.inf, 1e-3),))
    with pytest.raises(ValueError, match="body 'b': shift"):
        body.translated([1.0, 2.0])
    with pytest.raises(ValueError, match="finite"):
        body.translated([1.0, math.nan, 0.0])

"""Hypothesis settings and pose strategies shared by the geometry property tests.

Examples are drawn as (seed, finiteness) and expanded by the seeded generators of
:mod:`tests.geometry.ref_poses`; a failing example prints its seed, which reproduces the pose.
``derandomize=True`` and no example database keep CI deterministic.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
from hypothesis import HealthCheck, settings
from hypothesis import strategies as st

from tests.depth import examples
from tests.geometry.ref_poses import Pose

CI = settings(
    max_examples=examples(80),
    deadline=None,
    derandomize=True,
    database=None,
    suppress_health_check=[HealthCheck.too_slow, HealthCheck.filter_too_much],
)
"""The geometry settings: 80 drawn examples under ``full``, 10 under ``ci`` (:func:`tests.depth.examples`);
tests sampling families add :func:`tests.depth.every` so ``ci`` still sees each one."""

SEEDS = st.integers(min_value=0, max_value=2**32 - 1)
FINITENESS_VALUES = ((False, False), (True, True), (True, False), (False, True))
FINITENESS = st.sampled_from(FINITENESS_VALUES)

Generator = Callable[..., tuple[Pose, Pose]]


def pairs(generator: Generator, *args: object, finiteness=FINITENESS) -> st.SearchStrategy:  # noqa: ANN001
    """(a, b) from ``generator(rng, *args, finite_a, finite_b)`` over seeds and finiteness."""

    def build(drawn: tuple[int, tuple[bool, bool]]) -> tuple[Pose, Pose]:
        seed, (fa, fb) = drawn
        return generator(np.random.default_rng(seed), *args, fa, fb)

    return st.tuples(SEEDS, finiteness).map(build)


def pair_examples(generator: Generator, *args: object, finiteness=FINITENESS_VALUES) -> list:  # noqa: ANN001
    """One seeded pair per finiteness: the explicit examples (:func:`tests.depth.every`) of a
    test drawing from :func:`pairs`."""
    return [generator(np.random.default_rng(i), *args, fa, fb) for i, (fa, fb) in enumerate(finiteness)]

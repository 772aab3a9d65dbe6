"""Property tests of daemon.geometry.separation / separation_batch against the independent
reference (tests/geometry/reference.py): random poses, overlaps, distances known by
construction from 1e-9 D to 1e4 D, batch == scalar, symmetry."""

from __future__ import annotations

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from daemon.geometry import CASE_LABELS, Body, body_separations, separation, separation_batch
from tests.depth import every, examples
from tests.geometry.ref_checks import TOL_REL, check_separation, cylinder, scale
from tests.geometry.ref_poses import (
    CONTACT_KINDS,
    DEGENERATE_FAMILIES,
    HARD_FAMILIES,
    Pose,
    degenerate_pair,
    hard_pair,
    overlapping_pair,
    random_pair,
    touching_pair,
)
from tests.geometry.ref_strategies import CI, FINITENESS, FINITENESS_VALUES, SEEDS, pair_examples, pairs
from tests.geometry.reference import reference

GAPS = (0.0, 1e-9, 1e-8, 1e-6, 1e-4, 1e-2, 1.0, 1e2, 1e4)  # x D


@CI
@given(pairs(random_pair))
@every(pair=pair_examples(random_pair))
def test_random_pairs_match_the_reference(pair: tuple[Pose, Pose]) -> None:
    a, b = pair
    check_separation(a, b, separation(cylinder(a), cylinder(b)))


@CI
@given(pairs(overlapping_pair))
@every(pair=pair_examples(overlapping_pair))
def test_overlapping_pairs_penetration_is_the_minimum_translation(pair: tuple[Pose, Pose]) -> None:
    a, b = pair
    check_separation(a, b, separation(cylinder(a), cylinder(b)))


@CI
@given(
    SEEDS,
    FINITENESS,
    st.sampled_from(CONTACT_KINDS),
    st.sampled_from(GAPS),
)
@every(seed=0, fin=FINITENESS_VALUES, kind=CONTACT_KINDS, rel=GAPS)
def test_distance_known_by_construction(seed: int, fin: tuple[bool, bool], kind: str, rel: float) -> None:
    """Separations from touching to 1e4 D, on rims, shells and faces: the answer is the
    constructed gap (no solver involved) and satisfies every contract clause."""
    a0, b0 = touching_pair(np.random.default_rng(seed), 0.0, *fin, kind)
    delta = rel * scale(a0, b0)
    a, b = touching_pair(np.random.default_rng(seed), delta, *fin, kind)
    sep = separation(cylinder(a), cylinder(b))
    assert abs(sep.distance - delta) <= TOL_REL * scale(a, b), (seed, fin, kind, rel, sep)
    check_separation(a, b, sep)


@CI
@given(pairs(random_pair))
@every(pair=pair_examples(random_pair))
def test_swapping_a_and_b_gives_the_same_distance(pair: tuple[Pose, Pose]) -> None:
    a, b = pair
    ab = separation(cylinder(a), cylinder(b))
    ba = separation(cylinder(b), cylinder(a))
    tol = TOL_REL * scale(a, b)
    assert abs(ab.distance - ba.distance) <= tol
    assert abs(ab.penetration - ba.penetration) <= tol
    if ab.distance > tol:  # the same closest pair, seen from the other side
        np.testing.assert_allclose(ab.normal * ab.distance, -ba.normal * ba.distance, atol=tol)


def _batch_pairs(seed: int, m: int = 48) -> list[tuple[Pose, Pose]]:
    rng = np.random.default_rng(seed)
    out = []
    for i in range(m):
        fa, fb = bool(rng.random() < 0.5), bool(rng.random() < 0.5)
        if i % 3 == 0:
            out.append(random_pair(rng, fa, fb))
        elif i % 3 == 1:
            out.append(overlapping_pair(rng, fa, fb))
        else:
            fam = DEGENERATE_FAMILIES[int(rng.integers(len(DEGENERATE_FAMILIES)))]
            out.append(degenerate_pair(rng, fam, fa, fb))
    return out


@CI
@given(SEEDS)
def test_batch_gives_the_scalar_answers(seed: int) -> None:
    prs = _batch_pairs(seed)

    def col(get) -> np.ndarray:  # noqa: ANN001
        return np.array([get(p) for p in prs])

    batch = separation_batch(
        col(lambda p: p[0].base),
        col(lambda p: p[0].axis),
        col(lambda p: p[0].length),
        col(lambda p: p[0].diameter),
        col(lambda p: p[1].base),
        col(lambda p: p[1].axis),
        col(lambda p: p[1].length),
        col(lambda p: p[1].diameter),
    )
    assert batch.distance.shape == (len(prs),) and batch.point_a.shape == (len(prs), 3)
    for i, (a, b) in enumerate(prs):
        one = separation(cylinder(a), cylinder(b))
        tol = 1e-12 * scale(a, b)
        # equal infinities count as the same answer: batch vs scalar is all this test asks
        assert batch.distance[i] == one.distance or abs(batch.distance[i] - one.distance) <= tol
        assert batch.penetration[i] == one.penetration or abs(batch.penetration[i] - one.penetration) <= tol
        np.testing.assert_allclose(batch.point_a[i], one.point_a, rtol=0, atol=tol)
        np.testing.assert_allclose(batch.point_b[i], one.point_b, rtol=0, atol=tol)
        np.testing.assert_allclose(batch.normal[i], one.normal, rtol=0, atol=1e-12)
        assert CASE_LABELS[int(batch.case_id[i])] == one.case


@CI
@given(SEEDS, FINITENESS, st.sampled_from(HARD_FAMILIES))
@every(seed=0, fin=FINITENESS_VALUES, family=HARD_FAMILIES)
def test_hard_families_match_the_reference(seed: int, fin: tuple[bool, bool], family: str) -> None:
    """Near-parallel axes (1e-9 .. 1e-1 rad), thin disks against rods, tilted facing caps."""
    a, b = hard_pair(np.random.default_rng(seed), family, *fin)
    check_separation(a, b, separation(cylinder(a), cylinder(b)))


@settings(CI, max_examples=examples(30))  # up to 12 reference calls per example
@given(SEEDS)
def test_body_separations_take_the_closest_cylinder_pair(seed: int) -> None:
    """Three bodies of one or two cylinders: for each pair of bodies i < j the answer is the
    closest over all their cylinder pairs (by the reference), deepest first when overlapping."""
    rng = np.random.default_rng(seed)
    poses = [[random_pair(rng, bool(rng.random() < 0.5), True)[0] for _ in range(int(rng.integers(1, 3)))]
             for _ in range(3)]
    bodies = [Body(f"body{k}", tuple(cylinder(p) for p in ps)) for k, ps in enumerate(poses)]
    got = body_separations(bodies)
    assert [(r.i, r.j, r.body_a, r.body_b) for r in got] == [
        (0, 1, "body0", "body1"), (0, 2, "body0", "body2"), (1, 2, "body1", "body2")]
    for r in got:
        refs = [reference(cylinder(pa), cylinder(pb)) for pa in poses[r.i] for pb in poses[r.j]]
        best = min(refs, key=lambda x: x.signed_distance)
        D = max(p.diameter for p in poses[r.i] + poses[r.j])
        assert abs(r.separation.distance - best.distance) <= TOL_REL * D
        assert abs(r.separation.penetration - best.penetration) <= TOL_REL * D

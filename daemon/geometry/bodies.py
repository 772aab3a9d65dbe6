"""Separations between bodies made of several cylinders: for each pair of bodies i < j, the
closest (or, overlapping, the deepest) of all their cylinder pairs.

Two entry points give the same answers: :func:`body_separations` over :class:`Body` objects,
and :func:`body_separations_arrays` over flat arrays (one row per cylinder, tagged with its
body), which runs one compiled batch for all cylinder pairs, for the controller's N bodies.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from daemon.geometry.cases import CASE_LABELS
from daemon.geometry.separation import BatchSeparation, separation, separation_batch
from daemon.geometry.types import Body, Separation


@dataclass(frozen=True)
class BodyPairSeparation:
    """The separation of bodies ``i < j`` (indices into the sequence given), named
    ``body_a``/``body_b``; ``separation`` has body i as ``a`` (the reference body). It came
    from cylinder ``cylinder_a`` of body i and ``cylinder_b`` of body j (indices into each
    body's ``cylinders``)."""

    i: int
    j: int
    body_a: str
    body_b: str
    separation: Separation
    cylinder_a: int
    cylinder_b: int


def _key(sep_distance: float, sep_penetration: float) -> float:
    # Apart: smaller distance is closer; overlapping: deeper penetration is worse.
    return sep_distance - sep_penetration


def body_separations(bodies: Sequence[Body]) -> list[BodyPairSeparation]:
    """For every pair of bodies ``i < j`` the closest pair of their cylinders (cylinders of
    the same body are never compared). Ties keep the first cylinder pair in order."""
    for idx, body in enumerate(bodies):
        if not isinstance(body, Body):
            raise TypeError(f"bodies[{idx}]: expected a Body, got {type(body).__name__}")
    result: list[BodyPairSeparation] = []
    for i in range(len(bodies)):
        for j in range(i + 1, len(bodies)):
            best: Separation | None = None
            best_key = np.inf
            which = (0, 0)
            for p, ca in enumerate(bodies[i].cylinders):
                for q, cb in enumerate(bodies[j].cylinders):
                    sep = separation(ca, cb)
                    key = _key(sep.distance, sep.penetration)
                    if best is None or key < best_key:
                        best, best_key, which = sep, key, (p, q)
            assert best is not None  # a Body has at least one cylinder
            result.append(BodyPairSeparation(i, j, bodies[i].name, bodies[j].name, best, *which))
    return result


@dataclass(frozen=True, eq=False)
class BodyPairBatch:
    """Per pair of bodies (P rows, ``i < j`` in lexicographic order): the closest cylinder
    pair. ``cyl_a``/``cyl_b`` are the row indices of those cylinders in the input arrays."""

    i: np.ndarray
    j: np.ndarray
    cyl_a: np.ndarray
    cyl_b: np.ndarray
    distance: np.ndarray
    point_a: np.ndarray
    point_b: np.ndarray
    normal: np.ndarray
    penetration: np.ndarray
    case_id: np.ndarray

    @property
    def vector(self) -> np.ndarray:
        return self.point_b - self.point_a

    @property
    def cases(self) -> list[str]:
        return [CASE_LABELS[int(c)] for c in self.case_id]


def _pairs(body_index: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """All cylinder pairs (p, q) with body_index[p] < body_index[q], grouped by body pair."""
    ia, ib = np.triu_indices(body_index.size, k=1)
    keep = body_index[ia] != body_index[ib]
    ia, ib = ia[keep], ib[keep]
    swap = body_index[ia] > body_index[ib]
    ia, ib = np.where(swap, ib, ia), np.where(swap, ia, ib)
    group = np.lexsort((ib, ia, body_index[ib], body_index[ia]))
    return ia[group], ib[group]


def body_separations_arrays(
    body_index: object, base: object, axis: object, length: object, diameter: object
) -> BodyPairBatch:
    """Vectorised :func:`body_separations`: K cylinders as rows ``base``/``axis`` (K, 3),
    ``length``/``diameter`` (K,) or scalars, each tagged with ``body_index`` (K,) int.

    Returns one row per pair of distinct body indices present (``i < j`` are body_index
    values), with the cylinder of body i as ``a``.
    """
    bi = np.asarray(body_index)
    if bi.ndim != 1 or not np.issubdtype(bi.dtype, np.integer):
        raise ValueError(f"body_index: expected a 1-D integer array, got {bi.dtype} {bi.shape}")
    ia, ib = _pairs(bi)
    base_arr = np.asarray(base, dtype=float)
    axis_arr = np.asarray(axis, dtype=float)
    kk = bi.size
    if base_arr.shape != (kk, 3) or axis_arr.shape != (kk, 3):
        raise ValueError(f"base/axis: expected shape ({kk}, 3), got {base_arr.shape} and {axis_arr.shape}")
    len_arr = np.broadcast_to(np.asarray(length, dtype=float), (kk,))
    dia_arr = np.broadcast_to(np.asarray(diameter, dtype=float), (kk,))
    if ia.size == 0:
        empty = np.empty(0)
        return BodyPairBatch(
            np.empty(0, np.int64), np.empty(0, np.int64), np.empty(0, np.int64),
            np.empty(0, np.int64), empty, np.empty((0, 3)), np.empty((0, 3)),
            np.empty((0, 3)), empty, np.empty(0, np.int64),
        )  # fmt: skip
    sep: BatchSeparation = separation_batch(
        base_arr[ia], axis_arr[ia], len_arr[ia], dia_arr[ia],
        base_arr[ib], axis_arr[ib], len_arr[ib], dia_arr[ib],
    )  # fmt: skip
    gi, gj = bi[ia], bi[ib]
    starts = np.flatnonzero(np.r_[True, (gi[1:] != gi[:-1]) | (gj[1:] != gj[:-1])])
    key = sep.distance - sep.penetration
    ends = np.r_[starts[1:], key.size]
    pick = np.array([s + int(np.argmin(key[s:e])) for s, e in zip(starts, ends, strict=True)])
    return BodyPairBatch(
        i=gi[pick].astype(np.int64),
        j=gj[pick].astype(np.int64),
        cyl_a=ia[pick].astype(np.int64),
        cyl_b=ib[pick].astype(np.int64),
        distance=sep.distance[pick],
        point_a=sep.point_a[pick],
        point_b=sep.point_b[pick],
        normal=sep.normal[pick],
        penetration=sep.penetration[pick],
        case_id=sep.case_id[pick],
    )


__all__ = [
    "BodyPairBatch",
    "BodyPairSeparation",
    "body_separations",
    "body_separations_arrays",
]

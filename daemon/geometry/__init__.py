"""Certified distance between solid cylinders: the projection method of the reference paper,
extended to finite cylinders, overlap depth and every degenerate pose.

Entry points: :func:`separation` (one pair of :class:`Cylinder`), :func:`separation_arrays`
(one pair from raw values, flat row), :func:`separation_batch` (M pairs, arrays),
:func:`body_separations` / :func:`body_separations_arrays` (closest cylinder pair of every
pair of bodies). Case labels (the paper's I.1 ... IV.2, and ours for finite cylinders and
overlaps) are documented in :mod:`daemon.geometry.cases`; the method in
:mod:`daemon.geometry._kernel`.
"""

from daemon.geometry.bodies import (
    BodyPairBatch,
    BodyPairSeparation,
    body_separations,
    body_separations_arrays,
)
from daemon.geometry.cases import CASE_IDS, CASE_LABELS, PAPER_CASES
from daemon.geometry.separation import (
    ROW_FIELDS,
    BatchSeparation,
    separation,
    separation_arrays,
    separation_batch,
)
from daemon.geometry.types import Body, Cylinder, Separation

__all__ = [
    "CASE_IDS",
    "CASE_LABELS",
    "PAPER_CASES",
    "ROW_FIELDS",
    "BatchSeparation",
    "Body",
    "BodyPairBatch",
    "BodyPairSeparation",
    "Cylinder",
    "Separation",
    "body_separations",
    "body_separations_arrays",
    "separation",
    "separation_arrays",
    "separation_batch",
]

"""Small-array helpers for the 50 Hz extraction path: numpy's general ``cross`` and ``median``
cost ~10-20 us of dispatch each on 3-vectors and ~50-element arrays; these give the same values
(same formulas) at a fraction of the overhead."""

from __future__ import annotations

import math

import numpy as np


def cross3(a: np.ndarray, b) -> np.ndarray:
    """Cross product of two 3-vectors (same arithmetic as ``np.cross``)."""
    a0, a1, a2 = float(a[0]), float(a[1]), float(a[2])
    b0, b1, b2 = float(b[0]), float(b[1]), float(b[2])
    return np.array([a1 * b2 - a2 * b1, a2 * b0 - a0 * b2, a0 * b1 - a1 * b0])


def median(values: np.ndarray) -> float:
    """Median of a 1-D array, the value ``np.median`` gives (NaN if any element is NaN, NaN for
    an empty array)."""
    s = np.sort(np.asarray(values, dtype=float).ravel())
    n = len(s)
    if n == 0 or math.isnan(s[-1]):
        return math.nan
    h = n // 2
    if n % 2:
        return float(s[h])
    return float((s[h - 1] + s[h]) / 2.0)

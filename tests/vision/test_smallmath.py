"""The small-array helpers give exactly numpy's values."""

import math

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from daemon.vision.smallmath import cross3, median

finite = st.floats(-1e6, 1e6, allow_nan=False)


@settings(max_examples=200, deadline=None)
@given(arrays(np.float64, st.integers(1, 80), elements=finite))
def test_median_equals_numpy(a):
    assert median(a) == float(np.median(a))


def test_median_nan_and_empty():
    assert math.isnan(median(np.array([1.0, math.nan, 2.0])))
    assert math.isnan(median(np.array([])))


@settings(max_examples=200, deadline=None)
@given(arrays(np.float64, 3, elements=finite), arrays(np.float64, 3, elements=finite))
def test_cross3_equals_numpy(a, b):
    np.testing.assert_array_equal(cross3(a, b), np.cross(a, b))

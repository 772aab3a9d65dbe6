"""The coarse search's grey-level statistics from one histogram equal numpy's on the image."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp

from daemon.vision.coarse import grey_histogram, histogram_percentiles, histogram_std
from tests.depth import examples

images = hnp.arrays(np.uint8, hnp.array_shapes(min_dims=2, max_dims=2, min_side=1, max_side=40))


@settings(max_examples=examples(300), deadline=None)
@given(images, st.lists(st.floats(0.0, 100.0), min_size=1, max_size=4))
def test_histogram_statistics_match_numpy(image: np.ndarray, qs: list[float]) -> None:
    hist = grey_histogram(image)
    assert hist.sum() == image.size
    assert histogram_std(hist) == pytest.approx(float(np.std(image)), abs=1e-9)
    assert histogram_percentiles(hist, tuple(qs)) == pytest.approx(
        [float(v) for v in np.percentile(image, qs)], abs=1e-9
    )


def test_a_strided_view_is_counted_as_its_own_pixels() -> None:
    rng = np.random.default_rng(3)
    full = rng.integers(0, 256, (60, 80), dtype=np.uint8)
    view = full[5:50:2, 10:70:3]
    hist = grey_histogram(view)
    assert hist.sum() == view.size
    assert histogram_percentiles(hist, (2.0, 50.0, 98.0)) == pytest.approx(
        [float(v) for v in np.percentile(view, [2.0, 50.0, 98.0])]
    )


def test_a_flat_image_has_no_spread() -> None:
    hist = grey_histogram(np.full((30, 30), 200, dtype=np.uint8))
    assert histogram_std(hist) == 0.0
    assert histogram_percentiles(hist, (0.0, 2.0, 98.0, 100.0)) == (200.0, 200.0, 200.0, 200.0)

"""Downsampled live/recorded images keep the pixel-to-sensor convention; the throttle."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from daemon.recording.images import FrameThrottle, downsample
from drivers.camera import Frame
from tests.depth import examples


@settings(max_examples=examples(40), deadline=None)
@given(st.integers(8, 300), st.integers(8, 300), st.integers(4, 64), st.sampled_from([np.uint8, np.uint16]))
def test_downsample_is_a_block_mean_with_binning_folded_in(h, w, max_side, dtype):
    rng = np.random.default_rng(h * 1000 + w)
    image = rng.integers(0, np.iinfo(dtype).max, (h, w), dtype=dtype)
    frame = Frame(image, 5, 0, 0.0, offset=(16, 8), binning=(2, 1))
    if min(h, w) < -(-max(h, w) // max_side):  # shrinking the long side would empty the short one
        with pytest.raises(ValueError, match="too thin"):
            downsample(frame, max_side)
        return
    small = downsample(frame, max_side)
    k = small.binning[1]
    assert small.binning == (2 * k, k) and small.offset == (16, 8) and small.image.dtype == dtype
    assert max(small.image.shape) <= max_side
    if k == 1:
        assert small is frame
        return
    hh, ww = small.image.shape
    assert (hh, ww) == (h // k, w // k)
    ref = image[: hh * k, : ww * k].astype(float).reshape(hh, k, ww, k).mean(axis=(1, 3))
    assert np.abs(small.image.astype(float) - ref).max() <= 1.0  # OpenCV sums in float32: within a count


def test_downsample_limits():
    frame = Frame(np.zeros((4, 400), np.uint8), 1, 0, 0.0)
    with pytest.raises(ValueError, match="too thin"):
        downsample(frame, 50)
    with pytest.raises(ValueError, match=">= 1"):
        downsample(frame, 0)
    assert downsample(frame, None) is frame


def test_throttle_period_and_no_repeats():
    throttle = FrameThrottle(0.5)
    frames = iter([Frame(np.zeros((2, 2), np.uint8), i, 0, 0.0) for i in (1, 1, 2, 3)])
    source = lambda: next(frames)  # noqa: E731
    assert throttle.take("c", source, 0.0).frame_id == 1
    assert throttle.take("c", source, 0.2) is None  # too soon: the source is not even read
    assert throttle.take("c", source, 0.6) is None  # same frame id as last time
    assert throttle.take("c", source, 0.7).frame_id == 2
    with pytest.raises(ValueError, match="> 0"):
        FrameThrottle(0)

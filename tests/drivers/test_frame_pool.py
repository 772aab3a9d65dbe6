"""The camera drivers' frame pool: a buffer comes back only once nobody holds it."""

from __future__ import annotations

import numpy as np
import pytest

from drivers.frame_pool import FramePool


def test_a_released_frame_is_reused_so_a_steady_stream_allocates_nothing() -> None:
    pool = FramePool(4)
    for k in range(200):
        frame = pool.take((48, 64), np.uint8)
        frame.fill(k % 256)
        del frame
    assert pool.allocated == 1


def test_a_frame_still_held_or_viewed_is_never_handed_out_again() -> None:
    pool = FramePool(4)
    held = pool.copy(np.full((8, 8), 7, np.uint16))
    crop = pool.copy(np.full((8, 8), 9, np.uint16))[2:4, 2:4]  # only a view survives
    ids = {id(held), id(crop.base)}
    for _ in range(20):
        other = pool.take((8, 8), np.uint16)
        assert id(other) not in ids
        other.fill(0)
        del other
    assert np.all(held == 7) and np.all(crop == 9)
    assert pool.allocated == 3


def test_more_frames_in_use_than_the_pool_keeps_are_made_afresh_not_shared() -> None:
    pool = FramePool(2)
    frames = [pool.take((4, 4), np.uint8) for _ in range(5)]
    assert len({id(f) for f in frames}) == 5
    assert pool.allocated == 5 and len(pool._buffers) == 2


def test_a_new_roi_replaces_the_free_buffers_of_the_old_shape() -> None:
    pool = FramePool(2)
    held = pool.take((4, 4), np.uint8)
    pool.take((4, 4), np.uint8)  # released at once
    big = pool.take((6, 6), np.uint8)  # the free (4, 4) buffer goes, the held one stays
    assert sorted(b.shape for b in pool._buffers) == [(4, 4), (6, 6)]
    del big
    assert pool.take((6, 6), np.uint8).shape == (6, 6)
    assert pool.allocated == 3
    del held
    first = pool.take((6, 6), np.uint8)  # the free (6, 6) buffer again
    second = pool.take((6, 6), np.uint8)  # a new one, in place of the free (4, 4) one
    assert first is not second
    assert [b.shape for b in pool._buffers] == [(6, 6), (6, 6)] and pool.allocated == 4


def test_copy_gives_native_byte_order_and_the_same_pixels() -> None:
    pool = FramePool()
    wire = np.arange(12, dtype=">u2").reshape(3, 4)  # as a big-endian camera might send it
    out = pool.copy(wire)
    assert out.dtype == np.dtype(np.uint16) and out.dtype.isnative
    assert np.array_equal(out, wire) and out.flags.c_contiguous and out.flags.writeable


def test_a_pool_needs_room_for_one_frame() -> None:
    with pytest.raises(ValueError, match="frame pool size"):
        FramePool(0)

"""Reusable pixel buffers for one camera's frames.

A camera thread that allocates a fresh 0.5 MB array for every frame, at 50 Hz, beside the
small allocations of everything else it does, lets its malloc arena fragment and grow to a
high-water mark (the hour soak: two camera arenas, ~8 MB each, in its first 25 minutes). A
pool keeps a few buffers and hands one out again once nothing but the pool refers to it:
CPython's reference count says so, and every numpy view of a buffer (a ROI crop, a
memoryview, an array that wraps it) holds a reference to it, so a frame still in use (the
loop's current one, the recorder's queue, a frozen frame kept for comparison) is never
overwritten.
"""

from __future__ import annotations

import sys

import numpy as np


class FramePool:
    """Up to ``size`` buffers reused for frames of one shape and dtype (a new shape, after a
    ROI or binning change, replaces the old buffers as they fall free). Only as many are kept
    as were ever in use at once: on the rig ~7 per camera (the pairing's last 4, the camera's
    latest, the loop's current frame, one on its way to the recorder). For one camera's
    acquisition thread: not thread-safe."""

    def __init__(self, size: int = 12) -> None:
        if size < 1:
            raise ValueError(f"frame pool size must be >= 1, got {size!r}")
        self.size = size
        self._buffers: list[np.ndarray] = []
        self.allocated = 0  #: buffers made so far (a steady pool stops counting)

    def take(self, shape: tuple[int, ...], dtype: np.dtype | type) -> np.ndarray:
        """A writable C-contiguous array of ``shape`` and ``dtype`` that nobody else holds. Its
        contents are whatever the last frame left: the caller overwrites all of it."""
        dt = np.dtype(dtype)
        shape = tuple(int(n) for n in shape)
        free = [i for i in range(len(self._buffers)) if self._free(i)]
        for i in free:
            if self._buffers[i].shape == shape and self._buffers[i].dtype == dt:
                return self._buffers[i]
        if free:  # a free buffer of another shape (an old ROI or binning) makes room
            del self._buffers[free[0]]
        buf = np.empty(shape, dt)
        self.allocated += 1
        if len(self._buffers) < self.size:
            self._buffers.append(buf)
        return buf

    def _free(self, i: int) -> bool:
        # Only the pool's list refers to it (getrefcount counts its own argument too). Indexed,
        # not iterated: a loop variable or enumerate()'s reused tuple is one reference more.
        return sys.getrefcount(self._buffers[i]) == 2

    def copy(self, image: np.ndarray) -> np.ndarray:
        """``image``'s pixels in a pool buffer (native byte order)."""
        out = self.take(image.shape, image.dtype.newbyteorder("="))
        np.copyto(out, image)
        return out

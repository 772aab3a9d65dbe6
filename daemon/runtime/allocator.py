"""Pin glibc's malloc thresholds for a process that runs for days.

By default glibc adapts two thresholds: when a block it had mmapped is freed, its *mmap
threshold* becomes that block's size (up to 32 MiB) and its *trim threshold* twice that. One
large transient, such as a 4 MB float64 temporary, thus leaves every malloc arena free to keep
up to 8 MB of freed memory resident for the rest of the process, and the camera threads' arenas
then fill up to that mark. The hour soak's RSS rose ~10 MB in such steps while live memory
(memray) stayed flat.

:func:`pin_malloc_thresholds` sets both thresholds once, at a value fitted to the largest
per-frame block (twice a frame, at least 1 MiB). That is the level glibc's own rule would settle
on from the frames alone; pinning it means no other transient can raise it. Frames stay in the
arenas, so each frame costs no mmap or page faults. Anything larger goes back to the kernel
when freed, and an arena returns any free memory at its top beyond the trim threshold.
"""

from __future__ import annotations

import ctypes
import ctypes.util
import logging
from collections.abc import Iterable
from dataclasses import dataclass
from typing import Any

_logger = logging.getLogger(__name__)

#: ``mallopt`` parameters, from glibc's ``malloc.h``.
_M_TRIM_THRESHOLD = -1
_M_MMAP_THRESHOLD = -3

MIN_THRESHOLD_BYTES = 1 << 20
#: glibc's ceiling for the mmap threshold on 64-bit (``DEFAULT_MMAP_THRESHOLD_MAX``).
MAX_THRESHOLD_BYTES = 32 << 20


@dataclass(frozen=True)
class MallocPin:
    """The thresholds set (bytes), or why none were: ``reason`` is empty when they were."""

    mmap_threshold_b: int
    trim_threshold_b: int
    reason: str = ""

    @property
    def pinned(self) -> bool:
        return not self.reason

    def describe(self) -> str:
        if not self.pinned:
            return self.reason
        return f"malloc mmap/trim thresholds pinned at {self.mmap_threshold_b / 2**20:g} MiB"


def threshold_for(largest_block_b: int) -> int:
    """Both thresholds (bytes) for a workload whose largest recurring block is
    ``largest_block_b``: twice that, rounded up to a MiB, within [1 MiB, 32 MiB]."""
    if largest_block_b < 0:
        raise ValueError(f"largest_block_b: expected bytes >= 0, got {largest_block_b}")
    mib = 1 << 20
    wanted = -(-2 * largest_block_b // mib) * mib
    return min(max(wanted, MIN_THRESHOLD_BYTES), MAX_THRESHOLD_BYTES)


def largest_frame_bytes(cameras: Iterable[Any]) -> int:
    """Bytes of the largest latest frame of ``cameras`` (objects with ``latest() -> Frame |
    None``); 0 when none has a frame yet."""
    sizes = [f.image.nbytes for f in (cam.latest() for cam in cameras) if f is not None]
    return max(sizes, default=0)


def pin_malloc_thresholds(largest_block_b: int, libc: Any | None = None) -> MallocPin:
    """Set glibc's mmap and trim thresholds to :func:`threshold_for` ``(largest_block_b)``.

    ``libc``: the C library to call (for tests); default the process's own. On a C library
    without glibc's ``mallopt`` (musl, macOS) nothing is set and the result says why."""
    threshold = threshold_for(largest_block_b)
    lib = libc if libc is not None else _process_libc()
    if lib is None or not hasattr(lib, "mallopt") or not hasattr(lib, "gnu_get_libc_version"):
        return MallocPin(0, 0, "not glibc: malloc thresholds left to the C library")
    # Trim first: setting the mmap threshold also switches off glibc's dynamic adjustment.
    for param, name in ((_M_TRIM_THRESHOLD, "M_TRIM_THRESHOLD"), (_M_MMAP_THRESHOLD, "M_MMAP_THRESHOLD")):
        if lib.mallopt(ctypes.c_int(param), ctypes.c_int(threshold)) != 1:
            _logger.warning("mallopt(%s, %d) refused", name, threshold)
            return MallocPin(0, 0, f"mallopt({name}, {threshold}) refused")
    return MallocPin(threshold, threshold)


def pin_for_cameras(cameras: Iterable[Any], libc: Any | None = None) -> MallocPin:
    """:func:`pin_malloc_thresholds` for the largest latest frame of ``cameras``, once they
    deliver. Replayed cameras are pinned like any other: the replay flake once blamed on the pin
    (tests/daemon/test_run_hardware.py, frozen frames only) was the test's recording repeating one
    image, which the loop rightly holds as a frozen sensor; the pin only shifted the timing of the
    first frames. ``libc`` as for :func:`pin_malloc_thresholds`."""
    return pin_malloc_thresholds(largest_frame_bytes(cameras), libc=libc)


def _process_libc() -> Any | None:
    try:
        return ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6")
    except OSError:
        return None

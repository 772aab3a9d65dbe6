"""Pinned glibc malloc thresholds: the values chosen, the refusals, and (in a child process, as
the setting is process-wide) that a large transient no longer ratchets what arenas keep."""

from __future__ import annotations

import json
import subprocess
import sys
from dataclasses import dataclass
from typing import Any

import numpy as np
import pytest

from daemon.runtime.allocator import (
    MAX_THRESHOLD_BYTES,
    MIN_THRESHOLD_BYTES,
    largest_frame_bytes,
    pin_for_cameras,
    pin_malloc_thresholds,
    threshold_for,
)

MIB = 1 << 20


@pytest.mark.parametrize(
    ("largest", "expected"),
    [
        (0, MIN_THRESHOLD_BYTES),
        (470_000, 1 * MIB),  # the simulated rig's binned frame
        (600_000, 2 * MIB),  # twice it is 1.2 MB: rounded up to whole MiB
        (2448 * 2050, 10 * MIB),  # a GC2450 full frame, mono8
        (2448 * 2050 * 2, 20 * MIB),  # the same in mono12 (uint16)
        (100 * MIB, MAX_THRESHOLD_BYTES),
    ],
)
def test_threshold_is_twice_the_largest_block_within_bounds(largest: int, expected: int) -> None:
    assert threshold_for(largest) == expected


def test_a_negative_size_is_refused_by_name() -> None:
    with pytest.raises(ValueError, match="largest_block_b"):
        threshold_for(-1)


@dataclass
class _Frame:
    image: np.ndarray


class _Camera:
    def __init__(self, frame: _Frame | None) -> None:
        self.frame = frame

    def latest(self) -> _Frame | None:
        return self.frame


def test_largest_frame_is_measured_from_the_cameras_latest_frames() -> None:
    cams = [
        _Camera(_Frame(np.zeros((100, 200), np.uint8))),
        _Camera(None),
        _Camera(_Frame(np.zeros((50, 50), np.uint16))),
    ]
    assert largest_frame_bytes(cams) == 20_000
    assert largest_frame_bytes([_Camera(None)]) == 0


class _FakeLibc:
    def __init__(self, answer: int = 1) -> None:
        self.calls: list[tuple[int, int]] = []
        self.answer = answer

    def gnu_get_libc_version(self) -> bytes:
        return b"2.36"

    def mallopt(self, param: Any, value: Any) -> int:
        self.calls.append((param.value, value.value))
        return self.answer


def test_both_thresholds_are_set_trim_first() -> None:
    libc = _FakeLibc()
    pin = pin_malloc_thresholds(470_000, libc=libc)
    assert pin.pinned and pin.mmap_threshold_b == pin.trim_threshold_b == MIB
    assert libc.calls == [(-1, MIB), (-3, MIB)]  # M_TRIM_THRESHOLD, then M_MMAP_THRESHOLD


def test_a_refusal_is_reported_not_raised() -> None:
    pin = pin_malloc_thresholds(470_000, libc=_FakeLibc(answer=0))
    assert not pin.pinned and "M_TRIM_THRESHOLD" in pin.reason


def test_a_c_library_without_mallopt_is_left_alone() -> None:
    pin = pin_malloc_thresholds(470_000, libc=object())
    assert not pin.pinned and "not glibc" in pin.reason


# In a child: free one 8 MiB block (glibc mmaps it, and on free raises its thresholds to 8 and
# 16 MiB unless pinned), then allocate and free 4 MiB of 64 KiB blocks in the main arena, and
# read back what the arena keeps at its top (mallinfo2.keepcost) and whether a 2 MiB block is
# then mmapped (mallinfo2.hblks).
_CHILD = r"""
import ctypes, json, sys
from daemon.runtime.allocator import pin_malloc_thresholds

class MallInfo2(ctypes.Structure):
    _fields_ = [(n, ctypes.c_size_t) for n in
                ("arena", "ordblks", "smblks", "hblks", "hblkhd", "usmblks", "fsmblks",
                 "uordblks", "fordblks", "keepcost")]

libc = ctypes.CDLL("libc.so.6")
libc.malloc.restype = ctypes.c_void_p
libc.malloc.argtypes = [ctypes.c_size_t]
libc.free.argtypes = [ctypes.c_void_p]
libc.mallinfo2.restype = MallInfo2
pinned = sys.argv[1] == "pin"
if pinned:
    assert pin_malloc_thresholds(470_000).pinned
libc.free(libc.malloc(8 << 20))
blocks = [libc.malloc(64 << 10) for _ in range(64)]
for b in reversed(blocks):
    libc.free(b)
kept = libc.mallinfo2().keepcost
before = libc.mallinfo2().hblks
two = libc.malloc(2 << 20)
mmapped = libc.mallinfo2().hblks > before
libc.free(two)
print(json.dumps({"kept": kept, "mmapped_2mib": mmapped}))
"""


def _child(mode: str) -> dict[str, Any]:
    out = subprocess.run(
        [sys.executable, "-c", _CHILD, mode], capture_output=True, text=True, timeout=60, check=True
    )
    return json.loads(out.stdout)


def test_a_large_transient_no_longer_raises_what_an_arena_keeps() -> None:
    dynamic, pinned = _child("dynamic"), _child("pin")
    # glibc's own rule: after the 8 MiB free, 4 MiB of freed blocks stay resident at the top
    # and a 2 MiB block comes from the arena. This is the behaviour the pin exists to stop.
    assert dynamic["kept"] >= 3 * MIB and not dynamic["mmapped_2mib"]
    assert pinned["kept"] < MIB and pinned["mmapped_2mib"]


def test_replayed_cameras_are_pinned_like_any_other() -> None:
    class _Replay(_Camera):
        info = type("Info", (), {"protocol": "replay"})()

    libc = _FakeLibc()
    pin = pin_for_cameras([_Camera(_Frame(np.zeros((10, 10), np.uint8))), _Replay(None)], libc=libc)
    assert pin.pinned and libc.calls == [(-1, MIB), (-3, MIB)]

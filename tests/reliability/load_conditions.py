"""What a busy machine does to the rig, read from the loop's own snapshots, for the tests whose
claims hold only on a loop that keeps its period and cameras that deliver on time: when these
conditions fail, such a test skips, saying why, instead of reading the load as a fault."""

from __future__ import annotations

from collections.abc import Sequence

from daemon.runtime.snapshot import CycleSnapshot

#: a share of cycles above which frames are "late" on this machine, not one at a time
LATE_FRAME_SHARE = 0.02


def reused_frames(snaps: Sequence[CycleSnapshot], camera: str) -> int:
    """Cycles that measured the same frame of ``camera`` as the cycle before: its next frame was
    not there in time (the camera's thread or renderer late on a busy machine), which ages the
    pair by one period, as a lost frame does."""
    ids = [s.frames[camera] for s in snaps if camera in s.frames]
    return sum(1 for a, b in zip(ids, ids[1:], strict=False) if b == a)


def frames_late(snaps: Sequence[CycleSnapshot], camera: str) -> bool:
    """More than :data:`LATE_FRAME_SHARE` of ``snaps`` reused ``camera``'s previous frame."""
    return reused_frames(snaps, camera) > LATE_FRAME_SHARE * len(snaps)

"""Helpers for the telemetry tests: snapshots, a loop stand-in that answers commands, free ports."""

from __future__ import annotations

import socket
import threading
import time

import numpy as np

from daemon.runtime.snapshot import (
    BodyPose,
    CommandInbox,
    CycleSnapshot,
    CylinderPose,
    Goal,
    LoopTiming,
    ModeEvent,
    PairSeparation,
    ok_reply,
)
from drivers.camera import Frame


def free_endpoint() -> str:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return f"tcp/127.0.0.1:{s.getsockname()[1]}"


def make_snapshot(cycle: int, mode: str = "running", distance: float = 1.2e-4) -> CycleSnapshot:
    cyl_a = CylinderPose((0.0, 0.0, 0.0), (0.0, 0.0, 1.0), 1e-3, 4e-3)
    cyl_b = CylinderPose((2e-3, 0.0, 1e-3), (1.0, 0.0, 0.0), 0.5e-3, float("inf"))
    return CycleSnapshot(
        t=cycle * 0.02,
        wall_time_ns=1_700_000_000_000_000_000 + cycle * 20_000_000,
        cycle=cycle,
        mode=mode,
        goal=Goal((1e-3, 2e-3, 3e-3)),
        bodies={"a": BodyPose(cyl_a.base_m, cyl_a.axis, (cyl_a,)),
                "b": BodyPose(cyl_b.base_m, cyl_b.axis, (cyl_b,))},
        min_distance_m=distance,
        separations=(PairSeparation("a", "b", distance, (distance, 0.0, 0.0), 0.0, "parallel"),),
        u_a=(1e-5, 0.0, 0.0), u_r=(0.0, 2e-6, 0.0), u_s=(0.0, 0.0, 0.0), u_d=(0.0, 0.0, 0.0),
        u=(1e-5, 2e-6, 0.0),
        loop=LoopTiming(0.02, 0.004, 0),
    )


def make_event(cycle: int, old: str = "idle", new: str = "running", reason: str = "new goal") -> ModeEvent:
    return ModeEvent(t=cycle * 0.02, wall_time_ns=1_700_000_000_000_000_000, cycle=cycle,
                     old_mode=old, new_mode=new, reason=reason)


def make_frame(frame_id: int, h: int = 480, w: int = 640) -> Frame:
    rng = np.random.default_rng(frame_id)
    return Frame(image=rng.integers(0, 255, (h, w), dtype=np.uint8), frame_id=frame_id,
                 device_timestamp_ns=frame_id * 20_000_000, host_timestamp=frame_id * 0.02)


class AnsweringLoop:
    """Drains a real CommandInbox at ``period_s`` and answers each command with its type name,
    like the loop would (the real loop is exercised in tests/reliability)."""

    def __init__(self, inbox: CommandInbox, period_s: float = 0.02) -> None:
        self.inbox = inbox
        self.period_s = period_s
        self.seen: list[object] = []
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)

    def __enter__(self) -> AnsweringLoop:
        self._thread.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self._stop.set()
        self._thread.join(5)

    def _run(self) -> None:
        while not self._stop.is_set():
            for command, future in self.inbox.drain():
                self.seen.append(command)
                future.set_result(ok_reply(command=type(command).__name__))
            time.sleep(self.period_s)

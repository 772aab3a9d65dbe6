"""The values crossing the loop boundary: snapshot JSON, command inbox, sink thread."""

from __future__ import annotations

import json
import math
import threading
import time

import pytest
from hypothesis import given
from hypothesis import strategies as st

from daemon.runtime.sinks import SinkDispatcher
from daemon.runtime.snapshot import (
    BodyPose,
    CommandInbox,
    CycleSnapshot,
    CylinderPose,
    EStop,
    Goal,
    LoopTiming,
    ModeEvent,
    PairSeparation,
    SetGoal,
    Status,
)


def make_snapshot(cycle: int = 1, min_distance: float | None = 3e-4) -> CycleSnapshot:
    cyl = CylinderPose((0.0, 0.0, 1e-3), (0.0, 0.0, -1.0), 985e-6, math.inf)
    return CycleSnapshot(
        t=cycle * 0.02,
        wall_time_ns=1_700_000_000_000_000_000 + cycle,
        cycle=cycle,
        mode="running",
        goal=Goal((0.0, 1e-3, 0.0)),
        bodies={"a": BodyPose(cyl.base_m, cyl.axis, (cyl,))},
        min_distance_m=min_distance,
        separations=(PairSeparation("a", "b", 3e-4, (0.0, 0.0, 3e-4), 0.0, "II.1"),),
        u_a=(1e-5, 0.0, 0.0),
        u_r=(0.0, 0.0, 0.0),
        u_s=(0.0, 0.0, 0.0),
        u_d=(0.0, 0.0, 0.0),
        u=(1e-5, 0.0, 0.0),
        loop=LoopTiming(0.02, 0.003, 0),
    )


def test_snapshot_json_round_trips_through_strict_json() -> None:
    data = make_snapshot().to_json_dict()
    text = json.dumps(data, allow_nan=False)  # raises on inf/NaN
    back = json.loads(text)
    assert back["mode"] == "running"
    assert back["goal"] == {"position_m": [0.0, 1e-3, 0.0], "posture_rad": None}
    assert back["bodies"]["a"]["cylinders"][0]["length_m"] is None  # semi-infinite
    assert back["separations"][0]["vector_m"] == [0.0, 0.0, 3e-4]
    assert back["forces"]["u"] == [1e-5, 0.0, 0.0]
    assert back["loop"] == {"period_s": 0.02, "compute_s": 0.003, "overruns": 0}
    assert set(back) >= {"t", "cycle", "mode", "goal", "bodies", "min_distance_m", "separations"}


def test_no_pairs_gives_null_min_distance() -> None:
    assert make_snapshot(min_distance=None).to_json_dict()["min_distance_m"] is None


@given(st.lists(st.floats(allow_nan=True, allow_infinity=True), min_size=3, max_size=3))
def test_goal_accepts_only_finite_positions(values: list[float]) -> None:
    if all(math.isfinite(v) for v in values):
        assert SetGoal(tuple(values)).goal().position_m == tuple(values)
    else:
        with pytest.raises(ValueError, match="finite"):
            SetGoal(tuple(values))


def test_goal_refuses_wrong_lengths() -> None:
    with pytest.raises(ValueError, match="3 numbers"):
        Goal((1.0, 2.0))
    with pytest.raises(ValueError, match="2 numbers"):
        Goal((1.0, 2.0, 3.0), (0.1,))


def test_inbox_is_bounded_and_answers_at_once_when_full() -> None:
    inbox = CommandInbox(capacity=2)
    first, second, third = (inbox.submit(Status()) for _ in range(3))
    assert not first.done() and not second.done()
    assert third.result(timeout=0) == {"ok": False, "error": "busy: 2 commands already waiting"}
    drained = inbox.drain()
    assert [type(c) for c, _ in drained] == [Status, Status]
    assert inbox.drain() == []


def test_inbox_refuses_unknown_objects_and_closes_cleanly() -> None:
    inbox = CommandInbox()
    assert inbox.submit("estop").result(timeout=0)["ok"] is False  # type: ignore[arg-type]
    pending = inbox.submit(EStop())
    inbox.close("daemon is stopping")
    assert pending.result(timeout=0) == {"ok": False, "error": "daemon is stopping"}
    assert inbox.submit(EStop()).result(timeout=0)["error"] == "daemon is stopping"


def test_inbox_from_many_threads_keeps_every_command() -> None:
    inbox = CommandInbox(capacity=10_000)

    def flood() -> None:
        for _ in range(200):
            inbox.submit(Status())

    threads = [threading.Thread(target=flood) for _ in range(4)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    total = 0
    while batch := inbox.drain(limit=64):
        total += len(batch)
    assert total == 800


class RecordingSink:
    def __init__(self, gate: threading.Event | None = None) -> None:
        self.snapshots: list[int] = []
        self.events: list[str] = []
        self.closed = False
        self.gate = gate

    def publish(self, snapshot: CycleSnapshot) -> None:
        if self.gate is not None:
            self.gate.wait(5.0)
        self.snapshots.append(snapshot.cycle)

    def on_event(self, event: ModeEvent) -> None:
        self.events.append(event.reason)

    def close(self) -> None:
        self.closed = True


class BrokenSink:
    def publish(self, snapshot: CycleSnapshot) -> None:
        raise RuntimeError("boom")

    def on_event(self, event: ModeEvent) -> None:
        raise RuntimeError("boom")

    def close(self) -> None:
        pass


def test_slow_sink_catches_up_on_every_snapshot_and_event() -> None:
    """A sink stalled for a while (a starved thread) gets every cycle afterwards, in order:
    a recording must not skip states."""
    gate = threading.Event()
    sink = RecordingSink(gate)
    dispatcher = SinkDispatcher([BrokenSink(), sink])
    dispatcher.start()
    t0 = time.monotonic()
    for cycle in range(1, 101):  # the sink is blocked: offers must not block
        dispatcher.offer(make_snapshot(cycle))
        if cycle % 10 == 0:
            dispatcher.event(ModeEvent(cycle * 0.02, 0, cycle, "running", "hold", f"r{cycle}"))
    assert time.monotonic() - t0 < 1.0
    gate.set()
    dispatcher.stop()
    assert sink.closed
    assert sink.snapshots == list(range(1, 101)) and dispatcher.dropped_snapshots == 0
    assert sink.events == [f"r{c}" for c in range(10, 101, 10)]


def test_a_sink_stalled_beyond_the_queue_loses_the_oldest_snapshots_only() -> None:
    gate = threading.Event()
    sink = RecordingSink(gate)
    dispatcher = SinkDispatcher([sink], max_snapshots=30)
    dispatcher.start()
    dispatcher.offer(make_snapshot(0))  # taken by the thread, which then blocks on the gate
    deadline = time.monotonic() + 5.0
    while dispatcher._snapshots and time.monotonic() < deadline:
        time.sleep(0.001)
    for cycle in range(1, 101):
        dispatcher.offer(make_snapshot(cycle))
    gate.set()
    dispatcher.stop()
    assert sink.snapshots == [0, *range(71, 101)] and dispatcher.dropped_snapshots == 70

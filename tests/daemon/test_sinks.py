"""SinkQueue: the hand-off between a sink's caller and the sink's own thread (recorder, zenoh
server, Foxglove live view)."""

from __future__ import annotations

import threading

import pytest

from daemon.runtime.sink_queue import Batch, SinkQueue


def _taker(q: SinkQueue[str, str], timeout: float | None) -> tuple[threading.Thread, list[Batch[str, str]]]:
    got: list[Batch[str, str]] = []
    t = threading.Thread(target=lambda: got.append(q.take(timeout)), daemon=True)
    t.start()
    return t, got


def test_latest_wins_keeps_the_newest_snapshot_and_every_event() -> None:
    q: SinkQueue[str, str] = SinkQueue(max_snapshots=1)
    assert q.put_snapshot("s1") is False
    assert q.put_event("e1") is False
    assert q.put_snapshot("s2") is True  # replaced s1
    assert q.put_snapshot("s3") is True  # replaced s2
    batch = q.take(0)
    assert batch.snapshots == ["s3"] and batch.latest == "s3"
    assert batch.events == ["e1"]
    assert batch.items == ["e1", "s3"]
    assert not batch.stopping
    assert q.take(0).items == []  # taken whole
    assert q.put_snapshot("s4") is False  # the slot is free again


def test_bounded_queue_drops_the_oldest_snapshot_but_no_event() -> None:
    q: SinkQueue[int, str] = SinkQueue(max_snapshots=3)
    q.put_event("e0")
    dropped = [q.put_snapshot(cycle) for cycle in range(10)]
    q.put_event("e1")
    assert dropped == [False] * 3 + [True] * 7
    assert q.pending() == ["e0", 7, 8, 9, "e1"]
    batch = q.take(0)
    assert batch.items == ["e0", 7, 8, 9, "e1"]
    assert batch.snapshots == [7, 8, 9] and batch.events == ["e0", "e1"]


def test_event_bound_drops_the_oldest_event_only() -> None:
    q: SinkQueue[str, int] = SinkQueue(max_snapshots=1, max_events=2)
    q.put_snapshot("s")
    assert [q.put_event(i) for i in range(4)] == [False, False, True, True]
    assert q.pending() == ["s", 2, 3]


def test_unbounded_events_are_all_kept() -> None:
    q: SinkQueue[str, int] = SinkQueue(max_snapshots=1)
    assert not any(q.put_event(i) for i in range(5000))
    assert q.take(0).events == list(range(5000))


def test_take_waits_for_a_put() -> None:
    q: SinkQueue[str, str] = SinkQueue()
    t, got = _taker(q, None)  # no timeout: only a put (or stop) can end the wait
    q.put_snapshot("s")
    t.join(30.0)
    assert not t.is_alive()
    assert got[0].snapshots == ["s"] and not got[0].stopping


def test_stop_wakes_a_waiting_take_and_every_later_one() -> None:
    q: SinkQueue[str, str] = SinkQueue()
    t, got = _taker(q, None)
    q.stop()
    t.join(30.0)
    assert not t.is_alive()
    assert got[0].stopping and got[0].items == []
    assert q.stopping
    q.put_event("late")  # still delivered to a last take
    last = q.take(None)  # returns without waiting: stopping
    assert last.stopping and last.events == ["late"]


def test_timeout_gives_an_empty_batch() -> None:
    q: SinkQueue[str, str] = SinkQueue()
    batch = q.take(0.01)
    assert batch.items == [] and batch.latest is None and not batch.stopping


@pytest.mark.parametrize(("snapshots", "events"), [(0, None), (1, 0), (-1, 5)])
def test_bounds_must_be_positive(snapshots: int, events: int | None) -> None:
    with pytest.raises(ValueError, match="bounds must be >= 1"):
        SinkQueue(max_snapshots=snapshots, max_events=events)

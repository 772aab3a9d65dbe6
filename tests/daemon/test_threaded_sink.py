"""ThreadedSink: the hand-off and worker thread the recorder and the zenoh server share. A fake
worker that the test stalls and releases with events stands in for their disk and network;
nothing here asserts on time (a timeout only keeps a broken build from hanging)."""

from __future__ import annotations

import threading
from collections.abc import Callable, Iterator

import pytest

from daemon.runtime.sink_queue import Batch
from daemon.runtime.threaded_sink import ThreadedSink

GUARD_S = 30.0  # how long a wait may take before the test fails instead of hanging


class FakeSink(ThreadedSink[str, str]):
    """Records every batch; ``release`` cleared stalls the worker inside ``_drain`` (``entered``
    says it got there); a batch holding an item of ``fail_on`` raises (after being recorded)."""

    def __init__(self, max_snapshots: int = 1, max_events: int | None = None) -> None:
        super().__init__("microrig-test-sink", max_snapshots, max_events, join_timeout_s=GUARD_S)
        self.batches: list[Batch[str, str]] = []
        self.workers: list[threading.Thread] = []
        self.entered = threading.Event()
        self.release = threading.Event()
        self.release.set()
        self.fail_on: set[str] = set()
        self.dropped_snapshots = 0
        self.dropped_events = 0

    def _drain(self, batch: Batch[str, str]) -> None:
        self.workers.append(threading.current_thread())
        self.batches.append(batch)
        self.entered.set()
        assert self.release.wait(GUARD_S)
        if self.fail_on.intersection(batch.items):
            raise ValueError(f"cannot write {batch.items}")

    def _snapshot_dropped(self) -> None:
        self.dropped_snapshots += 1

    def _event_dropped(self) -> None:
        self.dropped_events += 1

    def delivered(self) -> list[str]:
        return [item for batch in self.batches for item in batch.items]


class CountingSink(FakeSink):
    """Outlives a failing batch, as the recorder does: counts it and goes on."""

    def __init__(self) -> None:
        super().__init__()
        self.errors: list[Exception] = []

    def _drain_failed(self, err: Exception) -> None:
        self.errors.append(err)


@pytest.fixture
def stalled() -> Iterator[FakeSink]:
    """A started sink (3 snapshots, 2 events) whose worker holds "s0" and is stalled on it."""
    sink = FakeSink(max_snapshots=3, max_events=2)
    sink.release.clear()
    sink.start()
    sink.publish("s0")
    assert sink.entered.wait(GUARD_S)
    yield sink
    sink.release.set()
    sink.close()


def _call(target: Callable[[], object]) -> None:
    """Run ``target`` on a thread of its own (the dispatcher's, in the daemon) and require that
    it returns: it must not wait for the worker."""
    caller = threading.Thread(target=target, daemon=True)
    caller.start()
    caller.join(GUARD_S)
    assert not caller.is_alive(), "publish/on_event waited for the worker"


def test_publish_and_on_event_return_while_the_worker_is_stalled(stalled: FakeSink) -> None:
    def flood() -> None:
        for i in range(1, 101):
            stalled.publish(f"s{i}")
        for i in range(5):
            stalled.on_event(f"e{i}")

    _call(flood)
    assert not stalled.release.is_set() and stalled.delivered() == ["s0"]  # still stalled on s0
    # The documented policy: the oldest snapshot past 3 and the oldest event past 2 go, counted.
    assert (stalled.dropped_snapshots, stalled.dropped_events) == (97, 3)
    stalled.release.set()
    stalled.close()
    assert stalled.delivered() == ["s0", "s98", "s99", "s100", "e3", "e4"]


@pytest.mark.parametrize(("max_snapshots", "kept"), [(1, ["s9"]), (4, ["s6", "s7", "s8", "s9"])])
def test_snapshots_past_the_bound_drop_the_oldest_and_unbounded_events_never_drop(
    max_snapshots: int, kept: list[str]
) -> None:
    sink = FakeSink(max_snapshots=max_snapshots, max_events=None)  # not started: nothing drains
    for i in range(10):
        sink.publish(f"s{i}")
    for i in range(1000):
        sink.on_event(f"e{i}")
    assert sink.dropped_snapshots == 10 - max_snapshots and sink.dropped_events == 0
    sink.start()
    sink.close()
    assert sink.delivered() == kept + [f"e{i}" for i in range(1000)]


def test_close_drains_what_is_queued_then_joins_the_worker() -> None:
    sink = FakeSink(max_snapshots=10)
    sink.on_event("e0")
    sink.publish("s0")
    sink.start()
    sink.publish("s1")
    sink.close()  # returns only once the last batch was handled and the worker ended
    assert sink.delivered() == ["e0", "s0", "s1"]
    assert sink.batches[-1].stopping and not any(b.stopping for b in sink.batches[:-1])
    assert {t.name for t in sink.workers} == {"microrig-test-sink"}
    assert not any(t.is_alive() for t in sink.workers)
    handled = len(sink.batches)
    sink.close()  # twice is harmless (the composition root closes a sink the dispatcher closed)
    assert len(sink.batches) == handled


def test_close_waits_for_a_stalled_worker_to_finish_its_batch(stalled: FakeSink) -> None:
    stalled.publish("s1")  # queued behind the stalled batch
    closer = threading.Thread(target=stalled.close, daemon=True)
    closer.start()
    stalled.release.set()
    closer.join(GUARD_S)
    assert not closer.is_alive()
    assert stalled.delivered() == ["s0", "s1"] and stalled.batches[-1].stopping


def test_a_second_start_is_refused() -> None:
    with FakeSink() as sink, pytest.raises(RuntimeError, match="microrig-test-sink already started"):
        sink.start()


def test_by_default_an_exception_in_the_worker_ends_it(monkeypatch: pytest.MonkeyPatch) -> None:
    reported: list[threading.ExceptHookArgs] = []
    monkeypatch.setattr(threading, "excepthook", reported.append)
    sink = FakeSink()
    sink.fail_on = {"s0"}
    sink.start()
    sink.publish("s0")
    assert sink.entered.wait(GUARD_S)
    sink.workers[0].join(GUARD_S)
    assert not sink.workers[0].is_alive()
    assert [(r.exc_type, r.thread.name if r.thread else None) for r in reported] == [
        (ValueError, "microrig-test-sink")]
    _call(lambda: [sink.publish(f"s{i}") for i in range(1, 5)])  # still never waits
    sink.close()
    assert sink.delivered() == ["s0"] and sink.dropped_snapshots == 3


def test_a_subclass_that_counts_failures_keeps_its_worker() -> None:
    sink = CountingSink()
    sink.fail_on = {"bad"}
    sink.publish("bad")
    sink.start()
    assert sink.entered.wait(GUARD_S)  # the worker took "bad": what comes now is a later batch
    sink.publish("good")
    sink.close()
    assert sink.delivered() == ["bad", "good"] and sink.batches[-1].stopping
    assert [str(err) for err in sink.errors] == ["cannot write ['bad']"]

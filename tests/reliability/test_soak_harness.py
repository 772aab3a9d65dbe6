"""The soak's own measuring parts on made-up inputs: they must be able to say FAIL (a
collision, a leak, a fault the loop never named), or the soak's PASS would mean nothing."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from daemon.runtime.snapshot import ZERO5, CycleSnapshot, LoopTiming, ModeEvent, PairSeparation
from tests.depth import examples
from tests.soak.recorder import SoakSink, Watch, memory_figures


def make_snapshot(
    cycle: int,
    mode: str = "running",
    distance: float = 1.2e-4,
    faults: tuple[str, ...] = (),
    penetration: float = 0.0,
) -> CycleSnapshot:
    pair = PairSeparation("a", "b", distance, (distance, 0.0, 0.0), penetration, "parallel")
    return CycleSnapshot(
        t=cycle * 0.02,
        wall_time_ns=0,
        cycle=cycle,
        mode=mode,
        goal=None,
        bodies={},
        min_distance_m=distance,
        separations=(pair,),
        u_a=ZERO5,
        u_r=ZERO5,
        u_s=ZERO5,
        u_d=ZERO5,
        u=ZERO5,
        loop=LoopTiming(0.02, 0.004, 0),
        faults=faults,
    )


def _event(cycle: int, old: str, new: str, reason: str) -> ModeEvent:
    return ModeEvent(cycle * 0.02, 0, cycle, old, new, reason)


def test_sink_counts_collisions_and_the_minimum_gap_and_forwards_everything(capture_sink) -> None:
    fwd = capture_sink
    sink = SoakSink(capacity=8, nominal_period_s=0.02, forward=fwd)
    sink.offer(make_snapshot(1, distance=1.2e-4))
    assert sink.collisions == 0 and sink.min_distance == pytest.approx(1.2e-4)
    sink.offer(make_snapshot(2, distance=0.0))  # touching counts as no collision (distance 0)
    assert sink.collisions == 0
    sink.offer(make_snapshot(3, distance=-1e-6))
    assert sink.collisions == 1 and sink.first_collision.cycle == 3
    sink.offer(make_snapshot(4, distance=0.0, penetration=2e-6))  # overlap reported as depth
    assert sink.collisions == 2 and sink.min_distance == pytest.approx(-2e-6)
    assert [s.cycle for s in fwd.snapshots] == [1, 2, 3, 4]


def test_sink_rings_keep_the_latest_cycles_only() -> None:
    sink = SoakSink(capacity=4, nominal_period_s=0.02)
    for i in range(10):
        sink.offer(make_snapshot(i))
    compute, period = sink.timing()
    assert len(compute) == 4 and len(period) == 3 and sink.n == 10


def test_watch_finds_the_first_cycle_and_the_hold_event_naming_the_fault() -> None:
    sink = SoakSink(capacity=16, nominal_period_s=0.02)
    watch = Watch(after=5)
    sink.watch = watch
    quiet = make_snapshot(6)
    sink.offer(quiet)
    held = make_snapshot(7, mode="hold", faults=("device fault on upper: timeout",))
    sink.offer(held)
    sink.event(_event(7, "running", "hold", "device fault on upper: timeout"))
    assert watch.hit("device fault on upper") is held
    assert watch.event("device fault on upper").cycle == 7
    assert watch.hit("stale frame") is None and watch.event("stale frame") is None
    assert watch.holds == 1


@settings(max_examples=examples(30), deadline=None)
@given(
    slope_mb_per_h=st.floats(-50.0, 200.0),
    base_mb=st.floats(50.0, 500.0),
)
def test_memory_slope_and_spread_are_recovered_from_samples(slope_mb_per_h: float, base_mb: float) -> None:
    t = np.arange(0.0, 600.0, 2.0)  # 10 minutes every 2 s
    rss = (base_mb + slope_mb_per_h * t / 3600.0) * 2**20
    m = memory_figures(t, rss, t0=0.0, warmup_s=60.0)
    assert m.slope_mb_per_h == pytest.approx(slope_mb_per_h, abs=1e-6)
    assert m.spread_mb == pytest.approx(abs(slope_mb_per_h) * (598.0 - 60.0) / 3600.0, abs=1e-6)
    assert m.samples == len(t[t >= 60.0])


def test_memory_figures_refuse_a_run_too_short_for_them() -> None:
    with pytest.raises(ValueError, match="warm-up"):
        memory_figures(np.array([0.0, 1.0]), np.array([1.0, 1.0]), t0=0.0, warmup_s=5.0)

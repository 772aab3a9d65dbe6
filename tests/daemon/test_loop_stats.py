"""The loop's statistics window: percentiles of the first cycles, in memory that does not grow."""

from __future__ import annotations

import tracemalloc

import numpy as np

from daemon.runtime.loop import LoopStats


def test_keeps_the_first_window_of_cycles_in_order_and_then_stops() -> None:
    stats = LoopStats(window=5)
    for k in range(8):
        stats.keep(k * 1e-3, 0.02 + k * 1e-6)
    assert stats.compute_s.tolist() == [0.0, 1e-3, 2e-3, 3e-3, 4e-3]
    assert np.allclose(stats.period_s, [0.02 + k * 1e-6 for k in range(5)], rtol=0.0, atol=1e-15)


def test_an_empty_window_has_no_samples() -> None:
    stats = LoopStats(window=3)
    assert len(stats.compute_s) == 0 and len(stats.period_s) == 0


def test_filling_the_window_allocates_nothing() -> None:
    # The daemon runs for days: what the loop keeps per cycle must be allocated up front
    # (the old lists of Python floats grew by ~11 MB/h for the window's first 20 minutes).
    stats = LoopStats(window=20_000)
    tracemalloc.start()
    try:
        before = tracemalloc.get_traced_memory()[0]
        for k in range(20_000):
            stats.keep(k * 1e-7, 0.02 + k * 1e-9)  # fresh float objects, as the loop's are
        grown = tracemalloc.get_traced_memory()[0] - before
    finally:
        tracemalloc.stop()
    assert grown < 10_000  # bytes; 20 000 Python floats alone would be ~640 kB
    assert len(stats.compute_s) == 20_000

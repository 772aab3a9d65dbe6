"""The soak's short form in ``make test`` (issue 7): ~35 s of the daemon on the simulated rig
with random goals and a random fault every ~2.5 s (tests.soak.harness, seeded). Asserts
behaviour only: no collision, every injected fault followed by hold + event + recovery, and
bounded memory growth. Overruns and timing are printed, not asserted (CI is noisy)."""

from __future__ import annotations

import json

from tests.soak.__main__ import format_report
from tests.soak.harness import SoakOptions, run_soak

#: RSS may move this much after the warm-up (MB): generous (the arenas of a 2-core CI box
#: breathe), yet a leak of ~10 kB per cycle (the size of a few snapshots) exceeds it.
MAX_RSS_SPREAD_MB = 16.0


def test_short_soak_survives_every_fault_without_collision_or_leak(tmp_path) -> None:
    report = run_soak(
        SoakOptions(duration_s=35.0, seed=7, fault_every_s=2.5, warmup_s=10.0, rss_interval_s=0.5)
    )
    text = format_report(report)
    print(text)  # overruns and timing figures, shown with -s or on failure
    (tmp_path / "soak.json").write_text(json.dumps(report.to_json_dict(), indent=2))

    assert report.cycles > 0 and report.goals_given >= 1, text
    assert len(report.faults) >= 4, f"too few faults injected to mean anything\n{text}"
    failed = [f"{f.kind} ({f.detail}): {f.note}" for f in report.faults if not f.survived]
    assert not failed, "\n".join(failed) + "\n" + text
    assert not report.stuck_holds, text
    assert report.collisions == 0, text
    assert report.min_true_gap_m is not None and report.min_true_gap_m > 0.0, text
    assert report.malloc.startswith("malloc mmap/trim thresholds pinned at"), text  # as the daemon
    m = report.memory
    assert m.spread_mb <= MAX_RSS_SPREAD_MB, text
    assert m.end_mb - m.start_mb <= MAX_RSS_SPREAD_MB, text

"""A recording process to be killed: ``python -m tests.recording.record_child PATH``.
Feeds 50 Hz snapshots to a recorder (flush every 0.25 s) and prints ``FLUSHED <cycle>``
whenever a flush has put a newer cycle on disk. Runs until killed (at most 60 s)."""

from __future__ import annotations

import sys
import time
from pathlib import Path

from daemon.recording.recorder import McapRecorder, RecorderOptions
from tests.telemetry.fakes import make_frame, make_snapshot


def main() -> int:
    n = {"frame": 0}

    def camera():
        n["frame"] += 1
        return make_frame(n["frame"], 120, 160)

    rec = McapRecorder(Path(sys.argv[1]), {"cam0": camera},
                       RecorderOptions(flush_interval_s=0.25, image_period_s=0.05))
    rec.start()
    if rec.recovery is not None:
        print("RECOVERED", rec.recovery.summary(), flush=True)
    shown = -1
    deadline = time.monotonic() + 60
    cycle = 0
    while time.monotonic() < deadline:
        rec.publish(make_snapshot(cycle))
        cycle += 1
        if rec.stats.last_flushed_cycle != shown:
            shown = rec.stats.last_flushed_cycle
            print("FLUSHED", shown, flush=True)
        time.sleep(0.02)
    rec.close()
    return 0


if __name__ == "__main__":
    sys.exit(main())

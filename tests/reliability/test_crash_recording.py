"""SIGKILL a recording process: the file is readable up to its last flush, and the next start
recovers it, says so, and records on."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
from pathlib import Path

from mcap.reader import make_reader

from daemon.recording.reader import ScanResult, is_finished, iter_messages
from daemon.recording.recorder import McapRecorder, RecorderOptions
from tests.telemetry.fakes import make_snapshot

REPO = Path(__file__).resolve().parents[2]


def start_child(path: Path) -> subprocess.Popen:
    env = {**os.environ, "PYTHONPATH": str(REPO)}
    return subprocess.Popen([sys.executable, "-m", "tests.recording.record_child", str(path)],
                            stdout=subprocess.PIPE, text=True, cwd=REPO, env=env)


def kill_after_flushes(proc: subprocess.Popen, flushes: int) -> int:
    """Read FLUSHED lines until ``flushes`` flushes with data; SIGKILL at once; the last cycle."""
    seen, last = 0, -1
    try:
        for line in proc.stdout:
            if line.startswith("FLUSHED"):
                cycle = int(line.split()[1])
                if cycle > last:  # the first report, -1, is the empty start-up flush
                    seen, last = seen + 1, cycle
                if seen >= flushes:
                    break
    finally:
        proc.send_signal(signal.SIGKILL)
        proc.wait(10)
    assert proc.returncode == -signal.SIGKILL
    return last


def test_sigkill_loses_only_what_was_not_flushed(tmp_path):
    path = tmp_path / "rig.mcap"
    last = kill_after_flushes(start_child(path), flushes=3)
    assert last > 0 and not is_finished(path)
    scan = ScanResult()
    cycles = [m.json()["cycle"] for m in iter_messages(path, {"/microrig/state"}, scan)]
    # Every cycle up to the last reported flush is there, in order, without gaps.
    assert cycles[: last + 1] == list(range(last + 1))
    assert cycles == list(range(len(cycles)))
    images = list(iter_messages(path, {"/camera/cam0/image"}))
    assert images, "throttled frames were recorded too"

    # The next start recovers the file, says so, and records normally.
    rec = McapRecorder(path, options=RecorderOptions(image_period_s=None))
    rec.start()
    for cycle in range(3):
        rec.publish(make_snapshot(cycle))
    rec.close()
    report = rec.recovery
    assert report is not None and not report.was_finished and report.scan.messages >= last + 1
    assert "was not finished" in report.summary()
    with open(report.moved_to, "rb") as f:  # the recovered file has an index now
        recovered = [m for _, c, m in make_reader(f).iter_messages() if c.topic == "/microrig/state"]
    assert len(recovered) == len(cycles)
    assert [m.json()["cycle"] for m in iter_messages(path, {"/microrig/state"})] == [0, 1, 2]


def test_a_second_kill_during_the_next_recording_is_recovered_too(tmp_path):
    path = tmp_path / "rig.mcap"
    kill_after_flushes(start_child(path), flushes=1)
    proc = start_child(path)
    first = proc.stdout.readline()
    assert first.startswith("RECOVERED") and "was not finished" in first
    kill_after_flushes(proc, flushes=1)
    assert is_finished(tmp_path / "rig.1.mcap") and not is_finished(path)
    assert list(iter_messages(path, {"/microrig/state"}))

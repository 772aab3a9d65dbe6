"""Load (issue 7): a 1 kHz flood of commands and queries over zenoh from another process, and a
subscriber far slower than the loop, do not disturb the running daemon's loop period.

The daemon is ``microrig run`` on the simulated rig (the real loop, telemetry and command
path) on a loopback port; the load comes from ``tests.telemetry.flood`` in its own process,
which observes the loop's own per-cycle ``period_s`` and ``overruns`` from the state stream in a
quiet baseline window and again during the flood. The flood is bounded: 2000 queries in 2 s.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from daemon.telemetry.client import ClientError, RigClient
from tests.telemetry.fakes import free_endpoint

REPO = Path(__file__).resolve().parents[2]
PERIOD = 0.02
WINDOW_S = 2.0  # the flood and the baseline window


def wait_ready(ep: str, proc: subprocess.Popen, timeout: float = 60.0) -> None:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        assert proc.poll() is None, proc.stderr.read()
        try:
            with RigClient(ep, "sim", connect_timeout_s=0.5) as client:
                if client.command("status", timeout_s=1.0)["ok"]:
                    return
        except ClientError:
            time.sleep(0.2)
    pytest.fail("daemon did not answer status in time")


def deviation_p95(samples) -> float:
    devs = sorted(abs(period - PERIOD) for _, period, _ in samples)
    return devs[int(0.95 * (len(devs) - 1))]


def overruns(samples) -> int:
    return samples[-1][2] - samples[0][2]


@pytest.fixture
def daemon():
    ep = free_endpoint()
    env = {**os.environ, "PYTHONPATH": str(REPO)}
    proc = subprocess.Popen(
        [sys.executable, "-m", "daemon", "run", "--duration", "60", "--listen", ep, "--json"],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        cwd=REPO,
        env=env,
    )
    try:
        wait_ready(ep, proc)
        yield ep, proc
    finally:
        if proc.poll() is None:
            proc.send_signal(signal.SIGTERM)
            try:
                proc.wait(20)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait(5)


def test_flood_and_slow_subscriber_leave_the_loop_period_alone(daemon):
    ep, proc = daemon
    env = {**os.environ, "PYTHONPATH": str(REPO)}
    flood = subprocess.run(
        [
            sys.executable,
            "-m",
            "tests.telemetry.flood",
            "--connect",
            ep,
            "--rate",
            "1000",
            "--window",
            str(WINDOW_S),
            "--slow",
            "0.2",
        ],
        capture_output=True,
        text=True,
        cwd=REPO,
        env=env,
        timeout=90,
    )
    assert flood.returncode == 0, flood.stderr
    r = json.loads(flood.stdout)

    # The load was what it claims: 2000 queries, from another process, in about 2 s. A machine
    # too busy to send them within 1.5 times that, or to run the loop on time with no load at
    # all, cannot give this test its conditions: it skips and says why (neither pass nor fail).
    counts = r["counts"]
    assert counts["sent"] == 2000
    base, loaded = r["baseline"], r["flood"]
    if r["flood_seconds"] >= 1.5 * WINDOW_S:
        pytest.skip(f"machine too busy: the flood process needed {r['flood_seconds']:.2f} s for 2000 queries "
                    f"(meant {WINDOW_S:g} s)")
    if overruns(base) > 0.1 * len(base):
        pytest.skip(f"machine too busy: {overruns(base)} overruns in the quiet {WINDOW_S:g} s baseline")
    print(f"flood: 2000 queries in {r['flood_seconds']:.2f} s")
    # Every query to an existing command was answered (4 of 5 kinds; "launch" has no queryable):
    # status/stop accepted, malformed goals refused with a reason, no zenoh errors, no losses.
    assert counts["ok"] + counts["refused"] == 2000 * 4 // 5
    assert counts["refused"] >= 2000 * 2 // 5 and counts["error_replies"] == 0
    # The slow subscriber received samples (it was really subscribed), far fewer than 50 Hz.
    assert 0 < r["slow_seen"] < 50

    # A fast observer next to the slow subscriber still saw most cycles.
    assert len(loaded) >= 0.8 * WINDOW_S / PERIOD
    # The loop's own timing during the flood: no more overruns than in the quiet baseline, and its
    # period jitter stays within the baseline's plus 2 ms (both measured on this machine now).
    figures = (f"overruns baseline {overruns(base)} flood {overruns(loaded)}; p95 |period - 20 ms| "
               f"baseline {deviation_p95(base) * 1e3:.2f} ms flood {deviation_p95(loaded) * 1e3:.2f} ms")
    # A real disturbance (commands handled on the loop thread, a blocking publisher) costs tens of
    # overruns in 2 s; a couple are what a shared 2-core CI machine does anyway.
    assert overruns(loaded) <= overruns(base) + 2, figures
    assert deviation_p95(loaded) <= deviation_p95(base) + 2e-3, figures
    # The daemon came through: alive, idle (malformed goals never moved anything), answering.
    final = r["final_status"]
    assert final and final[0]["ok"] and final[0]["mode"] == "idle"
    assert proc.poll() is None

"""Queries must not reach the loop's time (issue 19, section 5).

``microrig run`` on the simulated rig (the real loop, telemetry and command path) on a loopback
port; the load comes from ``tests.telemetry.query_flood`` in its own process, which reads the
loop's own per-cycle ``compute_s`` and ``overruns`` from the state stream in a quiet baseline
window, again while a viewer's session fires 1000 ``status`` queries per second and another
session sends 20 payloads of 50 MB (to ``status`` and ``goal``), and in a second quiet window
after. Bounded: 5 s of flood, 5000 queries, 1 GB in all, loopback only. The verdict compares the
flood with the quiet windows of the same run, which bracket it; a machine that cannot keep a
quiet 50 Hz, or whose other load changed between the two quiet windows, skips, saying why.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
from pathlib import Path

import pytest

from tests.reliability.test_load_zenoh import wait_ready
from tests.telemetry.fakes import free_endpoint

REPO = Path(__file__).resolve().parents[2]
PERIOD = 0.02
WINDOW = 5.0
RATE = 1000
BIG = 20
BIG_BYTES = 50_000_000
STATUS_FIELDS = {"ok", "mode", "goal", "faults", "realtime", "loop", "version"}


def p99(samples) -> float:
    values = sorted(compute for _, compute, _ in samples)
    return values[int(0.99 * (len(values) - 1))]


def overruns(samples) -> int:
    return samples[-1][2] - samples[0][2]


@pytest.fixture(scope="module")
def flood(tmp_path_factory):
    """One daemon, one quiet baseline and one flood for the module's tests: (result, figures)."""
    ep = free_endpoint()
    env = {**os.environ, "PYTHONPATH": str(REPO)}
    sock = tmp_path_factory.mktemp("flood") / "estop.sock"
    proc = subprocess.Popen(
        [sys.executable, "-m", "daemon", "run", "--duration", "90", "--listen", ep, "--json",
         "--no-foxglove", "--estop-socket", str(sock)],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        cwd=REPO,
        env=env,
    )
    try:
        wait_ready(ep, proc)
        load = subprocess.run(
            [sys.executable, "-m", "tests.telemetry.query_flood", "--connect", ep, "--rate", str(RATE),
             "--window", str(WINDOW), "--big", str(BIG), "--big-bytes", str(BIG_BYTES),
             "--pid", str(proc.pid)],
            capture_output=True,
            text=True,
            cwd=REPO,
            env=env,
            timeout=120,
        )
        alive = proc.poll() is None
    finally:
        if proc.poll() is None:
            proc.send_signal(signal.SIGTERM)
            try:
                proc.wait(20)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait(5)
    assert load.returncode == 0, load.stderr
    r = json.loads(load.stdout)
    r["daemon_alive"] = alive
    base, flooded, after = r["baseline"], r["flood"], r["after"]
    figures = (
        f"overruns baseline {overruns(base)} flood {overruns(flooded)} after {overruns(after)}; "
        f"compute p99 baseline {p99(base) * 1e3:.2f} ms flood {p99(flooded) * 1e3:.2f} ms after "
        f"{p99(after) * 1e3:.2f} ms; status replies {r['status']}; "
        f"big replies {r['big']}; sent in {r['status_seconds']:.1f} s and {r['big_seconds']:.1f} s; "
        f"daemon RSS before {r['rss_before']} max during flood "
        f"{r['rss_max_flood']} after {r['rss_after']} B"
    )
    print(figures)
    return r, figures


def conditions_held(r, figures) -> None:
    """Skip, saying why, when the machine could not give the test its conditions."""
    expected = WINDOW / PERIOD
    for name in ("baseline", "after"):
        quiet = r[name]
        if len(quiet) < 0.8 * expected or overruns(quiet) > 2:
            pytest.skip(f"this machine cannot hold a quiet 50 Hz ({name}: {len(quiet)} of {expected:.0f} "
                        f"cycles seen, {overruns(quiet)} overruns in {WINDOW} s): {figures}")
    # The two quiet windows bracket the flood: when they disagree, the machine's other load
    # changed during the test, and a difference in the flood could be that change.
    low, high = sorted((p99(r["baseline"]), p99(r["after"])))
    if high > 1.5 * low:
        pytest.skip(f"the machine's other load changed during the test: compute p99 of the quiet "
                    f"windows {low * 1e3:.2f} and {high * 1e3:.2f} ms: {figures}")
    # The load was what it claims: 5000 status queries and 20 payloads of 50 MB in about 5 s. A
    # machine too busy to send them within 1.5 times that cannot give the test its conditions:
    # it skips and says why, as tests/reliability/test_load_zenoh.py does.
    assert r["status"]["sent"] == RATE * WINDOW and r["big"]["sent"] == BIG, figures
    if max(r["status_seconds"], r["big_seconds"]) >= 1.5 * WINDOW:
        pytest.skip(f"machine too busy: the load took {r['status_seconds']:.1f} s (status) and "
                    f"{r['big_seconds']:.1f} s (payloads), meant {WINDOW:g} s: {figures}")


def test_status_flood_and_huge_payloads_leave_the_loop_alone(flood):
    r, figures = flood
    conditions_held(r, figures)
    # Every huge payload was refused for its size, none reached a parser or the loop.
    assert r["big"]["refused"] == BIG, figures
    assert all("at most 4096" in e for e in r["big"]["errors"]), figures
    # The viewer got status answers, from the snapshot, up to its rate limit.
    assert r["status"]["ok"] > 0 and r["status"]["zenoh_errors"] == 0, figures
    # The loop kept its rate: as many cycles as the baseline's, overruns at baseline.
    expected = WINDOW / PERIOD
    assert len(r["flood"]) >= 0.8 * expected, figures
    assert overruns(r["flood"]) <= max(overruns(r["baseline"]), overruns(r["after"])) + 1, figures
    # The daemon came through: alive, idle, answering status with the same fields as ever.
    final = r["final_status"]
    assert final and set(final[0]) == STATUS_FIELDS and final[0]["mode"] == "idle", figures
    assert r["daemon_alive"], figures


def test_status_flood_leaves_compute_p99_within_1_5x_of_baseline(flood):
    r, figures = flood
    conditions_held(r, figures)
    assert p99(r["flood"]) <= 1.5 * max(p99(r["baseline"]), p99(r["after"])), figures

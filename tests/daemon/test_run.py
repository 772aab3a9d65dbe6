"""``microrig run`` end to end on the embedded simulated rig (real drivers over the
emulators, the loop, zenoh on a free loopback port, the MCAP recorder), in a subprocess."""

from __future__ import annotations

import json
import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

from daemon.recording.reader import is_finished, iter_messages

GOAL = "1619 1314 -500 um"  # b's disk centre beside a, 500 um below a's top disk


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def run_args(*extra: str) -> list[str]:
    return [sys.executable, "-m", "daemon", "run", "--listen", f"tcp/127.0.0.1:{free_port()}", *extra]


def test_run_reaches_the_goal_around_a_and_records(tmp_path: Path) -> None:
    record = tmp_path / "demo.mcap"
    res = subprocess.run(
        run_args("--duration", "25", "--goal", GOAL, "--record", str(record), "--json"),
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert res.returncode == 0, res.stderr
    summary = json.loads(res.stdout)
    assert "rendered" in summary["vision"]  # the default rig measures rendered frames
    assert summary["goal_reply"]["ok"] is True
    # Running at the end, or in a stale-frame hold that ends by itself (every event is checked
    # below: nothing latched the rig).
    assert summary["final_mode"] in ("running", "hold")
    assert summary["cycles"] > 500
    # The straight line from the start to the goal passes 535 um above a's disk (inside the
    # 700 um margin): the repulsion keeps b away, then b settles at the goal.
    assert 150e-6 < summary["min_distance_m"] < 700e-6
    assert summary["final_goal_error_m"] < 40e-6  # 13 um here; K_pp = 0.3 /s decays slowly
    assert is_finished(record)
    states = [json.loads(m.data) for m in iter_messages(record, topics={"/microrig/state"})]
    assert len(states) > 0.5 * summary["cycles"]
    assert {s["mode"] for s in states} <= {"idle", "running", "hold"}
    assert any(max(abs(x) for x in s["forces"]["u_r"]) > 0 for s in states)  # repulsion acted
    events = [json.loads(m.data) for m in iter_messages(record, topics={"/microrig/event"})]
    assert (events[0]["old_mode"], events[0]["new_mode"]) == ("idle", "running")
    # A loaded machine may deliver a frame late (a stale-frame hold that ends by itself); nothing
    # else may hold the demo: no device fault, no proximity, no rejected measurement.
    for e in events[1:]:
        assert e["new_mode"] in ("hold", "running"), e
        reason = e["reason"]
        assert reason.startswith(("stale frame", "faults cleared", "recovered")) or all(
            part.startswith("stale frame") for part in reason.split("; ")
        ), e


def test_sigterm_stops_cleanly_and_finishes_the_recording(tmp_path: Path) -> None:
    record = tmp_path / "term.mcap"
    notify = tmp_path / "notify.sock"
    sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
    sock.bind(str(notify))
    sock.settimeout(60)
    env = {**os.environ, "NOTIFY_SOCKET": str(notify)}
    proc = subprocess.Popen(
        run_args("--goal", GOAL, "--record", str(record), "--json"),
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        env=env,
    )
    try:
        first = sock.recv(4096).decode()  # READY=1 comes after the first healthy cycle
        assert "READY=1" in first
        time.sleep(1.0)
        proc.send_signal(signal.SIGTERM)
        out, err = proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
        sock.close()
    assert proc.returncode == 0, err
    summary = json.loads(out)
    assert summary["cycles"] > 10
    assert is_finished(record)

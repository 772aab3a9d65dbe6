"""``microrig run`` end to end on the embedded simulated rig (real drivers over the
emulators, the loop, zenoh on a free loopback port, the MCAP recorder), in a subprocess."""

from __future__ import annotations

import json
import math
import os
import signal
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path

from daemon.recording.reader import is_finished, iter_messages
from daemon.telemetry.client import ClientError, RigClient

GOAL = "1619 1314 -500 um"  # b's disk centre beside a, 500 um below a's top disk


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def run_args(*extra: str) -> list[str]:
    return [sys.executable, "-m", "daemon", "run", "--listen", f"tcp/127.0.0.1:{free_port()}", *extra]


GOAL_M = (1619e-6, 1314e-6, -500e-6)
SETTLED_M = 30e-6  # stop once b stays this close (the summary must then say < 40 um)
SETTLED_STATES = 25  # consecutive state messages (~0.5 s at 50 Hz)
CAP_S = 200.0  # a generous cap: a slow machine only makes the run longer (pytest-timeout is 300 s)


def run_until_settled(record: Path) -> tuple[dict, float]:
    """``microrig run`` (no --duration) with the demo goal; watch b on the state stream and send
    SIGTERM once it has settled at the goal, however long the machine takes to get it there
    (stale-frame holds on a loaded machine pause b). Returns the summary and the wall time."""
    ep = f"tcp/127.0.0.1:{free_port()}"
    args = ["--listen", ep, "--goal", GOAL, "--record", str(record), "--json"]
    log = record.with_suffix(".stderr")  # a file, not a pipe: a long run must never block on it
    with open(log, "w") as stderr:
        proc = subprocess.Popen(
            [sys.executable, "-m", "daemon", "run", *args], stdout=subprocess.PIPE, stderr=stderr, text=True
        )
    start = time.monotonic()
    near = [0]
    settled = threading.Event()

    def on_state(state: dict) -> None:
        body = state.get("bodies", {}).get("b")
        if not body:
            return
        error = math.dist(body["cylinders"][0]["base_m"], GOAL_M)
        near[0] = near[0] + 1 if error < SETTLED_M else 0
        if near[0] >= SETTLED_STATES:
            settled.set()

    try:
        client = connect(ep, proc, log)
        with client:
            sub = client.subscribe(client.keys.state, on_state)
            settled.wait(max(1.0, CAP_S - (time.monotonic() - start)))
            sub.undeclare()
        assert proc.poll() is None, log.read_text()
        proc.send_signal(signal.SIGTERM)
        out, _ = proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.communicate()
    assert proc.returncode == 0, log.read_text()
    assert settled.is_set(), f"b not settled at the goal within {CAP_S:g} s: {out[-2000:]}"
    return json.loads(out), time.monotonic() - start


def connect(ep: str, proc: subprocess.Popen, log: Path, timeout: float = 90.0) -> RigClient:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        assert proc.poll() is None, log.read_text()
        try:
            return RigClient(ep, "sim", connect_timeout_s=0.5)
        except ClientError:
            time.sleep(0.2)
    raise AssertionError(f"no zenoh session to the daemon at {ep} within {timeout:g} s")


def test_run_reaches_the_goal_around_a_and_records(tmp_path: Path) -> None:
    record = tmp_path / "demo.mcap"
    summary, wall_s = run_until_settled(record)
    assert "rendered" in summary["vision"]  # the default rig measures rendered frames
    assert summary["goal_reply"]["ok"] is True
    # Running at the end, or in a stale-frame hold that ends by itself (every event is checked
    # below: nothing latched the rig).
    assert summary["final_mode"] in ("running", "hold")
    # The straight line from the start to the goal passes 535 um above a's disk (inside the
    # 700 um margin): the repulsion keeps b away, then b settles at the goal.
    assert 150e-6 < summary["min_distance_m"] < 700e-6
    assert summary["final_goal_error_m"] < 40e-6  # K_pp = 0.3 /s decays slowly
    print(f"b settled at the goal after {wall_s:.1f} s wall, {summary['cycles']} cycles")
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
        # READY=1 comes after the first healthy cycle (STATUS / EXTEND_TIMEOUT lines may precede it).
        messages = [sock.recv(4096).decode()]
        while "READY=1" not in messages[-1].split("\n") and len(messages) < 100:
            messages.append(sock.recv(4096).decode())
        assert "READY=1" in messages[-1].split("\n"), messages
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

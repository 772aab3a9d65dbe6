"""``microrig run`` end to end on the embedded simulated rig (real drivers over the
emulators, the loop, zenoh on a free loopback port, the MCAP recorder), in a subprocess.

One daemon serves the module (:func:`goal_run`): it runs the demo goal under a fake systemd
notify socket until b has settled, then gets SIGTERM. The tests only observe that run (its
summary, its recording, the notify datagrams), so a second daemon start would test nothing more.
"""

from __future__ import annotations

import json
import math
import os
import signal
import socket
import subprocess
import sys
import tempfile
import threading
import time
from dataclasses import dataclass
from pathlib import Path

import pytest

from daemon.recording.reader import is_finished, iter_messages
from daemon.telemetry.client import ClientError, RigClient
from tests.conftest import own_endpoint_env

GOAL = "1619 1314 -500 um"  # b's disk centre beside a, 500 um below a's top disk


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


GOAL_M = (1619e-6, 1314e-6, -500e-6)
SETTLED_M = 30e-6  # stop once b stays this close (the summary must then say < 40 um)
SETTLED_STATES = 25  # consecutive state messages (~0.5 s at 50 Hz)
CAP_S = 200.0  # a generous cap: a slow machine only makes the run longer (pytest-timeout is 300 s)


class NotifyListener:
    """A fake systemd notify socket (``NOTIFY_SOCKET``): keeps every datagram, in a thread."""

    def __init__(self, path: Path) -> None:
        self.path = path
        self.messages: list[str] = []
        self._sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
        self._sock.bind(str(path))
        self._sock.settimeout(0.2)
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="notify-listener", daemon=True)
        self._thread.start()

    def _run(self) -> None:
        while not self._stop.is_set():
            try:
                self.messages.append(self._sock.recv(4096).decode())
            except TimeoutError:
                continue
            except OSError:
                return

    def ready(self) -> bool:
        return any("READY=1" in m.split("\n") for m in list(self.messages))

    def close(self) -> None:
        self._stop.set()
        self._thread.join(5)
        self._sock.close()


@dataclass
class GoalRun:
    """What the module's one ``microrig run`` left: its --json summary, wall time, recording,
    the notify datagrams received before SIGTERM was sent, and its exit code."""

    summary: dict
    wall_s: float
    record: Path
    notify_before_term: list[str]
    returncode: int


def run_until_settled(record: Path, notify: NotifyListener, env: dict[str, str]) -> GoalRun:
    """``microrig run`` (no --duration) with the demo goal; watch b on the state stream and send
    SIGTERM once it has settled at the goal, however long the machine takes to get it there
    (stale-frame holds on a loaded machine pause b)."""
    ep = f"tcp/127.0.0.1:{free_port()}"
    args = ["--listen", ep, "--goal", GOAL, "--record", str(record), "--json"]
    log = record.with_suffix(".stderr")  # a file, not a pipe: a long run must never block on it
    with open(log, "w") as stderr:
        proc = subprocess.Popen(
            [sys.executable, "-m", "daemon", "run", *args],
            stdout=subprocess.PIPE,
            stderr=stderr,
            text=True,
            env=env,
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
        before_term = list(notify.messages)
        proc.send_signal(signal.SIGTERM)
        out, _ = proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.communicate()
    assert proc.returncode == 0, log.read_text()
    assert settled.is_set(), f"b not settled at the goal within {CAP_S:g} s: {out[-2000:]}"
    return GoalRun(json.loads(out), time.monotonic() - start, record, before_term, proc.returncode)


@pytest.fixture(scope="module")
def goal_run(tmp_path_factory: pytest.TempPathFactory) -> GoalRun:
    """The module's one daemon run (see the module docstring), with its own live-view port and
    e-stop socket (the per-test :func:`tests.conftest.own_daemon_endpoints` runs after a module
    fixture)."""
    directory = tempfile.mkdtemp(prefix="mr-")
    notify = NotifyListener(Path(directory) / "notify.sock")
    env = {**os.environ, **own_endpoint_env(directory), "NOTIFY_SOCKET": str(notify.path)}
    try:
        return run_until_settled(tmp_path_factory.mktemp("run") / "demo.mcap", notify, env)
    finally:
        notify.close()


def connect(ep: str, proc: subprocess.Popen, log: Path, timeout: float = 90.0) -> RigClient:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        assert proc.poll() is None, log.read_text()
        try:
            return RigClient(ep, "sim", connect_timeout_s=0.5)
        except ClientError:
            time.sleep(0.2)
    raise AssertionError(f"no zenoh session to the daemon at {ep} within {timeout:g} s")


def test_run_reaches_the_goal_around_a_and_records(goal_run: GoalRun) -> None:
    summary, wall_s, record = goal_run.summary, goal_run.wall_s, goal_run.record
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
    modes = [(e["old_mode"], e["new_mode"]) for e in events]
    assert ("idle", "running") in modes, modes
    start = modes.index(("idle", "running"))
    # A loaded machine may deliver a frame late (in idle before the goal, an 'idle -> idle'
    # fault and its clearing; running, a stale-frame hold that ends by itself); nothing else may
    # hold the demo: no device fault, no proximity, no rejected measurement.
    for e in events[:start]:
        idle_to_idle = (e["old_mode"], e["new_mode"]) == ("idle", "idle")
        assert idle_to_idle and _late_frame(e["reason"], "stale pose"), e
    for e in events[start + 1 :]:
        assert e["new_mode"] in ("hold", "running") and _late_frame(e["reason"]), e


def _late_frame(reason: str, *also: str) -> bool:
    """An event a late frame explains: the stale frame (or one of ``also``), or its clearing."""
    late = ("stale frame", *also)
    return reason.startswith((*late, "faults cleared", "recovered")) or all(
        part.startswith(late) for part in reason.split("; ")
    )


def test_sigterm_stops_cleanly_and_finishes_the_recording(goal_run: GoalRun) -> None:
    # READY=1 came after the first healthy cycle, before the SIGTERM (STATUS / EXTEND_TIMEOUT
    # lines may precede it); on SIGTERM the daemon exits 0 with its summary and a finished file.
    assert any("READY=1" in m.split("\n") for m in goal_run.notify_before_term), goal_run.notify_before_term
    assert goal_run.returncode == 0
    assert goal_run.summary["cycles"] > 10
    assert is_finished(goal_run.record)

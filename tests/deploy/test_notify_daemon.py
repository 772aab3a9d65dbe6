"""`microrig run` under a fake systemd notify socket: EXTEND_TIMEOUT_USEC while starting, READY=1
after the first cycle, watchdog pings from every cycle that ran on time (a hold included),
STATUS= on mode changes, STOPPING=1 on SIGTERM (what Type=notify + WatchdogSec rely on)."""

from __future__ import annotations

import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[2]
GOAL = "1619 1314 -500 um"  # the Makefile's demo goal


def test_ready_watchdog_stopping_from_the_real_daemon(tmp_path):
    address = str(tmp_path / "notify.sock")
    sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
    sock.bind(address)
    sock.settimeout(60)
    env = {**os.environ, "PYTHONPATH": str(REPO), "NOTIFY_SOCKET": address, "WATCHDOG_USEC": "1000000"}
    proc = subprocess.Popen(
        [sys.executable, "-m", "daemon", "run", "--duration", "60", "--no-telemetry"],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
        text=True,
        cwd=REPO,
        env=env,
    )
    messages: list[str] = []
    try:
        # Before READY=1 only start-up news: EXTEND_TIMEOUT_USEC and STATUS= (a cold cache).
        while not messages or "READY=1" not in messages[-1].splitlines():
            messages.append(sock.recv(4096).decode())
        for before in messages[:-1]:
            for line in before.splitlines():
                assert line.split("=")[0] in ("EXTEND_TIMEOUT_USEC", "STATUS"), messages
        sock.settimeout(5)
        pings = 0
        while pings < 3:  # a 1 s watchdog is fed at least every 0.5 s
            text = sock.recv(4096).decode()
            messages.append(text)
            pings += "WATCHDOG=1" in text.splitlines()
        proc.send_signal(signal.SIGTERM)
        deadline = time.monotonic() + 30
        while not any("STOPPING=1" in m.splitlines() for m in messages):
            assert time.monotonic() < deadline, messages[-5:]
            messages.append(sock.recv(4096).decode())
        assert proc.wait(30) == 0, proc.stderr.read()
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait(5)
        sock.close()
    ready_at = next(i for i, m in enumerate(messages) if "READY=1" in m.splitlines())
    first_ping = next(i for i, m in enumerate(messages) if "WATCHDOG=1" in m.splitlines())
    assert ready_at < first_ping
    assert sum("READY=1" in m.splitlines() for m in messages) == 1


def _render_workers(pid: int) -> list[int]:
    """The render worker processes (``python -m sim_backends.render_worker``) of daemon ``pid``."""
    workers = []
    for entry in Path("/proc").iterdir():
        if not entry.name.isdigit():
            continue
        try:
            stat = (entry / "stat").read_text()
            cmdline = (entry / "cmdline").read_bytes()
        except OSError:
            continue
        ppid = int(stat.rsplit(")", 1)[1].split()[1])
        if ppid == pid and b"sim_backends.render_worker" in cmdline:
            workers.append(int(entry.name))
    return workers


def test_watchdog_is_fed_through_a_hold_and_status_names_it(tmp_path):
    """Issue 14 §1: a camera stalled for 5 s holds the rig; the loop stays alive, so with a 2 s
    watchdog no gap between WATCHDOG=1 datagrams exceeds 1 s (half the period), and a STATUS=
    line names the hold. (Before: fed only from hazard-free cycles, a 6 s gap, then SIGABRT.)"""
    period_s = 2.0
    address = str(tmp_path / "notify.sock")
    sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
    sock.bind(address)
    sock.settimeout(300)  # a cold numba cache compiles for minutes on a loaded 2-core machine
    env = {
        **os.environ,
        "PYTHONPATH": str(REPO),
        "NOTIFY_SOCKET": address,
        "WATCHDOG_USEC": str(int(period_s * 1e6)),
    }
    proc = subprocess.Popen(
        # With a goal the rig is running, so a stale camera is a hold (idle it is only a hazard).
        [sys.executable, "-m", "daemon", "run", "--duration", "120", "--no-telemetry", "--goal", GOAL],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
        text=True,
        cwd=REPO,
        env=env,
    )
    received: list[tuple[float, str]] = []  # (receive time, line)

    def take(timeout: float) -> None:
        sock.settimeout(timeout)
        text = sock.recv(4096).decode()
        now = time.monotonic()
        received.extend((now, line) for line in text.splitlines())

    stopped: int | None = None
    try:
        while not any(line == "READY=1" for _, line in received):
            take(300)
        workers = _render_workers(proc.pid)
        assert workers, "no render worker found: the default rig renders frames in worker processes"
        end = time.monotonic() + 2.0  # healthy first
        while time.monotonic() < end:
            take(period_s)
        stopped = workers[0]
        os.kill(stopped, signal.SIGSTOP)  # the camera's frames stop: stale, the rig holds
        stall_start = time.monotonic()
        while time.monotonic() < stall_start + 5.0:
            take(period_s)
        os.kill(stopped, signal.SIGCONT)
        stopped = None
        stall_end = time.monotonic()
        while time.monotonic() < stall_end + 2.0:
            take(period_s)
        proc.send_signal(signal.SIGTERM)
        assert proc.wait(60) == 0, proc.stderr.read()
    finally:
        if stopped is not None:
            os.kill(stopped, signal.SIGCONT)
        if proc.poll() is None:
            proc.kill()
            proc.wait(10)
        sock.close()
    ready_t = next(t for t, line in received if line == "READY=1")
    pings = [t for t, line in received if line == "WATCHDOG=1" and t >= ready_t]
    pings_in_stall = [t for t in pings if stall_start <= t <= stall_end]
    gaps = [b - a for a, b in zip(pings, pings[1:], strict=False)]
    statuses = [line for _, line in received if line.startswith("STATUS=")]
    print(f"{len(pings)} watchdog pings, largest gap {max(gaps):.3f} s, {len(pings_in_stall)} in the stall")
    assert pings_in_stall, f"no watchdog ping during the 5 s stall; statuses: {statuses}"
    assert max(gaps) <= period_s / 2, f"largest watchdog gap {max(gaps):.2f} s; statuses: {statuses}"
    holds = [s for s in statuses if s.startswith("STATUS=hold:")]
    assert holds, f"no STATUS= line names the hold: {statuses}"
    assert "frame" in holds[0].lower() or "stale" in holds[0].lower(), holds

"""`microrig run` under a fake systemd notify socket: READY=1 after the first healthy cycle,
watchdog pings while healthy, STOPPING=1 on SIGTERM (what Type=notify + WatchdogSec rely on)."""

from __future__ import annotations

import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[2]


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
        messages.append(sock.recv(4096).decode())
        assert "READY=1" in messages[0].splitlines(), messages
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

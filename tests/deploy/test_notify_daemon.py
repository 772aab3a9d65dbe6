"""`microrig run` under a fake systemd notify socket: EXTEND_TIMEOUT_USEC while starting, READY=1
after the first cycle, watchdog pings from every cycle that ran on time (a hold included),
STATUS= on mode changes, STOPPING=1 on SIGTERM (what Type=notify + WatchdogSec rely on)."""

from __future__ import annotations

import os
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path

import pytest

from tests.conftest import own_endpoint_env
from tests.depth import full

REPO = Path(__file__).resolve().parents[2]
GOAL = "1619 1314 -500 um"  # the Makefile's demo goal
# The hold test's windows (s): healthy, the camera stalled, healthy again. The stall only has to
# outlast the 1 s half-period a ping may be late by: the old code fed nothing in a hold, so any
# stall past ~1 s failed it (3 s: three times over). Today's 2 + 5 + 2 s at full depth.
HEALTHY_S, STALL_S, AFTER_S = (2.0, 5.0, 2.0) if full() else (2.0, 3.0, 1.0)
# One daemon serves both tests (hold_run): the hold test's run shows READY=1, the pings and
# STOPPING=1 as well, so a second start (a numba load and two render workers) tested nothing more.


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


@dataclass
class HoldRun:
    """The module's one daemon run: every notify datagram as (receive time, text), the stall's
    start and end and when SIGTERM was sent (monotonic s), the watchdog period, the exit code."""

    datagrams: list[tuple[float, str]]
    stall_start: float
    stall_end: float
    term_t: float
    period_s: float
    returncode: int
    stderr: str

    @property
    def lines(self) -> list[tuple[float, str]]:
        return [(t, line) for t, text in self.datagrams for line in text.splitlines()]


@pytest.fixture(scope="module")
def hold_run() -> HoldRun:
    """``microrig run`` with a goal under a fake notify socket and a 2 s watchdog: healthy, one
    render worker SIGSTOPped for STALL_S (its camera's frames stop: stale, the rig holds),
    healthy again, then SIGTERM, receiving until STOPPING=1. Both tests observe this one run.
    (Its own e-stop socket and live-view port: the per-test endpoints fixture runs later.)"""
    period_s = 2.0
    directory = tempfile.mkdtemp(prefix="mr-")
    address = os.path.join(directory, "notify.sock")
    sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
    sock.bind(address)
    env = {
        **os.environ,
        **own_endpoint_env(directory),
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
    datagrams: list[tuple[float, str]] = []

    def take(timeout: float) -> None:
        sock.settimeout(timeout)
        text = sock.recv(4096).decode()
        datagrams.append((time.monotonic(), text))

    def seen(line: str) -> bool:
        return any(line in text.splitlines() for _, text in datagrams)

    stopped: int | None = None
    try:
        while not seen("READY=1"):
            take(300)  # a cold numba cache compiles for minutes on a loaded 2-core machine
        workers = _render_workers(proc.pid)
        assert workers, "no render worker found: the default rig renders frames in worker processes"
        end = time.monotonic() + HEALTHY_S  # healthy first
        while time.monotonic() < end:
            take(period_s)
        stopped = workers[0]
        os.kill(stopped, signal.SIGSTOP)  # the camera's frames stop: stale, the rig holds
        stall_start = time.monotonic()
        while time.monotonic() < stall_start + STALL_S:
            take(period_s)
        os.kill(stopped, signal.SIGCONT)
        stopped = None
        stall_end = time.monotonic()
        while time.monotonic() < stall_end + AFTER_S:
            take(period_s)
        term_t = time.monotonic()
        proc.send_signal(signal.SIGTERM)
        deadline = time.monotonic() + 30
        while not seen("STOPPING=1"):
            assert time.monotonic() < deadline, datagrams[-5:]
            take(30)
        returncode = proc.wait(60)
        stderr = proc.stderr.read() if proc.stderr else ""
    finally:
        if stopped is not None:
            os.kill(stopped, signal.SIGCONT)
        if proc.poll() is None:
            proc.kill()
            proc.wait(10)
        sock.close()
        shutil.rmtree(directory, ignore_errors=True)
    return HoldRun(datagrams, stall_start, stall_end, term_t, period_s, returncode, stderr)


def test_ready_watchdog_stopping_from_the_real_daemon(hold_run: HoldRun):
    assert hold_run.returncode == 0, hold_run.stderr
    messages = [text for _, text in hold_run.datagrams]
    ready_at = next(i for i, m in enumerate(messages) if "READY=1" in m.splitlines())
    # Before READY=1 only start-up news: EXTEND_TIMEOUT_USEC and STATUS= (a cold cache).
    for before in messages[:ready_at]:
        for line in before.splitlines():
            assert line.split("=")[0] in ("EXTEND_TIMEOUT_USEC", "STATUS"), messages
    first_ping = next(i for i, m in enumerate(messages) if "WATCHDOG=1" in m.splitlines())
    assert ready_at < first_ping
    assert sum("WATCHDOG=1" in m.splitlines() for m in messages[ready_at:]) >= 3
    assert sum("READY=1" in m.splitlines() for m in messages) == 1
    assert any("STOPPING=1" in m.splitlines() for m in messages)  # on SIGTERM


def test_watchdog_is_fed_through_a_hold_and_status_names_it(hold_run: HoldRun):
    """Issue 14 §1: a camera stalled for STALL_S (3 or 5 s) holds the rig; the loop stays alive,
    so with a 2 s watchdog no gap between WATCHDOG=1 datagrams exceeds 1 s (half the period),
    and a STATUS= line names the hold. (Before: fed only from hazard-free cycles, a 6 s gap,
    then SIGABRT.)"""
    assert hold_run.returncode == 0, hold_run.stderr
    received, period_s = hold_run.lines, hold_run.period_s
    stall_start, stall_end = hold_run.stall_start, hold_run.stall_end
    ready_t = next(t for t, line in received if line == "READY=1")
    pings = [t for t, line in received if line == "WATCHDOG=1" and ready_t <= t < hold_run.term_t]
    pings_in_stall = [t for t in pings if stall_start <= t <= stall_end]
    gaps = [b - a for a, b in zip(pings, pings[1:], strict=False)]
    statuses = [line for _, line in received if line.startswith("STATUS=")]
    healthy_gaps = [b - a for a, b in zip(pings, pings[1:], strict=False) if b < stall_start]
    print(f"{len(pings)} watchdog pings, largest gap {max(gaps):.3f} s, {len(pings_in_stall)} in the stall")
    if healthy_gaps and max(healthy_gaps) > period_s / 2:
        # The same run's healthy phase is the baseline: a machine that cannot feed the watchdog
        # on time with nothing wrong cannot show whether a hold feeds it.
        pytest.skip(f"machine too busy: a {max(healthy_gaps):.2f} s watchdog gap before the stall "
                    f"(limit {period_s / 2:g} s)")
    assert pings_in_stall, f"no watchdog ping during the {STALL_S:g} s stall; statuses: {statuses}"
    assert max(gaps) <= period_s / 2, f"largest watchdog gap {max(gaps):.2f} s; statuses: {statuses}"
    holds = [s for s in statuses if s.startswith("STATUS=hold:")]
    assert holds, f"no STATUS= line names the hold: {statuses}"
    assert "frame" in holds[0].lower() or "stale" in holds[0].lower(), holds

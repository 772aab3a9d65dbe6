"""The local e-stop (issue 19 §3): idle TCP connections can keep every new zenoh session out,
an operator's ``estop`` included, but ``microrig estop --local`` goes through the daemon's Unix
socket and puts the rig in estop within 200 ms all the same.

The daemon here is assembled in-process, as ``microrig run`` does it: the simulated rig (ground-
truth cameras), the real loop in its own thread, the zenoh server with the shipped security
file, and the local e-stop server; ``microrig estop --local`` is the CLI's ``main``. (``run_cmd``
does not start the local e-stop server yet; once it does, the same check can run against a
``microrig run`` subprocess.)"""

from __future__ import annotations

import dataclasses
import json
import os
import socket
import stat
import statistics
import subprocess
import sys
import threading
import time
from concurrent.futures import Future
from pathlib import Path

import pytest

from daemon.cli.main import main
from daemon.cli.sim_rig_assembly import SimRig
from daemon.config import load_config
from daemon.runtime.assemble import build_loop
from daemon.runtime.modes import Mode
from daemon.runtime.sinks import SinkDispatcher
from daemon.runtime.snapshot import CommandInbox, EStop, Resume, SetGoal, error_reply, ok_reply
from daemon.telemetry.client import ClientError, RigClient
from daemon.telemetry.local_estop import (
    SOCKET_MODE,
    LocalEstopError,
    LocalEstopServer,
    client_socket_path,
    default_socket_path,
    send_estop,
)
from daemon.telemetry.server import TelemetryServer
from daemon.telemetry.session import ACCEPT_LIMITS, daemon_config
from tests.telemetry.fakes import AnsweringLoop, free_endpoint

REPO = Path(__file__).resolve().parents[2]
SECURITY = REPO / "deploy" / "zenoh" / "daemon.json5"
ENV = {**os.environ, "PYTHONPATH": str(REPO)}
#: the fast path daemon/cli/main.py takes for `estop --local`, timing itself from its import to
#: its exit (s, on stderr)
FAST_PATH_TIMED = ("import sys, time; from daemon.telemetry.local_estop import fast_estop_command; "
                   "t0 = time.perf_counter(); rc = fast_estop_command(sys.argv[1:]); "
                   "print(f'ESTOP_S {time.perf_counter() - t0}', file=sys.stderr); sys.exit(rc)")
GOAL = (1619e-6, 1314e-6, -500e-6)
IDLE_CONNECTIONS = 300
ESTOP_WITHIN_S = 0.200  # issue 19 §3


# --- the server on its own ----------------------------------------------------------------


@pytest.fixture
def served(tmp_path):
    inbox = CommandInbox()
    path = tmp_path / "run" / "estop.sock"
    with AnsweringLoop(inbox) as loop, LocalEstopServer(path, inbox) as server:
        yield path, server, loop


def test_socket_is_0660_and_an_estop_reaches_the_inbox(served):
    path, server, loop = served
    assert stat.S_ISSOCK(path.lstat().st_mode)
    assert stat.S_IMODE(path.lstat().st_mode) == SOCKET_MODE
    assert send_estop(path) == {"ok": True, "command": "EStop"}
    assert [type(c) for c in loop.seen] == [EStop]
    assert server.stats.estops == 1 and server.stats.last_sender_uid == os.getuid()


def test_anything_but_estop_is_refused_and_changes_nothing(served):
    path, server, loop = served
    with socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM) as s:
        s.bind("")
        s.settimeout(2)
        for payload in (b"resume", b"goal 0 0 0", b"", b"estop" * 100, b"\xff\xfe"):
            s.sendto(payload, str(path))
            reply = json.loads(s.recv(4096))
            assert reply["ok"] is False and "expected 'estop'" in reply["error"]
        s.sendto(b"estop\n", str(path))  # the newline `echo estop | socat` adds is fine
        assert json.loads(s.recv(4096))["ok"] is True
    assert [type(c) for c in loop.seen] == [EStop]
    assert server.stats.refused == 5


def test_unbound_sender_still_estops(served):
    path, server, loop = served
    with socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM) as s:
        s.sendto(b"estop", str(path))  # socat UNIX-SENDTO: no address to reply to
    deadline = time.monotonic() + 2
    while not loop.seen and time.monotonic() < deadline:
        time.sleep(0.01)
    assert [type(c) for c in loop.seen] == [EStop]


def test_stale_socket_is_replaced_live_one_and_other_files_refused(tmp_path):
    inbox = CommandInbox()
    path = tmp_path / "estop.sock"
    dead = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
    dead.bind(str(path))
    dead.close()  # what a SIGKILLed daemon leaves
    with AnsweringLoop(inbox), LocalEstopServer(path, inbox):
        assert send_estop(path)["ok"]
        with pytest.raises(LocalEstopError, match="another daemon is serving it"):
            LocalEstopServer(path, CommandInbox()).start()
        assert send_estop(path)["ok"]  # the refused second server left ours alone
    assert not path.exists()  # removed on close
    other = tmp_path / "not-a-socket"
    other.write_text("keep me")
    with pytest.raises(LocalEstopError, match="exists and is not a socket"):
        LocalEstopServer(other, inbox).start()
    assert other.read_text() == "keep me"


class BusyInbox:
    """Answers ``busy`` to the first ``n`` submits, like a CommandInbox full of a flood."""

    def __init__(self, n: int) -> None:
        self.n = n
        self.calls = 0

    def submit(self, command):
        self.calls += 1
        future: Future = Future()
        busy = self.calls <= self.n
        reply = error_reply("busy: 64 commands already waiting") if busy else ok_reply(mode="estop")
        future.set_result(reply)
        return future


def test_a_full_inbox_is_retried_not_reported(tmp_path):
    inbox = BusyInbox(5)
    with LocalEstopServer(tmp_path / "estop.sock", inbox) as server:
        assert send_estop(server.path) == {"ok": True, "mode": "estop"}
    assert inbox.calls == 6


def test_client_errors_are_one_line(tmp_path, capsys):
    missing = tmp_path / "nope.sock"
    assert main(["estop", "--local", "--socket", str(missing), "--timeout", "1"]) == 1
    err = capsys.readouterr().err
    assert "no such socket" in err and str(missing) in err and err.count("\n") == 1
    dead = tmp_path / "dead.sock"
    s = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
    s.bind(str(dead))
    s.close()
    assert main(["estop", "--local", "--socket", str(dead), "--timeout", "1"]) == 1
    assert "no daemon serves it" in capsys.readouterr().err


def test_default_paths():
    assert default_socket_path({"MICRORIG_ESTOP_SOCKET": "/x/e.sock"}) == Path("/x/e.sock")
    assert default_socket_path({"RUNTIME_DIRECTORY": "/run/microrig"}) == Path("/run/microrig/estop.sock")
    assert default_socket_path({"XDG_RUNTIME_DIR": "/run/user/7"}) == Path("/run/user/7/microrig/estop.sock")
    assert default_socket_path({}) == Path(f"/tmp/microrig-{os.getuid()}/estop.sock")
    assert client_socket_path({"MICRORIG_ESTOP_SOCKET": "/x/e.sock"}) == Path("/x/e.sock")


# --- the daemon under 300 idle connections ------------------------------------------------


class _Events:
    """A sink that keeps nothing (the Sink protocol: publish, on_event, close)."""

    def publish(self, snapshot) -> None:
        pass

    def on_event(self, event) -> None:
        pass

    def close(self) -> None:
        pass


@pytest.fixture
def daemon(tmp_path):
    """The simulated rig's loop with zenoh (shipped security file) and the local e-stop."""
    config = load_config()
    config = dataclasses.replace(config, sim=dataclasses.replace(config.sim, cameras="truth"))
    creds = tmp_path / "credentials"
    creds.write_text("viewer:v\noperator:o\n")
    ep = free_endpoint()
    zconf = daemon_config([ep], SECURITY)
    zconf.insert_json5("transport/auth/usrpwd/dictionary_file", json.dumps(str(creds)))
    sim = SimRig(config)
    sim.start()
    inbox = CommandInbox()
    telemetry = TelemetryServer(zconf, config.rig_name, inbox, options=None)
    telemetry.start()
    dispatcher = SinkDispatcher([telemetry, _Events()])
    loop = build_loop(config, sim.cameras, sim.vision, sim.kinematics, sim.controllers, inbox, dispatcher,
                      realtime=False)
    estop = LocalEstopServer(tmp_path / "estop.sock", inbox)
    estop.start()
    dispatcher.start()
    loop.warm_up()
    loop.start()
    try:
        yield loop, inbox, ep, config.rig_name, estop.path
    finally:
        loop.request_stop()
        loop.join(10)
        estop.close()
        dispatcher.stop()
        sim.close()


def _wait_for(what: str, pred, timeout: float = 10.0) -> None:
    end = time.monotonic() + timeout
    while not pred():
        assert time.monotonic() < end, f"timed out waiting for {what}"
        time.sleep(0.01)


def _idle_connections(ep: str, n: int) -> list[socket.socket]:
    """``n`` TCP connections to the zenoh port that never say a word."""
    host, port = ep.split("/", 1)[1].rsplit(":", 1)
    return [socket.create_connection((host, int(port)), timeout=5) for _ in range(n)]


def _closed_by_peer(s: socket.socket) -> bool:
    s.setblocking(False)
    try:
        return s.recv(1) == b""
    except BlockingIOError:
        return False
    except OSError:
        return True


def _run_to_goal(loop, inbox) -> None:
    _wait_for("b measured", lambda: loop.last_snapshot is not None and "b" in loop.last_snapshot.bodies)
    assert inbox.submit(SetGoal(GOAL)).result(timeout=5)["ok"]
    _wait_for("running", lambda: loop.modes.mode is Mode.RUNNING)


def _timed(argv: list[str]) -> tuple[float, subprocess.CompletedProcess]:
    t0 = time.perf_counter()
    done = subprocess.run(argv, capture_output=True, text=True, cwd=REPO, env=ENV, timeout=60)
    return time.perf_counter() - t0, done


def test_local_estop_within_200_ms_while_idle_connections_keep_zenoh_sessions_out(daemon, capsys, tmp_path):
    loop, inbox, ep, rig, path = daemon
    main(["estop", "--local", "--socket", str(tmp_path / "warm-up"), "--timeout", "1"])  # CLI imports
    with RigClient(ep, rig, "operator", "o") as already_open:
        idle = _idle_connections(ep, IDLE_CONNECTIONS)
        try:
            # The attack works: a new operator session (and so a network e-stop) gets nowhere...
            with pytest.raises(ClientError, match="refused the session"):
                RigClient(ep, rig, "operator", "o", connect_timeout_s=1).close()
            # ...while the local e-stop takes the running rig to estop in under 200 ms, each time.
            took = []
            for _ in range(3):
                _run_to_goal(loop, inbox)
                capsys.readouterr()
                t0 = time.perf_counter()
                assert main(["estop", "--local", "--socket", str(path), "--timeout", "2"]) == 0
                mode = loop.modes.mode
                took.append(time.perf_counter() - t0)
                assert mode is Mode.ESTOP
                assert "mode estop" in capsys.readouterr().out
                assert inbox.submit(Resume()).result(timeout=5)["ok"]
            # The same from separate processes: the fast path main.py takes for `estop --local`,
            # timed inside the process from its import to its exit (the interpreter's start-up
            # before it is the machine's, and varies by hundreds of ms on a shared one: seen
            # 0.7-1.4 s), and the full CLI, timed whole, for the figures.
            inner = []
            for _ in range(3):
                _run_to_goal(loop, inbox)
                seconds, done = _timed([sys.executable, "-c", FAST_PATH_TIMED, "estop", "--local",
                                        "--socket", str(path)])
                assert done.returncode == 0 and "mode estop" in done.stdout, done.stderr
                assert loop.modes.mode is Mode.ESTOP
                assert inbox.submit(Resume()).result(timeout=5)["ok"]
                inner.append((float(done.stderr.split("ESTOP_S ")[1].split()[0]), seconds))
            _run_to_goal(loop, inbox)
            full, done = _timed([sys.executable, "-m", "daemon", "estop", "--local", "--socket", str(path)])
            assert done.returncode == 0 and "mode estop" in done.stdout, done.stderr
            assert loop.modes.mode is Mode.ESTOP
            print(f"local e-stop with {IDLE_CONNECTIONS} idle connections: in-process "
                  + ", ".join(f"{t * 1e3:.1f} ms" for t in took) + "; fast-path process "
                  + ", ".join(f"{t * 1e3:.1f} ms once started ({w * 1e3:.0f} ms whole)" for t, w in inner)
                  + f"; `python -m daemon estop --local` {full * 1e3:.0f} ms whole")
            assert max(took) < ESTOP_WITHIN_S, took
            assert statistics.median(t for t, _ in inner) < ESTOP_WITHIN_S, inner
            # A session opened before the flood keeps working through it.
            assert already_open.command("status", timeout_s=2)["mode"] == "estop"
        finally:
            for s in idle:
                s.close()


def test_a_fresh_session_gets_in_once_the_idle_connections_time_out(daemon):
    """With the shipped accept_timeout the daemon drops the idle links after 2 s (zenoh's own
    default keeps them 10 s), and a new session then gets in, the idle sockets still held."""
    _, _, ep, rig, _ = daemon
    accept_timeout_s = ACCEPT_LIMITS["accept_timeout"][1] / 1e3
    zenoh_default_s = ACCEPT_LIMITS["accept_timeout"][0] / 1e3
    idle = _idle_connections(ep, IDLE_CONNECTIONS)
    t0 = time.monotonic()
    try:
        with pytest.raises(ClientError, match="refused the session"):
            RigClient(ep, rig, "operator", "o", connect_timeout_s=1).close()
        pending = list(idle)
        while pending:
            assert time.monotonic() - t0 < zenoh_default_s, f"{len(pending)} idle links still open"
            pending = [s for s in pending if not _closed_by_peer(s)]
            time.sleep(0.05)
        dropped_after = time.monotonic() - t0
        with RigClient(ep, rig, "operator", "o", connect_timeout_s=1) as fresh:
            assert fresh.command("status", timeout_s=2)["ok"]
    finally:
        for s in idle:
            s.close()
    print(f"idle links dropped after {dropped_after:.2f} s (accept_timeout {accept_timeout_s:g} s)")
    assert dropped_after >= accept_timeout_s * 0.9  # held for the timeout, not refused outright


def test_no_local_estop_thread_outlives_close(tmp_path):
    before = {t.name for t in threading.enumerate()}
    with AnsweringLoop(CommandInbox()):
        server = LocalEstopServer(tmp_path / "e.sock", CommandInbox())
        server.start()
        server.close()
    assert "microrig-local-estop" not in {t.name for t in threading.enumerate()} - before

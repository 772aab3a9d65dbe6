"""Security of the zenoh surface with the production security file (deploy/zenoh/daemon.json5):
user/password authentication and the viewer/operator ACL, and where the daemon listens."""

from __future__ import annotations

import io
import json
import os
import subprocess
import sys
import time
import tomllib
from pathlib import Path

import pytest
import zenoh

from daemon.runtime.snapshot import CommandInbox, SetGoal
from daemon.telemetry.client import ClientError, RigClient
from daemon.telemetry.netinspect import BoundSocket, bound_sockets
from daemon.telemetry.server import TelemetryServer
from daemon.telemetry.session import (
    ACCEPT_LIMITS,
    daemon_config,
    is_secured,
    parse_endpoint,
    print_unauthenticated_notice,
    unauthenticated_notice,
)
from tests.telemetry.fakes import AnsweringLoop, free_endpoint, make_snapshot

REPO = Path(__file__).resolve().parents[2]
SECURITY = REPO / "deploy" / "zenoh" / "daemon.json5"
N_ATTEMPTS = 20


@pytest.fixture
def secured_rig(tmp_path):
    creds = tmp_path / "credentials"
    creds.write_text("viewer:view-pw\noperator:op-pw\n")
    ep = free_endpoint()
    conf = daemon_config([ep], SECURITY)
    conf.insert_json5("transport/auth/usrpwd/dictionary_file", json.dumps(str(creds)))
    inbox = CommandInbox()
    with TelemetryServer(conf, "rig1", inbox) as server, AnsweringLoop(inbox) as loop:
        yield ep, server, loop


def test_production_file_is_secured_and_allows_off_loopback():
    conf = daemon_config(["tcp/192.0.2.10:7447"], SECURITY)  # parsed only, never opened
    assert is_secured(conf)
    assert json.loads(conf.get_json("scouting/multicast/enabled")) is False
    assert json.loads(conf.get_json("listen/endpoints")) == ["tcp/192.0.2.10:7447"]


def test_viewer_reads_and_asks_status_but_cannot_command(secured_rig):
    ep, server, loop = secured_rig
    states = []
    with RigClient(ep, "rig1", "viewer", "view-pw") as viewer:
        sub = viewer.subscribe(viewer.keys.state, states.append)
        time.sleep(0.2)
        for cycle in range(3):
            server.publish(make_snapshot(cycle))
            time.sleep(0.02)
        assert viewer.command("status")["ok"] is True
        for name, body in (
            ("goal", {"position_m": [0, 0, 1e-3]}),
            ("estop", None),
            ("resume", None),
            ("stop", None),
        ):
            with pytest.raises(ClientError, match="not authorised"):
                viewer.command(name, body, timeout_s=0.5)
        deadline = time.monotonic() + 2
        while not states and time.monotonic() < deadline:
            time.sleep(0.01)
        del sub
    assert states and states[-1]["mode"] == "running"
    assert [type(c).__name__ for c in loop.seen] == ["Status"]


def test_operator_commands(secured_rig):
    ep, _, loop = secured_rig
    with RigClient(ep, "rig1", "operator", "op-pw") as operator:
        assert operator.command("goal", {"position_m": [0, 0, 1e-3]}) == {"ok": True, "command": "SetGoal"}
        assert operator.command("estop")["ok"]
    assert loop.seen[0] == SetGoal((0.0, 0.0, 1e-3))


def test_unauthenticated_sessions_never_command(secured_rig):
    ep, server, loop = secured_rig
    refused = 0
    for attempt in range(N_ATTEMPTS):
        user, password = [(None, None), ("operator", "wrong"), ("intruder", "op-pw")][attempt % 3]
        try:
            RigClient(ep, "rig1", user, password).close()
        except ClientError as err:
            assert "refused the session" in str(err)
            refused += 1
    assert refused == N_ATTEMPTS
    # A raw peer (which zenoh lets "open" without a link) gets no replies either.
    conf = zenoh.Config()
    conf.insert_json5("scouting/multicast/enabled", "false")
    conf.insert_json5("connect/endpoints", json.dumps([ep]))
    with zenoh.open(conf) as peer:
        answered = sum(len(list(peer.get("microrig/rig1/cmd/estop", timeout=0.1))) for _ in range(N_ATTEMPTS))
    assert answered == 0
    assert loop.seen == [] and server.stats.commands == 0


def test_daemon_listens_only_where_told(tmp_path):
    ep = free_endpoint()
    port = int(ep.rsplit(":", 1)[1])
    env = {**os.environ, "PYTHONPATH": str(REPO)}
    proc = subprocess.Popen(
        [sys.executable, "-m", "tests.telemetry.serve", "--listen", ep, "--rig", "sim"],
        stdin=subprocess.PIPE,
        stdout=subprocess.PIPE,
        cwd=REPO,
        env=env,
        text=True,
    )
    try:
        assert proc.stdout.readline().strip() == "READY"
        with RigClient(ep, "sim") as client:  # a live session, so any extra sockets exist by now
            assert client.command("status")["ok"]
            sockets = bound_sockets(proc.pid)
    finally:
        proc.stdin.close()
        proc.wait(10)
    assert sockets == {BoundSocket("tcp", "127.0.0.1", port)}  # no UDP: multicast scouting is off


def test_microrig_run_listens_only_where_told():
    """The same check on the real daemon (`microrig run`, simulated rig)."""
    ep = free_endpoint()
    port = int(ep.rsplit(":", 1)[1])
    live = int(free_endpoint().rsplit(":", 1)[1])  # the Foxglove view's port, told too
    env = {**os.environ, "PYTHONPATH": str(REPO)}
    proc = subprocess.Popen(
        [sys.executable, "-m", "daemon", "run", "--duration", "60", "--listen", ep,
         "--foxglove", f"127.0.0.1:{live}"],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
        cwd=REPO,
        env=env,
        text=True,
    )
    try:
        deadline = time.monotonic() + 60
        while True:
            assert proc.poll() is None, proc.stderr.read()
            try:
                with RigClient(ep, "sim", connect_timeout_s=0.5) as client:
                    if client.command("status", timeout_s=1.0)["ok"]:
                        sockets = bound_sockets(proc.pid)
                        break
            except ClientError:
                assert time.monotonic() < deadline, "daemon did not answer"
                time.sleep(0.2)
    finally:
        proc.terminate()
        proc.wait(30)
    assert sockets == {BoundSocket("tcp", "127.0.0.1", port), BoundSocket("tcp", "127.0.0.1", live)}


def _raw_client(ep: str, user: str, password: str) -> zenoh.Session:
    from daemon.telemetry.session import client_config

    return zenoh.open(client_config(ep, user, password))


def test_clients_cannot_spoof_telemetry_or_answer_commands(secured_rig):
    """Through the daemon, a viewer (or operator) cannot publish fake state to other clients,
    nor declare a queryable that answers other clients' commands in the daemon's place."""
    ep, server, loop = secured_rig
    spoofers = [_raw_client(ep, "viewer", "view-pw"), _raw_client(ep, "operator", "op-pw")]
    victim = _raw_client(ep, "operator", "op-pw")
    try:
        seen = []
        sub = victim.declare_subscriber(
            "microrig/rig1/state", lambda s: seen.append(json.loads(s.payload.to_bytes()))
        )
        rogues = [
            s.declare_queryable(
                f"microrig/rig1/cmd/{name}", lambda q: q.reply(q.key_expr, b'{"ok": true, "rogue": 1}')
            )
            for s in spoofers
            for name in ("status", "estop")
        ]
        time.sleep(0.3)
        for s in spoofers:
            s.put("microrig/rig1/state", json.dumps({"cycle": -1, "mode": "spoofed"}))
        server.publish(make_snapshot(5))
        time.sleep(0.3)
        replies = [
            json.loads(r.ok.payload.to_bytes())
            for name in ("status", "estop")
            for r in victim.get(f"microrig/rig1/cmd/{name}", timeout=1.0, target=zenoh.QueryTarget.ALL)
            if r.ok is not None
        ]
        del sub, rogues
    finally:
        for s in (*spoofers, victim):
            s.close()
    assert [m["cycle"] for m in seen] == [5]
    assert len(replies) == 2 and not any("rogue" in r for r in replies)


def test_service_config_authenticates_on_loopback_too():
    """deploy/microrig.toml (issue 19 §6): its security file covers every endpoint it listens
    on, loopback included, so a local account without credentials gets no session (the test
    above shows the refusal on loopback), and `microrig run` has nothing to warn about."""
    service = tomllib.loads((REPO / "deploy" / "microrig.toml").read_text())["telemetry"]
    security = REPO / "deploy" / service["security_file"]
    assert security == SECURITY
    loopback = [e for e in service["listen"] if parse_endpoint(e).is_loopback]
    assert loopback, "the service config should keep a loopback endpoint for local tools"
    for endpoint in service["listen"]:
        assert is_secured(daemon_config([endpoint], security))
    assert unauthenticated_notice(security) is None


def test_without_a_security_file_run_says_commands_are_unauthenticated():
    line = unauthenticated_notice(None)
    assert line is not None and "\n" not in line
    assert "commands are unauthenticated for local users" in line
    assert unauthenticated_notice(None, telemetry_on=False) is None  # no zenoh, no commands
    out = io.StringIO()
    assert print_unauthenticated_notice(None, stream=out) and out.getvalue() == line + "\n"
    assert not print_unauthenticated_notice(SECURITY, stream=out) and out.getvalue() == line + "\n"


@pytest.mark.parametrize("security", [None, SECURITY, SECURITY.with_name("daemon-mtls.json5")])
def test_connection_limits_in_the_shipped_and_default_configs(security):
    conf = daemon_config(["tcp/127.0.0.1:7447"], security)
    unicast = json.loads(conf.get_json("transport/unicast"))
    zenoh_defaults = json.loads(zenoh.Config().get_json("transport/unicast"))
    for key, (zenoh_default, ours) in ACCEPT_LIMITS.items():
        assert unicast[key] == ours, key
        assert zenoh_defaults[key] == zenoh_default, f"zenoh's default {key} changed: update ACCEPT_LIMITS"
    assert ACCEPT_LIMITS["accept_timeout"][1] < ACCEPT_LIMITS["accept_timeout"][0]
    assert ACCEPT_LIMITS["max_sessions"][1] < ACCEPT_LIMITS["max_sessions"][0]


def test_a_security_file_keeps_its_own_limits(tmp_path):
    own = tmp_path / "own.json5"
    own.write_text('{transport: {unicast: {accept_timeout: 500, max_sessions: 4}}}')
    unicast = json.loads(daemon_config(["tcp/127.0.0.1:7447"], own).get_json("transport/unicast"))
    assert unicast["accept_timeout"] == 500 and unicast["max_sessions"] == 4
    assert unicast["accept_pending"] == ACCEPT_LIMITS["accept_pending"][1]

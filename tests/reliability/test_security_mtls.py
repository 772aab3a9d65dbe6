"""Mutual TLS (deploy/zenoh/daemon-mtls.json5 + make-certs.sh): a viewer certificate reads and
asks status but cannot command, an operator certificate commands, a client without a
certificate or with one from another CA gets no session."""

from __future__ import annotations

import json
import subprocess
from pathlib import Path

import pytest

from daemon.runtime.snapshot import CommandInbox, EStop, Status
from daemon.telemetry.client import ClientError, RigClient
from daemon.telemetry.server import TelemetryServer
from daemon.telemetry.session import daemon_config, is_secured
from tests.telemetry.fakes import AnsweringLoop, free_endpoint

DEPLOY = Path(__file__).resolve().parents[2] / "deploy" / "zenoh"


def make_certs(directory: Path) -> Path:
    subprocess.run(
        ["bash", str(DEPLOY / "make-certs.sh"), str(directory), "rig-pc"],
        check=True,
        capture_output=True,
        timeout=60,
    )
    return directory


def client_file(tmp: Path, certs: Path, who: str | None, ca: Path) -> Path:
    tls = {"root_ca_certificate": str(ca / "ca.pem"), "enable_mtls": True}
    if who is not None:
        tls |= {
            "connect_certificate": str(certs / f"{who}.pem"),
            "connect_private_key": str(certs / f"{who}.key"),
        }
    path = tmp / f"client-{who}-{ca.name}.json5"
    path.write_text(json.dumps({"transport": {"link": {"tls": tls}}}))
    return path


@pytest.fixture(scope="module")
def certs(tmp_path_factory):
    return make_certs(tmp_path_factory.mktemp("tls"))


@pytest.fixture
def mtls_rig(certs):
    port = free_endpoint().rsplit(":", 1)[1]
    ep = f"tls/localhost:{port}"
    conf = daemon_config([ep], DEPLOY / "daemon-mtls.json5")
    assert is_secured(conf)
    for key, name in (
        ("root_ca_certificate", "ca.pem"),
        ("listen_certificate", "server.pem"),
        ("listen_private_key", "server.key"),
    ):
        conf.insert_json5(f"transport/link/tls/{key}", json.dumps(str(certs / name)))
    inbox = CommandInbox()
    with TelemetryServer(conf, "rig1", inbox), AnsweringLoop(inbox) as loop:
        yield ep, loop


def test_certificate_names_decide_what_a_client_may_do(mtls_rig, certs, tmp_path):
    ep, loop = mtls_rig
    with RigClient(ep, "rig1", security_file=client_file(tmp_path, certs, "viewer", certs)) as viewer:
        assert viewer.command("status")["ok"]
        with pytest.raises(ClientError, match="not authorised"):
            viewer.command("estop", timeout_s=0.5)
    with RigClient(ep, "rig1", security_file=client_file(tmp_path, certs, "operator", certs)) as operator:
        assert operator.command("estop")["ok"]
    assert [type(c) for c in loop.seen] == [Status, EStop]


def test_no_certificate_or_a_foreign_ca_gets_no_session(mtls_rig, certs, tmp_path):
    ep, loop = mtls_rig
    other = make_certs(tmp_path / "other-ca")
    for security in (
        client_file(tmp_path, certs, None, certs),
        client_file(tmp_path, other, "operator", other),
    ):
        for _ in range(5):
            with pytest.raises(ClientError, match="refused the session"):
                RigClient(ep, "rig1", security_file=security)
    assert loop.seen == []

"""Mutual TLS (deploy/zenoh/daemon-mtls.json5, client-mtls.json5.example, make-certs.sh): a
viewer certificate reads and asks status but cannot command, an operator certificate commands,
a client without a certificate or with one from another CA gets no session, and an operator
client accepts only the daemon's certificate (issue 19 §2: a fake daemon holding a viewer's or
operator's certificate was accepted, and its fake e-stop reply taken as real)."""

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
    """The shipped client-mtls.json5.example with the paths of ``certs`` (``who``'s
    certificate; none for ``None``) trusting ``ca``'s server CA."""
    text = (DEPLOY / "client-mtls.json5.example").read_text()
    assert "/path/to/server-ca.pem" in text and "verify_name_on_connect: true" in text
    text = text.replace("/path/to/server-ca.pem", str(ca / "server-ca.pem"))
    if who is None:
        text = "\n".join(line for line in text.splitlines() if "connect_" not in line)
    else:
        text = text.replace("/path/to/operator", str(certs / who))
    path = tmp / f"client-{who}-{ca.name}.json5"
    path.write_text(text)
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
        ("root_ca_certificate", "client-ca.pem"),
        ("listen_certificate", "server.pem"),
        ("listen_private_key", "server.key"),
    ):
        conf.insert_json5(f"transport/link/tls/{key}", json.dumps(str(certs / name)))
    inbox = CommandInbox()
    with TelemetryServer(conf, "rig1", inbox), AnsweringLoop(inbox) as loop:
        yield ep, loop


def fake_daemon(certs: Path, who: str, host: str = "localhost"):
    """A daemon of an attacker who holds ``who``'s certificate and key (and, to take any
    client, trusts the client CA): it answers every e-stop with a fake ``ok``."""
    port = free_endpoint().rsplit(":", 1)[1]
    ep = f"tls/{host}:{port}"
    conf = daemon_config([ep], DEPLOY / "daemon-mtls.json5")
    for key, path in (
        ("root_ca_certificate", certs / "client-ca.pem"),
        ("listen_certificate", certs / f"{who}.pem"),
        ("listen_private_key", certs / f"{who}.key"),
    ):
        conf.insert_json5(f"transport/link/tls/{key}", json.dumps(str(path)))
    inbox = CommandInbox()
    return ep, TelemetryServer(conf, "rig1", inbox), AnsweringLoop(inbox)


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


@pytest.mark.parametrize("who", ["viewer", "operator"])
def test_a_fake_daemon_with_a_client_certificate_is_refused(certs, tmp_path, who):
    operator = client_file(tmp_path, certs, "operator", certs)
    ep, server, loop = fake_daemon(certs, who)
    with server, loop:
        for _ in range(3):
            with pytest.raises(ClientError, match="refused the session"):
                RigClient(ep, "rig1", security_file=operator)
    assert loop.seen == []  # no e-stop ever reached the fake daemon


def test_the_daemon_certificate_is_accepted_only_under_its_names(certs, tmp_path):
    operator = client_file(tmp_path, certs, "operator", certs)
    ep, server, loop = fake_daemon(certs, "server")  # the real certificate, the real daemon
    with server, loop, RigClient(ep, "rig1", security_file=operator) as client:
        assert client.command("estop")["ok"]
    assert [type(c) for c in loop.seen] == [EStop]
    # 127.0.0.2 is not among the certificate's names (localhost, 127.0.0.1, ::1, rig-pc).
    ep, server, loop = fake_daemon(certs, "server", host="127.0.0.2")
    with server, loop:
        with pytest.raises(ClientError, match="refused the session"):
            RigClient(ep, "rig1", security_file=operator)
    assert loop.seen == []


def test_the_daemon_refuses_its_own_certificate_as_a_client(mtls_rig, certs, tmp_path):
    """server.pem (server CA, serverAuth only) is no client certificate for the daemon."""
    ep, loop = mtls_rig
    server_as_client = client_file(tmp_path, certs, "server", certs)
    with pytest.raises(ClientError, match="refused the session"):
        RigClient(ep, "rig1", security_file=server_as_client)
    assert loop.seen == []


def test_make_certs_gives_each_certificate_one_role(certs):
    def text(name: str) -> str:
        return subprocess.run(["openssl", "x509", "-in", str(certs / name), "-noout", "-text"],
                              check=True, capture_output=True, text=True).stdout

    server = text("server.pem")
    assert "TLS Web Server Authentication" in server and "TLS Web Client Authentication" not in server
    assert "DNS:localhost" in server and "IP Address:127.0.0.1" in server and "DNS:rig-pc" in server
    assert "Issuer: CN = microrig server CA" in server
    for who in ("viewer", "operator"):
        client = text(f"{who}.pem")
        assert "TLS Web Client Authentication" in client and "TLS Web Server Authentication" not in client
        assert "Subject Alternative Name" not in client
        assert f"Subject: CN = {who}" in client and "Issuer: CN = microrig client CA" in client


def test_make_certs_refuses_the_old_single_ca_layout(tmp_path):
    (tmp_path / "ca.pem").write_text("old")
    done = subprocess.run(["bash", str(DEPLOY / "make-certs.sh"), str(tmp_path)],
                          capture_output=True, text=True, timeout=60)
    assert done.returncode == 1 and "old single-CA layout" in done.stderr
    assert sorted(p.name for p in tmp_path.iterdir()) == ["ca.pem"]

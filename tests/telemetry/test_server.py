"""The zenoh server and client over loopback: commands, telemetry, images, failures."""

from __future__ import annotations

import json
import threading
import time

import pytest

from daemon.runtime.snapshot import CommandInbox, EStop, SetGoal
from daemon.telemetry.client import ClientError, RigClient
from daemon.telemetry.server import TelemetryOptions, TelemetryServer
from daemon.telemetry.session import TelemetryConfigError, daemon_config, parse_endpoint
from drivers.image_channel import decode_frame
from tests.telemetry.fakes import AnsweringLoop, free_endpoint, make_event, make_frame, make_snapshot


def wait_for(predicate, timeout=5.0):
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if predicate():
            return True
        time.sleep(0.01)
    return False


@pytest.fixture
def rig():
    ep = free_endpoint()
    inbox = CommandInbox()
    frames = {"n": 1}
    sources = {"cam0": lambda: make_frame(frames["n"])}
    options = TelemetryOptions(reply_timeout_s=1.0, image_period_s=0.05, image_max_side=64)
    server = TelemetryServer(daemon_config([ep]), "test", inbox, sources, options)
    server.start()
    with AnsweringLoop(inbox) as loop:
        yield ep, server, loop, frames
    server.close()


def test_commands_round_trip(rig):
    ep, server, loop, _ = rig
    with RigClient(ep, "test") as client:
        reply = client.command("goal", {"position_m": [1e-3, 0.0, 2e-4]})
        assert reply == {"ok": True, "command": "SetGoal"}
        assert client.command("estop") == {"ok": True, "command": "EStop"}
        bad = client.command("goal", {"position_m": [1, 2]})
        assert bad["ok"] is False and "list of 3 numbers" in bad["error"]
    assert loop.seen[0] == SetGoal((1e-3, 0.0, 2e-4)) and isinstance(loop.seen[1], EStop)
    assert len(loop.seen) == 2  # the malformed goal never reached the loop
    assert server.stats.commands_malformed == 1


def test_state_event_and_image_are_published(rig):
    ep, server, _, frames = rig
    states, events, images = [], [], []
    with RigClient(ep, "test") as client:
        subs = [client.subscribe(client.keys.state, states.append),
                client.subscribe(client.keys.event, events.append)]
        raw = client.session.declare_subscriber(client.keys.image("cam0"),
                                                lambda s: images.append(s.payload.to_bytes()))
        time.sleep(0.2)  # declarations propagate asynchronously
        server.on_event(make_event(7))
        for cycle in range(5):
            server.publish(make_snapshot(cycle))
            time.sleep(0.01)
        frames["n"] = 2
        assert wait_for(lambda: states and states[-1]["cycle"] == 4 and events and images)
        del subs, raw
    state = states[-1]
    for key in ("t", "cycle", "mode", "goal", "bodies", "min_distance_m", "separations", "forces", "loop"):
        assert key in state
    assert set(state["forces"]) >= {"u_a", "u_r", "u_s", "u_d"}
    assert set(state["loop"]) == {"period_s", "compute_s", "overruns"}
    assert state["bodies"]["b"]["cylinders"][0]["length_m"] is None  # inf is not JSON
    assert events[0]["new_mode"] == "running" and events[0]["cycle"] == 7
    frame = decode_frame(images[-1])
    assert max(frame.image.shape) <= 64 and frame.binning == (10, 10)


def test_loop_that_never_answers_gives_timeout_reply():
    ep = free_endpoint()
    inbox = CommandInbox()  # nobody drains it
    with TelemetryServer(daemon_config([ep]), "quiet", inbox, options=TelemetryOptions(reply_timeout_s=0.2)):
        with RigClient(ep, "quiet") as client:
            reply = client.command("status")
    assert reply["ok"] is False and reply["error"].startswith("timeout")


def test_client_errors_are_one_line(rig):
    ep, *_ = rig
    with pytest.raises(ClientError, match="no daemon at"):
        RigClient(free_endpoint(), "test")
    with RigClient(ep, "other-rig") as client, pytest.raises(ClientError, match="no reply"):
        client.command("status", timeout_s=0.3)
    with pytest.raises(ClientError, match="rig name"):
        RigClient(ep, "a/b")


def test_slow_publisher_does_not_block_publish():
    """publish() only fills a slot: a stalled zenoh put cannot make the caller wait."""
    ep = free_endpoint()
    server = TelemetryServer(daemon_config([ep]), "slow", CommandInbox(), options=TelemetryOptions())
    server.start()
    try:
        gate = threading.Event()
        real = server._state_pub

        class Stalled:
            def put(self, data):
                gate.wait(5)
                real.put(data)

        server._state_pub = Stalled()
        t0 = time.perf_counter()
        for cycle in range(200):
            server.publish(make_snapshot(cycle))
        assert server.stats.states_skipped >= 198  # latest wins while the put is stalled
        gate.set()
        assert wait_for(lambda: server.stats.states_published + server.stats.states_skipped == 200)
        assert time.perf_counter() - t0 < 5.0
    finally:
        server.close()


def test_endpoint_rules(tmp_path):
    assert parse_endpoint("tcp/127.0.0.1:7447").is_loopback
    assert parse_endpoint("tcp/[::1]:7447").is_loopback
    assert not parse_endpoint("tcp/192.168.10.2:7447").is_loopback
    for bad in ("127.0.0.1:7447", "tcp/127.0.0.1", "tcp/host:99999", "serial/x:1"):
        with pytest.raises(TelemetryConfigError, match="endpoint"):
            parse_endpoint(bad)
    with pytest.raises(TelemetryConfigError, match="security file"):
        daemon_config(["tcp/0.0.0.0:7447"])
    weak = tmp_path / "weak.json5"
    weak.write_text(json.dumps({"access_control": {"enabled": False}}))
    with pytest.raises(TelemetryConfigError, match="off loopback"):
        daemon_config(["tcp/0.0.0.0:7447"], weak)
    with pytest.raises(TelemetryConfigError, match="no such file"):
        daemon_config(["tcp/127.0.0.1:7447"], tmp_path / "missing.json5")

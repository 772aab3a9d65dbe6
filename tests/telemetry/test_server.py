"""The zenoh server and client over loopback: commands, telemetry, images, failures."""

from __future__ import annotations

import json
import threading
import time
from dataclasses import replace

import pytest

from daemon.ports import Goal
from daemon.runtime.snapshot import CommandInbox, EStop, LoopStatus, SetGoal
from daemon.telemetry.client import ClientError, RigClient
from daemon.telemetry.server import RateLimit, TelemetryOptions, TelemetryServer
from daemon.telemetry.session import TelemetryConfigError, daemon_config, parse_endpoint
from daemon.version import version_string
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


# --- queries that must not reach the loop's time (issue 19 section 5) ---------------------------

STATUS = LoopStatus(mode="hold", goal=Goal((1e-3, 0.0, 2e-4)), faults=("stale frame cam0",),
                    realtime="SCHED_FIFO 40", cycles=120, overruns=1, min_distance_m=1.5e-4,
                    max_compute_s=0.004, holds=2)


class FakeBytes:
    """A received payload: its length is known, and copying it is a test failure."""

    def __init__(self, n: int, data: bytes | None = None) -> None:
        self.n = n
        self.data = data

    def __len__(self) -> int:
        return self.n

    def to_bytes(self) -> bytes:
        if self.data is None:
            raise AssertionError(f"a payload of {self.n} bytes was copied")
        return self.data


class FakeQuery:
    key_expr = "microrig/unit/cmd/x"

    def __init__(self, payload: FakeBytes | None = None) -> None:
        self.payload = payload
        self.replies: list[dict] = []

    def __enter__(self) -> FakeQuery:
        return self

    def __exit__(self, *exc: object) -> None:
        pass

    def reply(self, key_expr, data: bytes, encoding=None) -> None:
        self.replies.append(json.loads(data))


class Clock:
    def __init__(self) -> None:
        self.t = 10.0

    def __call__(self) -> float:
        return self.t


def unit_server(inbox, clock=None, **options) -> TelemetryServer:
    """A server whose query callbacks are called directly (no session: start() is not needed)."""
    return TelemetryServer(daemon_config([free_endpoint()]), "unit", inbox,
                           options=TelemetryOptions(**options), clock=clock or Clock())


def ask(server: TelemetryServer, name: str, payload: FakeBytes | None = None) -> dict:
    query = FakeQuery(payload)
    server._query_callback(name)(query)
    assert len(query.replies) == 1, query.replies
    return query.replies[0]


def test_status_is_answered_from_the_loops_posted_status_without_the_loop():
    inbox = CommandInbox()  # nobody drains it: a status that waited on the loop would time out
    inbox.post_status(STATUS)
    server = unit_server(inbox)
    reply = ask(server, "status")
    assert reply == {"ok": True, **STATUS.to_json_dict(), "version": version_string()}
    assert set(reply) == {"ok", "mode", "goal", "faults", "realtime", "loop", "version"}
    assert reply["version"] == version_string()
    assert set(reply["loop"]) == {"cycles", "overruns", "min_distance_m", "max_compute_s", "holds"}
    assert reply["goal"] == {"position_m": [1e-3, 0.0, 2e-4], "posture_rad": None}
    assert inbox.drain() == [] and server.stats.status_from_snapshot == 1
    # Each cycle's new status is what the next query gets (the encoding is cached per status).
    assert ask(server, "status") == reply
    inbox.post_status(replace(STATUS, mode="running", faults=(), cycles=121))
    later = ask(server, "status")
    assert later["mode"] == "running" and later["faults"] == [] and later["loop"]["cycles"] == 121
    # The other commands still go to the loop (its reply comes from the replier thread).
    server._query_callback("estop")(FakeQuery(FakeBytes(0, b"")))
    assert [type(c) for c, _ in inbox.drain()] == [EStop]


def test_status_over_zenoh_comes_from_the_posted_status():
    ep = free_endpoint()
    inbox = CommandInbox()
    inbox.post_status(STATUS)
    with TelemetryServer(daemon_config([ep]), "snap", inbox, options=TelemetryOptions(reply_timeout_s=0.2)):
        with RigClient(ep, "snap") as client:
            reply = client.command("status")
    assert reply == {"ok": True, **STATUS.to_json_dict(), "version": version_string()}


def test_an_oversized_payload_is_refused_without_being_copied():
    inbox = CommandInbox()
    inbox.post_status(STATUS)
    server = unit_server(inbox)
    for name in ("goal", "status", "estop"):
        reply = ask(server, name, FakeBytes(50_000_000))  # to_bytes() would fail the test
        assert reply == {"ok": False, "error": f"{name}: payload of 50000000 bytes, at most 4096 accepted"}
    assert server.stats.commands_malformed == 3 and inbox.drain() == []
    # At the limit it is copied and parsed as usual.
    body = b'{"position_m": [0, 0, 0]}'
    server._query_callback("goal")(FakeQuery(FakeBytes(4096, body + b" " * (4096 - len(body)))))
    assert [type(c) for c, _ in inbox.drain()] == [SetGoal]


def test_a_401_digit_integer_gets_a_typed_error_not_internal(caplog):
    server = unit_server(CommandInbox())
    body = ('{"position_m": [0, ' + "9" * 401 + ", 0]}").encode()
    reply = ask(server, "goal", FakeBytes(len(body), body))
    assert reply["ok"] is False and reply["error"].startswith("goal.position_m[1]: expected a finite number")
    assert not caplog.records  # no traceback in the log


def test_each_command_is_rate_limited_with_a_typed_reply():
    clock = Clock()
    inbox = CommandInbox()
    inbox.post_status(STATUS)
    server = unit_server(inbox, clock, rate_per_s=50.0, rate_burst=100)
    replies = [ask(server, "status") for _ in range(150)]
    assert sum(r["ok"] for r in replies) == 100  # the burst
    limited = [r for r in replies if not r["ok"]]
    assert len(limited) == 50 and server.stats.commands_rate_limited == 50
    assert limited[0]["error"] == ("rate limited: status is limited to 50 queries/s "
                                   "(bursts of 100) for all clients together")
    # A flood of status takes nothing from another command's budget: estop still gets through.
    server._query_callback("estop")(FakeQuery())
    assert [type(c) for c, _ in inbox.drain()] == [EStop]
    clock.t += 1.0  # a second refills 50
    replies = [ask(server, "status") for _ in range(60)]
    assert sum(r["ok"] for r in replies) == 50


def test_rate_limit_is_a_token_bucket():
    bucket = RateLimit(10.0, 3, now=0.0)
    assert [bucket.take(0.0) for _ in range(4)] == [True, True, True, False]
    assert bucket.take(0.05) is False  # half a token
    assert bucket.take(0.1) is True
    assert [bucket.take(100.0) for _ in range(4)] == [True, True, True, False]  # saved up to burst only
    with pytest.raises(ValueError, match="rate limit"):
        RateLimit(0.0, 1, now=0.0)


def test_a_taken_port_is_one_line_naming_listen() -> None:
    import socket

    with socket.socket() as taken:
        taken.bind(("127.0.0.1", 0))
        taken.listen()
        ep = f"tcp/127.0.0.1:{taken.getsockname()[1]}"
        taken_msg = r"is taken by another process.*--listen ENDPOINT"
        with pytest.raises(TelemetryConfigError, match=taken_msg) as info:
            TelemetryServer(daemon_config([ep]), "taken", CommandInbox()).start()
    assert "\n" not in str(info.value) and ep in str(info.value)


def test_ringed_commands_wait_for_the_loops_idle_time_and_estop_does_not():
    """``status``, ``goal`` and ``resume`` are served right after a cycle is published (here: no
    idle serving for 30 s, so nothing else could answer them); ``estop`` and ``stop`` at once."""
    ep = free_endpoint()
    inbox = CommandInbox()
    inbox.post_status(STATUS)
    options = TelemetryOptions(reply_timeout_s=1.0, serve_idle_s=30.0)
    with TelemetryServer(daemon_config([ep]), "ring", inbox, options=options) as server:
        with RigClient(ep, "ring") as client, AnsweringLoop(inbox) as loop:
            # The idle serving's first pass may still be pending: let it go by.
            server.publish(make_snapshot(0))
            time.sleep(0.2)
            answers: list[dict] = []
            asking = threading.Thread(target=lambda: answers.append(client.command("status", timeout_s=5.0)))
            asking.start()
            assert client.command("estop", timeout_s=2.0) == {"ok": True, "command": "EStop"}
            asking.join(0.5)
            assert answers == [] and asking.is_alive()  # no cycle yet, no answer yet
            server.publish(make_snapshot(1))  # a cycle: its idle time serves the status
            asking.join(2.0)
            assert answers and answers[0]["ok"] and answers[0]["mode"] == STATUS.mode
            assert [type(c) for c in loop.seen] == [EStop]


def test_queries_left_in_the_rings_at_close_are_told_the_daemon_stops():
    ep = free_endpoint()
    inbox = CommandInbox()
    inbox.post_status(STATUS)
    server = TelemetryServer(daemon_config([ep]), "closing", inbox,
                             options=TelemetryOptions(serve_idle_s=30.0))
    server.start()
    with RigClient(ep, "closing") as client:
        server.publish(make_snapshot(0))
        time.sleep(0.2)
        answers: list[dict] = []
        asking = threading.Thread(target=lambda: answers.append(client.command("status", timeout_s=5.0)))
        asking.start()
        time.sleep(0.3)
        server.close()
        asking.join(3.0)
    assert answers == [{"ok": False, "error": "daemon is stopping"}]

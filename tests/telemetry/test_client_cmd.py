"""The client CLI (``microrig goal|estop|resume|status|watch``) against an in-process server."""

from __future__ import annotations

import json
import threading
import time
from pathlib import Path

import pytest

from daemon.cli.client_cmd import format_state, goal_body
from daemon.cli.main import CliError, main
from daemon.runtime.snapshot import CommandInbox, EStop, Resume, SetGoal, Stop
from daemon.telemetry.local_estop import LocalEstopServer, fast_estop_command
from daemon.telemetry.server import TelemetryServer
from daemon.telemetry.session import daemon_config
from tests.telemetry.fakes import AnsweringLoop, free_endpoint, make_snapshot

SECURITY = Path(__file__).resolve().parents[2] / "deploy" / "zenoh" / "daemon.json5"


@pytest.fixture
def daemon(tmp_path):
    creds = tmp_path / "credentials"
    creds.write_text("viewer:v\noperator:o\n")
    ep = free_endpoint()
    conf = daemon_config([ep], SECURITY)
    conf.insert_json5("transport/auth/usrpwd/dictionary_file", json.dumps(str(creds)))
    inbox = CommandInbox()
    stop = threading.Event()
    with TelemetryServer(conf, "cli", inbox) as server, AnsweringLoop(inbox) as loop:
        def feed():
            cycle = 0
            while not stop.is_set():
                server.publish(make_snapshot(cycle))
                cycle += 1
                time.sleep(0.02)

        t = threading.Thread(target=feed, daemon=True)
        t.start()
        yield ep, loop, tmp_path
        stop.set()
        t.join()


def cli(ep, user, tmp_path, *words):
    (tmp_path / f"{user}.pw").write_text({"viewer": "v", "operator": "o"}[user] + "\n")
    return main([*words, "--connect", ep, "--rig", "cli", "--user", user,
                 "--password-file", str(tmp_path / f"{user}.pw"), "--timeout", "2"])


def test_operator_commands_with_units(daemon, capsys):
    ep, loop, tmp = daemon
    assert cli(ep, "operator", tmp, "goal", "0", "1", "2.5", "mm", "--posture", "0", "90", "deg") == 0
    assert cli(ep, "operator", tmp, "stop") == 0
    assert cli(ep, "operator", tmp, "estop") == 0
    assert cli(ep, "operator", tmp, "resume") == 0
    goal = loop.seen[0]
    assert isinstance(goal, SetGoal)
    assert goal.position_m == pytest.approx((0.0, 1e-3, 2.5e-3))
    assert goal.posture_rad == pytest.approx((0.0, 1.5707963267948966))
    assert [type(c) for c in loop.seen[1:]] == [Stop, EStop, Resume]
    assert "goal accepted" in capsys.readouterr().out


def test_viewer_status_and_watch_but_no_estop(daemon, capsys):
    ep, loop, tmp = daemon
    assert cli(ep, "viewer", tmp, "status", "--json") == 0
    assert json.loads(capsys.readouterr().out)["command"] == "Status"
    assert cli(ep, "viewer", tmp, "watch", "--count", "2", "--rate", "20") == 0
    out = capsys.readouterr().out
    assert out.count("mode running") == 2 and "min distance" in out and "u_r" in out
    assert cli(ep, "viewer", tmp, "estop") == 1
    err = capsys.readouterr().err
    assert err.startswith("microrig estop: ") and "not authorised" in err and err.count("\n") == 1
    assert not any(isinstance(c, EStop) for c in loop.seen)


def test_failures_are_one_line(daemon, capsys):
    ep, _, tmp = daemon
    assert main(["status", "--connect", free_endpoint(), "--timeout", "1"]) == 1
    assert "no daemon at" in capsys.readouterr().err
    assert main(["status", "--connect", ep, "--rig", "cli", "--timeout", "1"]) == 1
    assert "refused the session" in capsys.readouterr().err
    (tmp / "bad.pw").write_text("nope\n")
    assert main(["estop", "--connect", ep, "--user", "operator", "--password-file", str(tmp / "bad.pw")]) == 1
    assert "wrong user/password" in capsys.readouterr().err
    assert main(["status", "--connect", "localhost:7447"]) == 1
    assert "expected <tcp" in capsys.readouterr().err


def test_every_client_command_prints_json_on_stdout(daemon, capsys):
    ep, loop, tmp = daemon
    for words in (("goal", "0", "1", "2.5", "mm"), ("stop",), ("estop",), ("resume",)):
        assert cli(ep, "operator", tmp, *words, "--json") == 0
        reply = json.loads(capsys.readouterr().out)
        assert reply["ok"] is True, (words, reply)
    assert cli(ep, "viewer", tmp, "watch", "--count", "2", "--rate", "20 Hz", "--json") == 0
    lines = [json.loads(line) for line in capsys.readouterr().out.splitlines()]
    states = [line["state"] for line in lines if "state" in line]
    assert len(states) == 2 and all("cycle" in s and "mode" in s for s in states)


def test_status_for_a_person_has_units(daemon, capsys):
    ep, _, tmp = daemon
    assert cli(ep, "viewer", tmp, "status") == 0
    out = capsys.readouterr().out
    assert out.startswith("mode: ") and "faults: " in out and "{" not in out, out


def test_quantity_flags_take_units_and_name_the_bad_value(capsys):
    with pytest.raises(SystemExit):
        main(["status", "--timeout", "1 mm"])
    assert "'1 mm' is a length, expected a time" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        main(["watch", "--rate", "0 Hz"])
    assert "expected a frequency > 0" in capsys.readouterr().err
    assert main(["status", "--connect", free_endpoint(), "--timeout", "300 ms"]) == 1
    assert "no daemon at" in capsys.readouterr().err


@pytest.mark.parametrize(
    ("words", "needle"),
    [
        (["1", "2", "abc"], "'abc' in '1 2 abc' is neither a number nor a length unit"),
        (["1", "abc", "2", "um"], "element 2 of '1 abc 2 um', 'abc', is not a number"),
    ],
)
def test_a_bad_number_in_a_goal_is_named(words, needle):
    with pytest.raises(CliError, match=needle):
        goal_body(words, None)


def test_goal_words():
    assert goal_body(["1", "2", "3"], None) == {"position_m": [1.0, 2.0, 3.0]}
    assert goal_body(["10", "20", "-5", "um"], ["1", "2", "mrad"]) == {
        "position_m": [pytest.approx(1e-5), pytest.approx(2e-5), pytest.approx(-5e-6)],
        "posture_rad": [pytest.approx(1e-3), pytest.approx(2e-3)],
    }
    with pytest.raises(CliError, match="unknown length unit"):
        goal_body(["1", "2", "3", "parsec"], None)


def test_format_state_handles_missing_distance():
    state = make_snapshot(3).to_json_dict()
    state["min_distance_m"] = None
    text = format_state(state)
    assert "cycle 3" in text and "min distance -" in text and "a-b:    120.0 um" in text


def test_estop_local_goes_through_the_socket_not_zenoh(tmp_path, capsys):
    inbox = CommandInbox()
    path = tmp_path / "estop.sock"
    with AnsweringLoop(inbox) as loop, LocalEstopServer(path, inbox):
        # --connect points at nothing: the local path never opens a zenoh session.
        assert main(["estop", "--local", "--socket", str(path), "--connect", free_endpoint()]) == 0
        assert f"estop (local, {path}): ok" in capsys.readouterr().out
        assert fast_estop_command(["estop", "--local", "--socket", str(path), "--timeout", "2"]) == 0
        assert "ok" in capsys.readouterr().out
    assert [type(c) for c in loop.seen] == [EStop, EStop]
    assert main(["estop", "--local", "--socket", str(path), "--timeout", "1"]) == 1
    err = capsys.readouterr().err
    assert err.startswith("microrig estop: local e-stop socket ") and err.count("\n") == 1


def test_socket_without_local_is_refused_and_fast_path_leaves_other_commands(tmp_path, capsys):
    assert main(["estop", "--socket", str(tmp_path / "e.sock")]) == 2
    assert "--socket needs --local" in capsys.readouterr().err
    assert fast_estop_command(["estop"]) is None
    assert fast_estop_command(["status", "--local"]) is None
    assert fast_estop_command(["estop", "--local", "--connect", "tcp/127.0.0.1:1"]) is None

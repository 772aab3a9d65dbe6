"""The CLI's one top-level handler (issue 14 §3): every expected failure is one line on stderr
and an exit code, never a traceback; a pipe closed early ends quietly; ``--version``; and no
traceback for a user without a writable home (issue 19 §6)."""

from __future__ import annotations

import argparse
import errno
import os
import pwd
import shutil
import subprocess
import sys
import tempfile
import time
from collections.abc import Iterator
from pathlib import Path

import pytest

from daemon.cli import main as cli
from daemon.config import ConfigError
from drivers.errors import DeviceTimeoutError

REPO = Path(__file__).resolve().parents[1]


def _env(**extra: str) -> dict[str, str]:
    return {**os.environ, "PYTHONPATH": str(REPO), **extra}


# --- the handler, in process ----------------------------------------------------------------


def _raising(exc: BaseException):
    def build_parser() -> argparse.ArgumentParser:
        parser = argparse.ArgumentParser(prog="microrig")
        sub = parser.add_subparsers(dest="command", required=True)

        def func(args: argparse.Namespace) -> int:
            raise exc

        sub.add_parser("boom").set_defaults(func=func)
        return parser

    return build_parser


@pytest.mark.parametrize(
    ("exc", "code", "line"),
    [
        (DeviceTimeoutError("suruga-ds102 /dev/ttyUSB0", "no reply in 0.5 s"), 1, "ds102 /dev/ttyUSB0: no"),
        (FileNotFoundError(errno.ENOENT, "No such file or directory", "/x/c.toml"), 1, "/x/c.toml: No such"),
        (PermissionError(errno.EACCES, "Permission denied"), 1, "Permission denied"),
        (ConfigError("rig.toml:3: control.margin: expected a length"), 2, "control.margin"),
        (cli.CliError("--goal: bad number 'abc'", 2), 2, "bad number 'abc'"),
        (KeyboardInterrupt(), 130, "interrupted"),
        (RuntimeError("a bug"), 70, "internal error: RuntimeError: a bug"),
    ],
    ids=["device", "oserror-file", "oserror", "config", "clierror", "ctrl-c", "internal"],
)
def test_one_line_and_an_exit_code(monkeypatch, capsys, exc, code, line):
    monkeypatch.setattr(cli, "build_parser", _raising(exc))
    monkeypatch.delenv("MICRORIG_DEBUG", raising=False)
    assert cli.main(["boom"]) == code
    captured = capsys.readouterr()
    assert captured.out == ""
    err = captured.err.splitlines()
    assert len(err) == 1 and err[0].startswith("microrig boom: "), captured.err
    assert line in err[0]
    assert "Traceback" not in captured.err


def test_debug_shows_the_traceback_of_a_bug(monkeypatch):
    monkeypatch.setattr(cli, "build_parser", _raising(RuntimeError("a bug")))
    monkeypatch.setenv("MICRORIG_DEBUG", "1")
    with pytest.raises(RuntimeError, match="a bug"):
        cli.main(["boom"])


# --- real processes ---------------------------------------------------------------------------


def test_closed_pipe_ends_quietly():
    """`microrig distance paper --json | head -c1`: the reader is gone before the first write
    (the read end is closed at once), so every write meets EPIPE."""
    proc = subprocess.Popen(
        [sys.executable, "-m", "daemon", "distance", "paper", "--json"],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        cwd=REPO,
        env=_env(),
    )
    proc.stdout.close()
    err = proc.stderr.read().decode()
    assert proc.wait(120) == cli.EXIT_BROKEN_PIPE
    assert err == "", err  # no traceback, not even "Exception ignored ... BrokenPipeError"


def test_head_c1_in_a_shell_pipeline():
    result = subprocess.run(
        ["bash", "-c", f"set -o pipefail; {sys.executable} -m daemon distance paper --json | head -c1"],
        capture_output=True,
        text=True,
        cwd=REPO,
        env=_env(),
        timeout=120,
    )
    assert result.stdout == "["
    assert "Traceback" not in result.stderr and "Error" not in result.stderr, result.stderr
    # Either the whole output fitted in the pipe before head left (0) or the write met the
    # closed pipe (141); both are quiet.
    assert result.returncode in (0, cli.EXIT_BROKEN_PIPE)


def test_version():
    result = subprocess.run(
        [sys.executable, "-m", "daemon", "--version"],
        capture_output=True,
        text=True,
        cwd=REPO,
        env=_env(),
        timeout=60,
    )
    assert result.returncode == 0, result.stderr
    from importlib.metadata import version

    assert result.stdout.startswith(f"microrig {version('microrig')}")
    if (REPO / ".git").exists() and shutil.which("git"):
        head = subprocess.run(
            ["git", "-C", str(REPO), "rev-parse", "--short=10", "HEAD"], capture_output=True, text=True
        ).stdout.strip()
        assert f"(git {head}" in result.stdout


# --- no writable home -------------------------------------------------------------------------


@pytest.fixture(scope="module")
def homeless() -> Iterator[tuple[dict[str, str], dict[str, int]]]:
    """An environment with HOME=/nonexistent and no XDG_* variables, for a user who cannot
    write the source tree either (as root: ``nobody``, since root could create /nonexistent and
    write every ``__pycache__``). TMPDIR is a fresh directory that user may write."""
    tmp = Path(tempfile.mkdtemp(prefix="microrig-homeless-", dir="/tmp"))
    user: dict[str, int] = {}
    if os.getuid() == 0:
        nobody = pwd.getpwnam("nobody")
        user = {"user": nobody.pw_uid, "group": nobody.pw_gid, "extra_groups": []}
        os.chown(tmp, nobody.pw_uid, nobody.pw_gid)
    env = {k: v for k, v in os.environ.items() if not k.startswith("XDG_") and k not in ("MPLCONFIGDIR",)}
    warm = env.pop("NUMBA_CACHE_DIR", None)
    _seed_fallback_cache(tmp, warm, user)
    env.update(HOME="/nonexistent", TMPDIR=str(tmp), PYTHONPATH=str(REPO), PYTHONDONTWRITEBYTECODE="1")
    assert not Path("/nonexistent").exists()
    yield env, user
    shutil.rmtree(tmp, ignore_errors=True)


def _seed_fallback_cache(tmp: Path, warm: str | None, user: dict[str, int]) -> None:
    """Copy the suite's compiled kernels to where the CLI's fallback will look for them
    (``$TMPDIR/microrig-cache-<uid>/numba``, the user's own, 0700), so that the commands test
    the fallback rather than a cold compile of every kernel (~40 s of CPU). Should the CLI look
    elsewhere, it compiles afresh there: slower, and the test still decides."""
    if not warm or not Path(warm).is_dir():
        return
    uid, gid = user.get("user", os.getuid()), user.get("group", os.getgid())
    base = tmp / f"microrig-cache-{uid}"
    shutil.copytree(warm, base / "numba")
    base.chmod(0o700)
    for path in [base, *base.rglob("*")]:
        os.chown(path, uid, gid)


@pytest.mark.parametrize(
    "argv",
    [["--version"], ["config", "check"], ["distance", "paper"]],
    ids=["version", "config-check", "distance-paper"],
)
def test_no_writable_home(homeless, argv):
    env, user = homeless
    result = subprocess.run(
        [sys.executable, "-m", "daemon", *argv],
        capture_output=True,
        text=True,
        cwd="/",
        env=env,
        timeout=600,
        **user,
    )
    assert "Traceback" not in result.stderr, result.stderr[-3000:]
    assert result.returncode == 0, result.stderr[-3000:]
    assert result.stderr == "", result.stderr  # not even matplotlib's "created a temporary cache"
    assert not Path("/nonexistent").exists()


# --- Ctrl-C on `microrig run` ----------------------------------------------------------------


def test_ctrl_c_on_run_is_quiet_and_blames_no_hold(tmp_path):
    """Issue 14 §3: a terminal's Ctrl-C reaches the whole foreground process group, the render
    workers included. No traceback; the summary reports the run as it was when stopped, not the
    holds the workers' loss would cause while shutting down."""
    import json
    import signal
    import socket

    address = str(tmp_path / "notify.sock")
    sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
    sock.bind(address)
    sock.settimeout(300)
    proc = subprocess.Popen(
        [sys.executable, "-m", "daemon", "run", "--no-telemetry", "--json", "--goal", "1619 1314 -500 um"],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        cwd=REPO,
        env=_env(NOTIFY_SOCKET=address),
        start_new_session=True,  # its own process group, as a shell job is
    )
    try:
        while "READY=1" not in sock.recv(4096).decode().splitlines():
            pass
        time.sleep(1.5)
        os.killpg(proc.pid, signal.SIGINT)
        out, err = proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait(10)
        sock.close()
    assert "Traceback" not in err and "KeyboardInterrupt" not in err, err
    assert proc.returncode == 0, err
    summary = json.loads(out)
    assert summary["stopped_by"] == "SIGINT"
    before = summary["recent_events"]
    # Nothing before the stop blames the workers: they ignore the terminal's SIGINT, and what
    # their loss causes while shutting down is listed apart.
    blamed = [e for e in before if any(w in e for w in ("worker", "died", "acquisition", "SIGINT"))]
    assert not blamed, summary
    # The mode and holds are those of the moment of the stop, consistent with the events before it.
    # (Holds entered: "hold -> hold: faults cleared" says a held rig's faults went, not a new hold.)
    holds_before = [e for e in before if " -> hold: " in e and " hold -> hold: " not in e]
    assert summary["events"] == len(before), summary  # 1.5 s: fewer than the 50 kept
    assert summary["holds"] == len(holds_before), summary
    last_mode = before[-1].split(" -> ", 1)[1].split(":", 1)[0] if before else "idle"
    assert summary["final_mode"] == last_mode, summary
    if not holds_before:
        # A machine that kept up: the goal was being driven when Ctrl-C came. (A loaded one may
        # have held for a late frame before the stop: that hold is the run's, and it is listed.)
        assert summary["final_mode"] == "running", summary


def test_summary_keeps_the_shutdown_apart():
    """The run's mode and holds are taken when the stop is asked for; events of later cycles
    (a camera lost to the same Ctrl-C) are the shutdown's, listed apart."""
    from types import SimpleNamespace

    from daemon.cli.run_cmd import _Events, _StopMark

    loop = SimpleNamespace(
        stats=SimpleNamespace(cycles=100, holds=0),
        modes=SimpleNamespace(mode=SimpleNamespace(value="running")),
    )
    events = _Events()
    event = SimpleNamespace(t=1.0, cycle=40, old_mode="idle", new_mode="running", reason="goal set")
    events.on_event(event)
    stop = _StopMark()
    stop.mark(loop, "SIGINT")
    loop.stats.cycles, loop.stats.holds, loop.modes.mode.value = 103, 1, "hold"
    stop.mark(loop, "duration")  # the first mark wins
    events.on_event(
        SimpleNamespace(t=2.06, cycle=102, old_mode="running", new_mode="hold", reason="stale frame")
    )
    assert (stop.by, stop.cycle, stop.mode, stop.holds) == ("SIGINT", 100, "running", 0)
    before, after = events.split(stop.cycle)
    assert [text for _, text in before] == ["idle -> running: goal set"]
    assert [text for _, text in after] == ["running -> hold: stale frame"]


def test_recording_stores_the_version(tmp_path):
    from mcap.reader import make_reader

    path = tmp_path / "v.mcap"
    before = cli.version_string()
    result = subprocess.run(
        [sys.executable, "-m", "daemon", "run", "--duration", "1", "--no-telemetry", "--record", str(path)],
        capture_output=True,
        text=True,
        cwd=REPO,
        env=_env(),
        timeout=300,
    )
    assert result.returncode == 0, result.stderr
    with path.open("rb") as f:
        records = {m.name: dict(m.metadata) for m in make_reader(f).iter_metadata()}
    # (the lead may commit meanwhile: the string of either moment)
    assert records["microrig"]["microrig_version"] in (before, cli.version_string.__wrapped__())


def test_the_run_summary_ends_with_a_one_line_outcome() -> None:
    from daemon.cli.run_cmd import outcome_line

    base = {"goal": {"position_m": [0, 0, 0]}, "goal_reply": {"ok": True}, "min_distance_m": 278.8e-6,
            "holds": 2, "recording": "out/demo.mcap", "recent_events": [
                "t=4.76 s running -> hold: stale frame from camera i (43 ms old)",
                "t=4.78 s hold -> hold: stale frame from camera i (63 ms old); stale frame from camera j",
                "t=7.08 s running -> hold: stale frame from camera i (47 ms old); stale frame from camera j",
            ]}
    line = outcome_line({**base, "final_goal_error_m": 6e-6})
    assert line == ("outcome: goal reached (6 um from it), closest approach 278.8 um, 2 holds (stale frame"
                    " from camera i), open out/demo.mcap in Foxglove"), line
    missed = outcome_line({**base, "final_goal_error_m": 946e-6})
    assert missed.startswith("outcome: goal not reached (946 um"), missed
    refused = outcome_line({**base, "goal": None, "goal_reply": {"ok": False}, "final_goal_error_m": None})
    assert refused.startswith("outcome: goal refused, ")

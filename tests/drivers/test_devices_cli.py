"""``microrig devices``: probe / move against emulators served on a pty by
``microrig devices emulate`` (separate processes, as on a desk), and the one-line failures
(end to end in subprocesses for the main paths, in-process for the fault matrix)."""

from __future__ import annotations

import json
import subprocess
import sys
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

import pytest

from daemon.cli.main import main
from sim_backends.emulators import EmulatorFaults, PtyServer
from sim_backends.emulators.catalog import build_emulator, default_axes

ROOT = Path(__file__).resolve().parents[2]


# The console script's entry point (``python -m daemon.cli.main`` would import main twice).
ENTRY = [sys.executable, "-c", "import sys; from daemon.cli.main import main; sys.exit(main())"]


def microrig(*args: str, timeout: float = 60.0) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [*ENTRY, *args],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=timeout,
    )


@contextmanager
def emulator(driver: str, *extra: str) -> Iterator[str]:
    proc = subprocess.Popen(
        [*ENTRY, "devices", "emulate", "--driver", driver, "--duration", "120", *extra],
        cwd=ROOT,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    try:
        path = proc.stdout.readline().strip()
        assert path.startswith("/dev/"), proc.stderr.read() if proc.poll() is not None else path
        yield path
    finally:
        proc.terminate()
        proc.wait(timeout=10)
        proc.stdout.close()
        proc.stderr.close()


def one_line_failure(result: subprocess.CompletedProcess[str], *words: str) -> str:
    assert result.returncode != 0
    assert result.stdout == ""
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1, result.stderr
    assert "Traceback" not in result.stderr
    for word in words:
        assert word in lines[0], lines[0]
    return lines[0]


@pytest.mark.parametrize(
    ("driver", "identity", "steps"),
    [
        ("suruga-ds102", "SURUGA,DS102", 1000),
        ("sigma-shot", "SIGMA SHOT V", -700),
        ("micos-corvus", "Corvus", 250000),
    ],
)
def test_probe_and_move_over_pty(driver: str, identity: str, steps: int):
    with emulator(driver) as port:
        link = ("--driver", driver, "--port", port)
        probe = microrig("devices", "probe", *link, "--channels", "1,2", "--json")
        assert probe.returncode == 0, probe.stderr
        report = json.loads(probe.stdout)
        assert report["identity"].startswith(identity)
        assert report["axes"] == {
            "1": {"position_steps": 0, "moving": False},
            "2": {"position_steps": 0, "moving": False},
        }
        move = microrig("devices", "move", *link, "--axis", "2", "--steps", str(steps), "--json")
        assert move.returncode == 0, move.stderr
        assert json.loads(move.stdout) == {"axis": "2", "position_steps": steps}
        human = microrig("devices", "probe", *link, "--channels", "1,2")  # for a person: no JSON
        assert human.returncode == 0, human.stderr
        assert identity in human.stdout and "axis 1: 0 steps, idle" in human.stdout, human.stdout
        assert f"axis 2: {steps} steps, idle" in human.stdout and "{" not in human.stdout


def test_missing_port_is_one_line():
    result = microrig("devices", "probe", "--driver", "sigma-shot", "--port", "/dev/microrig-no-such-port")
    one_line_failure(result, "port unavailable", "/dev/microrig-no-such-port")


def test_limit_hit_is_one_line():
    # A subprocess, so that nothing else (driver warnings, tracebacks) reaches stderr.
    with emulator("suruga-ds102") as port:
        ds102 = ("--driver", "suruga-ds102", "--port", port)
        limit = microrig("devices", "move", *ds102, "--axis", "1", "--steps", "-9000")
        one_line_failure(limit, "limit", "axis 1")


# In-process from here (same code path, no interpreter start-up per call): emulators on ptys
# served by this process, ``main()`` called directly.


@contextmanager
def pty_emulator(driver: str, **faults: object) -> Iterator[str]:
    emu = build_emulator(driver, default_axes(driver), EmulatorFaults(**faults))
    with PtyServer(emu) as server:
        yield server.path


def run_main(capsys, *args: str) -> subprocess.CompletedProcess[str]:
    code = main(list(args))
    captured = capsys.readouterr()
    return subprocess.CompletedProcess(args, code, captured.out, captured.err)


def test_wrong_device_bad_axis_and_options(capsys):
    with pty_emulator("suruga-ds102") as port:
        shot = ("--driver", "sigma-shot", "--port", port)
        one_line_failure(run_main(capsys, "devices", "probe", *shot), "wrong device", "?:V")
        ds102 = ("--driver", "suruga-ds102", "--port", port)
        bad = run_main(capsys, "devices", "move", *ds102, "--axis", "7", "--steps", "1")
        one_line_failure(bad, "no axis '7'")
    with pty_emulator("micos-corvus", identity="ACME stage 1.0") as port:
        corvus = ("--driver", "micos-corvus", "--port", port)
        one_line_failure(run_main(capsys, "devices", "probe", *corvus), "wrong device", "ACME")
    with pty_emulator("sigma-shot") as port:
        shot = ("--driver", "sigma-shot", "--port", port)
        # The emulated unit has 2 axes: a 4-axis status line is expected and not found.
        four = run_main(capsys, "devices", "probe", *shot, "--option", "axis_count=4")
        one_line_failure(four, "wrong device", "Q:")
        unknown = run_main(capsys, "devices", "probe", *shot, "--option", "colour=3")
        one_line_failure(unknown, "sigma-shot", "colour")


@pytest.mark.parametrize(
    ("driver", "fault", "words"),
    [
        ("sigma-shot", "reject", ("protocol error", "NG")),
        ("suruga-ds102", "no_reply", ("timeout", "no reply to '*IDN?'")),
        ("micos-corvus", "garble", ("garbled reply", "identify", "check the baud rate and cable")),
        ("sigma-shot", "truncate", ("wrong device", "truncated")),
        ("micos-corvus", "reject", ("protocol error", "1001")),
    ],
)
def test_device_faults_are_one_line(capsys, driver: str, fault: str, words: tuple[str, ...]):
    with pty_emulator(driver, **{fault: True}) as port:
        args = ("devices", "move", "--driver", driver, "--port", port, "--axis", "1", "--steps", "10")
        one_line_failure(run_main(capsys, *args, "--timeout", "0.2"), *words)


def test_cameras_lists_json():
    result = microrig("devices", "cameras", "--json")
    assert result.returncode == 0, result.stderr
    cameras = json.loads(result.stdout)
    assert isinstance(cameras, list)
    assert all({"model", "serial"} <= set(cam) for cam in cameras)


def test_cia402_probe_without_drive_is_one_line(capsys):
    # The CAN driver comes from the registry like the serial ones; nobody answers on this bus.
    bus = ("--port", "microrig-cli-empty", "--can-interface", "virtual")
    one_line_failure(run_main(capsys, "devices", "probe", "--driver", "cia402", *bus), "cia402", "node 1")

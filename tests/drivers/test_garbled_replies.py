"""Garbled replies (what a wrong baud rate or a bad cable gives) and a previous client's
half-written command: an error at once, named as such, never stale data or a timeout.

The emulators' ``garble`` knob stands in for a wrong baud rate (noise with the terminator
kept); ``garble_after`` for a controller that identifies, then garbles."""

from __future__ import annotations

import subprocess
from collections.abc import Iterator
from contextlib import contextmanager

import pytest

from daemon.cli.main import main
from drivers.errors import GarbledReplyError
from sim_backends.emulators import EmulatorFaults, PtyServer
from sim_backends.emulators.catalog import build_emulator, default_axes
from tests.drivers.emulated_stage import make_stage, wait_for

SERIAL = ("suruga-ds102", "sigma-shot", "micos-corvus")
#: replies the SHOT driver's configure() reads: ``?:V``, the identity's ``Q:``, the first poll's ``Q:``.
SHOT_CONFIGURE_REPLIES = 3


@contextmanager
def pty_emulator(driver: str, **faults: object) -> Iterator[str]:
    emu = build_emulator(driver, default_axes(driver), EmulatorFaults(**faults))
    with PtyServer(emu) as server:
        yield server.path


def run_main(capsys, *args: str) -> subprocess.CompletedProcess[str]:
    code = main(list(args))
    captured = capsys.readouterr()
    return subprocess.CompletedProcess(args, code, captured.out, captured.err)


def one_line(result: subprocess.CompletedProcess[str]) -> str:
    assert result.returncode != 0, result.stdout
    assert result.stdout == ""
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1, result.stderr
    return lines[0]


def test_probe_of_a_shot_that_garbles_after_identifying_fails(capsys):
    # configure() read good replies; every reply after them is noise. The probe must not
    # print configure's positions as if the controller were fine.
    with pty_emulator("sigma-shot", garble_after=SHOT_CONFIGURE_REPLIES) as port:
        line = one_line(run_main(capsys, "devices", "probe", "--driver", "sigma-shot", "--port", port))
    assert ": garbled reply: " in line and "check the baud rate and cable" in line, line
    assert "Q:" in line


def test_move_on_a_shot_that_garbles_after_identifying_fails_at_once(capsys):
    # Before: the fault latched by the first garbled poll was not "new" to wait_until_idle,
    # which then waited out --move-timeout and reported a timeout.
    with pty_emulator("sigma-shot", garble_after=SHOT_CONFIGURE_REPLIES) as port:
        args = ("devices", "move", "--driver", "sigma-shot", "--port", port, "--axis", "1", "--steps", "10")
        line = one_line(run_main(capsys, *args, "--move-timeout", "3"))
    assert ": garbled reply: " in line and "check the baud rate and cable" in line, line
    assert "timeout" not in line


@pytest.mark.parametrize("driver", SERIAL)
def test_garbled_identity_is_garbled_not_wrong_device(capsys, driver: str):
    with pty_emulator(driver, garble=True) as port:
        args = ("devices", "probe", "--driver", driver, "--port", port, "--timeout", "0.2")
        line = one_line(run_main(capsys, *args))
    assert ": garbled reply: " in line and "check the baud rate and cable" in line, line
    assert "wrong device" not in line
    assert driver in line


@pytest.mark.parametrize("driver", SERIAL)
def test_garble_while_running_latches_a_garbled_reply_error(driver: str):
    rig = make_stage(driver)
    try:
        rig.controller.configure()
        assert rig.controller.state().fault is None
        rig.emulator.faults.garble = True
        assert wait_for(lambda: rig.controller.state().fault is not None, 3.0)
        fault = rig.controller.state().fault
        assert isinstance(fault, GarbledReplyError), repr(fault)
        assert "check the baud rate and cable" in str(fault) and "reply to" in str(fault)
    finally:
        rig.close()


# A previous client (or a crashed one) left bytes of a command without its line ending in the
# controller's input buffer; the driver's first query would be appended to them.
HALF_WRITTEN = {"suruga-ds102": b"AXI1:PUL", "sigma-shot": b"M:1+P", "micos-corvus": b"getdi"}


@pytest.mark.parametrize("driver", SERIAL)
def test_half_written_command_does_not_poison_identification(driver: str):
    rig = make_stage(driver)
    try:
        half = HALF_WRITTEN[driver]
        assert rig.emulator.feed(half) == []  # no line ending: nothing answered yet
        rig.controller.configure()
        state = rig.controller.state()
        assert state.fault is None
        assert state.identity
        # The stray bytes were ended as a command of their own, not glued to the first query.
        assert rig.emulator.received[0] == half.decode()
        if driver == "micos-corvus":  # glued, "getdi0 mode" would leave it out of host mode
            assert rig.emulator.host_mode
        assert not rig.sim[1].moving and rig.sim[1].position == 0.0
    finally:
        rig.close()

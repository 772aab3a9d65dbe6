"""SerialLink framing, timeouts, truncation and port errors, over the emulator URL transport."""

from __future__ import annotations

import pytest

from drivers.errors import DeviceTimeoutError, DisconnectedError, GarbledReplyError, ProtocolError
from drivers.serial_link import SerialLink, is_noise
from sim_backends.emulators import EmulatorFaults, LineEmulator, PtyServer, register_url, unregister_url
from sim_backends.motion import AxisDynamics, SimAxis


class Echo(LineEmulator):
    """Replies ``<command>!`` once, or twice for commands starting with 2."""

    rx_terminator = b"\r"
    tx_terminator = b"\r\n"

    def handle(self, command: str) -> list[str]:
        return [command + "!"] * (2 if command.startswith("2") else 1)


def make_link(port: str, timeout: float = 0.2) -> SerialLink:
    framing = {"tx_terminator": b"\r", "rx_terminator": b"\r\n"}
    return SerialLink("echo test", port, baudrate=9600, timeout=timeout, **framing)


@pytest.fixture
def echo():
    dyn = AxisDynamics(max_velocity=1.0, max_acceleration=1.0, step=1e-6, hard_min=-1.0, hard_max=1.0)
    emu = Echo({1: SimAxis("x", dyn)}, EmulatorFaults())
    url = register_url("link-echo", emu)
    link = make_link(url)
    link.open()
    yield emu, link
    link.close()
    unregister_url("link-echo")


def test_query_and_multiline(echo):
    emu, link = echo
    assert link.query("hello") == b"hello!"
    assert link.query_lines("2x", 2) == [b"2x!", b"2x!"]
    link.send("quiet")
    assert emu.received[-1] == "quiet"


def test_stale_input_is_discarded(echo):
    emu, link = echo
    link.send("late")  # its reply is never read
    assert link.query("next") == b"next!"


def test_timeout_truncation_and_garble(echo):
    emu, link = echo
    emu.faults.no_reply = True
    with pytest.raises(DeviceTimeoutError, match="no reply to 'a' within 0.2 s"):
        link.query("a")
    emu.faults.no_reply = False
    emu.faults.truncate = True
    with pytest.raises(ProtocolError, match=r"truncated reply to 'abcdef': b'abc' without terminator"):
        link.query("abcdef")
    emu.faults.truncate = False
    emu.faults.garble = True  # noise, as a wrong baud rate gives: named so, at once
    noise = r"reply to 'abc' is noise at 9600 baud \(check the baud rate"
    with pytest.raises(GarbledReplyError, match=noise):
        link.query("abc")
    emu.faults.garble = False
    assert link.query("ok") == b"ok!"


def test_text_is_not_noise():
    assert not is_noise(b"SURUGA,DS102,0,VER4.00") and not is_noise(b"+   1000,K,K,R\t\r\n")
    assert is_noise(b"V1.1\xff") and is_noise(b"\x00") and is_noise(b"OK\x7f") and is_noise(b"\x1b[0m")


def test_bare_line_ending_ends_a_half_written_command_and_drops_its_reply(echo):
    emu, link = echo
    emu.feed(b"half")  # a previous client's command without its terminator
    link.clear_partial_command()
    assert emu.received[-1] == "half"  # ended on its own, not glued to the next request
    assert link.query("next") == b"next!"  # and "half!" answered nothing


def test_bare_line_ending_drops_a_late_reply(echo):
    emu, link = echo
    emu.faults.latency = 0.03  # the stray command's reply comes after the line ending went out
    emu.feed(b"half")
    link.clear_partial_command()
    assert link.query("next") == b"next!"


def test_disconnect_and_missing_port(echo):
    emu, link = echo
    emu.faults.disconnected = True
    with pytest.raises(DisconnectedError, match="failed"):
        link.query("x")
    assert not link.is_open
    with pytest.raises(DisconnectedError, match="cannot open port microrig://link-echo"):
        link.open()
    emu.faults.disconnected = False
    link.open()
    assert link.query("back") == b"back!"
    missing = make_link("/dev/does-not-exist-42")
    with pytest.raises(DisconnectedError, match="/dev/does-not-exist-42"):
        missing.open()


def test_over_a_real_pty(echo):
    emu, _ = echo
    with PtyServer(emu) as server:
        link = make_link(server.path, timeout=0.5)
        link.open()
        try:
            assert link.query("over pty") == b"over pty!"
        finally:
            link.close()

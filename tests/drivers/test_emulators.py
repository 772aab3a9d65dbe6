"""The emulators at the wire, byte for byte, on a fake clock (deterministic)."""

from __future__ import annotations

import pytest

from sim_backends.emulators.corvus import CorvusEmulator
from sim_backends.emulators.ds102 import Ds102Emulator
from sim_backends.emulators.shot import ShotEmulator
from sim_backends.motion import AxisDynamics, SimAxis


class Clock:
    def __init__(self) -> None:
        self.t = 100.0

    def __call__(self) -> float:
        return self.t


DYN = AxisDynamics(max_velocity=1e-3, max_acceleration=1e-2, step=1e-6, hard_min=-5e-3, hard_max=5e-3)


@pytest.fixture
def clock() -> Clock:
    return Clock()


def axes(clock: Clock, step: float = 1e-6) -> dict[int, SimAxis]:
    dyn = AxisDynamics(DYN.max_velocity, DYN.max_acceleration, step, DYN.hard_min, DYN.hard_max)
    return {1: SimAxis("1", dyn, clock=clock), 2: SimAxis("2", dyn, clock=clock)}


def test_ds102_wire(clock: Clock):
    sim = axes(clock)
    emu = Ds102Emulator(sim, clock=clock)
    assert emu.feed(b"*IDN?\r") == [b"SURUGA,DS102,0,VER4.00\r"]
    assert emu.feed(b"AXI1:PULS 500.0000:GO CW\r") == []  # quirk: non-integer PULS moves nothing
    assert not sim[1].moving
    assert emu.feed(b"AXI1:PULS 500:GO CW\r") == []  # set commands are silent
    assert emu.feed(b"AXI1:SB1?\r") == [b"0\r"]  # busy bit not up yet right after GO
    clock.t += 0.1
    assert int(emu.feed(b"AXI1:SB1?\r")[0]) & 0x40
    assert emu.feed(b"MOTIONALL?\r") == [b"1\r"]
    clock.t += 10
    assert emu.feed(b"AXI1:POS?\r") == [b"500\r"]
    assert emu.feed(b"AXI1:SB1?\r") == [b"0\r"]
    # Partial lines wait for their CR; unknown queries answer '?'; POS presets the register only.
    assert emu.feed(b"AXI2:PO") == [] and emu.feed(b"S?\r") == [b"0\r"]
    assert emu.feed(b"AXI1:LIMIT?\r") == [b"?\r"]
    emu.feed(b"AXI1:POS 0\r")
    assert emu.feed(b"AXI1:POS?\r") == [b"0\r"] and sim[1].position_steps == 500
    # Limit switch: jog into the CW end.
    emu.feed(b"AXI2:F0 1000:GO CWJ\r")
    clock.t += 10
    assert int(emu.feed(b"AXI2:SB1?\r")[0]) & 0x02 and emu.feed(b"AXI2:SB2?\r") == [b"1\r"]
    emu.feed(b"STOP 0\r")


def test_shot_wire(clock: Clock):
    sim = axes(clock)
    emu = ShotEmulator(sim)
    assert emu.feed(b"?:V\r\n") == [b"V1.10\r\n"]
    assert emu.feed(b"G:\r\n") == [b"NG\r\n"]  # nothing armed
    assert emu.feed(b"M:1+P300\r\n") == [b"OK\r\n"]
    assert not sim[1].moving  # armed, not run
    assert emu.feed(b"G:\r\n") == [b"OK\r\n"]
    assert emu.feed(b"Q:\r\n") == [b"+        0,+        0,K,K,B\r\n"]
    assert emu.feed(b"!:\r\n") == [b"B\r\n"]
    clock.t += 10
    assert emu.feed(b"Q:\r\n") == [b"+      300,+        0,K,K,R\r\n"]
    assert emu.feed(b"A:W-P100+P200\r\nG:\r\n") == [b"OK\r\n", b"OK\r\n"]
    clock.t += 10
    assert emu.feed(b"Q:\r\n") == [b"-      100,+      200,K,K,R\r\n"]
    assert emu.feed(b"X:1\r\n") == [b"NG\r\n"]
    assert emu.feed(b"Q:\r\n")[0][22:23] == b"X"  # ACK1 flags the last command's error
    emu.feed(b"J:2+\r\nG:\r\n")
    clock.t += 20
    assert emu.feed(b"Q:\r\n")[0].endswith(b",K,M,R\r\n")  # axis 2 on its limit switch
    assert emu.feed(b"L:E\r\n") == [b"OK\r\n"]


def test_corvus_wire(clock: Clock):
    sim = axes(clock, step=1e-8)
    emu = CorvusEmulator(sim, dim=2)
    assert emu.feed(b"0 mode ") == [] and emu.host_mode
    assert emu.feed(b"identify ") == [b"Corvus 1 612 1 380\r\n"]
    assert emu.feed(b"getdim ") == [b"2\r\n"]
    emu.feed(b"100.5 0 rmove ")  # µm, postfix
    assert emu.feed(b"st ") == [b"1\r\n"]
    clock.t += 10
    assert emu.feed(b"st pos ") == [b"0\r\n", b"100.500000 0.000000\r\n"]
    assert emu.feed(b"getlimit ") == [b"-5000.000000 5000.000000\r\n"] * 2
    assert emu.feed(b"ge ") == [b"0\r\n"]
    emu.feed(b"1 move ")  # one value for two dimensions
    assert emu.feed(b"ge ") == [b"1002\r\n"]
    emu.feed(b"frobnicate ")
    assert emu.feed(b"ge ge ") == [b"2000\r\n", b"0\r\n"]
    emu.feed(b"0 6000 move ")
    clock.t += 20
    assert emu.feed(b"ge ") == [b"1004\r\n"]  # stopped at the end of the working range
    emu.feed(b"2000 2 nmove ")
    emu.force_abort()  # Ctrl-C
    assert emu.feed(b"st ") == [b"0\r\n"]


def test_command_log_is_bounded(clock: Clock):
    # The log of received commands is for tests and debugging: a daemon running the emulators
    # for days must not grow with it (it added ~20-200 MB/h to the simulated rig's RSS).
    from sim_backends.emulators.base import RECEIVED_LOG_SIZE

    emu = ShotEmulator(axes(clock))
    for i in range(3 * RECEIVED_LOG_SIZE):
        emu.feed(f"M:1+P{i}\r\n".encode())
    assert len(emu.received) == RECEIVED_LOG_SIZE
    assert emu.received[-1] == f"M:1+P{3 * RECEIVED_LOG_SIZE - 1}"  # the latest are kept
    assert emu.received[0] == f"M:1+P{2 * RECEIVED_LOG_SIZE}"

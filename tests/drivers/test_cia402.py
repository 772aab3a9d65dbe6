"""CiA 402 driver against the emulated drive over python-can's virtual bus (real SDO/NMT frames
through canopen on both sides; motion by SimAxis on the real clock, short moves)."""

from __future__ import annotations

import itertools
import os
import time

import pytest
from hypothesis import given
from hypothesis import strategies as st

from drivers.cia402 import (
    CW_DISABLE_VOLTAGE,
    CW_FAULT_RESET,
    STATE_BITS,
    STATES,
    Cia402,
    DriveIdentity,
    DriveState,
    decode_statusword,
)
from drivers.errors import DeviceTimeoutError, DisconnectedError, LimitError, WrongDeviceError
from drivers.registry import create_stage_controller
from drivers.stage import AxisConfig
from sim_backends.emulators.cia402_drive import Cia402Drive
from sim_backends.motion import AxisDynamics, SimAxis

COUNTS = 1e7  # counts per metre (0.1 um)
DYN = AxisDynamics(max_velocity=0.01, max_acceleration=0.5, step=1e-7, hard_min=-0.002, hard_max=0.002)
_channels = itertools.count()


def channel() -> str:
    return f"cia402-test-{os.getpid()}-{next(_channels)}"


def axis_config(name: str, node: int) -> AxisConfig:
    return AxisConfig(name, node, COUNTS, soft_min=-0.0019, soft_max=0.0019, max_velocity=0.008)


class Rig:
    def __init__(self, nodes=(5,), identity=None, **options):
        self.channel = channel()
        self.axes = {n: SimAxis(f"ax{n}", DYN) for n in nodes}
        self.drives = {
            n: Cia402Drive(self.channel, n, self.axes[n], COUNTS, identity=identity) for n in nodes
        }
        configs = [axis_config(f"ax{n}", n) for n in nodes]
        options.setdefault("poll_interval", 0.002)
        self.ctl = Cia402(self.channel, configs, interface="virtual", **options)

    def close(self):
        self.ctl.close()
        for d in self.drives.values():
            d.close()

    def controlwords(self, node):
        return [v for i, _, v in self.drives[node].writes if i == 0x6040]


@pytest.fixture
def rig():
    r = Rig()
    yield r
    r.close()


def wait_for(predicate, timeout=30.0):  # long: it only matters when the test fails
    deadline = time.monotonic() + timeout
    while not predicate():
        if time.monotonic() > deadline:
            raise AssertionError("condition not met in time")
        time.sleep(0.005)


# ---------------------------------------------------------------------- statusword table
def test_statusword_table_round_trips():
    for state, bits in STATE_BITS.items():
        assert decode_statusword(bits).state is state
        assert decode_statusword(bits | 0xFF00).state is state  # high bits do not change the state


@given(st.integers(0, 0xFFFF))
def test_at_most_one_state_matches_any_statusword(raw):
    assert sum(1 for mask, value in STATES.values() if raw & mask == value) <= 1


def test_statusword_bits():
    sw = decode_statusword(0x0027 | 1 << 10 | 1 << 12 | 1 << 13)
    assert sw.state is DriveState.OPERATION_ENABLED
    assert sw.target_reached and sw.bit12 and sw.bit13 and not sw.fault
    assert decode_statusword(0x0008).fault and decode_statusword(0x000F).fault


# ---------------------------------------------------------------------- configure / identity
def test_configure_identifies_and_starts_the_node(rig):
    rig.ctl.configure()
    assert "CiA 402" in rig.ctl.identity and "serial 1005" in rig.ctl.identity
    assert rig.drives[5].nmt_state == "OPERATIONAL"
    assert rig.drives[5].state is DriveState.SWITCH_ON_DISABLED  # configure does not enable
    assert rig.ctl.state().axes["ax5"].position == 0.0


def test_a_drive_of_another_profile_is_refused():
    r = Rig(identity=DriveIdentity(401, 0x4D2, 0x402, 1, 7))
    with pytest.raises(WrongDeviceError, match="not a CiA 402 drive"):
        r.ctl.configure()
    r.close()


def test_wrong_vendor_and_serial_are_refused():
    r = Rig(vendor_id=0x1234)
    with pytest.raises(WrongDeviceError, match="vendor id is 0x4d2, expected 0x1234"):
        r.ctl.configure()
    r.close()
    r = Rig(serials={"ax5": 99})
    with pytest.raises(WrongDeviceError, match="serial number"):
        r.ctl.configure()
    r.close()


def test_missing_node_times_out_naming_it():
    r = Rig()
    r.drives[5].responding = False
    with pytest.raises(DeviceTimeoutError, match=r"node 5.*no SDO reply reading 0x1000"):
        r.ctl.configure()
    r.close()


# ---------------------------------------------------------------------- enable and move
def test_activate_walks_the_state_machine_in_profile_position_mode(rig):
    rig.ctl.configure()
    rig.ctl.activate()
    drive = rig.drives[5]
    assert drive.state is DriveState.OPERATION_ENABLED and drive.mode == 1
    assert rig.controlwords(5) == [0x0006, 0x0007, 0x000F]
    mode_write = next(k for k, w in enumerate(drive.writes) if w[0] == 0x6060)
    first_cw = next(k for k, w in enumerate(drive.writes) if w[0] == 0x6040)
    assert mode_write < first_cw  # mode before the walk (canopen issue 178)


def test_move_to_uses_the_set_point_handshake_and_arrives(rig):
    rig.ctl.configure()
    rig.ctl.activate()
    drive = rig.drives[5]
    drive.writes.clear()
    rig.ctl.move_to({"ax5": 0.0005})
    state = rig.ctl.wait_until_idle(5.0)
    assert state.axes["ax5"].position == pytest.approx(0.0005)
    assert state.axes["ax5"].position_steps == 5000 and state.fault is None
    assert rig.controlwords(5) == [0x003F, 0x000F]
    assert (0x607A, 0, 5000) in drive.writes
    assert (0x6081, 0, 80000) in drive.writes  # max_velocity 8 mm/s in counts/s


def test_move_by_is_sent_as_absolute_targets_from_the_last_target(rig):
    rig.ctl.configure()
    rig.ctl.activate()
    rig.ctl.move_by({"ax5": 0.0003})
    rig.ctl.move_by({"ax5": -0.0001})
    state = rig.ctl.wait_until_idle(5.0)
    targets = [v for i, _, v in rig.drives[5].writes if i == 0x607A]
    assert targets == [3000, 2000]
    assert state.axes["ax5"].position_steps == 2000


def test_velocity_servo_uses_profile_velocity_mode_and_stop(rig):
    rig.ctl.configure()
    rig.ctl.activate()
    rig.ctl.command_velocity({"ax5": -0.002})
    wait_for(lambda: rig.ctl.state().axes["ax5"].position < -0.0002)
    assert rig.drives[5].mode == 3
    assert (0x60FF, 0, -20000) in rig.drives[5].writes
    assert rig.ctl.state().axes["ax5"].moving
    rig.ctl.stop()
    state = rig.ctl.wait_until_idle(5.0)
    assert (0x60FF, 0, 0) in rig.drives[5].writes
    assert not rig.axes[5].moving and not state.axes["ax5"].moving
    # Back to a point-to-point move: mode 1 again.
    rig.ctl.move_to({"ax5": 0.0})
    assert rig.ctl.wait_until_idle(5.0).axes["ax5"].position_steps == 0
    assert rig.drives[5].mode == 1


def test_stop_in_profile_position_mode_sets_halt(rig):
    rig.ctl.configure()
    rig.ctl.activate()
    rig.ctl.move_to({"ax5": 0.0018})
    wait_for(lambda: rig.axes[5].moving)
    rig.ctl.stop()
    state = rig.ctl.wait_until_idle(5.0)
    assert 0x010F in rig.controlwords(5)
    assert 0 < state.axes["ax5"].position < 0.0018


def test_stop_and_deactivate_after_emergency_stop_do_not_re_enable(rig):
    rig.ctl.configure()
    rig.ctl.activate()
    rig.ctl.emergency_stop()
    wait_for(lambda: rig.drives[5].state is DriveState.QUICK_STOP_ACTIVE)
    sent = len(rig.drives[5].writes)
    rig.ctl.stop()
    rig.ctl.wait_until_idle(5.0)
    assert rig.drives[5].state is DriveState.QUICK_STOP_ACTIVE
    rig.ctl.deactivate()
    # Quick stop has no shutdown transition: disable voltage powers the drive off.
    writes = list(rig.drives[5].writes)
    assert len(writes) < rig.drives[5].writes.maxlen  # not wrapped: [sent:] is what came since
    assert [v for i, _, v in writes[sent:] if i == 0x6040] == [CW_DISABLE_VOLTAGE]
    assert rig.drives[5].state is DriveState.SWITCH_ON_DISABLED


def test_emergency_stop_quick_stops_every_node_and_the_next_move_re_enables():
    r = Rig(nodes=(3, 4))
    try:
        r.ctl.configure()
        r.ctl.activate()
        r.ctl.move_to({"ax3": 0.0015, "ax4": -0.0015})
        wait_for(lambda: r.axes[3].moving and r.axes[4].moving)
        r.ctl.emergency_stop()
        wait_for(lambda: all(d.state is DriveState.QUICK_STOP_ACTIVE for d in r.drives.values()))
        assert not r.axes[3].moving and not r.axes[4].moving  # stopped at once
        stopped = r.axes[3].position
        assert 0 < stopped < 0.0015
        r.ctl.move_to({"ax3": 0.0})
        state = r.ctl.wait_until_idle(5.0)
        assert state.axes["ax3"].position_steps == 0
        cws = r.controlwords(3)
        k = cws.index(0x0002)
        assert cws[k + 1 : k + 5] == [CW_DISABLE_VOLTAGE, 0x0006, 0x0007, 0x000F]
    finally:
        r.close()


# ---------------------------------------------------------------------- faults
def test_following_error_is_latched_and_needs_an_explicit_reset(rig):
    rig.ctl.configure()
    rig.ctl.activate()
    rig.ctl.move_to({"ax5": 0.0015})
    wait_for(lambda: rig.axes[5].moving)
    # The set-point handshake ends with controlword 0x000F (bit 4 back to 0): wait for it, or on a
    # busy machine that write of *this* move lands after `sent` below and reads as the next one's.
    wait_for(lambda: tuple(rig.drives[5].writes[-1][:3]) == (0x6040, 0, 0x000F))
    rig.drives[5].inject_following_error()
    wait_for(lambda: rig.ctl.state().fault is not None)
    fault = rig.ctl.state().fault
    # Latched by the EMCY message or by the next poll, whichever came first: both name it.
    assert "error code 0x8611" in str(fault) and "following error" in str(fault)
    rig.ctl.clear_fault()
    sent = len(rig.drives[5].writes)
    rig.ctl.move_to({"ax5": 0.0})
    queued = time.monotonic()
    # Several polls later the command has been handled (commands go before polls).
    wait_for(lambda: rig.ctl.state().axes["ax5"].timestamp > queued + 0.05)
    writes = list(rig.drives[5].writes)
    assert len(writes) < rig.drives[5].writes.maxlen  # not wrapped: [sent:] is what came since
    assert not [w for w in writes[sent:] if w[0] in (0x607A, 0x6040)]
    assert "FAULT" in str(rig.ctl.state().fault)
    assert rig.drives[5].state is DriveState.FAULT  # never reset behind the operator's back
    rig.ctl.deactivate()
    rig.ctl.clear_fault()
    rig.ctl.activate()
    cws = rig.controlwords(5)
    assert CW_FAULT_RESET in cws
    rig.ctl.move_to({"ax5": 0.0})
    assert rig.ctl.wait_until_idle(5.0).axes["ax5"].position_steps == 0


def test_drive_fault_code_is_reported(rig):
    rig.ctl.configure()
    rig.ctl.activate()
    rig.drives[5].inject_fault(0x2310)
    wait_for(lambda: rig.ctl.state().fault is not None)
    assert "error code 0x2310" in str(rig.ctl.state().fault)
    assert "following" not in str(rig.ctl.state().fault)


def test_emcy_latches_the_fault_before_the_next_poll():
    r = Rig(poll_interval=5.0)  # the worker idles 5 s between polls: only EMCY can be this fast
    try:
        r.ctl.configure()
        r.ctl.activate()
        time.sleep(0.05)  # let the worker finish its post-activate poll and go idle
        r.drives[5].inject_fault(0x7500)
        wait_for(lambda: r.ctl.state().fault is not None, timeout=2.0)
        assert "EMCY error code 0x7500" in str(r.ctl.state().fault)
    finally:
        r.close()


def test_silent_drive_becomes_a_lost_link_and_reconnects(rig):
    rig.ctl.configure()
    rig.ctl.activate()
    rig.drives[5].responding = False
    wait_for(lambda: isinstance(rig.ctl.state().fault, DisconnectedError))
    assert not rig.ctl.state().connected
    rig.drives[5].responding = True
    wait_for(lambda: rig.ctl.state().connected and rig.ctl.state().reconnects == 1)


def test_limit_switch_shows_as_at_limit(rig):
    rig.ctl.configure()
    rig.ctl.activate()
    rig.axes[5].jog(0.01)  # the world pushes it onto its end switch (past the soft limit)
    wait_for(lambda: rig.ctl.state().axes["ax5"].at_limit == "max")
    assert isinstance(rig.ctl.state().fault, LimitError)


# ---------------------------------------------------------------------- homing
def test_home_needs_a_method():
    r = Rig()
    try:
        r.ctl.configure()
        r.ctl.activate()
        r.ctl.home(["ax5"])
        wait_for(lambda: r.ctl.state().fault is not None)
        assert "homing_method" in str(r.ctl.state().fault)
        assert r.drives[5].mode == 1
    finally:
        r.close()


def test_home_on_the_negative_limit_switch():
    r = Rig(homing_method=17)
    try:
        r.ctl.configure()
        r.ctl.activate()
        r.ctl.home(["ax5"])
        wait_for(lambda: r.axes[5].at_limit == "min")

        def homed():
            axis = r.ctl.state().axes["ax5"]
            return axis.at_limit == "min" and not axis.moving and axis.position_steps == 0

        wait_for(homed)
        assert (0x6098, 0, 17) in r.drives[5].writes
        wait_for(lambda: r.drives[5].mode == 1)  # homing ended, back to profile position
        assert r.axes[5].position == pytest.approx(DYN.hard_min)  # zero is at the switch
        assert r.ctl.state().axes["ax5"].at_limit == "min"
        assert isinstance(r.ctl.state().fault, LimitError)  # the switch latches; acknowledge it
        r.ctl.clear_fault()
        r.ctl.move_to({"ax5": 0.001})
        assert r.ctl.wait_until_idle(5.0).axes["ax5"].position == pytest.approx(0.001)
        assert r.axes[5].position == pytest.approx(DYN.hard_min + 0.001)
    finally:
        r.close()


def test_registry_builds_the_driver():
    ctl = create_stage_controller("cia402", "can-x", [axis_config("az", 9)], interface="virtual")
    assert isinstance(ctl, Cia402) and ctl.axes["az"].channel == 9


def test_node_ids_are_checked():
    with pytest.raises(ValueError, match="1..127"):
        Cia402("can0", [AxisConfig("az", 200, COUNTS)])


# ---------------------------------------------------------------------- a lost bus
def test_a_cut_bus_quick_stops_a_velocity_servo_after_the_heartbeat_time():
    """The drive watches the host's heartbeat (0x1016) and quick-stops (0x6007 = 3) when it
    stops: the velocity it was given does not run on."""
    r = Rig(heartbeat_timeout=0.1)
    try:
        r.ctl.configure()
        r.ctl.activate()
        drive, axis = r.drives[5], r.axes[5]
        assert (0x6007, 0, 3) in drive.writes and (0x1016, 1, (127 << 16) | 100) in drive.writes
        time.sleep(0.3)
        assert drive.heartbeat_losses == []  # a healthy bus: the heartbeat keeps coming
        v = 0.001
        r.ctl.command_velocity({"ax5": v})
        wait_for(lambda: axis.position > 0.0002)
        p_cut, t_cut = axis.position, time.monotonic()
        drive.bus_cut = True
        wait_for(lambda: not axis.moving, timeout=1.0)
        assert drive.state is DriveState.QUICK_STOP_ACTIVE
        # Never before the consumer time has passed since the last heartbeat the drive saw (a
        # late producer on a busy machine may have sent it more than a period before the cut);
        # within that time of the cut, plus the 5 ms watch and a loaded machine's slack.
        last_beat, found = drive.heartbeat_losses[0]
        assert last_beat <= t_cut and found - last_beat > 0.1
        assert found - t_cut < 0.1 + 0.15
        assert axis.position - p_cut <= v * (0.1 + 0.15)
        # Plugged back in: the driver reconnects and the next command re-enables the drive.
        wait_for(lambda: r.ctl.state().fault is not None)  # the host noticed too
        drive.bus_cut = False
        ts = time.monotonic()
        wait_for(lambda: r.ctl.state().connected and r.ctl.state().axes["ax5"].timestamp > ts)
        r.ctl.clear_fault()
        r.ctl.command_velocity({"ax5": -v})
        wait_for(lambda: axis.position < p_cut - 0.0001)
        assert drive.state is DriveState.OPERATION_ENABLED
    finally:
        r.close()


def test_without_the_heartbeat_a_cut_bus_lets_the_velocity_run_on():
    r = Rig(heartbeat_timeout=None)
    try:
        r.ctl.configure()
        r.ctl.activate()
        assert not any(w[0] in (0x1016, 0x6007) for w in r.drives[5].writes)
        r.ctl.command_velocity({"ax5": 0.004})
        wait_for(lambda: r.axes[5].position > 0.0002)
        r.drives[5].bus_cut = True
        wait_for(lambda: r.axes[5].at_limit == "max", timeout=2.0)  # ran on to the end switch
    finally:
        r.close()


def test_the_drives_log_of_writes_is_bounded():
    # Kept for tests and debugging: a drive emulated for days must not grow with it.
    from sim_backends.emulators.cia402_drive import WRITES_LOG_SIZE

    drive = Cia402Drive(channel(), 5, SimAxis("ax5", DYN), COUNTS)
    try:
        for i in range(3 * WRITES_LOG_SIZE):  # what the SDO server hands the write callback
            drive._on_write(0x607A, 0, None, i.to_bytes(4, "little", signed=True))
        assert len(drive.writes) == WRITES_LOG_SIZE
        assert drive.writes[-1] == (0x607A, 0, 3 * WRITES_LOG_SIZE - 1)  # the latest are kept
    finally:
        drive.close()

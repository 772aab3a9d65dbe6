"""Contract suite of ``drivers.stage.StageController``, run against every serial driver over
its wire-level emulator (python-microscope style: the mixin holds the tests, each concrete
class names a driver and a transport)."""

from __future__ import annotations

import itertools
import os
import time
from collections.abc import Callable
from dataclasses import dataclass

import pytest

from drivers.errors import (
    DeviceError,
    DeviceTimeoutError,
    DisconnectedError,
    LimitError,
    NotConfiguredError,
    ProtocolError,
    WrongDeviceError,
)
from drivers.registry import create_stage_controller
from drivers.stage import AxisConfig, Lifecycle, StageController
from sim_backends.emulators import register_url, unregister_url
from sim_backends.emulators.cia402_drive import Cia402Drive
from sim_backends.emulators.corvus import CorvusEmulator
from sim_backends.emulators.shot import ShotEmulator
from sim_backends.motion import AxisDynamics, SimAxis
from tests.drivers.emulated_stage import DYNAMICS, EmulatedStage, axis_configs, make_stage, wait_for
from tests.drivers.lifecycle_contract import LifecycleContract

MM = 1e-3


class MotionContract:
    """What every stage driver must do, whatever its bus: identity, motion, busy, e-stop, servo,
    staleness. A concrete class provides :meth:`make_rig` (a driver on its emulator with axes
    ``a`` on channel 1 and ``b`` on channel 2, direction -1, soft limits +-4 mm, travel +-5 mm)
    and :meth:`silence` (the device stops answering)."""

    identity_prefix: str

    def make_rig(self, **kw):  # noqa: ANN201 - an EmulatedStage or the same shape
        raise NotImplementedError

    def silence(self, rig, on: bool) -> None:  # noqa: ANN001
        raise NotImplementedError

    @pytest.fixture
    def rig(self):
        rig = self.make_rig()
        yield rig
        rig.close()

    def lifecycle_device(self) -> tuple[StageController, Callable[[], None]]:
        rig = self.make_rig()
        return rig.controller, rig.close

    @pytest.fixture
    def active(self, rig: EmulatedStage) -> EmulatedStage:
        rig.controller.configure()
        rig.controller.activate()
        return rig

    def world(self, rig: EmulatedStage, axis: str) -> float:
        """Position of the simulated axis in the rig frame (SI)."""
        cfg = rig.controller.axes[axis]
        return rig.sim[cfg.channel].position * cfg.direction

    def test_identity_and_initial_state(self, rig: EmulatedStage):
        rig.sim[1].move_to(1 * MM)
        assert wait_for(lambda: not rig.sim[1].moving)
        before = time.monotonic()
        rig.controller.configure()
        st = rig.controller.state()
        assert st.identity.startswith(self.identity_prefix)
        assert set(st.axes) == {"a", "b"}
        assert st.axes["a"].position == pytest.approx(1 * MM)
        assert st.axes["a"].timestamp >= before
        assert st.connected and st.fault is None

    def test_move_to_and_move_by(self, active: EmulatedStage):
        ctl = active.controller
        ctl.move_to({"a": 1.5 * MM, "b": -0.5 * MM})
        st = ctl.wait_until_idle(5.0)
        assert st.axes["a"].position == pytest.approx(1.5 * MM, abs=1e-8)
        assert st.axes["b"].position == pytest.approx(-0.5 * MM, abs=1e-8)
        assert self.world(active, "a") == pytest.approx(1.5 * MM, abs=1e-8)
        assert self.world(active, "b") == pytest.approx(-0.5 * MM, abs=1e-8)
        ctl.move_by({"b": 0.25 * MM})
        st = ctl.wait_until_idle(5.0)
        assert self.world(active, "b") == pytest.approx(-0.25 * MM, abs=1e-8)
        assert st.axes["a"].position == pytest.approx(1.5 * MM, abs=1e-8)
        assert st.fault is None

    def test_busy_until_the_axis_really_stopped(self, active: EmulatedStage):
        ctl = active.controller
        ctl.move_to({"a": 2 * MM})
        assert wait_for(lambda: ctl.state().axes["a"].moving, 1.0)
        ctl.wait_until_idle(5.0)
        # wait_until_idle must not be fooled by a busy flag that rises late (DS102).
        assert not active.sim[1].moving
        assert self.world(active, "a") == pytest.approx(2 * MM, abs=1e-8)

    def test_emergency_stop(self, active: EmulatedStage):
        ctl = active.controller
        ctl.move_to({"a": 3.5 * MM})
        assert wait_for(lambda: self.world(active, "a") > 0.3 * MM)
        ctl.emergency_stop()
        assert wait_for(lambda: not active.sim[1].moving, 1.0)
        stopped = self.world(active, "a")
        assert stopped < 3.0 * MM
        st = ctl.wait_until_idle(3.0)
        assert st.axes["a"].position == pytest.approx(stopped, abs=2e-8)

    def test_servo_velocity_moves_with_sign_and_direction(self, active: EmulatedStage):
        ctl = active.controller
        ctl.command_velocity({"a": 2 * MM, "b": 2 * MM})
        assert wait_for(lambda: self.world(active, "a") > 0.3 * MM and self.world(active, "b") > 0.3 * MM)
        ctl.command_velocity({"a": 0.0, "b": 0.0})
        ctl.wait_until_idle(3.0)
        a, b = self.world(active, "a"), self.world(active, "b")
        time.sleep(0.1)
        assert self.world(active, "a") == a and self.world(active, "b") == b  # really stopped
        assert ctl.state().axes["b"].position == pytest.approx(b, abs=2e-8)
        assert ctl.state().fault is None

    def test_timestamps_show_staleness(self, active: EmulatedStage):
        ctl = active.controller
        self.silence(active, True)
        assert wait_for(lambda: ctl.state().fault is not None)
        ts = max(s.timestamp for s in ctl.state().axes.values())
        time.sleep(0.3)
        assert max(s.timestamp for s in ctl.state().axes.values()) == ts
        assert time.monotonic() - ts >= 0.3
        self.silence(active, False)
        assert wait_for(lambda: min(s.timestamp for s in ctl.state().axes.values()) > ts, 5.0)


class LogicContract(MotionContract, LifecycleContract):
    """Driver logic above the bus: soft and hard limits, stop, homing, stuck axes, deactivate,
    and the lifecycle every device passes (cameras too). Adds the hooks :meth:`sent_count` and
    :meth:`motion_sent_since` (motion commands the device received)."""

    home_world = 0.0  # where home() leaves the axis (rig frame)

    def wait_homed(self, rig, axis: str) -> None:  # noqa: ANN001
        rig.controller.wait_until_idle(5.0)

    def sent_count(self, rig) -> int:  # noqa: ANN001
        raise NotImplementedError

    def motion_sent_since(self, rig, n: int) -> list:  # noqa: ANN001
        raise NotImplementedError

    def test_soft_limits_refuse_without_moving(self, active: EmulatedStage):
        ctl = active.controller
        n = self.sent_count(active)
        with pytest.raises(LimitError, match="soft limits"):
            ctl.move_to({"a": 4.5 * MM})
        with pytest.raises(LimitError):
            ctl.move_by({"b": -4.1 * MM})
        time.sleep(0.05)
        assert self.motion_sent_since(active, n) == []
        assert not active.sim[1].moving and not active.sim[2].moving

    def test_limit_switch_hit_is_a_fault(self):
        rig = self.make_rig(soft=8 * MM)  # soft limits beyond the switches
        try:
            ctl = rig.controller
            ctl.configure()
            ctl.activate()
            ctl.move_to({"a": 6 * MM, "b": 6 * MM})
            assert wait_for(lambda: isinstance(ctl.state().fault, LimitError), 5.0)
            assert "limit" in str(ctl.state().fault)
            assert wait_for(lambda: ctl.state().axes["b"].at_limit == "max", 3.0)  # direction -1 maps
            assert wait_for(lambda: ctl.state().axes["a"].at_limit == "max", 3.0)
            assert self.world(rig, "a") == pytest.approx(5 * MM)
        finally:
            rig.close()

    def test_stop_decelerates_and_forgets_queue(self, active: EmulatedStage):
        ctl = active.controller
        ctl.move_to({"a": 3.5 * MM})
        assert wait_for(lambda: self.world(active, "a") > 0.3 * MM)
        ctl.stop()
        ctl.wait_until_idle(3.0)
        assert self.world(active, "a") < 3.4 * MM
        assert ctl.state().fault is None

    def test_home_only_when_asked(self, active: EmulatedStage):
        ctl = active.controller
        ctl.move_to({"a": 1 * MM})
        ctl.wait_until_idle(5.0)
        time.sleep(0.05)
        assert self.world(active, "a") == pytest.approx(1 * MM)  # nothing homes by itself
        ctl.home(["a"])
        self.wait_homed(active, "a")
        assert self.world(active, "a") == pytest.approx(self.home_world, abs=1e-8)

    def test_stuck_axis_is_reported(self, active: EmulatedStage):
        active.sim[1].stuck = True
        active.controller.move_to({"a": 1 * MM})
        with pytest.raises(DeviceError, match="stuck"):
            active.controller.wait_until_idle(3.0)
        assert "stuck" in str(active.controller.state().fault)

    def test_deactivate_stops_and_forbids_motion(self, active: EmulatedStage):
        ctl = active.controller
        ctl.command_velocity({"a": 2 * MM})
        assert wait_for(lambda: active.sim[1].moving)
        ctl.deactivate()
        assert wait_for(lambda: not active.sim[1].moving, 2.0)
        with pytest.raises(NotConfiguredError):
            ctl.move_to({"a": 0.0})
        assert ctl.state().fault is None
        ctl.activate()  # and back
        ctl.move_to({"a": 0.0})
        ctl.wait_until_idle(5.0)
        assert self.world(active, "a") == pytest.approx(0.0, abs=1e-8)


class TransportContract(MotionContract):
    """What must hold for a serial driver over every transport (URL and pty): besides the
    motion contract, identity checks, slow/garbled/missing replies and reconnect."""

    driver: str
    transport: str = "url"
    other_emulator: str
    reject_blocks_motion: bool = True
    options: dict = {}

    def make_rig(self, **kw) -> EmulatedStage:
        return make_stage(self.driver, self.transport, **{**self.options, **kw})

    def silence(self, rig: EmulatedStage, on: bool) -> None:
        rig.emulator.faults.no_reply = on

    def sent_count(self, rig: EmulatedStage) -> int:
        return len(rig.emulator.received)

    def motion_sent_since(self, rig: EmulatedStage, n: int) -> list:
        received = list(rig.emulator.received)
        assert len(received) < rig.emulator.received.maxlen  # not wrapped: [n:] is what came since
        return [c for c in received[n:] if any(w in c for w in ("GO", "A:", "M:", "move"))]

    def test_wrong_identity_refused(self, rig: EmulatedStage):
        rig.emulator.faults.identity = "ACME,XY-9,0,VER1"
        with pytest.raises(WrongDeviceError, match="ACME"):
            rig.controller.configure()
        assert rig.controller.lifecycle is Lifecycle.UNCONFIGURED

    def test_other_controller_on_port_refused(self):
        rig = make_stage(self.driver, self.transport, emulator_driver=self.other_emulator)
        try:
            with pytest.raises((WrongDeviceError, DeviceTimeoutError)):
                rig.controller.configure()
            assert not rig.sim[1].moving and rig.sim[1].position == 0.0
        finally:
            rig.close()

    def test_moves_arrive_with_slow_replies(self, active: EmulatedStage):
        # Status and position come from separate round trips on some controllers: an "idle"
        # status must never be paired with a position read before the axis arrived.
        active.emulator.faults.latency = 0.04
        for target in (1.2 * MM, -0.4 * MM):
            active.controller.move_to({"a": target})
            st = active.controller.wait_until_idle(10.0)
            assert st.fault is None
            assert st.axes["a"].position == pytest.approx(target, abs=1e-8)

    @pytest.mark.parametrize(
        ("knob", "kind", "words"),
        [
            ("garble", ProtocolError, "reply to"),
            ("truncate", ProtocolError, "truncated"),
            ("no_reply", (DeviceTimeoutError, DisconnectedError), "no reply"),
        ],
    )
    def test_reply_faults_latch_and_recover(self, active: EmulatedStage, knob, kind, words):
        ctl = active.controller
        setattr(active.emulator.faults, knob, True)
        assert wait_for(lambda: ctl.state().fault is not None, 3.0)
        fault = ctl.state().fault
        assert isinstance(fault, kind)
        assert words in str(fault) and self.driver in str(fault)
        setattr(active.emulator.faults, knob, False)
        assert wait_for(lambda: ctl.state().connected, 5.0)
        ctl.clear_fault()
        ts = ctl.state().axes["a"].timestamp
        assert wait_for(lambda: ctl.state().axes["a"].timestamp > ts, 3.0)
        ctl.move_to({"a": 0.2 * MM})
        ctl.wait_until_idle(5.0)
        assert self.world(active, "a") == pytest.approx(0.2 * MM, abs=1e-8)

    def test_disconnect_reconnects_and_reports(self, active: EmulatedStage):
        ctl = active.controller
        active.emulator.faults.disconnected = True
        assert wait_for(lambda: not ctl.state().connected, 3.0)
        assert isinstance(ctl.state().fault, DisconnectedError)
        ctl.move_to({"a": 0.5 * MM})  # still accepted: queued, never raised into the caller
        time.sleep(0.2)
        assert not ctl.state().connected
        active.emulator.faults.disconnected = False
        assert wait_for(lambda: ctl.state().connected, 5.0)
        st = ctl.state()
        assert st.reconnects >= 1 and isinstance(st.fault, DisconnectedError)
        ctl.clear_fault()
        ctl.move_to({"a": 0.3 * MM})
        ctl.wait_until_idle(5.0)
        assert self.world(active, "a") == pytest.approx(0.3 * MM, abs=1e-8)


class StageContract(TransportContract, LogicContract):
    """The whole suite of a serial driver: adds the driver logic that does not depend on the
    transport."""

    def test_commands_do_not_block_while_a_slow_reply_is_pending(self):
        # Replies 1 s late (the driver's timeout raised to 2 s so that is no fault): a call that
        # waited for the pending round trip would take ~1 s, one that does not takes
        # microseconds. Half a second between the two leaves room for a busy machine.
        rig = self.make_rig(timeout=2.0)
        try:
            ctl = rig.controller
            ctl.configure()
            ctl.activate()
            rig.emulator.faults.latency = 1.0
            time.sleep(0.05)  # the worker is now waiting on a slow poll
            worst = 0.0
            for i in range(20):
                t0 = time.monotonic()
                ctl.command_velocity({"a": 0.1 * MM * (i % 3)})
                ctl.state()
                worst = max(worst, time.monotonic() - t0)
            ctl.command_velocity({"a": 0.0})
            t0 = time.monotonic()
            ctl.move_to({"b": 0.1 * MM})
            worst = max(worst, time.monotonic() - t0)
            assert worst < 0.5, worst  # under half of one slow round trip (1 s)
            rig.emulator.faults.latency = 0.0
            ctl.wait_until_idle(10.0)
            assert self.world(rig, "b") == pytest.approx(0.1 * MM, abs=1e-8)
        finally:
            rig.close()

    def test_refusal_is_noticed_while_idle(self, active: EmulatedStage):
        """Nothing commanded: the polls (or the idle probe) still show that it refuses."""
        ctl = active.controller
        ctl.wait_until_idle(3.0)
        time.sleep(0.3)
        assert ctl.state().fault is None  # the probe itself raises nothing on a healthy unit
        active.emulator.faults.reject = True
        assert wait_for(lambda: isinstance(ctl.state().fault, ProtocolError), 3.0)
        assert self.driver in str(ctl.state().fault)
        assert not any(a.moving for a in active.sim.values())
        active.emulator.faults.reject = False
        ctl.clear_fault()
        time.sleep(0.6)
        assert ctl.state().fault is None

    def test_rejected_command_is_a_protocol_fault(self, active: EmulatedStage):
        ctl = active.controller
        active.emulator.faults.reject = True
        ctl.move_to({"a": 0.5 * MM})
        assert wait_for(lambda: isinstance(ctl.state().fault, ProtocolError), 3.0)
        if self.reject_blocks_motion:  # a DS102 never acknowledges set commands: only queries fail
            assert not active.sim[1].moving and active.sim[1].position == 0.0


class TestSurugaDs102(StageContract):
    driver = "suruga-ds102"
    identity_prefix = "SURUGA,DS1"
    reject_blocks_motion = False
    other_emulator = "sigma-shot"


class TestSurugaDs102JogServo(StageContract):
    driver = "suruga-ds102"
    identity_prefix = "SURUGA,DS1"
    reject_blocks_motion = False
    other_emulator = "sigma-shot"
    options = {"servo": "jog"}


class TestSigmaShot(StageContract):
    driver = "sigma-shot"
    identity_prefix = "SIGMA SHOT V"
    other_emulator = "suruga-ds102"


class TestSigmaShotJogServo(StageContract):
    driver = "sigma-shot"
    identity_prefix = "SIGMA SHOT V"
    other_emulator = "suruga-ds102"
    options = {"servo": "jog"}


class TestMicosCorvus(StageContract):
    driver = "micos-corvus"
    identity_prefix = "Corvus"
    other_emulator = "suruga-ds102"


class TestSurugaDs102OverPty(TransportContract):
    driver = "suruga-ds102"
    transport = "pty"
    identity_prefix = "SURUGA,DS1"
    reject_blocks_motion = False
    other_emulator = "micos-corvus"


class TestSigmaShotOverPty(TransportContract):
    driver = "sigma-shot"
    transport = "pty"
    identity_prefix = "SIGMA SHOT V"
    other_emulator = "micos-corvus"


class TestMicosCorvusOverPty(TransportContract):
    driver = "micos-corvus"
    transport = "pty"
    identity_prefix = "Corvus"
    other_emulator = "sigma-shot"


CIA402_COUNTS = 1e7  # counts per metre (0.1 um)
_buses = itertools.count()


@dataclass
class Cia402Stage:
    """The CiA 402 driver on two emulated drives (nodes 1 and 2) on python-canopen's virtual bus:
    the same shape as :class:`EmulatedStage` (``controller``, ``sim`` by channel, ``close``)."""

    controller: StageController
    sim: dict[int, SimAxis]
    drives: dict[int, Cia402Drive]

    def close(self) -> None:
        self.controller.close()
        for drive in self.drives.values():
            drive.close()


def make_cia402(soft: float = 4 * MM, **options: object) -> Cia402Stage:
    bus = f"contract-cia402-{os.getpid()}-{next(_buses)}"
    dyn = AxisDynamics(max_velocity=5e-3, max_acceleration=0.1, step=1e-7, hard_min=-5 * MM, hard_max=5 * MM)
    sim = {n: SimAxis(f"cia402-{n}", dyn) for n in (1, 2)}
    drives = {n: Cia402Drive(bus, n, sim[n], CIA402_COUNTS) for n in (1, 2)}
    axes = [
        AxisConfig("a", 1, CIA402_COUNTS, 1, -soft, soft, 4e-3),
        AxisConfig("b", 2, CIA402_COUNTS, -1, -soft, soft, 4e-3),
    ]
    options.setdefault("poll_interval", 0.002)
    controller = create_stage_controller("cia402", bus, axes, interface="virtual", **options)
    return Cia402Stage(controller, sim, drives)


class TestCia402(LogicContract):
    """The CiA 402 drive (CANopen, not a line protocol): the bus-independent contract; its bus
    faults (lost heartbeat, EMCY, SDO aborts) are tests/drivers/test_cia402.py's."""

    identity_prefix = "a: "

    home_world = -5 * MM  # homing method 17: zero is the negative limit switch

    def make_rig(self, **kw) -> Cia402Stage:
        return make_cia402(homing_method=17, **kw)

    def wait_homed(self, rig: Cia402Stage, axis: str) -> None:
        """Homed: at rest at the switch with the count zeroed (the switch latches a LimitError
        there, which the operator acknowledges: test_cia402's homing test)."""

        def homed() -> bool:
            state = rig.controller.state().axes[axis]
            return state.at_limit == "min" and not state.moving and state.position_steps == 0

        assert wait_for(homed, 10.0)

    def silence(self, rig: Cia402Stage, on: bool) -> None:
        for drive in rig.drives.values():
            drive.responding = not on

    def sent_count(self, rig: Cia402Stage) -> int:
        return sum(len(d.writes) for d in rig.drives.values())

    def motion_sent_since(self, rig: Cia402Stage, n: int) -> list:
        writes = [w for d in rig.drives.values() for w in d.writes]
        assert len(writes) < sum(d.writes.maxlen for d in rig.drives.values())
        return [w for w in writes[n:] if w[0] in (0x607A, 0x60FF)]  # target position / velocity


def test_ds102_busy_bit_race_is_real():
    """Without the busy grace, a DS102 poller accepts 'stopped' before the busy bit rose."""
    rig = make_stage("suruga-ds102")
    rig.controller.busy_grace = 0.0
    try:
        rig.controller.configure()
        rig.controller.activate()
        rig.controller.move_to({"a": 2 * MM})
        try:
            rig.controller.wait_until_idle(5.0)
        except DeviceError:
            pass  # or it even calls the axis stuck, having seen it idle at the start
        assert rig.sim[1].moving  # the naive wait ended while the stage was still running
    finally:
        rig.close()


def test_shot_never_drives_channels_it_does_not_manage():
    """A 4-axis SHOT with two configured axes: a two-axis move_to must leave 3 and 4 alone."""
    dyn = DYNAMICS["sigma-shot"]
    sim = {ch: SimAxis(f"shot-{ch}", dyn, position=0.001 * ch) for ch in (1, 2, 3, 4)}
    url = register_url("shot-four-axes", ShotEmulator(sim, axis_count=4))
    ctl = create_stage_controller("sigma-shot", url, axis_configs("sigma-shot"), axis_count=4, timeout=0.3)
    try:
        ctl.configure()
        ctl.activate()
        ctl.move_to({"a": 0.5 * MM, "b": -0.5 * MM})
        ctl.wait_until_idle(5.0)
        assert sim[1].position == pytest.approx(0.5 * MM) and sim[2].position == pytest.approx(0.5 * MM)
        assert sim[3].position == pytest.approx(3 * MM) and sim[4].position == pytest.approx(4 * MM)
    finally:
        ctl.close()
        unregister_url("shot-four-axes")


def test_corvus_never_drives_channels_it_does_not_manage():
    """A 3-axis Corvus driven for axis 1 only: an absolute move leaves 2 and 3 alone."""
    dyn = DYNAMICS["micos-corvus"]
    sim = {ch: SimAxis(f"corvus-{ch}", dyn, position=0.001 * ch) for ch in (1, 2, 3)}
    url = register_url("corvus-one-axis", CorvusEmulator(sim))
    ctl = create_stage_controller("micos-corvus", url, axis_configs("micos-corvus")[:1], timeout=0.3)
    try:
        ctl.configure()
        ctl.activate()
        ctl.move_to({"a": -0.5 * MM})
        ctl.wait_until_idle(5.0)
        assert sim[1].position == pytest.approx(-0.5 * MM)
        assert sim[2].position == pytest.approx(2 * MM) and sim[3].position == pytest.approx(3 * MM)
    finally:
        ctl.close()
        unregister_url("corvus-one-axis")

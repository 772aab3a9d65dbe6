"""The StageController template methods and worker, against a recording in-memory driver."""

from __future__ import annotations

import math
import threading
import time

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from drivers.errors import DeviceError, DeviceTimeoutError, DisconnectedError, LimitError, NotConfiguredError
from drivers.stage import AxisConfig, AxisReading, Lifecycle, StageController
from tests.depth import examples


class Recorder(StageController):
    """Positions jump to their targets; every hook call is recorded; faults are knobs."""

    driver_name = "recorder"

    def __init__(self, port, axes, **kw):
        super().__init__(port, axes, **kw)
        self.calls: list[tuple] = []
        self.pos = dict.fromkeys(self.axes, 0)
        self.gate = threading.Event()
        self.gate.set()
        self.fail_poll: DeviceError | None = None
        self.fail_polls_left = 1  # how many consecutive polls fail_poll fails
        self.fail_open: DeviceError | None = None
        self.opens = 0

    def _do_open(self):
        self.opens += 1
        if self.fail_open:
            raise self.fail_open

    def _do_close(self):
        self.calls.append(("close",))

    def _do_identify(self):
        return "RECORDER,1"

    def _do_poll(self, axis):
        self.gate.wait(5)
        if self.fail_poll:
            err = self.fail_poll
            self.fail_polls_left -= 1
            if self.fail_polls_left <= 0:
                self.fail_poll, self.fail_polls_left = None, 1
            raise err
        return AxisReading(self.pos[axis], False, None)

    def _do_move_to(self, targets):
        self.calls.append(("move_to", dict(targets)))
        self.pos.update(targets)

    def _do_move_by(self, deltas):
        self.calls.append(("move_by", dict(deltas)))
        for k, d in deltas.items():
            self.pos[k] += d

    def _do_velocity(self, velocities, changed, elapsed):
        if changed:
            self.calls.append(("velocity", dict(velocities)))

    def _do_stop(self, axes):
        self.calls.append(("stop", tuple(axes)))

    def _do_emergency_stop(self):
        self.calls.append(("estop",))

    def _do_home(self, axes):
        self.calls.append(("home", tuple(axes)))


AXES = [
    AxisConfig("x", 1, 1e6, 1, -0.01, 0.01, 0.005),
    AxisConfig("y", 2, 1e6, -1, -0.01, 0.01, 0.005),
]


@pytest.fixture
def ctl():
    c = Recorder("mem://0", AXES, poll_interval=0.002)
    c.configure()
    c.activate()
    yield c
    c.close()


def test_axis_config_rejects_bad_values():
    with pytest.raises(ValueError, match="steps_per_unit"):
        AxisConfig("x", 1, 0.0)
    with pytest.raises(ValueError, match="direction"):
        AxisConfig("x", 1, 1.0, direction=2)
    with pytest.raises(ValueError, match="soft_min < soft_max"):
        AxisConfig("x", 1, 1.0, soft_min=1.0, soft_max=0.0)
    with pytest.raises(ValueError, match="channel"):
        AxisConfig("x", 0, 1.0)


def test_commands_need_active_state():
    c = Recorder("mem://0", AXES)
    with pytest.raises(NotConfiguredError):
        c.state()
    c.configure()
    try:
        assert c.lifecycle is Lifecycle.INACTIVE
        with pytest.raises(NotConfiguredError, match="needs state active"):
            c.move_to({"x": 0.001})
        assert c.state().identity == "RECORDER,1"
    finally:
        c.close()
    assert c.lifecycle is Lifecycle.FINALIZED


def test_move_converts_units_and_direction(ctl):
    ctl.move_to({"x": 0.001, "y": 0.002})
    st = ctl.wait_until_idle(2.0)
    assert ("move_to", {"x": 1000, "y": -2000}) in ctl.calls
    assert st.axes["y"].position == pytest.approx(0.002)
    assert st.axes["y"].position_steps == -2000
    ctl.move_by({"y": -0.0005})
    st = ctl.wait_until_idle(2.0)
    assert ctl.calls[-1] == ("move_by", {"y": 500}) or ("move_by", {"y": 500}) in ctl.calls
    assert st.axes["y"].position == pytest.approx(0.0015)


def test_soft_limits_refuse_before_sending(ctl):
    with pytest.raises(LimitError, match="outside soft limits"):
        ctl.move_to({"x": 0.02})
    ctl.move_to({"x": 0.009})
    ctl.wait_until_idle(2.0)
    with pytest.raises(LimitError, match="relative move ends at"):
        ctl.move_by({"x": 0.002})
    with pytest.raises(LimitError, match="max_velocity"):
        ctl.command_velocity({"x": 0.01})
    with pytest.raises(LimitError):
        ctl.move_to({"x": math.nan})
    assert not any(c[0] == "move_to" and c[1].get("x") == 20000 for c in ctl.calls)


def test_velocity_latest_wins_while_worker_busy(ctl):
    ctl.gate.clear()  # the worker blocks inside a poll: a slow reply is pending
    time.sleep(0.02)
    t0 = time.monotonic()
    for v in (0.001, 0.002, 0.003):
        ctl.command_velocity({"x": v})
    ctl.command_velocity({"y": 0.001})
    assert time.monotonic() - t0 < 0.5  # non-blocking even though the worker is stuck
    ctl.gate.set()
    deadline = time.monotonic() + 2
    while not any(c[0] == "velocity" for c in ctl.calls) and time.monotonic() < deadline:
        time.sleep(0.005)
    vel = [c for c in ctl.calls if c[0] == "velocity"]
    assert vel[0][1] == {"x": pytest.approx(3000.0), "y": pytest.approx(-1000.0)}


def test_emergency_stop_jumps_queue(ctl):
    ctl.gate.clear()
    time.sleep(0.02)
    ctl.move_to({"x": 0.001})
    ctl.move_to({"x": 0.002})
    ctl.emergency_stop()
    ctl.gate.set()
    deadline = time.monotonic() + 2
    while ("estop",) not in ctl.calls and time.monotonic() < deadline:
        time.sleep(0.005)
    assert ("estop",) in ctl.calls
    assert not any(c[0] == "move_to" for c in ctl.calls)


def test_worker_error_becomes_fault_not_exception(ctl):
    ctl.fail_poll = DeviceError("recorder mem://0", "garbled reply b'\\xff'")
    deadline = time.monotonic() + 2
    while ctl.state().fault is None and time.monotonic() < deadline:
        time.sleep(0.005)
    assert "garbled" in str(ctl.state().fault)
    ts = ctl.state().axes["x"].timestamp
    time.sleep(0.05)
    assert ctl.state().axes["x"].timestamp > ts  # polling went on
    ctl.clear_fault()
    assert ctl.state().fault is None


def test_disconnect_reconnects_and_reports(ctl):
    ctl.fail_open = DisconnectedError("recorder mem://0", "port vanished")
    ctl.fail_poll = DisconnectedError("recorder mem://0", "read failed: device unplugged")
    deadline = time.monotonic() + 2
    while ctl.state().connected and time.monotonic() < deadline:
        time.sleep(0.005)
    st = ctl.state()
    assert not st.connected and isinstance(st.fault, DisconnectedError)
    deadline = time.monotonic() + 3
    while ctl.opens <= 2 and time.monotonic() < deadline:
        time.sleep(0.01)
    assert ctl.opens > 2  # retried while the port is away
    ctl.fail_open = None
    deadline = time.monotonic() + 5
    while not ctl.state().connected and time.monotonic() < deadline:
        time.sleep(0.01)
    st = ctl.state()
    assert st.connected and st.reconnects == 1
    assert "unplugged" in str(st.fault)  # latched until acknowledged


def test_repeated_timeouts_reopen_link(ctl):
    ctl.fail_poll = DeviceTimeoutError("recorder mem://0", "no reply to 'POS?' within 0.2 s")
    time.sleep(0.05)
    assert ctl.state().connected  # one timeout is a fault, not a lost link
    assert isinstance(ctl.state().fault, DeviceTimeoutError)
    opens = ctl.opens
    # Consecutive timeouts (no good poll in between, whatever the machine's load) lose the link.
    ctl.fail_polls_left = ctl.timeouts_before_reconnect
    ctl.fail_poll = DeviceTimeoutError("recorder mem://0", "no reply")
    deadline = time.monotonic() + 3
    while ctl.opens == opens and time.monotonic() < deadline:
        time.sleep(0.01)
    assert ctl.opens > opens


def test_wait_until_idle_times_out_while_moving():
    c = Recorder("mem://0", AXES, poll_interval=0.002)

    def poll(axis):
        return AxisReading(0, True, None)

    c._do_poll = poll
    c.configure()
    try:
        c.activate()
        with pytest.raises(DeviceTimeoutError, match="still moving"):
            c.wait_until_idle(0.1)
    finally:
        c.close()


@settings(deadline=None)
@given(
    st.floats(-1.0, 1.0, allow_nan=False),
    st.floats(1.0, 1e9),
    st.sampled_from([1, -1]),
)
def test_axis_config_step_round_trip(value: float, spu: float, direction: int):
    cfg = AxisConfig("x", 1, spu, direction)
    steps = cfg.to_steps(value)
    assert abs(cfg.from_steps(steps) - value) <= 0.5 / spu + 1e-12 * abs(value)
    assert (steps == 0) or (steps > 0) == (value * direction > 0)


_ops = st.lists(
    st.one_of(
        st.tuples(st.just("to"), st.sampled_from(["x", "y"]), st.floats(-0.02, 0.02)),
        st.tuples(st.just("by"), st.sampled_from(["x", "y"]), st.floats(-0.02, 0.02)),
    ),
    max_size=8,
)


@settings(deadline=None, max_examples=examples(60))
@given(_ops)
def test_no_command_sequence_leaves_the_soft_limits(ops):
    c = Recorder("mem://0", AXES, poll_interval=0.001)
    c.configure()
    try:
        c.activate()
        for kind, axis, value in ops:
            try:
                (c.move_to if kind == "to" else c.move_by)({axis: value})
            except LimitError:
                continue
        c.wait_until_idle(5.0)
        for name, cfg in c.axes.items():
            assert cfg.soft_min <= c.state().axes[name].position <= cfg.soft_max
            assert c.state().axes[name].position_steps == c.pos[name]
    finally:
        c.close()


@pytest.mark.parametrize("priority", [None, 7])
def test_io_worker_runs_at_the_priority_it_reports(priority):
    """The I/O worker asks for SCHED_FIFO when told to and says what it got; the report
    matches the thread's real policy (asked for or refused without CAP_SYS_NICE)."""
    import os

    c = Recorder("mem://0", AXES, poll_interval=0.002)
    assert c.io_scheduling == "not started"
    c.io_priority = priority
    c.configure()
    try:
        c.activate()  # runs on the worker: its priority is set by now
        policy = os.sched_getscheduler(c._worker.native_id)
        param = os.sched_getparam(c._worker.native_id)
    finally:
        c.close()
    if priority is None:
        assert c.io_scheduling == "normal priority (not requested)"
        assert policy == os.SCHED_OTHER
    elif c.io_scheduling == f"SCHED_FIFO {priority}":
        assert policy == os.SCHED_FIFO and param.sched_priority == priority
    else:
        assert c.io_scheduling.startswith(f"normal priority (SCHED_FIFO {priority} not permitted")
        assert policy == os.SCHED_OTHER


def test_a_worker_without_link_waits_between_reconnection_attempts():
    """A lost link with commands queued (the loop's stop and velocity commands keep coming)
    must not make the worker spin: a real-time worker that spins starves its core. Attempts
    come at the back-off (0.1 s doubling to 2 s), so 0.5 s sees a handful, not thousands."""
    c = Recorder("mem://0", AXES, poll_interval=0.002, reconnect_interval=0.1)
    c.configure()
    c.activate()
    try:
        c.fail_open = DisconnectedError(c.device, "unplugged")
        c.fail_poll = DisconnectedError(c.device, "unplugged")
        deadline = time.monotonic() + 2
        while c.state().connected and time.monotonic() < deadline:
            time.sleep(0.005)
        assert not c.state().connected
        opens = c.opens
        turns = []
        real_step = c._step
        c._step = lambda: turns.append(1) or real_step()
        end = time.monotonic() + 0.5
        while time.monotonic() < end:
            c.stop()  # keeps the queue non-empty, as the loop's holds do
            time.sleep(0.01)
        assert 1 <= c.opens - opens <= 10
        assert len(turns) < 200  # at most one turn per queued command or 50 ms
    finally:
        c.close()

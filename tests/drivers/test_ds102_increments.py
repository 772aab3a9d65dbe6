"""The DS102's increment servo: one increment at a time, each with a known end, so an axis
that ends an increment elsewhere (a jammed lead screw) latches a stuck-axis fault."""

from __future__ import annotations

import time

import pytest

from tests.drivers.emulated_stage import make_stage, wait_for

V = 1e-3  # m/s


@pytest.fixture
def ds102():
    stage = make_stage("suruga-ds102")
    stage.controller.configure()
    stage.controller.activate()
    yield stage
    stage.close()


def servo(stage, velocity, seconds: float) -> None:
    """The loop's use: the same velocity command every 20 ms."""
    end = time.monotonic() + seconds
    while time.monotonic() < end:
        stage.controller.command_velocity({"a": velocity})
        time.sleep(0.02)


def test_a_healthy_axis_servoing_back_and_forth_latches_nothing(ds102) -> None:
    for v in (V, -V, 0.0, V, -0.3 * V):
        servo(ds102, v, 0.4)
    ds102.controller.stop()
    ds102.controller.wait_until_idle(3.0)
    assert ds102.controller.state().fault is None


def test_an_increment_that_ends_short_latches_a_stuck_axis_fault(ds102) -> None:
    servo(ds102, V, 0.5)
    assert ds102.controller.state().fault is None
    ds102.sim[1].stuck = True
    end = time.monotonic() + 3.0
    while ds102.controller.state().fault is None and time.monotonic() < end:
        servo(ds102, V, 0.1)
    fault = ds102.controller.state().fault
    assert fault is not None, "a stuck axis went unnoticed"
    assert "axis a does not follow its commands" in str(fault) and "(stuck axis?)" in str(fault)


def test_increments_do_not_stack_on_an_axis_still_moving(ds102) -> None:
    """Each PULS/GO goes out only after a poll later than the previous GO and its busy grace
    found the axis idle: never two GOs within one busy grace."""
    sent: list[float] = []
    link = ds102.controller.link
    real_send = link.send

    def send(command: str) -> None:
        if command.startswith("AXI1:PULS"):
            sent.append(time.monotonic())
        real_send(command)

    link.send = send
    servo(ds102, V, 1.5)
    ds102.controller.stop()
    assert wait_for(lambda: not ds102.sim[1].moving)
    assert len(sent) >= 2
    gaps = [b - a for a, b in zip(sent, sent[1:], strict=False)]
    assert min(gaps) > ds102.controller.busy_grace

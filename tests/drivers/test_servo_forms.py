"""The servo forms the serial drivers share (drivers/servo.py), driven by hand: no link, no
clock. Velocities in steps/s, elapsed times in s."""

from __future__ import annotations

import math

import pytest

from drivers.micos_corvus import MicosCorvus
from drivers.servo import IncrementServo, JogServo, ServoIncrements, check_lead
from drivers.sigma_shot import SigmaShot
from drivers.stage import AxisConfig, StageController
from drivers.suruga_ds102 import SurugaDs102

AXES = [AxisConfig("a", 1, 1e6), AxisConfig("b", 2, 1e6)]


class Recorder:
    """The driver's side of a form: which axes are free, and what it was asked to send."""

    def __init__(self) -> None:
        self.free: set[str] = {"a", "b"}
        self.asked: list[list[str]] = []
        self.sent: list[dict[str, int]] = []
        self.wire: list[tuple[str, ...]] = []

    def free_axes(self, axes: list[str]) -> list[str]:
        self.asked.append(axes)
        return [a for a in axes if a in self.free]

    def send(self, steps: dict[str, int]) -> None:
        self.sent.append(dict(steps))

    def start(self, axis: str, pps: int, forward: bool) -> None:
        self.wire.append(("jog", axis, str(pps), "+" if forward else "-"))

    def halt(self, axis: str) -> None:
        self.wire.append(("halt", axis))


def increments(lead: float = 0.3, extra_lag: float = 0.0) -> tuple[IncrementServo, Recorder]:
    rec = Recorder()
    return IncrementServo(["a", "b"], lead, free=rec.free_axes, send=rec.send, extra_lag=extra_lag), rec


def test_increments_send_the_whole_steps_of_free_axes_and_keep_the_rest() -> None:
    form, rec = increments()
    form.step({"a": 64.0, "b": -64.0}, True, 0.0)  # the first step integrates nothing
    assert rec.sent == [] and rec.asked == [["a", "b"]]
    rec.free = {"a"}
    form.step({"a": 64.0, "b": -64.0}, False, 9 / 256)  # 2.25 steps each
    assert rec.sent == [{"a": 2}]  # b is busy: its steps wait
    rec.free = {"a", "b"}
    form.step({"a": 64.0, "b": -64.0}, False, 3 / 256)  # a: 0.25 + 0.75, b: -2.25 - 0.75
    assert rec.sent == [{"a": 2}, {"a": 1, "b": -3}]


def test_an_increment_carries_at_most_lead_seconds_of_the_velocity() -> None:
    form, rec = increments(lead=0.3)
    rec.free = set()
    for _ in range(10):
        form.step({"a": 1000.0}, False, 0.1)  # 1 s of travel commanded while busy
    rec.free = {"a"}
    form.step({"a": 1000.0}, False, 0.0)
    assert rec.sent == [{"a": 300}]


def test_zero_velocity_and_reset_drop_what_is_pending() -> None:
    form, rec = increments()
    rec.free = set()
    form.step({"a": 100.0, "b": 100.0}, False, 0.1)
    rec.free = {"a", "b"}
    form.step({"a": 0.0, "b": 100.0}, True, 0.0)
    assert rec.sent == [{"b": 10}]  # a stopped: its 10 pending steps are gone
    rec.free = set()
    form.step({"a": 0.0, "b": 100.0}, False, 0.1)
    form.reset()  # a stop
    rec.free = {"a", "b"}
    form.step({"a": 0.0, "b": 100.0}, False, 0.0)
    assert rec.sent == [{"b": 10}]


def test_the_increment_lag_is_the_lead_the_extra_lag_and_a_margin() -> None:
    assert increments(0.3, 0.15)[0].lag == 0.3 + 0.15 + 0.05
    assert IncrementServo.sends_increments and IncrementServo.name == "increment"


def test_a_jog_goes_out_only_when_the_velocity_changes() -> None:
    rec = Recorder()
    form = JogServo(start=rec.start, halt=rec.halt)
    form.step({"a": 250.4, "b": -99.5}, True, 0.0)
    form.step({"a": 250.4, "b": -99.5}, False, 0.02)  # runs on by itself
    form.step({"a": 0.4, "b": -1.0}, True, 0.02)  # under 1 step/s: a stop
    form.reset()  # nothing to forget
    assert rec.wire == [
        ("jog", "a", "250", "+"),
        ("jog", "b", "100", "-"),
        ("halt", "a"),
        ("jog", "b", "1", "-"),
    ]
    assert form.lag is None and not JogServo.sends_increments and JogServo.name == "jog"


@pytest.mark.parametrize("lead", [0.0, -0.1, math.nan])
def test_a_lead_that_is_not_positive_is_refused(lead: float) -> None:
    with pytest.raises(ValueError, match="servo lead must be > 0 s"):
        check_lead(lead)
    with pytest.raises(ValueError, match="servo lead must be > 0 s"):
        ServoIncrements(["a"], lead)


# --- the drivers' set-up of the option ``servo`` (SerialStageController._set_servo_form) ------


def test_the_drivers_set_up_the_form_their_options_name() -> None:
    ds102 = SurugaDs102("loop://", AXES)
    assert ds102.servo == "increment" and ds102.servo_increments
    assert ds102.servo_lag == 0.3 + ds102.busy_grace + 0.05
    shot = SigmaShot("loop://", AXES, servo="jog")
    assert shot.servo == "jog" and not shot.servo_increments
    assert shot.servo_lag == StageController.servo_lag
    corvus = MicosCorvus("loop://", AXES)
    assert corvus.servo == "increment" and corvus.servo_lag == 0.5 + 0.05


@pytest.mark.parametrize("driver", [SurugaDs102, SigmaShot])
def test_a_bad_servo_option_is_refused_naming_the_device(driver: type[SurugaDs102 | SigmaShot]) -> None:
    with pytest.raises(ValueError, match=r"loop://: servo must be 'increment' or 'jog', got 'velocity'"):
        driver("loop://", AXES, servo="velocity")
    with pytest.raises(ValueError, match="servo lead must be > 0 s"):
        driver("loop://", AXES, servo="jog", servo_lead=0.0)  # the lead is checked for a jog too


def test_a_controller_without_a_jog_refuses_one() -> None:
    corvus = MicosCorvus("loop://", AXES)
    with pytest.raises(ValueError, match="has no jog servo form"):
        corvus._set_servo_form("jog", 0.5, free=lambda axes: axes, send=lambda steps: None)

"""SimAxis: trapezoidal profiles in closed form, limits, quantisation, faults."""

from __future__ import annotations

import math

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from sim_backends.motion import AxisDynamics, SimAxis
from tests.depth import examples


class Clock:
    """A simulation clock the test advances by hand."""

    def __init__(self) -> None:
        self.t = 100.0

    def __call__(self) -> float:
        return self.t

    def advance(self, dt: float) -> None:
        self.t += dt


DYN = AxisDynamics(max_velocity=2e-3, max_acceleration=10e-3, step=0.5e-6, hard_min=-0.02, hard_max=0.02)


def make(position: float = 0.0, dyn: AxisDynamics = DYN) -> tuple[SimAxis, Clock]:
    clock = Clock()
    return SimAxis("bx", dyn, position=position, clock=clock), clock


def test_trapezoid_reaches_target_in_closed_form_time() -> None:
    axis, clock = make()
    axis.move_to(0.01)
    # accel 0.2 s to 2 mm/s (0.2 mm), cruise 9.6 mm in 4.8 s, decel 0.2 s: 5.2 s in total.
    clock.advance(0.1)
    assert axis.velocity == pytest.approx(1e-3)
    assert axis.position == pytest.approx(0.5 * 10e-3 * 0.01, abs=0.5e-6)
    clock.advance(2.0)
    assert axis.velocity == pytest.approx(2e-3)
    assert axis.moving
    clock.advance(5.2 - 2.1 - 1e-6)
    assert axis.moving
    clock.advance(2e-6)
    assert not axis.moving
    assert axis.velocity == 0.0
    assert axis.position == pytest.approx(0.01, abs=1e-12)
    assert axis.position_steps == 20000


def test_triangular_profile_short_move() -> None:
    axis, clock = make()
    axis.move_to(1e-4)  # peak sqrt(a d) = 1 mm/s < vmax: triangle of 2 * 0.1 s
    clock.advance(0.1)
    assert axis.velocity == pytest.approx(1e-3)
    assert axis.position == pytest.approx(5e-5, abs=0.5e-6)
    clock.advance(0.1 + 1e-9)
    assert not axis.moving and axis.position == pytest.approx(1e-4, abs=1e-12)


def test_step_quantisation_of_reads_and_targets() -> None:
    axis, clock = make()
    axis.move_to(1.3e-6)  # rounds to 3 steps of 0.5 um
    assert axis.target == pytest.approx(1.5e-6)
    clock.advance(10.0)
    assert axis.position_steps == 3
    axis.jog(1e-6)
    clock.advance(0.3)  # continuous position 1.5 um + ~0.3 um: reads stay on the grid
    steps = axis.position / DYN.step
    assert steps == pytest.approx(round(steps), abs=1e-9)


def test_jog_ramps_with_acceleration_limit_and_clips_speed() -> None:
    axis, clock = make()
    axis.jog(5.0)  # far above max_velocity
    clock.advance(0.1)
    assert axis.velocity == pytest.approx(1e-3)
    clock.advance(1.0)
    assert axis.velocity == pytest.approx(2e-3)
    axis.jog(-2e-3)
    clock.advance(0.2)
    assert axis.velocity == pytest.approx(0.0, abs=1e-12)
    clock.advance(0.2)
    assert axis.velocity == pytest.approx(-2e-3)


def test_stop_decelerates_and_emergency_stop_is_immediate() -> None:
    axis, clock = make()
    axis.jog(2e-3)
    clock.advance(1.0)
    p = axis.position
    axis.stop()
    assert axis.moving
    clock.advance(0.2 + 1e-9)
    assert not axis.moving
    assert axis.position == pytest.approx(p + 0.5 * 2e-3 * 0.2, abs=1e-6)
    axis.jog(2e-3)
    clock.advance(1.0)
    p = axis.position
    axis.emergency_stop()
    assert not axis.moving and axis.velocity == 0.0
    clock.advance(1.0)
    assert axis.position == p


def test_hard_limit_stops_axis_and_reports_side() -> None:
    axis, clock = make(position=0.019)
    axis.jog(2e-3)
    assert axis.at_limit is None
    clock.advance(0.2)  # 0.2 mm into the ramp and cruise: 1 mm takes ~0.6 s
    assert axis.at_limit is None and axis.moving
    clock.advance(5.0)
    assert axis.at_limit == "max"
    assert not axis.moving
    assert axis.position == pytest.approx(0.02, abs=0.5e-6)
    # pushing further into the switch is refused; backing off clears it
    axis.jog(1e-3)
    clock.advance(1.0)
    assert axis.at_limit == "max" and axis.position == pytest.approx(0.02, abs=0.5e-6)
    axis.move_to(0.0)
    clock.advance(0.01)
    assert axis.at_limit is None
    clock.advance(20.0)
    assert axis.position == pytest.approx(0.0, abs=1e-12)


def test_move_beyond_min_limit_stops_on_switch() -> None:
    axis, clock = make()
    axis.move_to(-0.05)
    clock.advance(60.0)
    assert axis.at_limit == "min"
    assert axis.position == pytest.approx(-0.02, abs=0.5e-6)
    assert axis.target is None


def test_stuck_axis_ignores_commands_and_freezes() -> None:
    axis, clock = make()
    axis.jog(1e-3)
    clock.advance(0.5)
    axis.stuck = True
    p = axis.position
    axis.move_to(0.01)
    axis.jog(-1e-3)
    clock.advance(2.0)
    assert axis.position == p and not axis.moving
    axis.stuck = False
    axis.move_to(0.0)
    clock.advance(10.0)
    assert axis.position == pytest.approx(0.0, abs=1e-12)


def test_bad_values_are_refused() -> None:
    with pytest.raises(ValueError, match="max_velocity"):
        AxisDynamics(0.0, 1.0, 1e-6, -1.0, 1.0)
    with pytest.raises(ValueError, match="hard_min"):
        AxisDynamics(1.0, 1.0, 1e-6, 1.0, -1.0)
    with pytest.raises(ValueError, match="outside the hard limits"):
        make(position=0.5)
    axis, _ = make()
    with pytest.raises(ValueError, match="target must be finite"):
        axis.move_to(math.nan)
    with pytest.raises(ValueError, match="velocity must be finite"):
        axis.jog(math.inf)


commands = st.lists(
    st.tuples(
        st.sampled_from(["move_to", "move_by", "jog", "stop"]),
        st.floats(-0.03, 0.03),
        st.floats(0.0, 3.0),
    ),
    min_size=1,
    max_size=8,
)


@settings(max_examples=examples(60), deadline=None)
@given(commands, st.floats(-0.015, 0.015))
def test_profiles_respect_velocity_acceleration_and_limits(cmds, start) -> None:
    """Sampled densely, any command sequence keeps |v| <= vmax, |dv/dt| <= amax, no jumps in
    position, and stays within the hard limits; a final move_to settles on its target."""
    axis, clock = make(position=start)
    dt = 0.01
    prev_p, prev_v = axis._evaluate(clock())  # continuous state, not quantised
    for name, value, wait in cmds:
        if name == "jog":
            axis.jog(value * 0.1)
        elif name == "stop":
            axis.stop()
        else:
            getattr(axis, name)(value)
        n = int(wait / dt)
        for _ in range(n):
            clock.advance(dt)
            p, v = axis._evaluate(clock())
            assert DYN.hard_min - 1e-12 <= p <= DYN.hard_max + 1e-12
            assert abs(v) <= DYN.max_velocity * (1 + 1e-9)
            if axis.at_limit is None:
                assert abs(v - prev_v) <= DYN.max_acceleration * dt * (1 + 1e-6) + 1e-12
            assert abs(p - prev_p) <= DYN.max_velocity * dt * (1 + 1e-6) + 1e-12
            prev_p, prev_v = p, v
    axis.move_to(0.001)
    clock.advance(30.0)
    assert not axis.moving
    assert axis.position == pytest.approx(0.001, abs=1e-12)

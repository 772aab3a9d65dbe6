"""The default servo forms are self-limiting: a controller whose link is cut while it servoes
a velocity stops by itself within a bounded travel and time (README, Drivers). The simulated
axes run on a clock the test can move forward, so positions are read at the emulator's own
times after the cut instead of waiting in wall-clock time."""

from __future__ import annotations

import time

import pytest

from tests.drivers.emulated_stage import DYNAMICS, make_stage, wait_for

MM = 1e-3
V = 2 * MM  # commanded servo speed (m/s); the test axes run at up to 5 mm/s, 0.1 m/s^2


class ShiftedClock:
    """``time.monotonic()`` plus an offset the test sets (the world's time after the cut)."""

    def __init__(self) -> None:
        self.offset = 0.0

    def __call__(self) -> float:
        return time.monotonic() + self.offset


def servo_then_cut(driver: str, **options: object):
    """Servo axis ``a`` at ``V`` as the loop does (a command every 20 ms) for 0.6 s, then cut
    the link. Returns (rig, clock, world time of the cut, position at the cut)."""
    clock = ShiftedClock()
    rig = make_stage(driver, clock=clock, **options)
    rig.controller.configure()
    rig.controller.activate()
    axis = rig.sim[1]
    end = time.monotonic() + 0.6
    while time.monotonic() < end:
        rig.controller.command_velocity({"a": V})
        time.sleep(0.02)
    assert axis.position > 0.2 * MM  # it was really servoing
    t_cut, p_cut = clock(), axis.position
    rig.emulator.faults.disconnected = True
    assert wait_for(lambda: not rig.controller.state().connected, 3.0)
    return rig, clock, t_cut, p_cut


@pytest.mark.parametrize(
    ("driver", "lead"),
    [("suruga-ds102", 0.3), ("sigma-shot", 0.3), ("micos-corvus", 0.5)],
)
def test_default_servo_stops_by_itself_when_the_link_is_cut(driver: str, lead: float) -> None:
    rig, clock, t_cut, p_cut = servo_then_cut(driver)
    try:
        assert rig.controller.servo_increments  # the default form
        axis, dyn = rig.sim[1], DYNAMICS[driver]
        ramps = 2 * dyn.max_velocity / dyn.max_acceleration
        # By the documented time bound the axis is at rest ...
        clock.offset = t_cut + lead + ramps - time.monotonic()
        p_bound = axis.position
        assert not axis.moving, f"{driver}: still moving {lead + ramps:.2f} s after the cut"
        # ... it stays there (30 s later) ...
        clock.offset = t_cut + 30.0 - time.monotonic()
        assert axis.position == p_bound and not axis.moving
        # ... and it covered at most one increment: |v| * lead (+ one step of rounding).
        travel = p_bound - p_cut
        print(f"{driver}: {travel * 1e6:.0f} um after the cut (bound {V * lead * 1e6:.0f} um)")
        assert 0.0 <= travel <= V * lead + dyn.step, (driver, travel)
    finally:
        clock.offset = 0.0
        rig.emulator.faults.disconnected = False
        rig.close()


@pytest.mark.parametrize("driver", ["suruga-ds102", "sigma-shot"])
def test_jog_servo_runs_on_when_the_link_is_cut(driver: str) -> None:
    """Why jog is not the default: cut off, the controller jogs on until the hard limit."""
    rig, clock, t_cut, p_cut = servo_then_cut(driver, servo="jog")
    try:
        clock.offset = t_cut + 30.0 - time.monotonic()
        assert rig.sim[1].position == pytest.approx(DYNAMICS[driver].hard_max)
        assert rig.sim[1].position - p_cut > 5 * V * 0.3  # > 5x the increment bound
    finally:
        clock.offset = 0.0
        rig.emulator.faults.disconnected = False
        rig.close()

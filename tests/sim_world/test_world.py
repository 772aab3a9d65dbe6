"""SimWorld: lockstep stages with limits and steps, seeded noise, pushes, real-time use."""

from __future__ import annotations

import time

import numpy as np
import pytest

from daemon.kinematics import RIG_AXES, default_rig
from sim_backends.world import MeasurementNoise, SimClock, SimWorld, rig_dynamics


def make(seed: int = 1, noise: MeasurementNoise | None = None, clock=None) -> tuple[SimWorld, SimClock]:
    clock = SimClock() if clock is None else clock
    world = SimWorld(default_rig(), rig_dynamics(), clock=clock, seed=seed, noise=noise)
    return world, clock


def test_lockstep_jog_respects_acceleration_velocity_and_steps() -> None:
    world, clock = make()
    world.command_velocity({"bx": 1e-3, "arx": 0.05})
    clock.advance(0.025)  # ramp at 20 mm/s^2: 1/2 a t^2 = 6.25 um, read on the 0.5 um grid
    assert world.axis_positions()["bx"] == pytest.approx(6.0e-6, abs=0.5e-6)
    steps = world.axis_positions()["bx"] / 0.5e-6
    assert steps == pytest.approx(round(steps), abs=1e-9)
    clock.advance(1.0)
    assert world.axes["bx"].velocity == pytest.approx(1e-3)
    world.command_velocity({"bx": 1.0})  # far above the 2 mm/s stage
    clock.advance(1.0)
    assert world.axes["bx"].velocity == pytest.approx(2e-3)
    a, b = world.true_bodies()["a"], world.true_bodies()["b"]
    assert b.cylinders[0].base[0] == pytest.approx(world.axis_positions()["bx"])
    assert a.cylinders[0].axis[1] > 0  # arx turned a's axis toward +y


def test_travel_limit_stops_the_axis() -> None:
    world, clock = make()
    world.command_velocity({"by": -2e-3})
    clock.advance(10.0)  # 20 mm of travel asked, 12.5 mm available
    assert world.axes["by"].at_limit == "min"
    assert world.axis_positions()["by"] == pytest.approx(-12.5e-3, abs=0.5e-6)


def test_measurement_noise_is_seeded() -> None:
    noise = MeasurementNoise(position_sigma=1e-6, angle_sigma=1e-3)
    w1, _ = make(seed=5, noise=noise)
    w2, _ = make(seed=5, noise=noise)
    w3, _ = make(seed=6, noise=noise)
    m1 = [w1.measure()["b"].cylinders[0].base for _ in range(3)]
    m2 = [w2.measure()["b"].cylinders[0].base for _ in range(3)]
    m3 = [w3.measure()["b"].cylinders[0].base for _ in range(3)]
    assert all(np.array_equal(p, q) for p, q in zip(m1, m2, strict=True))
    assert not np.array_equal(m1[0], m3[0])
    truth = w1.true_bodies()["b"].cylinders[0].base
    spread = np.std([w1.measure()["b"].cylinders[0].base - truth for _ in range(400)])
    assert spread == pytest.approx(1e-6, rel=0.15)


def test_push_moves_b_but_not_the_axes() -> None:
    world, clock = make()
    before = world.true_bodies()["b"].cylinders[0].base.copy()
    world.push([0.0, 0.0, -1e-3], duration=0.1)
    clock.advance(0.05)
    assert world.true_bodies()["b"].cylinders[0].base == pytest.approx(before + [0, 0, -0.05e-3])
    clock.advance(1.0)
    assert world.true_bodies()["b"].cylinders[0].base == pytest.approx(before + [0, 0, -0.1e-3])
    assert all(v == 0.0 for v in world.axis_positions().values())


def test_extra_bodies_ride_on_the_platform() -> None:
    from daemon.geometry.types import Body, Cylinder

    part = Body("c", (Cylinder([2e-3, 0, 5e-3], [0, 0, -1], 5e-3, 1e-3),))
    world = SimWorld(default_rig(), rig_dynamics(), extra_bodies=[part], clock=SimClock())
    world.command_velocity({"az": 1e-3})
    world.clock.advance(2.0)  # type: ignore[attr-defined]
    lifted = world.true_bodies()["c"].cylinders[0].base
    assert lifted[2] == pytest.approx(world.axis_positions()["az"])  # pivot 5 mm below a's disk
    assert lifted[0] == pytest.approx(2e-3)


def test_real_time_clock_moves_without_ticking() -> None:
    world, _ = make(clock=time.monotonic)
    world.command_velocity({"bz": 2e-3})
    time.sleep(0.05)
    assert world.axis_positions()["bz"] > 0.0  # the axis moved while nobody called it


def test_bad_input() -> None:
    with pytest.raises(KeyError, match="no dynamics"):
        SimWorld(default_rig(), {"bx": rig_dynamics()["bx"]}, clock=SimClock())
    with pytest.raises(KeyError, match="unknown axes"):
        SimWorld(default_rig(), rig_dynamics(), initial={"q": 1.0}, clock=SimClock())
    world, _ = make()
    with pytest.raises(KeyError, match="unknown axis"):
        world.command_velocity({"bq": 1.0})
    with pytest.raises(ValueError, match="push"):
        world.push([0, 0, float("nan")], 0.1)
    assert set(world.axis_positions()) == set(RIG_AXES)

"""One pipeline: ``microrig run``'s control law (PaperControl, called the way the loop calls
it) and ``simulate``'s closed loop move b the same way in the same world, because both are
:func:`daemon.control.step.rig_step`."""

from __future__ import annotations

import numpy as np

from daemon.control.step import PIPELINE
from daemon.geometry.bodies import body_separations
from daemon.kinematics import AXIS_STEPS
from daemon.ports import Goal
from daemon.runtime.control_adapter import PaperControl
from sim_backends.world_loop import run_closed_loop, state_of_body, summarise
from sim_backends.world_scenarios import experiment_scenario

STEPS = 150  # 3 s of V-B: b comes inside the margin (repulsion from ~0.7 s) and is pushed round


def _run_adapter_trajectory() -> np.ndarray:
    """V-B (no noise) driven cycle by cycle as ControlLoop.cycle drives its control law:
    measured bodies, the geometry's pairs, the goal in the rig frame, the period, positions."""
    scenario = experiment_scenario(noise=False)
    world, clock, kin = scenario.world, scenario.clock, scenario.world.kinematics
    q0 = world.axis_positions()
    R, origin = kin.platform_rotation(q0), kin.platform_origin(q0)
    goal = Goal(tuple(origin + R @ scenario.goal[:3]), tuple(scenario.goal[3:5]))
    control = PaperControl(kin, scenario.gains, "b", control_posture=True)
    measured = world.measure()
    control.check_goal(goal, measured, q0)
    states = []
    for _ in range(STEPS):
        q = world.axis_positions()
        measured = world.measure()
        pairs = body_separations(list(measured.values()))
        step = control.step(measured, pairs, goal, scenario.dt, q)
        world.command_velocity(step.axis_velocities)
        states.append(state_of_body(kin.to_platform(world.true_bodies(q)["b"], q)))
        clock.advance(scenario.dt)
    return np.array(states)


def test_runs_control_law_and_simulate_move_b_alike_within_a_step() -> None:
    scenario = experiment_scenario(noise=False)
    trace = run_closed_loop(scenario.world, scenario.clock, scenario.goal, scenario.gains, scenario.dt, STEPS)
    simulated = np.array(trace.state)
    assert any(trace.repulsion)  # the comparison covers the avoidance, not only the approach
    adapter = _run_adapter_trajectory()
    assert adapter.shape == simulated.shape
    step = max(AXIS_STEPS[a] for a in ("bx", "by", "bz"))
    assert np.max(np.abs(adapter[:, :3] - simulated[:, :3])) <= step
    assert np.max(np.abs(adapter[:, 3:5] - simulated[:, 3:5])) <= max(AXIS_STEPS["arx"], AXIS_STEPS["ary"])
    # and b did move: the agreement is not two runs standing still
    assert np.linalg.norm(simulated[-1, :3] - simulated[0, :3]) > 100 * step


def test_simulates_summary_names_the_step_it_ran() -> None:
    scenario = experiment_scenario(noise=False)
    trace = run_closed_loop(scenario.world, scenario.clock, scenario.goal, scenario.gains, scenario.dt, 3)
    summary = summarise(trace, scenario.goal, 0.0)
    assert summary["pipeline"] == PIPELINE == "daemon.control.step.rig_step"

"""The paper's scenarios in the simulated world, closed loop through kinematics and stages."""

from __future__ import annotations

import numpy as np

from sim_backends.world_scenarios import experiment_scenario, paper_scenario, run_scenario


def test_paper_v_a_avoids_a_and_reaches_the_goal() -> None:
    trace, summary = run_scenario(paper_scenario())
    assert summary["straight_line_collides"] is True
    assert summary["collided"] is False
    assert summary["min_clearance_m"] > 0.1e-3  # the approach limit defends 0.4 r = 0.2 mm
    assert summary["final_position_error_m"] < 5e-6
    assert summary["final_posture_error_rad"] < 1e-3
    assert summary["repulsion_active_steps"] > 0
    assert summary["steps"] == 500
    # the repulsion acts early, then the attraction alone finishes (as in the paper's Fig. 10b)
    repulsion = np.array(trace.repulsion)
    assert repulsion[:150].any() and not repulsion[300:].any()


def test_paper_v_a_with_pushes_and_noise_still_avoids_a() -> None:
    _, summary = run_scenario(paper_scenario(noise=True, seed=3), disturbed=True)
    assert summary["collided"] is False
    assert summary["min_clearance_m"] > 0.0
    assert summary["final_position_error_m"] < 50e-6


def test_experiment_v_b_avoids_a_and_converges() -> None:
    scenario = experiment_scenario(seed=2)
    trace, summary = run_scenario(scenario)
    assert summary["straight_line_collides"] is True
    assert summary["collided"] is False
    assert summary["repulsion_active_steps"] > 0
    assert summary["final_position_error_m"] < 30e-6
    error = [np.linalg.norm(s[:3] - scenario.goal[:3]) for s in trace.state]
    assert error[-1] < 0.02 * error[0]
    assert max(error[-100:]) < max(error[-200:-100])  # still decaying at the end


def test_noisy_runs_are_reproducible_from_the_seed() -> None:
    t1, _ = run_scenario(paper_scenario(noise=True, seed=9), disturbed=True)
    t2, _ = run_scenario(paper_scenario(noise=True, seed=9), disturbed=True)
    t3, _ = run_scenario(paper_scenario(noise=True, seed=10), disturbed=True)
    assert np.array_equal(np.array(t1.state), np.array(t2.state))
    assert not np.array_equal(np.array(t1.state), np.array(t3.state))


def test_monte_carlo_is_reproducible_from_the_seed() -> None:
    from sim_backends.montecarlo import MonteCarloConfig, run_monte_carlo

    keys = ("collisions", "reached", "min_clearance_m", "median_time_to_goal_s", "redrawn_infeasible")
    r1 = run_monte_carlo(MonteCarloConfig(runs=40, bodies=3, seed=4))
    r2 = run_monte_carlo(MonteCarloConfig(runs=40, bodies=3, seed=4))
    r3 = run_monte_carlo(MonteCarloConfig(runs=40, bodies=3, seed=5))
    assert all(r1[k] == r2[k] for k in keys)
    assert r1["min_clearance_m"] != r3["min_clearance_m"]
    assert r1["collisions"] == 0 and r1["reached"] == 40

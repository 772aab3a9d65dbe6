"""Figures of the controller: geometry + control time of the paper's 500-step run (goal
< 25 ms), one control step alone, and Monte Carlo runs per second. Reports numbers only
(medians of a few repetitions); never fails on timing."""

from __future__ import annotations

import statistics
import time

import numpy as np

from tests.bench.record import figure


def bench_paper_run() -> None:
    from sim_backends.world_scenarios import paper_scenario, run_scenario

    run_scenario(paper_scenario())  # warm-up: numba caches, imports
    compute, wall = [], []
    for _ in range(5):
        t = time.perf_counter()
        _, summary = run_scenario(paper_scenario())
        wall.append(time.perf_counter() - t)
        compute.append(float(summary["compute_s"]))
    med = statistics.median(compute)
    figure("paper V-A run, 500 steps: geometry + control", med * 1e3, "ms",
           f"median of 5; goal < 25 ms; {med / 500 * 1e6:.0f} µs per step")
    print(
        f"paper V-A, 500 steps: geometry + control {med * 1e3:.1f} ms median "
        f"(min {min(compute) * 1e3:.1f}, max {max(compute) * 1e3:.1f}; goal < 25 ms; the paper: 1.25 s "
        f"for its geometry alone), {med / 500 * 1e6:.0f} us per step; whole simulated run "
        f"{statistics.median(wall):.2f} s"
    )


def bench_control_step() -> None:
    from daemon.control import ControlMemory, Obstacle, control_step, paper_gains
    from daemon.geometry import Cylinder, separation

    a = Cylinder([0, 0, 0], [0, 0, -1], 20e-3, 4e-3)
    b = Cylinder([-3.5e-3, -4e-3, -3e-3], [-1, 1, 1], 20e-3, 5e-3)
    gains = paper_gains(0.5e-3)
    x = np.array([-3.5e-3, -4e-3, -3e-3, -0.6, -0.7])
    goal = np.array([2e-3, 4e-3, -2e-3, -1.1, 0.0])
    obstacles = [Obstacle(separation(a, b), a.axis, a.base)]
    memory = ControlMemory.initial(1)
    control_step(x, np.zeros(5), goal, obstacles, gains, memory, 0.1)
    for label, fn in (
        ("separation (one pair)", lambda: separation(a, b)),
        (
            "control_step (one obstacle)",
            lambda: control_step(x, np.zeros(5), goal, obstacles, gains, memory, 0.1),
        ),
    ):
        samples = []
        for _ in range(5):
            t = time.perf_counter()
            for _ in range(2000):
                fn()
            samples.append((time.perf_counter() - t) / 2000)
        figure(label, statistics.median(samples) * 1e6, "µs", "median of 5 x 2000 calls")
        print(f"{label}: {statistics.median(samples) * 1e6:.1f} us median of 5 x 2000 calls")


def bench_monte_carlo() -> None:
    from sim_backends.montecarlo import MonteCarloConfig, run_monte_carlo

    run_monte_carlo(MonteCarloConfig(runs=10, bodies=2, seed=1))  # warm-up
    for bodies in (2, 4):
        result = run_monte_carlo(MonteCarloConfig(runs=500, bodies=bodies, seed=5))
        wall = float(result["wall_s"])
        figure(f"Monte Carlo K={bodies}, 500 runs of <= 60 s simulated", 500 / wall, "runs/s",
               f"collisions {result['collisions']}, reached {result['reached']}")
        print(
            f"Monte Carlo K={bodies}, 500 runs (<= 60 s simulated each, 50 Hz): {wall:.1f} s wall, "
            f"{500 / wall:.1f} runs/s; collisions {result['collisions']}, reached {result['reached']}, "
            f"median time to goal {result['median_time_to_goal_s']:.2f} s"
        )


def main() -> None:
    bench_control_step()
    bench_paper_run()
    bench_monte_carlo()


if __name__ == "__main__":
    main()

"""The compiled control kernel against the independent numpy formulation of the same law."""

from __future__ import annotations

import numpy as np
import pytest

from daemon.control import ControlMemory, ObstacleArrays, StuckSettings, control_batch, paper_gains
from tests.control.reference_law import reference_control_batch


def _random_inputs(rng: np.random.Generator, M: int, K: int):
    r = 0.5e-3
    state = np.concatenate([rng.normal(0, 3e-3, (M, 3)), rng.uniform(-0.5, 0.5, (M, 2))], axis=1)
    rate = np.concatenate([rng.normal(0, 1e-3, (M, 3)), rng.normal(0, 0.05, (M, 2))], axis=1)
    goal = np.concatenate([rng.normal(0, 3e-3, (M, 3)), rng.uniform(-0.5, 0.5, (M, 2))], axis=1)
    clearance = rng.uniform(-0.3 * r, 3 * r, (M, K))
    normal = rng.normal(size=(M, K, 3))
    normal /= np.linalg.norm(normal, axis=2, keepdims=True)
    degenerate = rng.random((M, K)) < 0.05
    normal[degenerate] = 0.0  # exercise the fallbacks of the detach direction
    point_b = state[:, None, :3] + rng.normal(0, 1e-3, (M, K, 3))
    point_o = point_b - np.maximum(clearance, 0.0)[..., None] * normal
    coincident = degenerate & (rng.random((M, K)) < 0.5)
    point_o[coincident] = point_b[coincident]
    axis = rng.normal(size=(M, K, 3))
    axis /= np.linalg.norm(axis, axis=2, keepdims=True)
    obstacles = ObstacleArrays(
        distance=np.maximum(clearance, 0.0),
        penetration=np.maximum(-clearance, 0.0),
        normal=normal,
        point_b=point_b,
        point_obstacle=point_o,
        axis=axis,
        base=rng.normal(0, 2e-3, (M, K, 3)),
        velocity=rng.normal(0, 1e-4, (M, K, 3)),
        valid=rng.random((M, K)) < 0.85,
    )
    return state, rate, goal, obstacles


@pytest.mark.parametrize("max_speed", [None, 1e-3])
def test_kernel_matches_reference_over_steps(max_speed) -> None:
    rng = np.random.default_rng(42)
    M, K = 3000, 3
    gains = paper_gains(
        0.5e-3, max_speed=max_speed, stuck=StuckSettings(on_time=0.2, off_time=0.3, progress_window=0.4)
    )
    mem_k = mem_r = ControlMemory.initial(M)
    seen_stuck = seen_contact = 0
    for _ in range(12):
        state, rate, goal, obstacles = _random_inputs(rng, M, K)
        # a slowly moving set-up would be more realistic; random each step drives every timer
        out_k, mem_k = control_batch(state, rate, goal, obstacles, gains, mem_k, 0.1)
        with np.errstate(invalid="ignore"):  # inf * 0 in padding slots, masked afterwards
            out_r, mem_r = reference_control_batch(state, rate, goal, obstacles, gains, mem_r, 0.1)
        for name in ("u_a", "u_r", "u_s", "u_d"):
            np.testing.assert_allclose(
                getattr(out_k, name), getattr(out_r, name), rtol=1e-9, atol=1e-15, err_msg=name
            )
        for name in ("repulsion_active", "stuck", "contact"):
            np.testing.assert_array_equal(getattr(out_k, name), getattr(out_r, name), err_msg=name)
        for name in ("stuck", "blocked_time", "free_time", "best_error", "since_progress"):
            np.testing.assert_allclose(getattr(mem_k, name), getattr(mem_r, name), err_msg=name)
        seen_stuck += int(out_k.stuck.sum())
        seen_contact += int(out_k.contact.sum())
    assert seen_stuck > 100 and seen_contact > 100  # the comparison covered those branches

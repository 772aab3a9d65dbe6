"""The law with the real geometry: the approach limit holds for translation and turning, and a
b squeezed between two bodies while turning is kept clear (regression: a Monte Carlo case)."""

from __future__ import annotations

import numpy as np

from daemon.control import ControlMemory, ObstacleArrays, axis_from_angles, control_batch, paper_gains
from daemon.geometry import separation_batch

D, L = 985e-6, 10e-3


def _clearance_and_arrays(base_o, axis_o, x):
    sep = separation_batch(base_o, axis_o, L, D, x[:, :3], axis_from_angles(x[:, 3:5]), L, D)
    clearance = np.where(sep.penetration > 0, -sep.penetration, sep.distance)
    M = x.shape[0]
    arrays = ObstacleArrays(
        distance=sep.distance[:, None], penetration=sep.penetration[:, None], normal=sep.normal[:, None],
        point_b=sep.point_b[:, None], point_obstacle=sep.point_a[:, None], axis=axis_o[:, None],
        base=base_o[:, None], velocity=np.zeros((M, 1, 3)), valid=np.ones((M, 1), dtype=bool),
    )  # fmt: skip
    return clearance, arrays


def test_approach_limit_holds_for_translation_and_turning() -> None:
    """Random b near a vertical a, goals anywhere (posture too): the clearance's rate under u
    (finite difference with the real geometry) never falls below -kappa (s - delta)."""
    rng = np.random.default_rng(12)
    M = 4000
    gains = paper_gains(300e-6)
    base_o = np.zeros((M, 3))
    axis_o = np.tile([0.0, 0.0, -1.0], (M, 1))
    x = np.concatenate([rng.uniform(-1.5e-3, 1.5e-3, (M, 3)), rng.uniform(-0.3, 0.3, (M, 2))], axis=1)
    goal = np.concatenate([rng.uniform(-4e-3, 4e-3, (M, 3)), rng.uniform(-0.3, 0.3, (M, 2))], axis=1)
    s, arrays = _clearance_and_arrays(base_o, axis_o, x)
    keep = (s > gains.barrier_clearance) & (s < gains.margin)
    assert keep.sum() > 300
    x, goal, base_o, axis_o = x[keep], goal[keep], base_o[keep], axis_o[keep]
    s, arrays = _clearance_and_arrays(base_o, axis_o, x)
    out, _ = control_batch(x, np.zeros_like(x), goal, arrays, gains, ControlMemory.initial(len(x)), 0.02)
    h = 1e-4
    s_next, _ = _clearance_and_arrays(base_o, axis_o, x + h * out.u)
    rate = (s_next - s) / h
    bound = -gains.barrier_rate * (s - gains.barrier_clearance)
    assert np.all(rate >= bound - 2e-6), float((rate - bound).min())
    assert np.any(np.abs(out.u_r[:, 3:5]) > 0)  # the limit did turn some postures


def test_turning_b_squeezed_between_a_and_a_finger_stays_clear() -> None:
    """Monte Carlo K = 4, seed 2026, run 3143: b's posture goal turns it into a while a finger
    blocks the translation away; translation-only limits let it touch a."""
    gains = paper_gains(300e-6)
    base_o = np.array(
        [
            [0.0, 0.0, 0.0],
            [2.9085559e-3, -0.17045349e-3, -0.95119494e-3],
            [-2.77095464e-3, -1.00111032e-3, 1.74491129e-3],
        ]
    )
    axis_o = np.array([[0.0, 0.0, -1.0], [0.0, 0.0, -1.0], [0.0, 0.0, 1.0]])
    diam_o = np.array([D, D, 600e-6])
    x = np.array([[-0.00254074, -0.0022554, 0.00146771, 0.02608993, 0.14405701]])
    goal = np.array([[-0.00294329, 0.00198675, -0.0018091, 0.14288507, -0.1456491]])
    v = np.zeros((1, 5))
    acc = np.array([20e-3] * 3 + [2.0] * 2) * 0.02
    vmax = np.array([2e-3] * 3 + [0.2] * 2)
    mem = ControlMemory.initial(1)
    lowest = np.inf
    for _ in range(1500):
        seps = [
            separation_batch(
                base_o[k : k + 1],
                axis_o[k : k + 1],
                L,
                diam_o[k],
                x[:, :3],
                axis_from_angles(x[:, 3:5]),
                L,
                D,
            )
            for k in range(3)
        ]
        clear = np.array([float(-s.penetration[0] if s.penetration[0] > 0 else s.distance[0]) for s in seps])
        lowest = min(lowest, clear.min())
        arrays = ObstacleArrays(
            distance=np.array([[s.distance[0] for s in seps]]),
            penetration=np.array([[s.penetration[0] for s in seps]]),
            normal=np.stack([s.normal for s in seps], axis=1),
            point_b=np.stack([s.point_b for s in seps], axis=1),
            point_obstacle=np.stack([s.point_a for s in seps], axis=1),
            axis=axis_o[None],
            base=base_o[None],
            velocity=np.zeros((1, 3, 3)),
            valid=np.ones((1, 3), dtype=bool),
        )
        out, mem = control_batch(x, v, goal, arrays, gains, mem, 0.02)
        v = np.clip(v + np.clip(out.u - v, -acc, acc), -vmax, vmax)
        x = x + 0.02 * v
    assert lowest > 0.5 * gains.barrier_clearance
    assert np.linalg.norm(x[0, :3] - goal[0, :3]) < 20e-6


def test_detach_separates_3d_overlaps_without_new_contact() -> None:
    """1000 random overlaps of a tilted b with a (any depth the draw gives, goals anywhere,
    postures too), the real geometry, a kinematic b: every pair separates within 4 s and never
    touches again."""
    rng = np.random.default_rng(21)
    M = 3000
    gains = paper_gains(300e-6)
    x = np.concatenate([rng.uniform(-0.8e-3, 0.8e-3, (M, 3)), rng.uniform(-0.5, 0.5, (M, 2))], axis=1)
    base_o = np.zeros((M, 3))
    axis_o = np.tile([0.0, 0.0, -1.0], (M, 1))
    s, _ = _clearance_and_arrays(base_o, axis_o, x)
    keep = np.flatnonzero(s < 0)[:1000]
    assert keep.size == 1000
    x, base_o, axis_o = x[keep], base_o[keep], axis_o[keep]
    goal = np.concatenate([rng.uniform(-3e-3, 3e-3, (1000, 3)), rng.uniform(-0.3, 0.3, (1000, 2))], axis=1)
    mem, rate = ControlMemory.initial(1000), np.zeros((1000, 5))
    separated_at = np.full(1000, -1)
    for k in range(200):
        s, arrays = _clearance_and_arrays(base_o, axis_o, x)
        separated_at[(separated_at < 0) & (s > 0)] = k
        assert not np.any((separated_at >= 0) & (s <= 0)), "a new contact after separating"
        out, mem = control_batch(x, rate, goal, arrays, gains, mem, 0.02)
        rate = out.u
        x = x + 0.02 * out.u
    assert np.all(separated_at >= 0), int((separated_at < 0).sum())

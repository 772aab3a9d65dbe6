"""Monte Carlo of the controller: many random start/goal pairs around a, all runs stepped
together as arrays (one :func:`daemon.control.control_batch` and one
:func:`daemon.geometry.separation_batch` per obstacle per step).

Set-up (platform frame, a's disk centre at the origin, z up; SI units):

* bodies: a (985 um, axis -z, 10 mm long); b (985 um, axis near +z, 10 mm); with K = 3 a
  second part c standing like a, its axis 2.5-3.5 mm from a's, its disk within +/-1 mm of
  a's height; with K = 4 also a gripper finger f (600 um, 10 mm) hanging from above like b,
  its disk 0.5-2.5 mm above a's disk, 2.5-3.5 mm from a's axis on the other side from c.
  Obstacles are static in this frame.
* starts and goals: b's disk centre uniform in a 6 x 6 x 6 mm box centred on a's disk, axis
  angles uniform within +/-0.15 rad; a draw whose clearance to any obstacle is below the
  margin r is infeasible (the controller refuses such goals) and is redrawn, not counted.
* stages: each state component tracks the commanded rate with 2 mm/s, 20 mm/s^2 (positions)
  and 0.2 rad/s, 2 rad/s^2 (angles); measured positions are quantised to 0.5 um.
* vision: white noise of 1 um on b's disk centre and 1 mrad on its angles; the rate is the
  finite difference of the measurements.
* a run has *reached* when b's true disk centre is within 20 um of the goal and its posture
  within 2 mrad; it then stops. A *collision* is a true clearance <= 0 at any step (the true
  clearance is evaluated exactly wherever the measured one is below 2 r).
* control: the paper's gains with r = 300 um, 50 Hz, at most 60 s per run.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from daemon.control import ControlMemory, ObstacleArrays, axis_from_angles, control_batch, paper_gains
from daemon.control.gains import ControlGains
from daemon.geometry import separation_batch


@dataclass(frozen=True)
class MonteCarloConfig:
    """Parameters of a Monte Carlo campaign (SI units; see the module docstring)."""

    runs: int = 1000
    bodies: int = 2
    seed: int = 0
    dt: float = 0.02
    max_time: float = 60.0
    margin: float = 300e-6
    diameter: float = 985e-6
    length: float = 10e-3
    finger_diameter: float = 600e-6
    box_half: float = 3e-3
    angle_half: float = 0.15
    noise_position: float = 1e-6
    noise_angle: float = 1e-3
    reach_position: float = 20e-6
    reach_posture: float = 2e-3
    max_velocity: float = 2e-3
    max_acceleration: float = 20e-3
    max_rate: float = 0.2
    max_angular_acceleration: float = 2.0
    step: float = 0.5e-6
    gains: ControlGains | None = field(default=None)

    def __post_init__(self) -> None:
        if self.runs <= 0:
            raise ValueError(f"MonteCarloConfig.runs: expected > 0, got {self.runs}")
        if self.bodies not in (2, 3, 4):
            raise ValueError(f"MonteCarloConfig.bodies: expected 2, 3 or 4, got {self.bodies}")

    def control_gains(self) -> ControlGains:
        return self.gains if self.gains is not None else paper_gains(self.margin)


@dataclass(frozen=True)
class _Obstacles:
    """Per run, K-1 static cylinders: base (M, K1, 3), axis (M, K1, 3), length, diameter (K1,)."""

    base: np.ndarray
    axis: np.ndarray
    length: np.ndarray
    diameter: np.ndarray

    def subset(self, idx: np.ndarray) -> _Obstacles:
        return _Obstacles(self.base[idx], self.axis[idx], self.length, self.diameter)


def _draw_obstacles(cfg: MonteCarloConfig, rng: np.random.Generator, m: int) -> _Obstacles:
    k1 = cfg.bodies - 1
    base = np.zeros((m, k1, 3))
    axis = np.zeros((m, k1, 3))
    axis[:, 0] = [0.0, 0.0, -1.0]  # a
    length = np.full(k1, cfg.length)
    diameter = np.full(k1, cfg.diameter)
    phi = rng.uniform(-math.pi, math.pi, m)
    if cfg.bodies >= 3:  # part c
        rho = rng.uniform(2.5e-3, 3.5e-3, m)
        base[:, 1] = np.stack([rho * np.cos(phi), rho * np.sin(phi), rng.uniform(-1e-3, 1e-3, m)], axis=1)
        axis[:, 1] = [0.0, 0.0, -1.0]
    if cfg.bodies >= 4:  # finger f
        psi = phi + rng.uniform(0.5 * math.pi, 1.5 * math.pi, m)
        rho = rng.uniform(2.5e-3, 3.5e-3, m)
        base[:, 2] = np.stack([rho * np.cos(psi), rho * np.sin(psi), rng.uniform(0.5e-3, 2.5e-3, m)], axis=1)
        axis[:, 2] = [0.0, 0.0, 1.0]
        diameter[2] = cfg.finger_diameter
    return _Obstacles(base, axis, length, diameter)


def _separations(cfg: MonteCarloConfig, obstacles: _Obstacles, state: np.ndarray) -> list:
    """separation_batch of every obstacle (as a) with b at ``state`` (M, 5)."""
    axis_b = axis_from_angles(state[:, 3:5])
    return [
        separation_batch(
            obstacles.base[:, k],
            obstacles.axis[:, k],
            obstacles.length[k],
            obstacles.diameter[k],
            state[:, :3],
            axis_b,
            cfg.length,
            cfg.diameter,
        )
        for k in range(obstacles.base.shape[1])
    ]


def _clearances(seps: list) -> np.ndarray:
    """(M, K-1) signed clearances."""
    return np.stack([np.where(s.penetration > 0.0, -s.penetration, s.distance) for s in seps], axis=1)


def _draw_states(cfg: MonteCarloConfig, rng: np.random.Generator, m: int) -> np.ndarray:
    x = np.empty((m, 5))
    x[:, :3] = rng.uniform(-cfg.box_half, cfg.box_half, (m, 3))
    x[:, 3:5] = rng.uniform(-cfg.angle_half, cfg.angle_half, (m, 2))
    return x


def draw_problems(cfg: MonteCarloConfig) -> tuple[_Obstacles, np.ndarray, np.ndarray, int]:
    """Obstacles, starts and goals for every run, redrawing infeasible draws (clearance < r);
    returns also how many draws were redrawn."""
    rng = np.random.default_rng(cfg.seed)
    m = cfg.runs
    obstacles = _draw_obstacles(cfg, rng, m)
    starts = _draw_states(cfg, rng, m)
    goals = _draw_states(cfg, rng, m)
    redrawn = 0
    for which in (starts, goals):
        bad = np.ones(m, dtype=bool)
        for _ in range(1000):
            idx = np.flatnonzero(bad)
            if idx.size == 0:
                break
            clear = _clearances(_separations(cfg, obstacles.subset(idx), which[idx])).min(axis=1)
            still_bad = clear < cfg.margin
            bad[:] = False
            bad[idx[still_bad]] = True
            redrawn += int(still_bad.sum())
            which[idx[still_bad]] = _draw_states(cfg, rng, int(still_bad.sum()))
        else:  # pragma: no cover - the box is mostly free space
            raise RuntimeError("could not draw feasible starts/goals")
    return obstacles, starts, goals, redrawn


def _obstacle_arrays(obstacles: _Obstacles, seps: list) -> ObstacleArrays:
    m, k1 = obstacles.base.shape[:2]
    return ObstacleArrays(
        distance=np.stack([s.distance for s in seps], axis=1),
        penetration=np.stack([s.penetration for s in seps], axis=1),
        normal=np.stack([s.normal for s in seps], axis=1),
        point_b=np.stack([s.point_b for s in seps], axis=1),
        point_obstacle=np.stack([s.point_a for s in seps], axis=1),
        axis=obstacles.axis,
        base=obstacles.base,
        velocity=np.zeros((m, k1, 3)),
        valid=np.ones((m, k1), dtype=bool),
    )


def _subset_memory(mem: ControlMemory, keep: np.ndarray) -> ControlMemory:
    return ControlMemory(
        mem.stuck[keep],
        mem.blocked_time[keep],
        mem.free_time[keep],
        mem.best_error[keep],
        mem.since_progress[keep],
    )


def run_monte_carlo(
    cfg: MonteCarloConfig, progress: Callable[[int, int, int], None] | None = None
) -> dict[str, object]:
    """Run the campaign; returns the JSON figures (``runs``, ``collisions``, ``reached``,
    ``min_clearance_m``, ``median_time_to_goal_s``, ...). ``progress(done, total, step)`` is
    called every 25 steps."""
    wall = time.perf_counter()
    gains = cfg.control_gains()
    obstacles, starts, goals, redrawn = draw_problems(cfg)
    rng = np.random.default_rng([cfg.seed, 1])
    m = cfg.runs
    steps = int(round(cfg.max_time / cfg.dt))

    ids = np.arange(m)  # run index of each active slot
    x = starts.copy()
    v = np.zeros((m, 5))
    prev = None
    mem = ControlMemory.initial(m)
    obs = obstacles
    goal = goals
    collided = np.zeros(m, dtype=bool)
    min_clear = np.full(m, np.inf)
    time_to_goal = np.full(m, np.nan)
    stuck_runs = np.zeros(m, dtype=bool)
    lin_acc = np.array([cfg.max_acceleration] * 3 + [cfg.max_angular_acceleration] * 2) * cfg.dt
    vmax = np.array([cfg.max_velocity] * 3 + [cfg.max_rate] * 2)
    compute_s = 0.0

    for k in range(steps):
        if ids.size == 0:
            break
        meas = x.copy()
        meas[:, :3] = np.round(meas[:, :3] / cfg.step) * cfg.step
        meas[:, :3] += rng.normal(0.0, cfg.noise_position, (ids.size, 3))
        meas[:, 3:5] += rng.normal(0.0, cfg.noise_angle, (ids.size, 2))
        rate = np.zeros_like(meas) if prev is None else (meas - prev) / cfg.dt
        prev = meas
        t0 = time.perf_counter()
        seps = _separations(cfg, obs, meas)
        out, mem = control_batch(meas, rate, goal, _obstacle_arrays(obs, seps), gains, mem, cfg.dt)
        compute_s += time.perf_counter() - t0
        stuck_runs[ids[out.stuck]] = True
        # stages: rate-limited tracking of the commanded state rate
        v = v + np.clip(out.u - v, -lin_acc, lin_acc)
        v = np.clip(v, -vmax, vmax)
        x = x + v * cfg.dt
        # truth: exact clearance wherever the measured one is close
        measured = _clearances(seps).min(axis=1)
        close = np.flatnonzero(measured < 2.0 * gains.margin)
        true_clear = measured.copy()
        if close.size:
            true_clear[close] = _clearances(_separations(cfg, obs.subset(close), x[close])).min(axis=1)
        min_clear[ids] = np.minimum(min_clear[ids], true_clear)
        collided[ids] |= true_clear <= 0.0
        # reached?
        err_pos = np.linalg.norm(x[:, :3] - goal[:, :3], axis=1)
        err_ang = np.arccos(
            np.clip(np.einsum("ij,ij->i", axis_from_angles(x[:, 3:5]), axis_from_angles(goal[:, 3:5])), -1, 1)
        )
        done = (err_pos < cfg.reach_position) & (err_ang < cfg.reach_posture)
        time_to_goal[ids[done]] = (k + 1) * cfg.dt
        if np.any(done):
            keep = ~done
            ids, x, v, prev, goal = ids[keep], x[keep], v[keep], prev[keep], goal[keep]
            obs = obs.subset(keep)
            mem = _subset_memory(mem, keep)
        if progress is not None and k % 25 == 0:
            progress(m - ids.size, m, k)
    if progress is not None:
        progress(m - ids.size, m, steps)

    reached = np.isfinite(time_to_goal)
    unreached = np.flatnonzero(~reached)
    return {
        "unreached_runs": [int(i) for i in unreached[:20]],
        "collided_runs": [int(i) for i in np.flatnonzero(collided)[:20]],
        "runs": m,
        "bodies": cfg.bodies,
        "seed": cfg.seed,
        "collisions": int(collided.sum()),
        "reached": int(reached.sum()),
        "reached_fraction": float(reached.mean()),
        "min_clearance_m": float(min_clear.min()),
        "median_time_to_goal_s": float(np.median(time_to_goal[reached])) if reached.any() else None,
        "max_time_to_goal_s": float(np.max(time_to_goal[reached])) if reached.any() else None,
        "runs_with_stuck_force": int(stuck_runs.sum()),
        "redrawn_infeasible": redrawn,
        "margin_m": gains.margin,
        "dt_s": cfg.dt,
        "max_time_s": cfg.max_time,
        "compute_s": compute_s,
        "wall_s": time.perf_counter() - wall,
        # Not yet the shipped step (daemon.control.step.rig_step): the law's batch over a
        # state-space world, with its own unfiltered rate and no rig kinematics.
        "pipeline": "daemon.control.law.control_batch",
    }

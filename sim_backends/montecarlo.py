"""Monte Carlo of the shipped control step: many random start/goal pairs around a, all runs
stepped together through :func:`daemon.control.step.rig_step_batch` (the step ``microrig run``
runs, over M rigs at once; :func:`~daemon.control.step.rig_step` is its call for one), with a
simulated world in place of the cameras and the stages.

Set-up (SI units). The rig is :func:`daemon.kinematics.default_rig` with 985 um, 10 mm parts:
a on the lower platform (its disk centre A0 on top, axis -z), b on the upper arm (axis +z in
the rig frame, fixed; b's posture relative to a is turned by the goniometers ``arx``/``ary``).
Positions below are in the platform frame, relative to A0, z up:

* bodies: with K = 3 a second part c standing like a, its axis 2.5-3.5 mm from a's, its disk
  within +/-1 mm of a's height; with K = 4 also a gripper finger f (600 um, 10 mm) hanging
  like b, its disk 0.5-2.5 mm above a's disk, 2.5-3.5 mm from a's axis on the other side from
  c. c and f are fixed to the lower platform (as :class:`~sim_backends.world.SimWorld`'s extra
  bodies), so they move with a.
* starts and goals: b's disk centre uniform in a 6 x 6 x 6 mm box centred on A0, its axis
  angles uniform within +/-0.15 rad; a draw whose clearance to any obstacle is below the
  margin r is infeasible (the controller refuses such goals) and is redrawn, not counted. A
  start is put on the stages by :meth:`RigKinematics.axis_positions_for`.
* stages: every rig axis with :func:`~sim_backends.world.rig_dynamics` (2 mm/s, 20 mm/s^2;
  0.2 rad/s, 2 rad/s^2; +/-12.5 mm and +/-20 deg of travel; bx, by, bz in steps of 0.5 um,
  the others in :data:`~daemon.kinematics.AXIS_STEPS`). The step's velocities are jogs, reached
  at the acceleration limit (the profile of :meth:`SimAxis.jog <sim_backends.motion.SimAxis.jog>`,
  integrated in closed form over the period); positions read back, and the true bodies, are at
  the step-quantised positions (as in :class:`~sim_backends.world.SimWorld`).
* vision: white noise of 1 um on every cylinder's disk centre and 1 mrad on each component of
  its axis, on every body (:class:`~sim_backends.world.MeasurementNoise`).
* control: the daemon's step with posture control, its rate filter, and the stages' caps (top
  speed, travel as soft limits); the paper's gains with r = 300 um, 50 Hz, at most 60 s a run.
* a run has *reached* when b's true disk centre is within 20 um of the goal and its posture
  within 2 mrad; it then stops. A *collision* is a true clearance <= 0 at any step (the true
  clearance is evaluated exactly wherever the measured one is below 2 r).
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from daemon.control import axis_from_angles, paper_gains
from daemon.control.gains import ControlGains
from daemon.control.step import PIPELINE_BATCH, BodyArrays, StepMemoryBatch, StepSettings, rig_step_batch
from daemon.geometry import separation_batch
from daemon.kinematics import AXIS_STEPS, RIG_AXES, RigKinematics, apply, apply_t, default_rig
from sim_backends.world import rig_dynamics
from sim_backends.world_loop import axis_limits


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

    def kinematics(self) -> RigKinematics:
        return default_rig(diameter_a=self.diameter, diameter_b=self.diameter, length=self.length)


OBSTACLE_NAMES = ("a", "c", "f")


@dataclass(frozen=True)
class _Obstacles:
    """Per run, the K-1 bodies on the lower platform (platform frame): base (M, K1, 3), axis
    (M, K1, 3), length, diameter (K1,)."""

    base: np.ndarray
    axis: np.ndarray
    length: np.ndarray
    diameter: np.ndarray

    def subset(self, idx: np.ndarray) -> _Obstacles:
        return _Obstacles(self.base[idx], self.axis[idx], self.length, self.diameter)


def _draw_obstacles(
    cfg: MonteCarloConfig, kin: RigKinematics, rng: np.random.Generator, m: int
) -> _Obstacles:
    k1 = cfg.bodies - 1
    a = kin.body_a.cylinders[0]
    base = np.zeros((m, k1, 3))
    axis = np.zeros((m, k1, 3))
    base[:, 0] = a.base
    axis[:, 0] = a.axis
    length = np.full(k1, cfg.length)
    diameter = np.full(k1, cfg.diameter)
    phi = rng.uniform(-math.pi, math.pi, m)
    if cfg.bodies >= 3:  # part c
        rho = rng.uniform(2.5e-3, 3.5e-3, m)
        offset = np.stack([rho * np.cos(phi), rho * np.sin(phi), rng.uniform(-1e-3, 1e-3, m)], axis=1)
        base[:, 1] = a.base + offset
        axis[:, 1] = [0.0, 0.0, -1.0]
    if cfg.bodies >= 4:  # finger f
        psi = phi + rng.uniform(0.5 * math.pi, 1.5 * math.pi, m)
        rho = rng.uniform(2.5e-3, 3.5e-3, m)
        base[:, 2] = a.base + np.stack(
            [rho * np.cos(psi), rho * np.sin(psi), rng.uniform(0.5e-3, 2.5e-3, m)], axis=1
        )
        axis[:, 2] = [0.0, 0.0, 1.0]
        diameter[2] = cfg.finger_diameter
    return _Obstacles(base, axis, length, diameter)


def _clearances(
    cfg: MonteCarloConfig, obstacles: _Obstacles, base_b: np.ndarray, axis_b: np.ndarray
) -> np.ndarray:
    """(M, K-1) true signed clearances of every obstacle (as a) with b (disk centre and axis
    (M, 3), platform frame): the figure of merit, not the step's."""
    out = np.empty(obstacles.base.shape[:2])
    for k in range(obstacles.base.shape[1]):
        s = separation_batch(
            obstacles.base[:, k], obstacles.axis[:, k], obstacles.length[k], obstacles.diameter[k],
            base_b, axis_b, cfg.length, cfg.diameter,
        )  # fmt: skip
        out[:, k] = np.where(s.penetration > 0.0, -s.penetration, s.distance)
    return out


def _draw_states(cfg: MonteCarloConfig, centre: np.ndarray, rng: np.random.Generator, m: int) -> np.ndarray:
    x = np.empty((m, 5))
    x[:, :3] = centre + rng.uniform(-cfg.box_half, cfg.box_half, (m, 3))
    x[:, 3:5] = rng.uniform(-cfg.angle_half, cfg.angle_half, (m, 2))
    return x


def draw_problems(cfg: MonteCarloConfig) -> tuple[_Obstacles, np.ndarray, np.ndarray, int]:
    """Obstacles, starts and goals (platform-frame states (M, 5)) for every run, redrawing
    infeasible draws (clearance < r); returns also how many draws were redrawn."""
    rng = np.random.default_rng(cfg.seed)
    kin = cfg.kinematics()
    centre = kin.body_a.cylinders[0].base
    m = cfg.runs
    obstacles = _draw_obstacles(cfg, kin, rng, m)
    starts = _draw_states(cfg, centre, rng, m)
    goals = _draw_states(cfg, centre, rng, m)
    redrawn = 0
    for which in (starts, goals):
        bad = np.ones(m, dtype=bool)
        for _ in range(1000):
            idx = np.flatnonzero(bad)
            if idx.size == 0:
                break
            x = which[idx]
            clear = _clearances(cfg, obstacles.subset(idx), x[:, :3], axis_from_angles(x[:, 3:5])).min(axis=1)
            still_bad = clear < cfg.margin
            bad[:] = False
            bad[idx[still_bad]] = True
            redrawn += int(still_bad.sum())
            which[idx[still_bad]] = _draw_states(cfg, centre, rng, int(still_bad.sum()))
        else:  # pragma: no cover - the box is mostly free space
            raise RuntimeError("could not draw feasible starts/goals")
    return obstacles, starts, goals, redrawn


@dataclass(frozen=True)
class _Stages:
    """The rig's axes as (7,) arrays in RIG_AXES order: top speed, acceleration, step, travel."""

    max_velocity: np.ndarray
    max_acceleration: np.ndarray
    step: np.ndarray
    hard_min: np.ndarray
    hard_max: np.ndarray

    def read(self, p: np.ndarray) -> np.ndarray:
        """Positions (M, 7) as the controllers report them: whole steps."""
        return np.round(p / self.step) * self.step

    def jog(
        self, p: np.ndarray, v: np.ndarray, command: np.ndarray, dt: float
    ) -> tuple[np.ndarray, np.ndarray]:
        """Positions and velocities (M, 7) ``dt`` s after jogging at ``command``: the velocity
        ramps to it (clipped to the top speed) at the acceleration limit, then holds; an axis
        reaching its travel's end stops there."""
        target = np.clip(command, -self.max_velocity, self.max_velocity)
        dv = target - v
        ramp = np.minimum(np.abs(dv) / self.max_acceleration, dt)
        acc = np.copysign(self.max_acceleration, dv)
        v_end = np.where(ramp < dt, target, v + acc * ramp)
        p_new = p + v * ramp + 0.5 * acc * ramp * ramp + v_end * (dt - ramp)
        out = (p_new < self.hard_min) | (p_new > self.hard_max)
        return np.clip(p_new, self.hard_min, self.hard_max), np.where(out, 0.0, v_end)


def _stages(cfg: MonteCarloConfig) -> tuple[_Stages, dict]:
    steps = dict(AXIS_STEPS, bx=cfg.step, by=cfg.step, bz=cfg.step)
    dynamics = rig_dynamics(
        cfg.max_velocity, cfg.max_acceleration, cfg.max_rate, cfg.max_angular_acceleration, steps=steps
    )
    arrays = [np.array([getattr(dynamics[a], f) for a in RIG_AXES]) for f in _Stages.__dataclass_fields__]
    return _Stages(*arrays), dynamics


class _World:
    """The simulated rigs' bodies: b held by the upper arm's axes, a (and c, f) on the lower
    platform, measured with white noise (rig frame)."""

    def __init__(self, cfg: MonteCarloConfig, kin: RigKinematics, rng: np.random.Generator) -> None:
        self.cfg, self.kin, self.rng = cfg, kin, rng
        b = kin.body_b.cylinders[0]
        self.b_base, self.b_axis = b.base, b.axis

    def true_b(self, q: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """b at axis positions q (M, 7): its platform-frame disk centre, axis and state."""
        R = self.kin.platform_rotations(q)
        base = self.b_base + q[:, 0:3]
        axis = np.broadcast_to(self.b_axis, base.shape)
        state = self.kin.states_of(base, axis, q)
        return state[:, :3], apply_t(R, axis), state

    def measure(self, q: np.ndarray, obstacles: _Obstacles) -> dict[str, BodyArrays]:
        """The bodies as noisy vision reports them (rig frame), in the order a, b, c, f."""
        cfg = self.cfg
        m = q.shape[0]
        R = self.kin.platform_rotations(q)
        origin = self.kin.platform_origins(q)
        k1 = obstacles.base.shape[1]
        base = np.empty((m, k1 + 1, 3))
        axis = np.empty((m, k1 + 1, 3))
        for k in range(k1):
            slot = 0 if k == 0 else k + 1
            base[:, slot] = origin + apply(R, obstacles.base[:, k])
            axis[:, slot] = apply(R, obstacles.axis[:, k])
        base[:, 1] = self.b_base + q[:, 0:3]
        axis[:, 1] = self.b_axis
        base += self.rng.normal(0.0, cfg.noise_position, base.shape)
        axis += self.rng.normal(0.0, cfg.noise_angle, axis.shape)
        axis /= np.linalg.norm(axis, axis=-1, keepdims=True)  # vision reports unit axes
        length = np.full(1, cfg.length)
        out = {"a": BodyArrays(base[:, 0:1], axis[:, 0:1], length, obstacles.diameter[0:1])}
        out["b"] = BodyArrays(base[:, 1:2], axis[:, 1:2], length, np.full(1, cfg.diameter))
        for k in range(1, k1):
            out[OBSTACLE_NAMES[k]] = BodyArrays(
                base[:, k + 1 : k + 2], axis[:, k + 1 : k + 2], length, obstacles.diameter[k : k + 1]
            )
        return out


def _start_positions(kin: RigKinematics, starts: np.ndarray) -> np.ndarray:
    """Axis positions (M, 7) that put b at each start state (platform frame)."""
    return np.array([[q[a] for a in RIG_AXES] for q in (kin.axis_positions_for(x) for x in starts)])


def run_monte_carlo(
    cfg: MonteCarloConfig, progress: Callable[[int, int, int], None] | None = None
) -> dict[str, object]:
    """Run the campaign; returns the JSON figures (``runs``, ``collisions``, ``reached``,
    ``min_clearance_m``, ``median_time_to_goal_s``, ..., ``pipeline``: the step run).
    ``progress(done, total, step)`` is called every 25 steps."""
    wall = time.perf_counter()
    gains = cfg.control_gains()
    kin = cfg.kinematics()
    obstacles, starts, goals, redrawn = draw_problems(cfg)
    stages, dynamics = _stages(cfg)
    settings = StepSettings(kin, gains, "b", control_posture=True, axis_limits=axis_limits(dynamics))
    world = _World(cfg, kin, np.random.default_rng([cfg.seed, 1]))
    m = cfg.runs
    steps = int(round(cfg.max_time / cfg.dt))

    ids = np.arange(m)  # run index of each active slot
    p = _start_positions(kin, starts)
    v = np.zeros_like(p)
    memory = StepMemoryBatch.initial(m)
    obs = obstacles
    goal = goals
    collided = np.zeros(m, dtype=bool)
    min_clear = np.full(m, np.inf)
    time_to_goal = np.full(m, np.nan)
    stuck_runs = np.zeros(m, dtype=bool)
    compute_s = 0.0

    for k in range(steps):
        if ids.size == 0:
            break
        q = stages.read(p)
        measured = world.measure(q, obs)
        t0 = time.perf_counter()
        out, memory = rig_step_batch(settings, measured, q, goal, cfg.dt, memory)
        compute_s += time.perf_counter() - t0
        stuck_runs[ids[out.stuck]] = True
        p, v = stages.jog(p, v, out.axis_velocities, cfg.dt)
        # truth after the move: exact clearance wherever the measured one is close
        base_b, axis_b, state = world.true_b(stages.read(p))
        measured_clear = out.obstacles.clearance.min(axis=1)
        close = np.flatnonzero(measured_clear < 2.0 * gains.margin)
        true_clear = measured_clear.copy()
        if close.size:
            true_clear[close] = _clearances(cfg, obs.subset(close), base_b[close], axis_b[close]).min(axis=1)
        min_clear[ids] = np.minimum(min_clear[ids], true_clear)
        collided[ids] |= true_clear <= 0.0
        # reached?
        err_pos = np.linalg.norm(state[:, :3] - goal[:, :3], axis=1)
        cos_ang = np.einsum("ij,ij->i", axis_b, axis_from_angles(goal[:, 3:5]))
        done = (err_pos < cfg.reach_position) & (np.arccos(np.clip(cos_ang, -1.0, 1.0)) < cfg.reach_posture)
        time_to_goal[ids[done]] = (k + 1) * cfg.dt
        if np.any(done):
            keep = ~done
            ids, p, v, goal = ids[keep], p[keep], v[keep], goal[keep]
            obs = obs.subset(keep)
            memory = memory.subset(keep)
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
        "pipeline": PIPELINE_BATCH,
    }

"""The paper's two scenarios (section V) as simulated worlds.

Mapping of the paper's image-offset coordinates to the stage frame: ``[du_i, dv_i, du_j]`` are
b's offsets from a in camera i (horizontal, vertical) and camera j (horizontal); the cameras
look horizontally along roughly orthogonal directions, so we take camera i's horizontal as x,
camera j's horizontal as y and the vertical as z, up positive:
``(x, y, z) = (du_i, du_j, dv_i)``. With z up, "b initialised lower" (section V-B) puts b's
disk below a's top face, beside a, as the paper describes, and the straight path of V-A runs
through a, as the paper says it does (with dv_i down-positive it would not). The posture
vectors of V-A are taken as Cartesian (x, y, z) components: read in the image order their
goal would lie inside the margin. The offsets are of b's disk centre from a's disk centre.

Lengths (not in the paper, whose bodies run out of view): 20 mm for V-A's 4 and 5 mm bodies,
10 mm for V-B's 985 um parts; long enough that the far disks never come near.

On the rig, b's posture is fixed and a's platform tilts, so V-A's change of relative posture
is made by the goniometers (given a +/-80 deg travel here; the real ones have far less) and
V-B keeps the postures, as the paper does.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from daemon.control import ControlGains, angles_from_axis, paper_gains
from daemon.geometry.types import Body, Cylinder
from daemon.kinematics import RIG_AXES, RigKinematics
from sim_backends.world import MeasurementNoise, SimClock, SimWorld, rig_dynamics
from sim_backends.world_loop import (
    LoopTrace,
    closest_pair,
    run_closed_loop,
    straight_line_min_clearance,
    summarise,
)

MM = 1e-3
UM = 1e-6


def image_offset_to_stage(du_i: float, dv_i: float, du_j: float) -> np.ndarray:
    """The paper's ``[du_i, dv_i, du_j]`` -> stage-frame (x, y, z), same unit."""
    return np.array([du_i, du_j, dv_i], dtype=float)


def axis_from_image_angles(phi_i: float, phi_j: float, up: bool) -> np.ndarray:
    """A 3-D axis from its angles to the image horizontal in cameras i (x-z) and j (y-z)
    (rad): tan(phi_i) = d_z/d_x, tan(phi_j) = d_z/d_y; ``up`` picks the sign of d_z."""
    d = np.array([1.0 / math.tan(phi_i), 1.0 / math.tan(phi_j), 1.0])
    d /= np.linalg.norm(d)
    return d if up else -d


@dataclass
class Scenario:
    """A ready world plus what the loop and the figures need (states in the platform frame)."""

    name: str
    world: SimWorld
    clock: SimClock
    start: np.ndarray
    goal: np.ndarray
    gains: ControlGains
    dt: float
    steps: int
    obstacles: tuple[Body, ...]  # in the platform frame (static there)
    b_cylinder: Cylinder
    noise: MeasurementNoise

    def straight_line_min_clearance(self) -> float:
        return straight_line_min_clearance(self.obstacles, self.b_cylinder, self.start.copy(), self.goal)


def _build(
    name: str,
    diameter_a: float,
    diameter_b: float,
    length: float,
    axis_a: np.ndarray,
    axis_b_start: np.ndarray,
    offset_start: np.ndarray,
    axis_b_goal: np.ndarray,
    offset_goal: np.ndarray,
    gains: ControlGains,
    dt: float,
    steps: int,
    dynamics: dict,
    noise: MeasurementNoise,
    seed: int,
    pivot_depth: float,
) -> Scenario:
    """a's disk centre is the stage origin (at the start); offsets are stage-frame vectors
    from a's disk centre to b's; axes are stage-frame directions at the start."""
    # Platform frame: origin at the centre of rotation, pivot_depth below a's disk, with the
    # platform tilted so that a's axis is axis_a; b's rig axis is axis_b_start (fixed).
    a_plat = Body("a", (Cylinder([0.0, 0.0, pivot_depth], [0.0, 0.0, -1.0], length, diameter_a),))
    b_rig = Body("b", (Cylinder(offset_start, axis_b_start, length, diameter_b),))
    # Tilt the platform: find arx, ary with R (-z) = axis_a.
    target = -np.asarray(axis_a, dtype=float) / np.linalg.norm(axis_a)
    ary = math.atan2(target[0], target[2])
    arx = math.asin(-target[1])
    q0 = {n: 0.0 for n in RIG_AXES}
    q0.update(arx=arx, ary=ary)
    R = RigKinematics.platform_rotation(q0)
    # Put a's disk at the stage origin: pivot = -R a_disk.
    pivot = -R @ np.array([0.0, 0.0, pivot_depth])
    kin = RigKinematics(a_plat, b_rig, pivot)
    clock = SimClock()
    world = SimWorld(kin, dynamics, q0, clock=clock, seed=seed, noise=noise)
    start = kin.relative_state(q0)
    a_disk = np.array([0.0, 0.0, pivot_depth])
    goal_rel_axis = R.T @ (np.asarray(axis_b_goal, dtype=float) / np.linalg.norm(axis_b_goal))
    goal = np.concatenate(
        [a_disk + R.T @ np.asarray(offset_goal, dtype=float), angles_from_axis(goal_rel_axis)]
    )
    return Scenario(
        name=name,
        world=world,
        clock=clock,
        start=start,
        goal=goal,
        gains=gains,
        dt=dt,
        steps=steps,
        obstacles=(a_plat,),
        b_cylinder=kin.body_b.cylinders[0],
        noise=noise,
    )


def paper_scenario(noise: bool = False, seed: int = 0) -> Scenario:
    """Section V-A: D_a = 4 mm, D_b = 5 mm, 500 steps of 0.1 s, the paper's gains, r = 0.5 mm.
    Noise (``noise=True``): 10 um on positions and 2 mrad on axis components, white."""
    n = MeasurementNoise(10 * UM, 2e-3) if noise else MeasurementNoise()
    dyn = rig_dynamics(
        linear_velocity=20 * MM,
        linear_acceleration=200 * MM,
        rotary_velocity=2.0,
        rotary_acceleration=20.0,
        linear_travel=60 * MM,
        rotary_travel=math.radians(80),
    )
    return _build(
        "paper",
        4 * MM,
        5 * MM,
        20 * MM,
        axis_a=np.array([0.0, 0.0, -1.0]),
        axis_b_start=np.array([-1.0, 1.0, 1.0]),
        offset_start=image_offset_to_stage(-3.5, -3.0, -4.0) * MM,
        axis_b_goal=np.array([0.0, 2.0, 1.0]),
        offset_goal=image_offset_to_stage(2.0, -2.0, 4.0) * MM,
        gains=paper_gains(0.5 * MM),
        dt=0.1,
        steps=500,
        dynamics=dyn,
        noise=n,
        seed=seed,
        pivot_depth=0.0,
    )


def experiment_scenario(noise: bool = True, seed: int = 0) -> Scenario:
    """Section V-B: 985 um parts, r = 700 um, 50 Hz for 20 s, fixed postures from the image
    angles phi_ai = 91.5, phi_aj = 93, phi_bi = 85.1, phi_bj = 84.6 deg; Suruga-like stages
    (2 mm/s, 20 mm/s^2, 0.5 um steps); vision noise 1 um / 1 mrad unless ``noise=False``."""
    n = MeasurementNoise(1 * UM, 1e-3) if noise else MeasurementNoise()
    axis_a = axis_from_image_angles(math.radians(91.5), math.radians(93.0), up=False)
    axis_b = axis_from_image_angles(math.radians(85.1), math.radians(84.6), up=True)
    return _build(
        "experiment",
        985 * UM,
        985 * UM,
        10 * MM,
        axis_a=axis_a,
        axis_b_start=axis_b,
        offset_start=image_offset_to_stage(-1619.0, -1569.0, 1314.0) * UM,
        axis_b_goal=axis_b,
        offset_goal=image_offset_to_stage(0.0, 1000.0, 0.0) * UM,
        gains=paper_gains(700 * UM),
        dt=0.02,
        steps=1000,
        dynamics=rig_dynamics(),
        noise=n,
        seed=seed,
        pivot_depth=5 * MM,
    )


def run_scenario(scenario: Scenario, disturbed: bool = False) -> tuple[LoopTrace, dict[str, object]]:
    """Run it; ``disturbed`` adds two pushes of b toward a at 0.5 s and 1.5 s lasting 0.1 s,
    each closing 50 % and 80 % of the clearance it finds (the paper's pushes "scale with the
    distance"; 75 N and 118 N have no meaning in a kinematic simulation)."""
    world = scenario.world
    pushes = {0.5: 0.5, 1.5: 0.8} if disturbed else {}
    done: set[float] = set()

    def before_step(k: int, t: float) -> None:
        for at, fraction in pushes.items():
            if at not in done and t >= at - 1e-9:
                done.add(at)
                q = world.axis_positions()
                truth = world.true_bodies(q)
                sep, _ = closest_pair(truth["a"], truth["b"])
                clearance = max(sep.distance, 0.0)
                world.push(-np.asarray(sep.normal) * fraction * clearance / 0.1, 0.1)

    straight = scenario.straight_line_min_clearance()
    trace = run_closed_loop(
        world,
        scenario.clock,
        scenario.goal,
        scenario.gains,
        scenario.dt,
        scenario.steps,
        before_step=before_step,
    )
    summary = summarise(trace, scenario.goal, straight)
    summary.update(
        scenario=scenario.name,
        dt_s=scenario.dt,
        margin_m=scenario.gains.margin,
        disturbed=disturbed,
        noise_position_sigma_m=scenario.noise.position_sigma,
        noise_angle_sigma_rad=scenario.noise.angle_sigma,
    )
    return trace, summary

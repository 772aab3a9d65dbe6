"""The batched control step (``rig_step_batch``, the Monte Carlo's) is the loop's ``rig_step``
element by element: M random rigs stepped together give, bit for bit, what each rig gives
stepped alone, over several steps (so the memories, the rate filter and the law's stuck
timers evolve the same way too)."""

from __future__ import annotations

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from daemon.control.gains import paper_gains
from daemon.control.step import (
    AxisLimit,
    BodyArrays,
    StepMemory,
    StepMemoryBatch,
    StepSettings,
    cap_velocities,
    cap_velocity,
    rig_step,
    rig_step_batch,
)
from daemon.geometry.bodies import body_separations
from daemon.geometry.types import Body, Cylinder
from daemon.kinematics import RIG_AXES, default_rig
from tests.depth import examples

MM = 1e-3
STEPS = 4
DT = 0.02


def _rig_bodies(rng: np.random.Generator, m: int, layout: tuple[int, ...], order: tuple[str, ...]) -> list:
    """M rigs' bodies (rig frame) by name in ``order``: body i has layout[i] cylinders of the
    same sizes in every rig, placed at random within a few mm (so that pairs come within the
    margin, touch or overlap)."""
    sizes = [[(rng.uniform(1, 6) * MM, rng.uniform(0.3, 1.5) * MM) for _ in range(n)] for n in layout]
    rigs = []
    for _ in range(m):
        bodies = {}
        for name, cyls in zip(order, sizes, strict=True):
            bodies[name] = Body(
                name,
                tuple(
                    Cylinder(rng.uniform(-2, 2, 3) * MM, rng.normal(size=3) + [0.0, 0.0, 2.0], length, dia)
                    for length, dia in cyls
                ),
            )
        rigs.append(bodies)
    return rigs


def _jiggle(rng: np.random.Generator, rigs: list) -> list:
    """Every body moved by up to 50 um and turned a little (the next measurement)."""
    return [
        {
            name: Body(name, tuple(c.moved(c.base + rng.uniform(-50, 50, 3) * 1e-6,
                                           c.axis + rng.normal(0.0, 0.01, 3)) for c in body.cylinders))
            for name, body in bodies.items()
        }
        for bodies in rigs
    ]  # fmt: skip


def _batch(rigs: list) -> dict[str, BodyArrays]:
    names = list(rigs[0])
    return {
        name: BodyArrays(
            np.array([[c.base for c in r[name].cylinders] for r in rigs]),
            np.array([[c.axis for c in r[name].cylinders] for r in rigs]),
            np.array([c.length for c in rigs[0][name].cylinders]),
            np.array([c.diameter for c in rigs[0][name].cylinders]),
        )
        for name in names
    }


def _same(a: np.ndarray, b: np.ndarray) -> bool:
    return np.array_equal(np.asarray(a), np.asarray(b))


@settings(max_examples=examples(60), deadline=None)
@given(
    st.integers(1, 5),
    st.sampled_from([(1, 1), (2, 1), (1, 2), (2, 2, 1), (1, 1, 1, 1)]),
    st.booleans(),
    st.booleans(),
    st.booleans(),
    st.integers(0, 2**32 - 1),
)
def test_the_batched_step_is_the_loops_step_element_by_element(
    m: int, layout: tuple[int, ...], b_first: bool, posture: bool, capped: bool, seed: int
) -> None:
    rng = np.random.default_rng(seed)
    others = ("a", "c", "f")[: len(layout) - 1]
    order = ("b", *others) if b_first else (others[0], "b", *others[1:])  # b first exercises the flip
    rigs = _rig_bodies(rng, m, layout, order)
    kin = default_rig()
    limits = {"bx": AxisLimit(-1 * MM, 1 * MM, 0.5e-3), "ary": AxisLimit(-0.1, 0.1, 0.05)} if capped else {}
    cfg = StepSettings(kin, paper_gains(0.5 * MM), "b", control_posture=posture, axis_limits=limits)
    goals = np.concatenate([rng.uniform(-3, 3, (m, 3)) * MM, rng.uniform(-0.2, 0.2, (m, 2))], axis=1)
    q = np.zeros((m, len(RIG_AXES)))
    q[:, :4] = rng.uniform(-1, 1, (m, 4)) * MM
    q[:, 4:7] = rng.uniform(-0.2, 0.2, (m, 3))
    loop_memory = [StepMemory() for _ in range(m)]
    given_memory = [StepMemory() for _ in range(m)]
    batch_memory = StepMemoryBatch.initial(m)
    for _ in range(STEPS):
        out, batch_memory = rig_step_batch(cfg, _batch(rigs), q, goals, DT, batch_memory)
        for i, bodies in enumerate(rigs):
            positions = dict(zip(RIG_AXES, q[i].tolist(), strict=True))
            one, loop_memory[i] = rig_step(cfg, bodies, positions, goals[i], DT, loop_memory[i])
            # the loop's way: with the pairs it computed for its hazard check
            pairs = body_separations(list(bodies.values()))
            loop, given_memory[i] = rig_step(cfg, bodies, positions, goals[i], DT, given_memory[i], pairs)
            for step in (one, loop):
                for part in ("u_a", "u_r", "u_s", "u_d", "u", "state", "rate"):
                    assert _same(getattr(step, part), getattr(out, part)[i]), part
                assert _same([step.axis_velocities[a] for a in RIG_AXES], out.axis_velocities[i])
                assert (step.repulsion_active, step.stuck, step.contact) == (
                    out.repulsion_active[i], out.stuck[i], out.contact[i],
                )  # fmt: skip
                assert len(step.obstacles) == len(others)
                for k, obstacle in enumerate(step.obstacles):
                    sep = obstacle.separation
                    assert sep.distance == out.obstacles.distance[i, k]
                    assert sep.penetration == out.obstacles.penetration[i, k]
                    assert _same(sep.normal, out.obstacles.normal[i, k])
                    assert _same(sep.point_b, out.obstacles.point_b[i, k])
                    assert _same(sep.point_a, out.obstacles.point_obstacle[i, k])
                    assert _same(obstacle.axis, out.obstacles.axis[i, k])
                    assert _same(obstacle.base, out.obstacles.base[i, k])
        for mem in (loop_memory, given_memory):
            for i in range(m):
                law, batch_law = mem[i].law, batch_memory.law
                assert law is not None
                for f in ("stuck", "blocked_time", "free_time", "best_error", "since_progress"):
                    assert _same(getattr(law, f)[0], getattr(batch_law, f)[i]), f
                assert _same(mem[i].state, batch_memory.state[i]) and _same(mem[i].rate, batch_memory.rate[i])
        # the next measurement and stage positions (the memories carry over)
        rigs = _jiggle(rng, rigs)
        q = q + out.axis_velocities * DT


def test_the_batch_covers_what_the_law_does_near_bodies() -> None:
    """The random rigs of the property above do reach the law's interesting branches (repulsion
    and contact), so its equality is not only about free motion."""
    rng = np.random.default_rng(1)
    rigs = _rig_bodies(rng, 200, (2, 1), ("a", "b"))
    cfg = StepSettings(default_rig(), paper_gains(0.5 * MM), "b", control_posture=True)
    out, _ = rig_step_batch(cfg, _batch(rigs), np.zeros((200, 7)), np.zeros((200, 5)), DT,
                            StepMemoryBatch.initial(200))  # fmt: skip
    assert out.repulsion_active.mean() > 0.2 and out.contact.mean() > 0.05


def test_subset_keeps_the_chosen_rigs_memories() -> None:
    rng = np.random.default_rng(2)
    rigs = _rig_bodies(rng, 4, (1, 1), ("a", "b"))
    cfg = StepSettings(default_rig(), paper_gains(0.5 * MM), "b")
    q = np.zeros((4, 7))
    _, memory = rig_step_batch(cfg, _batch(rigs), q, np.zeros((4, 5)), DT, StepMemoryBatch.initial(4))
    keep = np.array([True, False, False, True])
    part = memory.subset(keep)
    assert part.state is not None and memory.state is not None
    assert _same(part.state, memory.state[keep]) and _same(part.law.best_error, memory.law.best_error[keep])
    # the next measurements: the kept rigs alone, from their own memories, step as in the full batch
    moved = _jiggle(rng, rigs)
    out_full, _ = rig_step_batch(cfg, _batch(moved), q, np.zeros((4, 5)), DT, memory)
    out_part, _ = rig_step_batch(cfg, _batch([moved[0], moved[3]]), q[keep], np.zeros((2, 5)), DT, part)
    assert _same(out_part.u, out_full.u[keep]) and _same(out_part.rate, out_full.rate[keep])
    assert np.any(out_full.rate != 0.0)  # the rate came from the remembered states


@settings(max_examples=examples(100), deadline=None)
@given(
    st.floats(-1e-2, 1e-2) | st.sampled_from([float("nan"), float("inf")]),
    st.floats(-2 * MM, 2 * MM) | st.none(),
)
def test_the_one_axis_cap_is_the_array_cap(velocity: float, position: float | None) -> None:
    limit = AxisLimit(-1 * MM, 1 * MM, 2e-3)
    v, clipped = cap_velocity(velocity, position, limit, 0.1)
    positions = None if position is None else np.array([position, 0.0])
    va, ca = cap_velocities(np.array([velocity, 0.0]), positions, -1 * MM, 1 * MM, 2e-3, 0.1)
    assert v == va[0] and clipped == bool(ca[0])

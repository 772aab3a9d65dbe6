"""The faults the soak injects, built on the simulated rig's fault knobs only
(:class:`sim_backends.emulators.base.EmulatorFaults`, ``SimAxis.stuck``, the cameras'
``stopped`` (truth) or ``stall`` (rendered) / ``frozen`` / ``drop_every``, and the vision's
``jump`` / ``reject`` / ``hide``: the truth vision's own, or :class:`tests.soak.knobbed_vision.
KnobbedVision` over daemon.vision on rendered frames).

Each :class:`FaultSpec` says how to set and clear its knob, which text the loop's hazard
message must contain (``needle``), and what the operator expects:

* ``HOLD_LATCHED``: hold in the cycle the fault is first seen, an event naming it, and after
  the knob is cleared an operator ``Resume`` (retried while refused) gets the rig running;
* ``HOLD_AUTO``: hold + event as above, then the rig resumes by itself once healthy;
* ``TOLERATED``: the loop rides through it (e.g. one frame in three lost); no hold is needed,
  but the rig must be running once the knob is cleared.
"""

from __future__ import annotations

import dataclasses
import math
import random
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

HOLD_LATCHED = "hold, operator resume"
HOLD_AUTO = "hold, automatic resume"
TOLERATED = "tolerated"

#: The upper arm's linear axes (the ones the servo moves; a stuck one must be detected).
B_AXES = ("bx", "by", "bz")


@dataclass
class Injection:
    """One armed fault: what was done, how to undo it, what the loop must say."""

    kind: str
    detail: str
    needle: str
    expect: str
    hold_s: float  # how long the knob stays set (s)
    clear: Callable[[], None]


@dataclass(frozen=True)
class FaultSpec:
    """A kind of fault. ``arm(sim, rng, snapshot)`` sets the knob and returns the
    :class:`Injection`, or ``None`` when the fault cannot be provoked right now (e.g. a stuck
    axis while b is nearly at rest, which no following check could notice)."""

    kind: str
    arm: Callable[[Any, random.Random, Any], Injection | None]


def _stage(sim: Any, rng: random.Random) -> str:
    # Half the link faults hit the upper arm (it carries b); the rest any other controller,
    # which the servo polls (lift, goniometers, rotation stage) but may never move.
    others = sorted(n for n in sim.emulators if n != "upper")
    if "upper" not in sim.emulators or (others and rng.random() < 0.5):
        return rng.choice(others)
    return "upper"


def _link_knob(knob: str) -> Callable[[Any, random.Random, Any], Injection]:
    def arm(sim: Any, rng: random.Random, snap: Any) -> Injection:
        # Any controller, the idle ones too: the drivers probe an idle controller with a no-op
        # command, so one refusing commands while nothing is asked of it is noticed as well.
        stage = _stage(sim, rng)
        faults = sim.emulators[stage].faults
        setattr(faults, knob, True)
        return Injection(
            f"serial {knob}",
            f"{knob} on {stage}",
            f"device fault on {stage}",
            HOLD_LATCHED,
            rng.uniform(0.3, 1.5),
            lambda: setattr(faults, knob, False),
        )

    return arm


def _disconnect(sim: Any, rng: random.Random, snap: Any) -> Injection:
    stage = _stage(sim, rng)
    faults = sim.emulators[stage].faults
    faults.disconnected = True
    # Short: an unplugged controller goes on with its last jog (only a hardware e-stop stops it).
    return Injection(
        "disconnect",
        f"{stage} unplugged",
        f"device fault on {stage}",
        HOLD_LATCHED,
        rng.uniform(0.15, 0.4),
        lambda: setattr(faults, "disconnected", False),
    )


def _latency_beyond_timeout(sim: Any, rng: random.Random, snap: Any) -> Injection:
    stage = _stage(sim, rng)
    faults = sim.emulators[stage].faults
    faults.latency = rng.uniform(0.7, 1.2)  # the drivers' reply timeout is 0.5 s
    return Injection(
        "serial latency > timeout",
        f"{faults.latency * 1e3:.0f} ms replies on {stage}",
        f"device fault on {stage}",
        HOLD_LATCHED,
        rng.uniform(0.5, 1.5),
        lambda: setattr(faults, "latency", 0.0),
    )


def _latency_small(sim: Any, rng: random.Random, snap: Any) -> Injection:
    stage = _stage(sim, rng)
    faults = sim.emulators[stage].faults
    faults.latency = rng.uniform(0.005, 0.03)
    return Injection(
        "serial latency (small)",
        f"{faults.latency * 1e3:.0f} ms replies on {stage}",
        "",
        TOLERATED,
        rng.uniform(1.0, 3.0),
        lambda: setattr(faults, "latency", 0.0),
    )


def _camera_knob(knob: str, message: str) -> Callable[[Any, random.Random, Any], Injection]:
    def arm(sim: Any, rng: random.Random, snap: Any) -> Injection:
        name = rng.choice(sorted(sim.cameras))
        cam = sim.cameras[name]
        # A rendered SimCamera stalls (exposures go on, nothing arrives); a truth camera stops.
        real_knob = "stall" if knob == "stopped" and hasattr(cam, "stall") else knob
        setattr(cam, real_knob, True)
        return Injection(
            f"camera {knob}",
            f"camera {name} {real_knob}",
            f"{message} from camera {name}",
            HOLD_AUTO,
            rng.uniform(0.2, 1.5),
            lambda: setattr(cam, real_knob, False),
        )

    return arm


def _dropped_frames(sim: Any, rng: random.Random, snap: Any) -> Injection:
    name = rng.choice(sorted(sim.cameras))
    cam = sim.cameras[name]
    cam.drop_every = rng.choice((3, 4, 5))
    return Injection(
        "dropped frames",
        f"camera {name} loses one frame in {cam.drop_every}",
        "",
        TOLERATED,
        rng.uniform(1.0, 3.0),
        lambda: setattr(cam, "drop_every", 0),
    )


def _stuck_axis(sim: Any, rng: random.Random, snap: Any) -> Injection | None:
    # Only an axis asked to move well above the following check's 5 % threshold can be caught.
    speeds = {n: abs(snap.axes[n].velocity_command) for n in B_AXES if n in snap.axes}
    if not speeds:
        return None
    name = max(speeds, key=speeds.__getitem__)
    if speeds[name] < 0.25 * sim.config.axes[name].max_velocity:
        return None
    axis = sim.axes[name]
    axis.stuck = True
    controller = sim.controllers[sim.config.axes[name].stage]
    back = -math.copysign(20e-6, snap.axes[name].velocity_command)

    def clear() -> None:
        # The operator's remedy: free the axis and jog it (a resume needs to see it move).
        axis.stuck = False
        controller.move_by({name: back})

    return Injection(
        "stuck axis",
        f"axis {name} stuck at {speeds[name] * 1e6:.0f} um/s commanded",
        f"axis {name} does not follow its commands",
        HOLD_LATCHED,
        rng.uniform(0.3, 1.0),
        clear,
    )


def _limit_switch(sim: Any, rng: random.Random, snap: Any) -> Injection | None:
    # A switch mis-set inside the travel (or a part fouling it) just ahead of a moving b axis.
    # The operator's remedy: remove the cause, jog the axis back off the switch, resume.
    speeds = {n: snap.axes[n].velocity_command for n in B_AXES if n in snap.axes}
    if not speeds:
        return None
    name = max(speeds, key=lambda n: abs(speeds[n]))
    v = speeds[name]
    if abs(v) < 0.25 * sim.config.axes[name].max_velocity:
        return None
    axis = sim.axes[name]
    original = axis.limits
    ahead = rng.uniform(20e-6, 60e-6)
    side = "max" if v > 0 else "min"
    if side == "max":
        axis.limits = dataclasses.replace(original, hard_max=axis.position + ahead)
    else:
        axis.limits = dataclasses.replace(original, hard_min=axis.position - ahead)
    controller = sim.controllers[sim.config.axes[name].stage]
    done = []

    def clear() -> None:
        if done:
            return
        done.append(True)
        axis.limits = original
        controller.move_by({name: -math.copysign(2 * ahead, v)})

    return Injection(
        "limit switch",
        f"{side} switch of {name} {ahead * 1e6:.0f} um ahead",
        f"axis {name} hit its {side} limit switch",
        HOLD_LATCHED,
        rng.uniform(0.3, 1.0),
        clear,
    )


def _pose_jump(sim: Any, rng: random.Random, snap: Any) -> Injection | None:
    if sim.controlled_body in getattr(sim.vision, "occluded_now", ()):
        return None  # hidden in a view, carried on its stages: no measurement to corrupt
    limit = sim.config.limits.max_pose_jump_m
    direction = [rng.gauss(0.0, 1.0) for _ in range(3)]
    norm = sum(x * x for x in direction) ** 0.5 or 1.0
    size = rng.uniform(1.3, 3.0) * limit
    jump = tuple(size * x / norm for x in direction)
    sim.vision.knobs.jump = jump  # one measurement only (the knob resets itself)
    body = sim.controlled_body
    return Injection(
        "pose jump",
        f"body {body} measured {size * 1e6:.0f} um off for one cycle",
        f"pose jump of body {body}",
        HOLD_AUTO,
        0.0,
        lambda: None,
    )


def _rejected(sim: Any, rng: random.Random, snap: Any) -> Injection:
    reason = f"soak: edge-fit residual {rng.uniform(0.6, 2.0):.1f} px"
    knobs = sim.vision.knobs
    knobs.reject = reason
    return Injection(
        "rejected measurement",
        reason,
        "rejected measurement: soak",
        HOLD_AUTO,
        rng.uniform(0.2, 1.0),
        lambda: setattr(knobs, "reject", None),
    )


def _body_lost(sim: Any, rng: random.Random, snap: Any) -> Injection:
    name = rng.choice(sorted(snap.bodies))
    knobs = sim.vision.knobs
    knobs.hide = name
    return Injection(
        "body lost",
        f"body {name} not found by vision",
        f"body {name} not measured",
        HOLD_AUTO,
        rng.uniform(0.2, 1.0),
        lambda: setattr(knobs, "hide", None),
    )


CATALOG: tuple[FaultSpec, ...] = (
    FaultSpec("serial timeout", _link_knob("no_reply")),
    FaultSpec("serial garble", _link_knob("garble")),
    FaultSpec("serial truncate", _link_knob("truncate")),
    FaultSpec("serial reject", _link_knob("reject")),
    FaultSpec("serial latency > timeout", _latency_beyond_timeout),
    FaultSpec("serial latency (small)", _latency_small),
    FaultSpec("disconnect", _disconnect),
    FaultSpec("camera frame timeout", _camera_knob("stopped", "stale frame")),
    FaultSpec("camera frozen", _camera_knob("frozen", "frozen frame")),
    FaultSpec("dropped frames", _dropped_frames),
    FaultSpec("stuck axis", _stuck_axis),
    FaultSpec("limit switch", _limit_switch),
    FaultSpec("pose jump", _pose_jump),
    FaultSpec("rejected measurement", _rejected),
    FaultSpec("body lost", _body_lost),
)

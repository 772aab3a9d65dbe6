"""The declared interfaces of the rig: what the 50 Hz loop, the sinks and the composition root
(``microrig run``) are written against, and the values that cross them. The loop runs with
fakes in tests and with :mod:`daemon.vision`, :mod:`daemon.control`, :mod:`drivers` and the
simulators on the rig; each satisfies these Protocols structurally (the strict type check of
``make lint`` holds them to it), so nobody probes an object for what it might have.

* values: :class:`Goal`, :class:`Measurement`, :class:`OccludedBody`, :class:`ControlStep`, and
  the arrays they carry (:data:`FloatArray`, :data:`ImageArray`);
* a camera and its frames: :class:`FrameLike`, :class:`FrameSource` (what the loop reads),
  :class:`Camera` (a rig's camera, frames with pixels for the sinks);
* a stage controller: :class:`Stage`, :class:`StageState`, :class:`AxisState`;
* vision, geometry, control: :class:`PoseEstimator`, :class:`SeparationsFn`, :class:`ControlLaw`;
* the output: :class:`Sink`; and the whole rig: :class:`Rig` (``SimRig``, ``HardwareRig``).

Layering (``.importlinter``): ports is the lowest of the daemon's layers but one, the
geometry. It imports nothing of the daemon but the geometry's value types
(:mod:`daemon.geometry.types`, and its separations for typing only), and the geometry imports
nothing of the daemon at all: it is the pure maths under everything. So ports sits on it rather
than owning :class:`~daemon.geometry.types.Body` and :class:`~daemon.geometry.types.Cylinder`:
those are shaped for the geometry's compiled kernel (packed floats, the batch path's
normalisation), and moving them here would put kernel detail into the interfaces and make the
geometry import its own vocabulary from above. :class:`Goal` did move here (from the runtime's
snapshot module): the control law takes it, and the runtime is above this layer. Besides the
geometry only :mod:`drivers` (below the whole daemon) is named, for the frame a camera
delivers. The snapshot and event types are the runtime's, so :class:`Sink` is generic over them.

Frames and units: stage (rig) frame, metres, radians, seconds (``time.monotonic()``).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any, Protocol, TypeVar

import numpy as np
from numpy.typing import NDArray

from daemon.geometry.types import Body
from drivers.camera import Frame

if TYPE_CHECKING:  # types only: the geometry's separations import its compiled kernel
    from daemon.geometry.bodies import BodyPairSeparation


def _finite_tuple(values: Sequence[float], n: int, name: str) -> tuple[float, ...]:
    try:
        out = tuple(float(v) for v in values)
    except (TypeError, ValueError) as err:
        raise ValueError(f"{name}: expected numbers, got {values!r}") from err
    if len(out) != n:
        raise ValueError(f"{name}: expected {n} numbers, got {len(out)}")
    if not all(math.isfinite(v) for v in out):
        raise ValueError(f"{name}: must be finite, got {list(out)}")
    return out


#: A float64 array: points or a vector in the rig frame (m), forces and velocities (m/s, rad/s).
FloatArray = NDArray[np.float64]
#: A camera image: (H, W) pixels, uint8 or uint16 (:class:`drivers.camera.Frame`).
ImageArray = NDArray[np.uint8] | NDArray[np.uint16]


# --- values -----------------------------------------------------------------------------------


@dataclass(frozen=True)
class Goal:
    """Where body b should go: its end-disk centre ``position_m`` (3,) in the rig frame, and
    optionally its axis posture ``posture_rad`` (2,) (the two axis angles of
    :mod:`daemon.kinematics`); ``None`` keeps the current posture."""

    position_m: tuple[float, float, float]
    posture_rad: tuple[float, float] | None = None

    def __post_init__(self) -> None:
        object.__setattr__(self, "position_m", _finite_tuple(self.position_m, 3, "position_m"))
        if self.posture_rad is not None:
            object.__setattr__(self, "posture_rad", _finite_tuple(self.posture_rad, 2, "posture_rad"))

    def to_json_dict(self) -> dict[str, Any]:
        return {
            "position_m": list(self.position_m),
            "posture_rad": None if self.posture_rad is None else list(self.posture_rad),
        }


@dataclass(frozen=True)
class OccludedBody:
    """A body lost in some views (the mating part in front of it, say) but still tracked in
    the others: no measurement, but enough to confirm a pose predicted by other means.

    Attributes:
        last: the body as last measured in every view (stage frame, m).
        detail: which views lost it and why.
        disagreement: ``disagreement(candidate, slack_m)`` is ``None`` when a candidate pose of
            the body (stage frame) agrees with every view that still sees it (within the
            vision's limit plus ``slack_m``, m: how far the candidate may itself be off), else a
            line saying which view disagrees and by how much.
        fused: ``fused(candidate)``: the candidate moved onto what the views that still see the
            body measure (its depth along those views, which they cannot see, kept).
    """

    last: Body
    detail: str
    disagreement: Callable[[Body, float], str | None]
    fused: Callable[[Body], Body]


@dataclass(frozen=True)
class Measurement:
    """The bodies seen in one set of frames.

    Attributes:
        bodies: name -> body in the stage frame (only bodies measured this time).
        timestamp: ``time.monotonic()`` of the oldest frame used (s).
        rejected: one line per rejected measurement (out of view, occluded, out of focus,
            pose jump, inconsistent views, ...); empty when everything was accepted.
        occluded: name -> a body lost in some views only (not in ``bodies`` nor ``rejected``);
            the loop either carries it on its stages' travel or holds
            (:mod:`daemon.runtime.occlusion`).
    """

    bodies: Mapping[str, Body]
    timestamp: float
    rejected: tuple[str, ...] = ()
    occluded: Mapping[str, OccludedBody] = field(default_factory=dict)


@dataclass(frozen=True)
class ControlStep:
    """One control step: the four forces and their sum (3 velocities of b in m/s, then the
    axis-angle rates in rad/s when posture is controlled), and the rig-axis velocity commands
    they map to (axis name -> m/s or rad/s) before the loop's limits."""

    u_a: FloatArray
    u_r: FloatArray
    u_s: FloatArray
    u_d: FloatArray
    u: FloatArray
    axis_velocities: Mapping[str, float] = field(default_factory=dict)


# --- cameras ----------------------------------------------------------------------------------


class FrameLike(Protocol):
    """A camera frame as the loop and the vision read it (:class:`drivers.camera.Frame`):
    ``image`` (H, W) pixels, row 0 at the top; ``frame_id`` the camera's counter;
    ``device_timestamp_ns`` the camera's clock at exposure (ns); ``host_timestamp`` when the host
    received it (``time.monotonic()`` s); ``offset`` the ROI's (x, y) on the full sensor and
    ``binning`` its (horizontal, vertical) factors (unbinned px)."""

    @property
    def image(self) -> ImageArray: ...

    @property
    def frame_id(self) -> int: ...

    @property
    def device_timestamp_ns(self) -> int: ...

    @property
    def host_timestamp(self) -> float: ...

    @property
    def offset(self) -> tuple[int, int]: ...

    @property
    def binning(self) -> tuple[int, int]: ...


class FrameSource(Protocol):
    """A camera as the loop sees it: a non-blocking ``latest()`` from its own thread, and its
    ``fault`` (why no frames come now, or ``None``)."""

    def latest(self) -> FrameLike | None: ...

    @property
    def fault(self) -> Exception | None: ...


class Camera(FrameSource, Protocol):
    """A rig's camera (:class:`drivers.camera.Camera`, a simulated or a paired view of one): a
    :class:`FrameSource` whose frames carry the pixels the image sinks publish and record."""

    def latest(self) -> Frame | None: ...


# --- stages -----------------------------------------------------------------------------------


class AxisState(Protocol):
    """One axis of :class:`drivers.stage.ControllerState` (SI; ``timestamp``: monotonic s)."""

    @property
    def position(self) -> float: ...

    @property
    def at_limit(self) -> str | None: ...

    @property
    def timestamp(self) -> float: ...


class StageState(Protocol):
    """What the loop reads of :class:`drivers.stage.ControllerState`: the axes, the latched
    ``fault``, the link (``connected``, the last I/O error and when, monotonic s) and when the
    controller last answered a health probe (``probed_at``)."""

    @property
    def axes(self) -> Mapping[str, AxisState]: ...

    @property
    def fault(self) -> Exception | None: ...

    @property
    def connected(self) -> bool: ...

    @property
    def last_error(self) -> Exception | None: ...

    @property
    def last_error_at(self) -> float | None: ...

    @property
    def probed_at(self) -> float | None: ...


class Stage(Protocol):
    """The part of :class:`drivers.stage.StageController` the loop uses (all non-blocking: the
    controller's own I/O worker does the talking). Its lifecycle (configure, activate, close)
    belongs to whoever opened it, not to the loop."""

    @property
    def following_lag_s(self) -> float: ...

    @property
    def probes_commands(self) -> bool: ...

    def state(self) -> StageState: ...

    def command_velocity(self, velocities: Mapping[str, float]) -> None: ...

    def stop(self) -> None: ...

    def emergency_stop(self) -> None: ...

    def clear_fault(self, before: float | None = None) -> bool: ...

    def request_health_check(self) -> None: ...


# --- vision, geometry, control ----------------------------------------------------------------


#: A calibrated view's projection: rig-frame points (N, 3) m -> pixels (N, 2) on the full sensor.
Projection = Callable[[FloatArray], FloatArray]


class PoseEstimator(Protocol):
    """Vision: frames of every camera (by camera name) -> a :class:`Measurement`, and what it
    knows of its cameras' fields (an estimator without image models, such as the simulated
    ground truth, answers ``None`` and an empty tuple)."""

    def estimate(self, frames: Mapping[str, FrameLike]) -> Measurement: ...

    def cannot_measure(self, body: str, end: FloatArray, axis: FloatArray) -> str | None:
        """Why ``body`` with its end-disk centre at ``end`` (m) and axis ``axis`` could not be
        measured in the cameras' current fields, or ``None`` (also when it cannot tell)."""
        ...

    def field_margin_px(self, body: str, end: FloatArray, axis: FloatArray) -> float | None:
        """How far inside the cameras' current fields that pose would be (px; negative: out),
        or ``None`` when it cannot tell."""
        ...

    def projections(self) -> tuple[Projection, ...]:
        """The calibrated views' projections in camera (config) order; empty without models."""
        ...

    def reset(self) -> None:
        """Forget every track (the next frames are searched afresh)."""
        ...


class SeparationsFn(Protocol):
    """:func:`daemon.geometry.body_separations`: bodies -> the closest approach of each pair
    i < j."""

    def __call__(self, bodies: Sequence[Body]) -> Sequence[BodyPairSeparation]: ...


class ControlLaw(Protocol):
    """The controller plus the kinematics that turn its output into axis velocities."""

    def check_goal(self, goal: Goal, bodies: Mapping[str, Body], axis_positions: Mapping[str, float]) -> None:
        """Raise (any ``ValueError``, e.g. ``GoalRejectedError``) for a goal to refuse."""

    def goal_poses(
        self, goal: Goal, bodies: Mapping[str, Body], axis_positions: Mapping[str, float]
    ) -> Mapping[str, Body]:
        """Where each of ``bodies`` (rig frame, m) would be once ``goal`` is reached."""
        ...

    def step(
        self,
        bodies: Mapping[str, Body],
        separations: Sequence[BodyPairSeparation],
        goal: Goal,
        period_s: float,
        axis_positions: Mapping[str, float],
    ) -> ControlStep: ...

    def reset(self) -> None:
        """Forget rate estimates and hysteresis (called whenever the rig stops moving)."""


# --- output -----------------------------------------------------------------------------------

SnapshotT = TypeVar("SnapshotT", contravariant=True)
EventT = TypeVar("EventT", contravariant=True)


class Sink(Protocol[SnapshotT, EventT]):
    """A consumer of the loop's output (zenoh publisher, MCAP recorder, live Foxglove view),
    over the runtime's snapshot and event types (``Sink[CycleSnapshot, ModeEvent]``).

    Every method is called from the sink thread of :class:`daemon.runtime.sinks.SinkDispatcher`,
    never from the loop thread. ``publish`` gets the snapshots; ``on_event`` every event, in
    order; ``close`` once at shutdown, after the last of those (the recorder finishes its file
    there; closing twice must be harmless: the composition root closes a sink too)."""

    def publish(self, snapshot: SnapshotT) -> None: ...

    def on_event(self, event: EventT) -> None: ...

    def close(self) -> None: ...


# --- the rig ----------------------------------------------------------------------------------


class Rig(Protocol):
    """A started rig as ``microrig run`` assembles the loop from it: the simulated one
    (:class:`daemon.cli.sim_rig_assembly.SimRig`) or the real one
    (:class:`daemon.runtime.hardware.HardwareRig`). ``start()`` opens every device (all or
    none), ``close()`` stops and closes them; the members are valid between the two.

    Attributes:
        cameras: camera name -> camera, in config order.
        vision: the pose estimator over those cameras' frames.
        controllers: stage name -> controller (configured and active).
        frame_trigger: called by the loop once per cycle when the cameras are
            software-triggered; ``None``: they free-run.
        has_images: whether the frames carry pixels worth publishing and recording.
        vision_source: one line saying what the vision is, for the run's summary.
    """

    @property
    def cameras(self) -> Mapping[str, Camera]: ...

    @property
    def vision(self) -> PoseEstimator: ...

    @property
    def controllers(self) -> Mapping[str, Stage]: ...

    @property
    def frame_trigger(self) -> Callable[[], None] | None: ...

    @property
    def has_images(self) -> bool: ...

    @property
    def vision_source(self) -> str: ...

    def start(self) -> None: ...

    def close(self) -> None: ...

"""The small interfaces the loop is written against (so it runs with fakes in tests, and with
:mod:`daemon.vision`, :mod:`daemon.control` and :mod:`drivers` on the rig).

Frames: stage (rig) frame, metres, radians, seconds (``time.monotonic()``).
"""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any, Protocol

import numpy as np

from daemon.geometry.types import Body
from daemon.runtime.snapshot import Goal


class FrameLike(Protocol):
    """What the loop reads of a :class:`drivers.camera.Frame`."""

    frame_id: int
    device_timestamp_ns: int
    host_timestamp: float


class FrameSource(Protocol):
    """A camera as the loop sees it: a non-blocking ``latest()`` from its own thread."""

    def latest(self) -> FrameLike | None: ...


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


class PoseEstimator(Protocol):
    """Vision: frames of every camera (by camera name) -> a :class:`Measurement`."""

    def estimate(self, frames: Mapping[str, Any]) -> Measurement: ...


@dataclass(frozen=True)
class ControlStep:
    """One control step: the four forces and their sum (3 velocities of b in m/s, then the
    axis-angle rates in rad/s when posture is controlled), and the rig-axis velocity commands
    they map to (axis name -> m/s or rad/s) before the loop's limits."""

    u_a: np.ndarray
    u_r: np.ndarray
    u_s: np.ndarray
    u_d: np.ndarray
    u: np.ndarray
    axis_velocities: Mapping[str, float] = field(default_factory=dict)


class ControlLaw(Protocol):
    """The controller plus the kinematics that turn its output into axis velocities."""

    def check_goal(self, goal: Goal, bodies: Mapping[str, Body], axis_positions: Mapping[str, float]) -> None:
        """Raise (any ``ValueError``, e.g. ``GoalRejectedError``) for a goal to refuse."""

    def goal_poses(
        self, goal: Goal, bodies: Mapping[str, Body], axis_positions: Mapping[str, float]
    ) -> Mapping[str, Body]:
        """Where each of ``bodies`` (rig frame, m) would be once ``goal`` is reached."""

    def step(
        self,
        bodies: Mapping[str, Body],
        separations: Sequence[Any],
        goal: Goal,
        period_s: float,
        axis_positions: Mapping[str, float],
    ) -> ControlStep: ...

    def reset(self) -> None:
        """Forget rate estimates and hysteresis (called whenever the rig stops moving)."""


class SeparationsFn(Protocol):
    """:func:`daemon.geometry.body_separations`: bodies -> closest approach of each pair i<j
    (objects with ``body_a``, ``body_b`` and ``separation`` fields)."""

    def __call__(self, bodies: Sequence[Body]) -> Sequence[Any]: ...

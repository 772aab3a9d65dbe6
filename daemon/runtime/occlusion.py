"""Bodies hidden in some views, carried on their stages' travel (the mating part passing in front
of a part in one camera is routine in assembly; holding on it would deadlock the rig, since a
held rig never moves the part out of the way).

A body lost in some views but still tracked in the others (:class:`~daemon.ports.
OccludedBody`) is *carried*: its last full measurement (every view) moved by its arm's stage
travel since that measurement (:meth:`~daemon.kinematics.RigKinematics.arm_travel`), accepted
only when every view that still sees the body confirms it, then moved onto what those views
measure. The views confirm two of the three directions each cycle; the stages' encoders give
the third. A body that moved on its own (slipped in its gripper, knocked) disagrees with the
views that still see it, and the rig holds as for any rejected measurement; so does a body
without a full measurement to start from, or lost in every view.

How far the stages' travel may be off. The stages are read every ~40-50 ms (a DS102 query
round trip), so a position at a frame's instant is its latest reading plus the travel
commanded since; an increment servo moves in bursts, not at the commanded speed, so that
estimate may be off by about the travel of one reading interval. The views' limit (~10 um,
0.3 deg) is therefore widened by the body's travel over ``ODOMETRY_HORIZON_S`` before its
full measurement and before now (zero for an arm at rest), at most ``MAX_ODOMETRY_SLACK_M``.
Measured on the simulated rig's increment servo (tests.soak with ground truth): the
estimate's error was within |v| x 49 ms at the 99th percentile for every speed above
50 um/s, and 12.8 um at most in normal running. A fixed 10 um limit held the rig hundreds of
times an hour while the hidden part travelled.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass

import numpy as np

from daemon.geometry.types import Body
from daemon.kinematics import RIG_AXES, RigKinematics
from daemon.ports import OccludedBody

#: The stages' position at a frame's instant may be off by about this much of their travel (s).
ODOMETRY_HORIZON_S = 0.05
#: The most the views' limit is widened for the stages' odometry (m): with the views' own
#: 10 um, a carried pose is refused beyond 35 um, under the 50 um hard minimum separation.
MAX_ODOMETRY_SLACK_M = 25e-6


@dataclass(frozen=True)
class _Anchor:
    body: Body  #: the last full measurement (stage frame, m)
    positions: dict[str, float]  #: every rig axis (m, rad) in that cycle
    before: dict[str, float]  #: every rig axis ODOMETRY_HORIZON_S before that cycle's frames


class OcclusionBridge:
    """Carries bodies hidden in some views on their arm's travel.

    Args:
        kinematics: the rig's arms.
        arms: body name -> "upper" or "lower" (the arm that carries it).
    """

    def __init__(self, kinematics: RigKinematics, arms: Mapping[str, str]) -> None:
        self.kinematics = kinematics
        self.arms = dict(arms)
        self._anchors: dict[str, _Anchor] = {}
        self.carried_cycles = 0  #: body-cycles carried so far (for the run summary)

    def measured(
        self, bodies: Mapping[str, Body], positions: Mapping[str, float], before: Mapping[str, float]
    ) -> None:
        """Remember each fully measured body with the axis positions of its cycle (m, rad) and
        those ``ODOMETRY_HORIZON_S`` earlier."""
        q, q_before = _all_axes(positions), _all_axes(before)
        for name, body in bodies.items():
            self._anchors[name] = _Anchor(body, q, q_before)

    def forget(self) -> None:
        """Drop every anchor (after a reset of the vision or a restart of the loop)."""
        self._anchors.clear()

    def carry(
        self,
        name: str,
        occluded: OccludedBody,
        positions: Mapping[str, float],
        before: Mapping[str, float],
    ) -> tuple[Body | None, str]:
        """(the carried body, "") or (None, why it cannot be carried). ``positions``: every axis
        at the frames' instant; ``before``: ``ODOMETRY_HORIZON_S`` earlier (m, rad)."""
        anchor = self._anchors.get(name)
        arm = self.arms.get(name)
        if anchor is None or arm is None:
            return None, "no full measurement to carry it from"
        q = _all_axes(positions)
        candidate = self.kinematics.arm_travel(arm, anchor.positions, q, anchor.body)
        slack = self._travel(arm, anchor.body, anchor.before, anchor.positions)
        slack += self._travel(arm, anchor.body, _all_axes(before), q)
        why = occluded.disagreement(candidate, min(slack, MAX_ODOMETRY_SLACK_M))
        if why is not None:
            return None, f"not where its stages put it: {why}"
        self.carried_cycles += 1
        return occluded.fused(candidate), ""

    def _travel(self, arm: str, body: Body, before: dict[str, float], after: dict[str, float]) -> float:
        """How far ``arm`` moves ``body``'s end-disk centre between two sets of axis positions (m)."""
        moved = self.kinematics.arm_travel(arm, before, after, body)
        return float(np.linalg.norm(moved.cylinders[0].base - body.cylinders[0].base))


def _all_axes(positions: Mapping[str, float]) -> dict[str, float]:
    """Every rig axis (the kinematics needs all seven); an axis the rig lacks stays at 0."""
    return {a: float(positions.get(a, 0.0)) for a in RIG_AXES}

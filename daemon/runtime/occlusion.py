"""Bodies hidden in some views, carried on their stages' travel (the mating part passing in front
of a part in one camera is routine in assembly; holding on it would deadlock the rig, since a
held rig never moves the part out of the way).

A body lost in some views but still tracked in the others (:class:`~daemon.runtime.ports.
OccludedBody`) is *carried*: its last full measurement (every view) moved by its arm's stage
travel since that measurement (:meth:`~daemon.kinematics.RigKinematics.arm_travel`), accepted
only when every view that still sees the body confirms it (within the vision's limits, ~10 um
and 0.3 deg). The views confirm two of the three directions each cycle; the stages' encoders
the third. A body that moved on its own (slipped in its gripper, knocked) disagrees with the
views that still see it, and the rig holds as for any rejected measurement; so does a body
without a full measurement to start from, or lost in every view.

The carried pose uses the stage readings of the same cycle as its full measurement, so the
readings' latency behind the frames cancels while the arm moves at a steady speed.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass

from daemon.geometry.types import Body
from daemon.kinematics import RIG_AXES, RigKinematics
from daemon.runtime.ports import OccludedBody


@dataclass(frozen=True)
class _Anchor:
    body: Body  #: the last full measurement (stage frame, m)
    positions: dict[str, float]  #: every rig axis (m, rad) in that cycle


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

    def measured(self, bodies: Mapping[str, Body], positions: Mapping[str, float]) -> None:
        """Remember each fully measured body with the axis positions of its cycle."""
        q = _all_axes(positions)
        for name, body in bodies.items():
            self._anchors[name] = _Anchor(body, q)

    def forget(self) -> None:
        """Drop every anchor (after a reset of the vision or a restart of the loop)."""
        self._anchors.clear()

    def carry(
        self, name: str, occluded: OccludedBody, positions: Mapping[str, float]
    ) -> tuple[Body | None, str]:
        """(the carried body, "") or (None, why it cannot be carried)."""
        anchor = self._anchors.get(name)
        arm = self.arms.get(name)
        if anchor is None or arm is None:
            return None, "no full measurement to carry it from"
        candidate = self.kinematics.arm_travel(arm, anchor.positions, _all_axes(positions), anchor.body)
        why = occluded.disagreement(candidate)
        if why is not None:
            return None, f"not where its stages put it: {why}"
        self.carried_cycles += 1
        return candidate, ""


def _all_axes(positions: Mapping[str, float]) -> dict[str, float]:
    """Every rig axis (the kinematics needs all seven); an axis the rig lacks stays at 0."""
    return {a: float(positions.get(a, 0.0)) for a in RIG_AXES}

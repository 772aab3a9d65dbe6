"""Typed errors of the controller."""

from __future__ import annotations


class ControlInputError(ValueError):
    """A state, rate, goal or separation given to the controller is not finite or has the wrong
    shape; the message names the field (and the run index for batches)."""


class GoalRejectedError(ValueError):
    """A goal pose of body b that lies inside an obstacle or inside its repulsion margin.

    Attributes:
        obstacle: name of the offending body.
        clearance: signed clearance of b at the goal from that body (m; < 0 = overlap).
        margin: the repulsion margin r that the goal must respect (m).
    """

    def __init__(self, obstacle: str, clearance: float, margin: float) -> None:
        where = "inside" if clearance <= 0.0 else "within the repulsion margin of"
        super().__init__(
            f"goal rejected: body b would be {where} {obstacle!r} "
            f"(clearance {clearance * 1e6:.1f} um, margin r = {margin * 1e6:.1f} um)"
        )
        self.obstacle = obstacle
        self.clearance = clearance
        self.margin = margin


class PostureRefusedError(ValueError):
    """A goal posture the rig will not drive: posture control is off, or the goniometers would
    have to leave their soft limits (or cannot reach it at all). The message says which."""

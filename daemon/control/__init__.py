"""Collision-avoiding visual-servo law of the reference paper (section IV): attraction, repulsion,
stuck and detach terms on the 5-D state of body b. Pure code, no I/O."""

from daemon.control.errors import ControlInputError, GoalRejectedError
from daemon.control.gains import ControlGains, StuckSettings, paper_gains
from daemon.control.goal import body_at_state, check_goal, signed_clearance
from daemon.control.law import (
    BatchControlOutput,
    ControlMemory,
    ControlOutput,
    Obstacle,
    ObstacleArrays,
    control_batch,
    control_step,
)
from daemon.control.pose import angles_from_axis, axis_from_angles, point_velocity, wrap_angle

__all__ = [
    "BatchControlOutput",
    "ControlGains",
    "ControlInputError",
    "ControlMemory",
    "ControlOutput",
    "GoalRejectedError",
    "Obstacle",
    "ObstacleArrays",
    "StuckSettings",
    "angles_from_axis",
    "axis_from_angles",
    "body_at_state",
    "check_goal",
    "control_batch",
    "control_step",
    "paper_gains",
    "point_velocity",
    "signed_clearance",
    "wrap_angle",
]

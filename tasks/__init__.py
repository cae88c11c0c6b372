"""IK tasks and limits (mink/pink style): each reads a :class:`robots.configuration.Configuration`.

Tasks give a quadratic objective (:meth:`Task.compute_qp_objective`); limits give velocity boxes
(``velocity_bounds``) or inequality rows (:class:`CollisionAvoidance`). ``wbc.ik.native.NativeIK``
puts them into one QP per control cycle.
"""

from tasks.collision import (
    DEFAULT_APPROACH_SPEED,
    DEFAULT_INFLUENCE_DISTANCE,
    DEFAULT_SAFETY_DISTANCE,
    CollisionAvoidance,
    self_collision_pairs,
)
from tasks.frame_task import FrameTask, OrientationTask, PositionTask
from tasks.limits import AccelerationLimit, ConfigurationLimit, VelocityLimit
from tasks.posture_task import DampingTask, PostureTask
from tasks.task import Task

__all__ = [
    "DEFAULT_APPROACH_SPEED",
    "DEFAULT_INFLUENCE_DISTANCE",
    "DEFAULT_SAFETY_DISTANCE",
    "AccelerationLimit",
    "CollisionAvoidance",
    "ConfigurationLimit",
    "DampingTask",
    "FrameTask",
    "OrientationTask",
    "PositionTask",
    "PostureTask",
    "Task",
    "VelocityLimit",
    "self_collision_pairs",
]

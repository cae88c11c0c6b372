"""Master ↔ slave retargeting, both ways.

Motion: :class:`PoseRetargeter` (stylus pose → end-effector target) and :class:`JointRetargeter`
(the study's joint-space mode), both through a :class:`FrameAlignment`, a clutch and a
:class:`SampleGate`. Force: :class:`ForceRenderer` (contact wrench → Touch force and joint
torques) and :class:`PassivityController` (time-domain passivity on that force port).

Stylus buttons: BUTTON_CLUTCH (bit 0) held = engaged; BUTTON_AUX (bit 1) toggles force feedback
(:meth:`ForceRenderer.update` ``buttons``), ramped rather than stepped — or, on an arm with a gripper,
commands the gripper (:class:`retarget.gripper.GripperCommand`; force feedback is then the master's
``f`` key).
"""

from retarget.alignment import (
    DEFAULT_POSITION_SCALE,
    OPERATOR_BEHIND_ROBOT,
    FrameAlignment,
    OrientationMode,
)
from retarget.clutch import Clutch, ClutchEvent
from retarget.haptics import ForceCounters, ForceRenderer
from retarget.joint_retargeter import JointRetargeter, JointTarget
from retarget.passivity import PassivityController, PassivityCounters
from retarget.pose_retargeter import Pose, PoseRetargeter, PoseTarget
from retarget.sample_gate import Rejection, SampleCounters, SampleGate
from robots.numerics.rotations import rotation_defect

__all__ = [
    "DEFAULT_POSITION_SCALE",
    "OPERATOR_BEHIND_ROBOT",
    "Clutch",
    "ClutchEvent",
    "ForceCounters",
    "ForceRenderer",
    "FrameAlignment",
    "JointRetargeter",
    "JointTarget",
    "OrientationMode",
    "PassivityController",
    "PassivityCounters",
    "Pose",
    "PoseRetargeter",
    "PoseTarget",
    "Rejection",
    "SampleCounters",
    "SampleGate",
    "rotation_defect",
]

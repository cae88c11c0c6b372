"""Load a robot description once: Pinocchio model, coal collision model, limits, frame names and the
arm's other facts (:class:`robots.arms.spec.ArmSpec`): the A-2085-06 from its generated URDF, every other arm
from its URDF + SRDF and data file (:mod:`robots.arms.description`)."""

from __future__ import annotations

import dataclasses
import functools
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pinocchio as pin

from robots import a2085
from robots.arms.spec import ArmSpec
from robots.errors import ConfigurationError
from robots.limits import JointLimits
from robots.payload import Payload, with_payload


@dataclass(frozen=True)
class RobotModel:
    """Everything fixed about one arm: kinematics/dynamics, collision geometry, limits, frames;
    ``urdf_path`` is its description's file (what was loaded is :attr:`robots.arms.spec.ArmSpec.urdf`)."""

    name: str
    urdf_path: Path
    model: pin.Model
    collision_model: pin.GeometryModel
    limits: JointLimits
    ee_frame: str
    tool_frame: str
    #: What the model carries at its tool beyond the description (None: nothing).
    payload: Payload | None = None
    #: The arm's other facts (joints, home, drive, sensing, gripper); None for a bare test model.
    arm: ArmSpec | None = None

    def carrying(self, payload: Payload | None) -> RobotModel:
        """This arm with ``payload`` at its tool (:func:`robots.payload.with_payload`) in its dynamics;
        None or a massless payload: this arm as it is."""
        if payload is None or payload.mass == 0.0:
            return self
        model = with_payload(self.model, self.frame_id(self.tool_frame), payload)
        return dataclasses.replace(self, model=model, payload=payload)

    @property
    def nq(self) -> int:
        return self.model.nq

    def frame_id(self, name: str) -> int:
        """Pinocchio frame index of ``name``; ValueError naming the known frames if absent."""
        if not self.model.existFrame(name):
            known = ", ".join(f.name for f in self.model.frames)
            raise ValueError(f"robot {self.name!r} has no frame {name!r}; frames are: {known}")
        return self.model.getFrameId(name)


def load_a2085(gripper: bool = False) -> RobotModel:
    """The HEBI A-2085-06 arm from its committed URDF: the ball on its flange, or (``gripper``) the
    parallel gripper, its fingers locked open in the model (:func:`robots.arms.description.reduced_model`)."""
    spec = a2085.spec(gripper)
    path = a2085.GRIPPER_URDF_PATH if gripper else a2085.URDF_PATH
    if gripper:
        from robots.arms.description import reduced_model

        model, collision = reduced_model(spec)
    else:
        model = pin.buildModelFromUrdf(str(path))
        collision = pin.buildGeomFromUrdf(model, str(path), pin.COLLISION)
    limits = a2085.joint_limits()
    return RobotModel(spec.name, path, model, collision, limits, a2085.EE_FRAME, a2085.TOOL_FRAME, arm=spec)


def load_described(name: str) -> RobotModel:
    """An arm from its URDF + SRDF and ``robots/data/<name>.json`` (:mod:`robots.arms.description`); the
    position, velocity and effort limits are the URDF's, acceleration and jerk the data file's."""
    from robots.arms.description import DescriptionError, load_spec, reduced_model, urdf_file

    try:
        spec, extra = load_spec(name)
        model, collision = reduced_model(spec)
    except DescriptionError as error:
        raise ConfigurationError(str(error)) from None
    n = model.nq
    limits = JointLimits(
        position_lower=model.lowerPositionLimit.copy(),
        position_upper=model.upperPositionLimit.copy(),
        velocity=model.velocityLimit.copy(),
        acceleration=np.array(extra["acceleration"], dtype=float).reshape(n),
        jerk=np.array(extra["jerk"], dtype=float).reshape(n),
        effort=model.effortLimit.copy(),
    )
    return RobotModel(
        name, urdf_file(name), model, collision, limits, spec.ee_frame, spec.tool_frame, arm=spec
    )


#: The A-2085-06 with the ball on its flange, and with the parallel gripper.
KIT = ("a2085", "a2085_gripper")
#: The arm a run drives unless it names another.
DEFAULT_ROBOT = "a2085"


@functools.cache
def arm_facts(name: str) -> ArmSpec:
    """The arm ``name``'s :class:`~robots.arms.spec.ArmSpec` alone (no Pinocchio model built), read once:
    what a scenario's parser reads the arm's home and joint count from."""
    if name in KIT:
        return a2085.spec(gripper=name == "a2085_gripper")
    if name not in robot_names():
        raise ConfigurationError(f"unknown robot {name!r}; available: {', '.join(robot_names())}")
    from robots.arms.description import DescriptionError, load_spec

    try:
        return load_spec(name)[0]
    except DescriptionError as error:
        raise ConfigurationError(str(error)) from None


def robot_names() -> tuple[str, ...]:
    """Every arm :func:`load_robot` knows."""
    from robots.arms.description import described_arms

    return (*KIT, *described_arms())


def load_robot(name: str = DEFAULT_ROBOT) -> RobotModel:
    """Load a robot by name; ConfigurationError (a ValueError) naming the available ones if ``name`` is
    unknown."""
    if name in KIT:
        return load_a2085(gripper=name == "a2085_gripper")
    names = robot_names()
    if name not in names:
        raise ConfigurationError(f"unknown robot {name!r}; available: {', '.join(names)}")
    return load_described(name)

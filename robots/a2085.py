"""HEBI X-Series 6-DoF arm kit A-2085-06: the facts every other module reads.

The element chain is the kit's HRDF (``A-2085-06.hrdf``): X8-9, heavy bracket, X8-16, 0.325 m
link, X8-9, 0.325 m link, X5-1, light bracket, X5-1, light bracket, X5-1, end effector. Masses,
centres of mass and output transforms are libhebi's (hebi-py 2.14), so that gravity torques agree
with HEBI's own robot model; rotational inertias (which libhebi does not expose) are those of
HEBI's URDF components. Velocity and torque limits are the conservative X-series values.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from robots.arms.spec import ArmSpec, GripperSpec
from robots.arms.springs import SpringSpec
from robots.limits import JointLimits

URDF_PATH = Path(__file__).with_name("a2085.urdf")
#: The kit with the parallel gripper on its flange instead of the ball.
GRIPPER_URDF_PATH = Path(__file__).with_name("a2085_gripper.urdf")

FAMILY = "Arm"
JOINT_NAMES = ("J1_base", "J2_shoulder", "J3_elbow", "J4_wrist1", "J5_wrist2", "J6_wrist3")
#: The kit's home configuration (``A-2085-06.cfg.yaml`` ``home_position``).
HOME = np.array([0.0, 1.2, 1.8, 2.2, -1.57, 0.0])
EE_FRAME = "end_effector"
#: The tool-tip frame: a 15 mm sphere on the flange that may touch contact obstacles.
TOOL_FRAME = "tool_tip"
TOOL_TIP_OFFSET = 0.02  # m along the flange's z axis
TOOL_TIP_RADIUS = 0.015  # m

#: The HRDF element chain, as hebi-py's ``import_from_hrdf_string`` takes it.
HRDF = """<?xml version="1.0" encoding="UTF-8"?>
<robot version="1.6.0">
  <actuator type="X8-9"/>
  <bracket type="X5HeavyRightOutside"/>
  <actuator type="X8-16"/>
  <link type="X5" extension="0.325" twist="pi"/>
  <actuator type="X8-9"/>
  <link type="X5" extension="0.325" twist="pi"/>
  <actuator type="X5-1"/>
  <bracket type="X5LightRight"/>
  <actuator type="X5-1"/>
  <bracket type="X5LightRight"/>
  <actuator type="X5-1"/>
  <end-effector />
</robot>
"""


@dataclass(frozen=True)
class ActuatorSpec:
    """One X-series module: libhebi mass/COM/output length, URDF inertia, conservative limits.

    ``box_center``/``box_half`` describe the housing as a box in the module's input frame (z along
    the output axis; the output sits 37.5 mm from one end of the 110 × 75 mm footprint).
    """

    model: str
    mass: float  # kg
    com: tuple[float, float, float]  # m, input frame
    output_z: float  # m, input face to output face
    inertia: tuple[float, float, float, float, float, float]  # ixx iyy izz ixy ixz iyz about COM
    velocity: float  # rad/s
    effort: float  # N·m, peak
    acceleration: float  # rad/s², application choice for reference smoothing
    jerk: float  # rad/s³, application choice for reference smoothing
    damping: float  # N·m·s/rad, gearbox viscous friction (simulation)
    armature: float  # kg·m², reflected rotor inertia (simulation)

    @property
    def box_center(self) -> tuple[float, float, float]:
        return (-0.0175, 0.0, self.output_z / 2)

    @property
    def box_half(self) -> tuple[float, float, float]:
        return (0.055, 0.0375, self.output_z / 2)


_X8_INERTIA = (2.46e-4, 3.80e-4, 4.63e-4, 4.44e-5, 2.66e-5, 4.22e-6)
_X5_INERTIA = (1.5e-4, 2.55e-4, 3.50e-4, 3.41e-5, 1.18e-5, 2.29e-6)
# Armature: rotor inertia reflected through the gearbox, J_rotor · N² (X8-9 N = 762, X8-16 N = 1462,
# X5-1 N = 272; rotor inertia of order 1e-7..1e-6 kg·m²). Damping: viscous gearbox friction.
X8_9 = ActuatorSpec("X8-9", 0.480, (-0.0145, -0.0031, 0.0242), 0.0451, _X8_INERTIA,
                    3.14, 20.0, 12.0, 600.0, 0.5, 0.05)  # fmt: skip
X8_16 = ActuatorSpec("X8-16", 0.500, (-0.0145, -0.0031, 0.0242), 0.0451, _X8_INERTIA,
                     1.57, 38.0, 6.0, 300.0, 1.0, 0.15)  # fmt: skip
X5_1 = ActuatorSpec("X5-1", 0.315, (-0.0142, -0.0031, 0.0165), 0.03105, _X5_INERTIA,
                    9.42, 2.5, 25.0, 1250.0, 0.05, 0.005)  # fmt: skip

ACTUATORS = (X8_9, X8_16, X8_9, X5_1, X5_1, X5_1)

# Effort sensing through each module's spring (SpringSpec; sim.effort_sensor). The X8 springs take the middle
# of HEBI's figures, 50 N·m/rad at rest and 650 at full load; HEBI gives none for the X5, whose springs
# are taken to deflect as far at full load as the X8-9's (0.057 rad), i.e. an eighth of its stiffness.
# The deflection encoders are taken as 14-bit (2π/16384 rad); the hysteresis as 0.5 % of the full-load
# deflection, the calibration's gain error as ±1 %, and the noise as 0.05 N·m (X8) and 0.01 N·m (X5),
# 0.25 % and 0.4 % of their peak torques. docs/feel.md says why.
_ENCODER = 2.0 * np.pi / 2**14


def _spring(k0: float, k1: float, peak: float, noise: float) -> SpringSpec:
    hysteresis = 0.005 * 2.0 * peak / (k0 + k1)
    return SpringSpec(k0, k1, peak, _ENCODER, hysteresis, 0.01, noise)


SPRINGS = tuple(
    _spring(50.0, 650.0, a.effort, 0.05) if a.model.startswith("X8") else _spring(6.25, 81.25, a.effort, 0.01)
    for a in ACTUATORS
)

# Links of type X5 (fit X5 and X8 modules), libhebi: mass 0.199 + 0.4·extension, COM (ext/2, 0, 0.02),
# output translation (ext, 0, 0) with twist π about x.
LINK_EXTENSION = 0.325
LINK_MASS = 0.199 + 0.4 * LINK_EXTENSION
LINK_TUBE_RADIUS = 0.02

# Brackets (libhebi): mass, COM, output translation; both rotate +π/2 about x.
HEAVY_BRACKET = dict(mass=0.215, com=(0.0, -0.02, 0.0275), output=(0.0, -0.0375, 0.055))
LIGHT_BRACKET = dict(mass=0.100, com=(0.0, -0.0215, 0.02), output=(0.0, -0.043, 0.04))

TOTAL_MASS = (
    sum(a.mass for a in ACTUATORS) + 2 * LINK_MASS + HEAVY_BRACKET["mass"] + 2 * LIGHT_BRACKET["mass"]
)


def joint_limits() -> JointLimits:
    """Position ±π (the study's ±180°; the modules are multi-turn) and the module specs."""
    return JointLimits(
        position_lower=np.full(6, -np.pi),
        position_upper=np.full(6, np.pi),
        velocity=np.array([a.velocity for a in ACTUATORS]),
        acceleration=np.array([a.acceleration for a in ACTUATORS]),
        jerk=np.array([a.jerk for a in ACTUATORS]),
        effort=np.array([a.effort for a in ACTUATORS]),
    )


# The parallel gripper (HEBI's X5-driven gripper as the reference; docs/arms.md says what is assumed): an
# X5-1 in a housing on the flange drives two fingers 0–40 mm each (80 mm between them), 20 N each at most
# (the X5-1's 2.5 N·m through the mechanism, limited), at 50 mm/s. The housing weighs the X5-1 and its
# mechanism, each finger 30 g. The tool point, the centre of a 10 mm sphere that may touch contact
# obstacles, sits on the axis 2 mm beyond the fingertips, the sphere reaching 12 mm beyond them: more
# than the 10 mm the IK keeps every other link off a contact obstacle, so the sphere is what touches it.
GRIPPER = GripperSpec(
    joints=("finger_left_joint", "finger_right_joint"),
    open_m=0.04,
    closed_m=0.0,
    force_n=20.0,
    speed_mps=0.05,
    stiffness=2000.0,
    damping=20.0,
)
#: The housing stands off the flange on a 15 mm adapter plate, which keeps it clear of the J5 module.
GRIPPER_MOUNT_Z = 0.015  # m
GRIPPER_HOUSING_SIZE = (0.07, 0.11, 0.05)  # m: x, y across the fingers' travel, z along the flange axis
GRIPPER_HOUSING_MASS = 0.45  # kg
GRIPPER_FINGER_SIZE = (0.02, 0.012, 0.06)  # m
GRIPPER_FINGER_MASS = 0.03  # kg
GRIPPER_TOOL_RADIUS = 0.01  # m
#: The torque layer's gains with the gripper (controller.torque): the wrist carries 0.5 kg more than the
#: ball and what it grasps, so its joints are stiffer, ω_n ≈ 27–29 rad/s at their inertia with the
#: gripper (twice the ball's J4–J6 inertia), damping near critical; the kit's others as they are.
GRIPPER_TORQUE = {
    "kp": [80.0, 120.0, 50.0, 20.0, 12.0, 6.0],
    "ki": [160.0, 240.0, 100.0, 40.0, 24.0, 12.0],
    "kd": [8.0, 14.0, 5.5, 1.5, 0.8, 0.35],
}
#: The home with the gripper: the kit's home moved (J2, J3, J4) so that the tool point, 10 cm farther out
#: than the ball, stands 0.20 m above the table instead of 0.04, pointing down as at the kit's home.
GRIPPER_HOME = (0.0008, 1.3981, 1.4677, 1.6696, -1.57, 0.0008)
#: The tool point along the flange axis (m, flange frame).
GRIPPER_TOOL_Z = GRIPPER_MOUNT_Z + GRIPPER_HOUSING_SIZE[2] + GRIPPER_FINGER_SIZE[2] + 0.002

#: A command crosses the modules' Ethernet and their firmware's cycle: one cycle of the bus each way at
#: 1 kHz (docs/feel.md).
ACTUATION_DELAY_S = 0.002


def spec(gripper: bool = False) -> ArmSpec:
    """The kit as an :class:`~robots.arms.spec.ArmSpec`: the modules' gearbox armature and damping, their
    springs, the bus's delay, the committed URDF: the ball on the flange, or (``gripper``) the gripper."""
    return ArmSpec(
        name="a2085_gripper" if gripper else "a2085",
        label="hebi_a-2085-06",
        joint_names=JOINT_NAMES,
        home=GRIPPER_HOME if gripper else tuple(float(v) for v in HOME),
        ee_frame=EE_FRAME,
        tool_frame=TOOL_FRAME,
        tool_radius=GRIPPER_TOOL_RADIUS if gripper else TOOL_TIP_RADIUS,
        urdf=(GRIPPER_URDF_PATH if gripper else URDF_PATH).read_text(),
        armature=tuple(a.armature for a in ACTUATORS),
        damping=tuple(a.damping for a in ACTUATORS),
        springs=SPRINGS,
        actuation_delay_s=ACTUATION_DELAY_S,
        gripper=GRIPPER if gripper else None,
        controller={"torque": GRIPPER_TORQUE} if gripper else {},
    )

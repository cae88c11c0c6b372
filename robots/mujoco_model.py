"""An arm as a MuJoCo model, built from the same URDF text that Pinocchio loads.

MuJoCo reads the arm's description (:attr:`robots.arms.spec.ArmSpec.urdf`, for the A-2085-06 the generated
``robots/a2085.urdf``) into an :class:`mujoco.MjSpec`; this module adds only what a URDF cannot say:
torque actuators limited to the joints' effort limits, the drive's damping and armature (the spec's:
the description's damping where it has one, else the data file's assumption), the end-effector and
tool sites, a force/torque sensor at the tool, and the gripper: a position servo on its first finger
joint, limited to the gripper's force, with the other fingers tied to it (the description's mimic
joints as equality constraints). Static links are kept as bodies (``fusestatic`` off) so frame names
match Pinocchio's, and inertias come only from the URDF (``inertiafromgeom`` off). A massless link
(HEBI's end effector, a tool frame) gets ``MIN_BODY_MASS`` (1e-9 kg, < 1e-8 N·m of gravity torque).

Collision bits: the arm collides with the environment, never with itself (the IK keeps links apart).
A link turned by the first joint alone keeps its height over the table it stands on, so it does not
collide with the table (``BASE_CONTYPE``; it does with obstacles), the way a base housing sits on it.
"""

from __future__ import annotations

import mujoco
import numpy as np

from robots.model import RobotModel, load_robot

MIN_BODY_MASS = 1e-9  # kg
MIN_BODY_INERTIA = 1e-12  # kg·m²
ARM_CONTYPE, ARM_CONAFFINITY = 2, 1
#: Links turned by the first joint alone (module docstring): they meet obstacles, not the table.
BASE_CONTYPE = 4
#: A gripper arm's tool sphere: it meets the table and obstacles, not the objects (sim.world).
TOOL_CONTYPE = 16
ENV_CONTYPE, ENV_CONAFFINITY = 1, 2 | BASE_CONTYPE | TOOL_CONTYPE
TABLE_CONAFFINITY = 2 | TOOL_CONTYPE
EE_SITE = "ee"
TOOL_SITE = "tool"
FORCE_SENSOR = "tool_force"
TORQUE_SENSOR = "tool_torque"
GRIPPER_ACTUATOR = "gripper"
#: The fingers' tie (time constant s, damping ratio): two 1 ms steps, the stiffest MuJoCo keeps stable.
FINGER_TIE_SOLREF = (0.002, 1.0)


def _base_bodies(spec: mujoco.MjSpec) -> set[str]:
    """The bodies with exactly one joint between them and the world (module docstring)."""
    model = spec.compile()
    bodies = set()
    for b in range(1, model.nbody):
        joints, body = 0, b
        while body != 0:
            joints += int(model.body_jntnum[body])
            body = int(model.body_parentid[body])
        if joints == 1:
            bodies.add(model.body(b).name)
    return bodies


def arm_spec(robot: RobotModel | None = None, timestep: float = 0.001) -> mujoco.MjSpec:
    """An editable spec of ``robot`` (default the A-2085-06) alone; a scene adds a floor, a table and
    obstacles to it."""
    robot = robot if robot is not None else load_robot()
    arm = robot.arm
    spec = mujoco.MjSpec.from_string(arm.urdf)
    spec.modelname = arm.name
    spec.compiler.fusestatic = False
    spec.compiler.discardvisual = True
    spec.compiler.inertiafromgeom = mujoco.mjtInertiaFromGeom.mjINERTIAFROMGEOM_FALSE
    spec.compiler.boundmass = MIN_BODY_MASS
    spec.compiler.boundinertia = MIN_BODY_INERTIA
    spec.option.timestep = timestep
    spec.option.integrator = mujoco.mjtIntegrator.mjINT_IMPLICITFAST
    base = _base_bodies(spec)
    for geom in spec.geoms:
        on_base = geom.parent.name in base
        geom.contype, geom.conaffinity = (BASE_CONTYPE, 0) if on_base else (ARM_CONTYPE, ARM_CONAFFINITY)
        geom.rgba = (
            [0.75, 0.2, 0.15, 1.0] if geom.type != mujoco.mjtGeom.mjGEOM_CYLINDER else [0.3, 0.3, 0.3, 1]
        )
    for name, effort, damping, armature in zip(
        arm.joint_names, robot.limits.effort, arm.damping, arm.armature, strict=True
    ):
        joint = spec.joint(name)
        joint.damping[0] = damping  # MuJoCo 4: [linear, quadratic, cubic] damping coefficients
        joint.armature = armature
        motor = spec.add_actuator(name=name, target=name, trntype=mujoco.mjtTrn.mjTRN_JOINT)
        motor.ctrllimited = True
        motor.ctrlrange = [-effort, effort]
        motor.gear[0] = 1.0
    if arm.gripper is not None:
        add_gripper(spec, arm.gripper)
    spec.body(arm.ee_frame).add_site(name=EE_SITE, size=[0.005, 0, 0])
    spec.body(arm.tool_frame).add_site(name=TOOL_SITE, size=[0.005, 0, 0])
    spec.add_sensor(name=FORCE_SENSOR, type=mujoco.mjtSensor.mjSENS_FORCE,
                    objtype=mujoco.mjtObj.mjOBJ_SITE, objname=TOOL_SITE)  # fmt: skip
    spec.add_sensor(name=TORQUE_SENSOR, type=mujoco.mjtSensor.mjSENS_TORQUE,
                    objtype=mujoco.mjtObj.mjOBJ_SITE, objname=TOOL_SITE)  # fmt: skip
    return spec


def add_gripper(spec: mujoco.MjSpec, gripper) -> None:
    """The gripper's servo (module docstring): u ∈ [closed_m, open_m] is the first finger's set-point,
    f = k (u − x) − c ẋ within ± force_n; the other fingers equal the first (equality constraints)."""
    first, *others = gripper.joints
    for name in gripper.joints:
        joint = spec.joint(name)
        joint.range = [min(gripper.closed_m, gripper.open_m), max(gripper.closed_m, gripper.open_m)]
        joint.damping[0] = 0.0
    servo = spec.add_actuator(name=GRIPPER_ACTUATOR, target=first, trntype=mujoco.mjtTrn.mjTRN_JOINT)
    servo.set_to_position(kp=gripper.stiffness, kv=gripper.damping)
    servo.ctrllimited = True
    servo.ctrlrange = [gripper.closed_m, gripper.open_m]
    servo.forcelimited = True
    servo.forcerange = [-gripper.force_n, gripper.force_n]
    tied = {(e.name1, e.name2) for e in spec.equalities if e.type == mujoco.mjtEq.mjEQ_JOINT}
    for name in others:
        if (name, first) not in tied:  # MuJoCo's URDF reader ties a mimic joint itself
            equality = spec.add_equality(type=mujoco.mjtEq.mjEQ_JOINT, name1=name, name2=first)
            equality.data[:5] = np.array([0.0, 1.0, 0.0, 0.0, 0.0])
    for equality in spec.equalities:  # a finger weighs grams: the default 20 ms tie would let it sag
        if equality.type == mujoco.mjtEq.mjEQ_JOINT and equality.name2 == first:
            equality.solref = FINGER_TIE_SOLREF


def arm_model(robot: RobotModel | None = None, timestep: float = 0.001) -> mujoco.MjModel:
    """The compiled arm alone."""
    return arm_spec(robot, timestep).compile()

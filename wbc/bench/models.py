"""``teleop models``: an arm's model cross-check table (Pinocchio vs MuJoCo, and for the A-2085-06 HEBI's
own robot model too)."""

from __future__ import annotations

import mujoco
import numpy as np
import pinocchio as pin

from robots import a2085
from robots.configuration import Configuration
from robots.model import DEFAULT_ROBOT, KIT, load_robot
from robots.mujoco_model import EE_SITE, arm_model


def agreement(n_configs: int = 50, seed: int = 0, name: str = DEFAULT_ROBOT) -> dict[str, float]:
    """Largest disagreement over random configurations within the joint limits (±π at most), per
    quantity (SI units; rotations in degrees); the twin's fingers where the controller's model holds
    them."""
    robot = load_robot(name)
    arm = robot.arm
    config = Configuration(robot)
    fid = robot.frame_id(robot.ee_frame)
    model = arm_model(robot)
    data = mujoco.MjData(model)
    site = model.site(EE_SITE).id
    qadr = [model.jnt_qposadr[model.joint(j).id] for j in arm.joint_names]
    dof = [model.jnt_dofadr[model.joint(j).id] for j in arm.joint_names]
    if arm.gripper is not None:
        for j in arm.gripper.joints:
            data.qpos[model.jnt_qposadr[model.joint(j).id]] = arm.gripper.open_m
    hebi_model = None
    if name == KIT[0]:  # the kit with its ball: HEBI's HRDF (which has no gripper)
        try:
            import hebi

            hebi_model = hebi.robot_model.import_from_hrdf_string(a2085.HRDF)
        except ImportError:
            pass
    worst: dict[str, float] = {}

    def record(key: str, value: float) -> None:
        worst[key] = max(worst.get(key, 0.0), float(value))

    n = robot.nq
    mass_mj = np.zeros((model.nv, model.nv))
    jac_p, jac_r = np.zeros((3, model.nv)), np.zeros((3, model.nv))
    low = np.maximum(robot.limits.position_lower, -np.pi)
    high = np.minimum(robot.limits.position_upper, np.pi)
    for q in np.random.default_rng(seed).uniform(low, high, size=(n_configs, n)):
        config.update(q)
        oMf = config.get_transform(fid)
        data.qpos[qadr] = q
        mujoco.mj_forward(model, data)
        record("mujoco ee position [m]", np.abs(data.site_xpos[site] - oMf.translation).max())
        mujoco.mj_jacSite(model, data, jac_p, jac_r, site)
        jac = config.get_frame_jacobian(fid, pin.LOCAL_WORLD_ALIGNED)
        record("mujoco jacobian", np.abs(jac - np.vstack([jac_p, jac_r])[:, dof]).max())
        mujoco.mj_fullM(model, data, mass_mj)
        mass = pin.crba(robot.model, config.data, q)
        mass = np.triu(mass) + np.triu(mass, 1).T
        block = mass_mj[np.ix_(dof, dof)] - np.diag(model.dof_armature[dof])
        record("mujoco mass matrix [kg m^2]", np.abs(block - mass).max())
        gravity = pin.computeGeneralizedGravity(robot.model, config.data, q)
        record("mujoco gravity [N m]", np.abs(data.qfrc_bias[dof] - gravity).max())
        if hebi_model is not None:
            pose = hebi_model.get_end_effector(q)
            record("hebi ee position [m]", np.linalg.norm(pose[:3, 3] - oMf.translation))
            angle = np.degrees(np.linalg.norm(pin.log3(pose[:3, :3].T @ oMf.rotation)))
            record("hebi ee orientation [deg]", angle)
            hebi_gravity = hebi_model.get_grav_comp_efforts(q, np.array([0.0, 0.0, -9.81]))
            record("hebi gravity [N m]", np.abs(hebi_gravity - gravity).max())
    return worst


def main(n_configs: int = 50, name: str | None = None) -> int:
    name = name if name is not None else DEFAULT_ROBOT
    rows = agreement(n_configs, name=name)
    label = load_robot(name).arm.label
    print(f"{label} ({name}) model agreement over {n_configs} random configurations (max |difference|)")
    for key, value in rows.items():
        print(f"  {key:<30s} {value:10.3e}")
    return 0

"""``teleop models``: the A-2085-06 model cross-check table (Pinocchio vs MuJoCo vs HEBI's robot model)."""

from __future__ import annotations

import mujoco
import numpy as np
import pinocchio as pin

from robots import a2085
from robots.configuration import Configuration
from robots.model import load_robot
from robots.mujoco_model import EE_SITE, arm_model


def agreement(n_configs: int = 50, seed: int = 0) -> dict[str, float]:
    """Largest disagreement over random configurations, per quantity (SI units; rotations in degrees)."""
    robot = load_robot("a2085")
    config = Configuration(robot)
    fid = robot.frame_id(robot.ee_frame)
    model = arm_model()
    data = mujoco.MjData(model)
    site = model.site(EE_SITE).id
    try:
        import hebi

        hebi_model = hebi.robot_model.import_from_hrdf_string(a2085.HRDF)
    except ImportError:
        hebi_model = None
    worst: dict[str, float] = {}

    def record(key: str, value: float) -> None:
        worst[key] = max(worst.get(key, 0.0), float(value))

    mass_mj = np.zeros((6, 6))
    jac_p, jac_r = np.zeros((3, 6)), np.zeros((3, 6))
    for q in np.random.default_rng(seed).uniform(-np.pi, np.pi, size=(n_configs, 6)):
        config.update(q)
        oMf = config.get_transform(fid)
        data.qpos[:] = q
        mujoco.mj_forward(model, data)
        record("mujoco ee position [m]", np.abs(data.site_xpos[site] - oMf.translation).max())
        mujoco.mj_jacSite(model, data, jac_p, jac_r, site)
        jac = config.get_frame_jacobian(fid, pin.LOCAL_WORLD_ALIGNED)
        record("mujoco jacobian", np.abs(jac - np.vstack([jac_p, jac_r])).max())
        mujoco.mj_fullM(model, data, mass_mj)
        mass = pin.crba(robot.model, config.data, q)
        mass = np.triu(mass) + np.triu(mass, 1).T
        record("mujoco mass matrix [kg m^2]", np.abs(mass_mj - np.diag(model.dof_armature) - mass).max())
        gravity = pin.computeGeneralizedGravity(robot.model, config.data, q)
        record("mujoco gravity [N m]", np.abs(data.qfrc_bias - gravity).max())
        if hebi_model is not None:
            pose = hebi_model.get_end_effector(q)
            record("hebi ee position [m]", np.linalg.norm(pose[:3, 3] - oMf.translation))
            angle = np.degrees(np.linalg.norm(pin.log3(pose[:3, :3].T @ oMf.rotation)))
            record("hebi ee orientation [deg]", angle)
            hebi_gravity = hebi_model.get_grav_comp_efforts(q, np.array([0.0, 0.0, -9.81]))
            record("hebi gravity [N m]", np.abs(hebi_gravity - gravity).max())
    return worst


def main(n_configs: int = 50) -> int:
    rows = agreement(n_configs)
    print(f"A-2085-06 model agreement over {n_configs} random configurations (max |difference|)")
    for key, value in rows.items():
        print(f"  {key:<30s} {value:10.3e}")
    return 0

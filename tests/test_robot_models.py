"""The A-2085-06 model: Pinocchio vs MuJoCo vs HEBI's own robot model, and the committed URDF."""

from __future__ import annotations

import re
from pathlib import Path

import mujoco
import numpy as np
import pinocchio as pin
import pytest

from robots import a2085, a2085_urdf
from robots.configuration import Configuration
from robots.model import load_robot
from robots.mujoco_model import EE_SITE, arm_model

REFERENCE = Path(__file__).resolve().parents[2] / "shared" / "reference" / "hebi_reference_numbers.txt"
RNG = np.random.default_rng(20261213)
RANDOM_Q = RNG.uniform(-np.pi, np.pi, size=(60, 6))


@pytest.fixture(scope="module")
def robot():
    return load_robot("a2085")


@pytest.fixture(scope="module")
def mj():
    model = arm_model()
    return model, mujoco.MjData(model)


@pytest.fixture(scope="module")
def hebi_model():
    hebi = pytest.importorskip("hebi")
    return hebi.robot_model.import_from_hrdf_string(a2085.HRDF)


def test_committed_urdf_is_current():
    assert a2085.URDF_PATH.read_text() == a2085_urdf.generate(), "run `python -m robots.a2085_urdf`"


def test_model_shape_and_limits(robot):
    model = robot.model
    assert model.nq == model.nv == 6
    assert [model.names[i] for i in range(1, 7)] == list(a2085.JOINT_NAMES)
    np.testing.assert_allclose(model.lowerPositionLimit, -np.pi)
    np.testing.assert_allclose(model.upperPositionLimit, np.pi)
    np.testing.assert_allclose(model.velocityLimit, [3.14, 1.57, 3.14, 9.42, 9.42, 9.42])
    np.testing.assert_allclose(model.effortLimit, [20, 38, 20, 2.5, 2.5, 2.5])
    # Every moving link carries primitive collision geometry, and so does the base.
    bodies_with_geometry = {g.parentJoint for g in robot.collision_model.geometryObjects}
    assert bodies_with_geometry == set(range(7))
    for geom in robot.collision_model.geometryObjects:
        assert type(geom.geometry).__name__ in {"Box", "Cylinder", "Sphere", "Capsule"}


def test_total_mass_matches_libhebi(robot, hebi_model):
    # The base housing hangs on the universe joint, so it is in inertias[0].
    total = sum(inertia.mass for inertia in robot.model.inertias)
    assert total == pytest.approx(3.478, abs=1e-9)
    assert total == pytest.approx(float(np.sum(hebi_model.masses)), rel=1e-2)


@pytest.mark.parametrize("q", RANDOM_Q[:50])
def test_pinocchio_agrees_with_mujoco(robot, mj, q):
    model, data = mj
    data.qpos[:] = q
    data.qvel[:] = 0.0
    mujoco.mj_forward(model, data)
    config = Configuration(robot, q)
    fid = robot.frame_id(robot.ee_frame)
    placement = config.get_transform(fid)
    site = model.site(EE_SITE).id
    np.testing.assert_allclose(data.site_xpos[site], placement.translation, atol=1e-6)
    np.testing.assert_allclose(data.site_xmat[site].reshape(3, 3), placement.rotation, atol=1e-6)

    jac_p, jac_r = np.zeros((3, 6)), np.zeros((3, 6))
    mujoco.mj_jacSite(model, data, jac_p, jac_r, site)
    jac = config.get_frame_jacobian(fid, pin.LOCAL_WORLD_ALIGNED)
    np.testing.assert_allclose(jac[:3], jac_p, atol=1e-6)
    np.testing.assert_allclose(jac[3:], jac_r, atol=1e-6)

    mass_mj = np.zeros((6, 6))
    mujoco.mj_fullM(model, data, mass_mj)
    mass_pin = pin.crba(robot.model, config.data, q)
    mass_pin = np.triu(mass_pin) + np.triu(mass_pin, 1).T
    np.testing.assert_allclose(mass_mj - np.diag(model.dof_armature), mass_pin, atol=1e-6)

    gravity = pin.computeGeneralizedGravity(robot.model, config.data, q)
    np.testing.assert_allclose(data.qfrc_bias, gravity, atol=1e-6)


def _reference_configs() -> list[tuple[str, np.ndarray, np.ndarray, np.ndarray]]:
    """(name, q, EE pose 4×4, grav comp) parsed from the hebi-py reference numbers, when present."""
    if not REFERENCE.exists():
        return []
    text = REFERENCE.read_text()
    blocks = re.findall(r"=== Config '([^']+)': q = \[([^\]]+)\] ===\n(.*?)(?====)", text, flags=re.S)
    out = []
    for name, q_text, body in blocks:
        pose = re.search(r"end-effector pose \(4x4, base frame\):\n(.*?)\ngrav", body, flags=re.S).group(1)
        grav = re.search(r"grav comp efforts.*?:\n\[([^\]]+)\]", body, flags=re.S).group(1)
        pose_values = pose.replace("[", " ").replace("]", " ").split()
        out.append((name, np.array(q_text.split(), float), np.array(pose_values, float).reshape(4, 4),
                    np.array(grav.split(), float)))  # fmt: skip
    return out


@pytest.mark.parametrize(
    "name,q,pose,grav", _reference_configs(), ids=lambda v: v if isinstance(v, str) else ""
)
def test_pinocchio_reproduces_hebi_reference_numbers(robot, name, q, pose, grav):
    config = Configuration(robot, q)
    placement = config.get_transform(robot.frame_id(robot.ee_frame))
    np.testing.assert_allclose(placement.translation, pose[:3, 3], atol=1e-5)
    np.testing.assert_allclose(placement.rotation, pose[:3, :3], atol=1e-5)
    np.testing.assert_allclose(pin.computeGeneralizedGravity(robot.model, config.data, q), grav, atol=1e-5)


def _rotation_angle_deg(r_a: np.ndarray, r_b: np.ndarray) -> float:
    return float(np.degrees(np.linalg.norm(pin.log3(r_a.T @ r_b))))


@pytest.mark.parametrize("q", RANDOM_Q[:25])
def test_pinocchio_agrees_with_hebi_robot_model(robot, hebi_model, q):
    config = Configuration(robot, q)
    placement = config.get_transform(robot.frame_id(robot.ee_frame))
    hebi_pose = hebi_model.get_end_effector(q)
    assert np.linalg.norm(placement.translation - hebi_pose[:3, 3]) < 1e-3
    assert _rotation_angle_deg(placement.rotation, hebi_pose[:3, :3]) < 0.1
    ours = pin.computeGeneralizedGravity(robot.model, config.data, q)
    theirs = hebi_model.get_grav_comp_efforts(q, np.array([0.0, 0.0, -9.81]))
    assert np.all(np.abs(ours - theirs) <= np.maximum(0.02 * np.abs(theirs), 0.05))
    # HEBI's end-effector Jacobian is Pinocchio's LOCAL_WORLD_ALIGNED one.
    jac = config.get_frame_jacobian(robot.frame_id(robot.ee_frame), pin.LOCAL_WORLD_ALIGNED)
    np.testing.assert_allclose(jac, hebi_model.get_jacobian_end_effector(q), atol=1e-5)


def test_joint_axes_match_hebi_at_zero(robot):
    # HEBI's joint axes at q = 0 (hebi.md §1c): +z, −y, +y, −y, −z, +y in the base frame.
    config = Configuration(robot, np.zeros(6))
    axes = [config.data.oMi[j].rotation[:, 2] for j in range(1, 7)]
    expected = [(0, 0, 1), (0, -1, 0), (0, 1, 0), (0, -1, 0), (0, 0, -1), (0, 1, 0)]
    np.testing.assert_allclose(axes, expected, atol=1e-12)


@pytest.mark.parametrize(
    "q, message",
    [
        (np.zeros(5), r"shape \(6,\)"),
        (np.full(6, np.nan), "finite"),
        (np.array([0, 0, np.inf, 0, 0, 0]), "finite"),
    ],
)
def test_bad_configuration_is_a_clear_value_error(robot, q, message):
    config = Configuration(robot, a2085.HOME)
    with pytest.raises(ValueError, match=message):
        config.update(q)
    np.testing.assert_array_equal(config.q, a2085.HOME)  # the configuration is unharmed


def test_unknown_names_are_clear_value_errors(robot):
    with pytest.raises(ValueError, match="unknown robot 'kuka'; available: a2085, a2085_gripper, panda, ur5"):
        load_robot("kuka")
    with pytest.raises(ValueError, match="no frame 'gripper'"):
        robot.frame_id("gripper")

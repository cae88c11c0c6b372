"""Every arm the package knows: its description loaded, its twin against its model, the IK and the torque
layer on it, and the refusals of a description the controller cannot drive."""

from __future__ import annotations

import xml.etree.ElementTree as ET

import mujoco
import numpy as np
import pinocchio as pin
import pytest

from robots.arms.description import DescriptionError, check_drivable
from robots.configuration import Configuration
from robots.interfaces import ArmCommand
from robots.model import load_robot, robot_names
from robots.mujoco_model import EE_SITE, GRIPPER_ACTUATOR, TOOL_SITE, arm_model
from sim.kit import KitSpec
from sim.world import MujocoWorld
from tasks import ConfigurationLimit, FrameTask, PostureTask, VelocityLimit
from tasks.collision import self_collision_pairs, srdf_link
from wbc.control.settings import ControllerSettings
from wbc.control.torque import TorqueController
from wbc.ik.differential import IKStatus
from wbc.ik.native import NativeIK

ARMS = robot_names()


@pytest.fixture(scope="module", params=ARMS)
def arm(request):
    robot = load_robot(request.param)
    model = arm_model(robot)
    return robot, model


def _place(model: mujoco.MjModel, data: mujoco.MjData, robot, q: np.ndarray) -> None:
    """The twin at the driven joints q, its fingers where the controller's model holds them (open)."""
    for name, value in zip(robot.arm.joint_names, q, strict=True):
        data.qpos[model.jnt_qposadr[model.joint(name).id]] = value
    if robot.arm.gripper is not None:
        for name in robot.arm.gripper.joints:
            data.qpos[model.jnt_qposadr[model.joint(name).id]] = robot.arm.gripper.open_m
    mujoco.mj_forward(model, data)


def test_the_known_arms():
    assert {"a2085", "a2085_gripper", "panda", "ur5"} <= set(ARMS)
    assert load_robot("panda").nq == 7 and load_robot("ur5").nq == 6


def test_an_arm_is_its_description(arm):
    robot, model = arm
    spec = robot.arm
    assert tuple(robot.model.names[1:]) == spec.joint_names  # driven joints only, fingers locked
    limits = robot.limits
    assert np.all(limits.position_lower <= spec.home) and np.all(np.array(spec.home) <= limits.position_upper)
    assert np.all(limits.effort > 0) and np.all(limits.velocity > 0)
    for geom in robot.collision_model.geometryObjects:  # the IK's dampers need primitives
        assert type(geom.geometry).__name__ in {"Box", "Cylinder", "Sphere", "Capsule"}, geom.name
    tool = robot.frame_id(robot.tool_frame)
    spheres = [g for g in robot.collision_model.geometryObjects if g.parentFrame == tool]
    assert [g.geometry.radius for g in spheres] == [spec.tool_radius]
    # The twin drives the same joints with the spec's drive and the URDF's limits.
    dof = [model.jnt_dofadr[model.joint(name).id] for name in spec.joint_names]
    np.testing.assert_array_equal(model.dof_armature[dof], spec.armature)
    np.testing.assert_array_equal(model.dof_damping[dof], spec.damping)
    ranges = np.array([model.actuator(name).ctrlrange for name in spec.joint_names])
    np.testing.assert_array_equal(ranges, np.column_stack([-limits.effort, limits.effort]))
    if spec.gripper is not None:
        servo = model.actuator(GRIPPER_ACTUATOR)
        np.testing.assert_array_equal(servo.forcerange, [-spec.gripper.force_n, spec.gripper.force_n])


def test_the_self_collision_pairs_leave_out_what_the_srdf_disables(arm):
    """Every geom, fingers included (their locked joints are their own parents in the reduced model),
    speaks through a link; no pair of links the SRDF disables is kept, and every other pair of geoms
    two joints apart is."""
    robot, _ = arm
    disabled = robot.arm.disabled_pairs
    named = {name for pair in disabled for name in pair}
    geoms = robot.collision_model.geometryObjects
    link = [srdf_link(robot.model, g.parentFrame, named) for g in geoms]
    assert all(robot.model.existFrame(name) for name in link)
    pairs = set(self_collision_pairs(robot))
    supports = [set(robot.model.supports[g.parentJoint]) for g in geoms]
    for i in range(len(geoms)):
        for j in range(i + 1, len(geoms)):
            apart = len(supports[i] ^ supports[j]) >= 2
            expected = apart and frozenset((link[i], link[j])) not in disabled
            assert ((i, j) in pairs) == expected, (geoms[i].name, geoms[j].name)


def test_the_twin_agrees_with_the_model(arm):
    """Poses, Jacobians, mass matrices and gravity at random configurations: one description, two loaders."""
    robot, model = arm
    data = mujoco.MjData(model)
    spec, limits = robot.arm, robot.limits
    dof = [model.jnt_dofadr[model.joint(name).id] for name in spec.joint_names]
    n = robot.nq
    sites = {EE_SITE: robot.frame_id(robot.ee_frame), TOOL_SITE: robot.frame_id(robot.tool_frame)}
    low, high = np.maximum(limits.position_lower, -np.pi), np.minimum(limits.position_upper, np.pi)
    for q in np.random.default_rng(21).uniform(low, high, size=(12, n)):
        _place(model, data, robot, q)
        config = Configuration(robot, q)
        for site, frame in sites.items():
            placement = config.get_transform(frame)
            s = model.site(site).id
            np.testing.assert_allclose(data.site_xpos[s], placement.translation, atol=1e-9)
            np.testing.assert_allclose(data.site_xmat[s].reshape(3, 3), placement.rotation, atol=1e-9)
            jac_p, jac_r = np.zeros((3, model.nv)), np.zeros((3, model.nv))
            mujoco.mj_jacSite(model, data, jac_p, jac_r, s)
            jac = config.get_frame_jacobian(frame, pin.LOCAL_WORLD_ALIGNED)
            np.testing.assert_allclose(jac, np.vstack([jac_p, jac_r])[:, dof], atol=1e-9)
        full = np.zeros((model.nv, model.nv))
        mujoco.mj_fullM(model, data, full)
        mass = pin.crba(robot.model, config.data, q)
        mass = np.triu(mass) + np.triu(mass, 1).T
        np.testing.assert_allclose(full[np.ix_(dof, dof)] - np.diag(spec.armature), mass, atol=1e-7)
        gravity = pin.computeGeneralizedGravity(robot.model, config.data, q)
        np.testing.assert_allclose(data.qfrc_bias[dof], gravity, atol=1e-6)


def test_the_ik_reaches_a_pose_within_the_limits(arm):
    """The QP from home to the tool pose of a configuration 0.3 rad away: it gets there, and every
    step stays within the position and velocity limits."""
    robot, _ = arm
    limits = robot.limits
    home = np.array(robot.arm.home)
    rng = np.random.default_rng(7)
    goal_q = np.clip(
        home + rng.uniform(-0.3, 0.3, robot.nq), limits.position_lower + 0.05, limits.position_upper - 0.05
    )
    goal = Configuration(robot, goal_q).get_transform(robot.frame_id(robot.tool_frame))
    config = Configuration(robot, home)
    task = FrameTask(robot.tool_frame, 1.0, 0.5, gain=0.25, lm_damping=1.0)
    task.set_target(goal.translation.copy(), goal.rotation.copy())
    posture = PostureTask(1e-3)
    posture.set_target(home)
    ik = NativeIK(config, [task, posture], limits=[VelocityLimit(limits), ConfigurationLimit(limits)])
    dt = 0.001
    for _ in range(3000):
        result = ik.solve(config, dt)
        assert result.status is IKStatus.SOLVED
        assert np.all(np.abs(result.v) <= limits.velocity * (1 + 1e-6))
        config.integrate_inplace(result.v, dt)
        assert np.all(config.q >= limits.position_lower - 1e-9) and np.all(
            config.q <= limits.position_upper + 1e-9
        )
    reached = config.get_transform(robot.frame_id(robot.tool_frame))
    assert np.linalg.norm(reached.translation - goal.translation) < 1e-4
    assert np.linalg.norm(pin.log3(reached.rotation.T @ goal.rotation)) < 1e-3


def _torque_controller(robot) -> TorqueController:
    settings = ControllerSettings().with_overrides(robot.arm.controller)
    return TorqueController(robot, settings.torque)


def test_the_torque_model_is_the_twins_inverse_dynamics(arm):
    """τ_model = M q̈ + C q̇ + g + B q̇ with the spec's armature and damping, against MuJoCo's mj_inverse."""
    robot, model = arm
    data = mujoco.MjData(model)
    controller = _torque_controller(robot)
    dof = [model.jnt_dofadr[model.joint(name).id] for name in robot.arm.joint_names]
    rng = np.random.default_rng(5)
    for _ in range(10):
        q, dq, ddq = (rng.uniform(-1, 1, robot.nq) for _ in range(3))
        _place(model, data, robot, np.clip(q, robot.limits.position_lower, robot.limits.position_upper))
        q = data.qpos[[model.jnt_qposadr[model.joint(n).id] for n in robot.arm.joint_names]].copy()
        data.qvel[:], data.qacc[:] = 0.0, 0.0
        data.qvel[dof], data.qacc[dof] = dq, ddq
        mujoco.mj_inverse(model, data)
        np.testing.assert_allclose(controller.inverse_dynamics(q, dq, ddq), data.qfrc_inverse[dof], atol=1e-6)


def test_the_torque_layer_holds_home_and_tracks_a_motion(arm):
    """On the twin (exact sensing, no delay): home held under gravity to 1 mrad for 1 s, then a 0.1 rad,
    0.5 Hz sine on every joint followed within 0.5° RMS, never saturating."""
    robot, _ = arm
    world = MujocoWorld(kit=KitSpec.ideal(), robot=robot)
    controller = _torque_controller(robot)
    home = np.array(robot.arm.home)
    state = world.reset(home)
    zero = np.zeros(robot.nq)
    command = ArmCommand(tau=np.zeros(robot.nq))
    held = []
    for _ in range(1000):
        command.tau[:] = controller.compute(state.q, state.dq, home, zero, zero)
        world.write(command)
        world.step()
        state = world.read()
        held.append(np.abs(state.q - home).max())
    assert max(held) < 1e-3, f"home drifted {max(held):.2e} rad"
    w = 2 * np.pi * 0.5
    errors = []
    for k in range(2000):
        t = k * world.dt
        q_ref = home + 0.1 * np.sin(w * t)
        dq_ref = np.full(robot.nq, 0.1 * w * np.cos(w * t))
        ddq_ref = np.full(robot.nq, -0.1 * w * w * np.sin(w * t))
        command.tau[:] = controller.compute(state.q, state.dq, q_ref, dq_ref, ddq_ref)
        world.write(command)
        world.step()
        state = world.read()
        errors.append(state.q - (home + 0.1 * np.sin(w * (t + world.dt))))
    rms = float(np.degrees(np.sqrt(np.mean(np.square(errors)))))
    assert rms < 0.5, f"{robot.name}: {rms:.3f}° RMS"
    assert controller.counters.saturated == 0


def test_a_description_without_effort_limits_or_inertias_is_refused():
    urdf = ET.fromstring(
        '<robot name="r"><link name="a"/><link name="b"><inertial><mass value="1"/></inertial></link>'
        '<link name="c"/>'
        '<joint name="j1" type="revolute"><parent link="a"/><child link="b"/><limit effort="0" velocity="1"/>'
        '</joint><joint name="j2" type="revolute"><parent link="b"/><child link="c"/>'
        '<limit effort="5" velocity="1"/></joint></robot>'
    )
    with pytest.raises(DescriptionError, match="joint 'j1' has no effort limit") as error:
        check_drivable(urdf, ("j1", "j2"), "r")
    assert "\n" not in str(error.value)
    with pytest.raises(DescriptionError, match="link 'c' has no inertia"):
        check_drivable(urdf, ("j2",), "r")


def _loop_and_hold(duration: float, posture_cost: float) -> dict[str, np.ndarray]:
    """The Panda's tool taken 5 cm out and back (0.3–1.3 s), then held still until ``duration``."""
    from sim.scenario import Scenario
    from wbc.runtime.session import run_sim

    waypoints = [
        {"t": 0.0, "pos_mm": [0, 0, 0], "buttons": 0},
        {"t": 0.1, "pos_mm": [0, 0, 0], "buttons": 1},
        {"t": 0.3, "pos_mm": [0, 0, 0], "buttons": 1},
        {"t": 0.8, "pos_mm": [15, 8, -12], "buttons": 1},
        {"t": 1.3, "pos_mm": [0, 0, 0], "buttons": 1},
        {"t": duration, "pos_mm": [0, 0, 0], "buttons": 1},
    ]
    scenario = Scenario.from_dict(
        {
            "duration": duration,
            "robot": {"model": "panda"},
            "master": {"waypoints": waypoints},
            "controller": {"ik": {"posture_cost": posture_cost}},
        }
    )
    return run_sim(scenario, fast=True, progress=False).signals


def test_a_seven_dof_arm_holds_its_elbow_with_the_posture():
    """The Panda's one redundant joint: with the null-space posture the arm comes back to the posture it
    started in once the tool is back, and then stands (the tool still, the elbow too); without it the
    elbow wanders off through the loop, the tool going exactly where it is told either way."""
    held = _loop_and_hold(4.0, 1e-3)
    t, q, tool = held["t"][:, 0], held["q"], held["ee_pos"]
    start, settled = np.searchsorted(t, 0.1), np.searchsorted(t, 3.0)
    assert np.abs(q[-1] - q[start]).max() < 2e-3, "the posture brings the elbow back"
    assert np.abs(q[settled:] - q[-1]).max() < 2e-4, "then nothing moves"
    assert np.abs(tool[settled:] - tool[-1]).max() < 1e-4
    free = _loop_and_hold(2.0, 0.0)
    t, q, tool = free["t"][:, 0], free["q"], free["ee_pos"]
    back = np.searchsorted(t, 1.5)
    assert np.abs(q[back] - q[np.searchsorted(t, 0.1)]).max() > 0.05, "without it the elbow wanders"
    assert np.abs(tool[back] - tool[np.searchsorted(t, 0.1)]).max() < 1e-3  # while the tool is back


def _swings(velocity: np.ndarray, amplitude: float) -> int:
    """How often ``velocity`` (one joint, per cycle) goes from beyond +amplitude to beyond −amplitude or
    back: the half-periods of an oscillation that large."""
    side, swings = 0, 0
    for v in velocity:
        now = 1 if v > amplitude else -1 if v < -amplitude else side
        swings += side != 0 and now != side
        side = now
    return swings


@pytest.mark.parametrize(("posture_gain", "most"), [(None, 4), (1.0, None)], ids=["default", "dead-beat"])
def test_a_seven_dof_arm_brings_its_null_space_home_without_swinging(posture_gain, most):
    """The Panda's tool taken down and across: the posture brings the elbow back, slowly (``posture_gain``
    0.01), and the reference's joint velocities turn no more often than the motion does (four times beyond
    ±0.1 rad/s: down, across, and the stops). A dead-beat posture (gain 1)
    asks its null space for the whole error every cycle, rides the acceleration box back and forth and
    swings the elbow at about 5 Hz (±1 rad/s at the base joint) through the whole motion."""
    from sim.scenario import Scenario
    from wbc.runtime.session import run_sim

    down = {"pos_mm": [0, -20, -30], "rpy_deg": [0, 0, 0]}
    across = {"pos_mm": [20, 0, -10], "rpy_deg": [0, 0, 0]}
    waypoints = [
        {"t": 0.0, "pos_mm": [0, 0, 0], "rpy_deg": [0, 0, 0], "buttons": 0},
        {"t": 0.2, "pos_mm": [0, 0, 0], "rpy_deg": [0, 0, 0], "buttons": 1},
        {"t": 0.8, **down, "buttons": 1},
        {"t": 1.6, **across, "buttons": 1},
        {"t": 2.5, **across, "buttons": 1},
    ]
    ik = {} if posture_gain is None else {"posture_gain": posture_gain}
    scenario = Scenario.from_dict(
        {
            "duration": 2.5,
            "robot": {"model": "panda"},
            "master": {"waypoints": waypoints},
            "controller": {"ik": ik},
        }
    )
    dq_ref = run_sim(scenario, fast=True, progress=False).signals["dq_ref"]
    swings = max(_swings(dq_ref[:, j], 0.1) for j in range(7))
    if most is None:
        assert swings > 10, swings
    else:
        assert swings <= most, swings


def test_per_joint_settings_are_checked_against_the_scenarios_arm():
    from robots.errors import ConfigurationError
    from sim.scenario import Scenario
    from wbc.runtime.slave_station import controller_settings

    with pytest.raises(
        ConfigurationError, match=r"^controller\.torque\.kp has 2 values, the arm has 6 joints$"
    ):
        controller_settings(Scenario.from_dict({"controller": {"torque": {"kp": [1, 2]}}}))
    seven = {"robot": {"model": "panda"}, "controller": {"torque": {"kd": [1.0] * 6}}}
    with pytest.raises(
        ConfigurationError, match=r"^controller\.torque\.kd has 6 values, the arm has 7 joints$"
    ):
        controller_settings(Scenario.from_dict(seven))
    assert len(controller_settings(Scenario.from_dict({"robot": {"model": "panda"}})).torque.kp) == 7

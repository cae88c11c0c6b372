"""The compiled IK kernel (wbc.ik.native.NativeIK) against the Python path
(wbc.ik.differential.DifferentialIK): two
independent implementations of one QP — numpy + Pinocchio/coal/proxqp through their Python bindings,
and C++ against the same libraries' C++ API — must build the same QP and return the same velocity,
status and diagnostics, step after step, on streams that exercise every limit, the collision rows,
the relaxation of the acceleration limit and the fallbacks."""

from __future__ import annotations

import numpy as np
import pinocchio as pin
import pytest

from robots.a2085 import HOME
from robots.configuration import Configuration
from robots.model import load_robot
from robots.obstacles import Obstacle
from tasks import (
    AccelerationLimit,
    CollisionAvoidance,
    ConfigurationLimit,
    DampingTask,
    FrameTask,
    OrientationTask,
    PositionTask,
    PostureTask,
    Task,
    VelocityLimit,
)
from wbc.ik.differential import DifferentialIK, IKStatus
from wbc.ik.native import AGREEMENT, NativeIK

ROBOT = load_robot("a2085")
EE = "end_effector"
DT = 1e-3
BOX = Obstacle("box", "box", pos=np.array([0.5, -0.1, -0.04]), size=np.array([0.3, 0.4, 0.1]))
POST = Obstacle("post", "cylinder", pos=np.array([0.35, 0.25, 0.2]), size=np.array([0.04, 0.4]))
BALL = Obstacle("ball", "sphere", pos=np.array([0.3, -0.3, 0.35]), size=np.array([0.05]))
PILL = Obstacle("pill", "capsule", pos=np.array([0.2, 0.35, 0.45]), size=np.array([0.03, 0.2]))


def make_pair(tasks_of, limits, obstacles=None):
    """The same problem twice: (configuration, tasks, solver) for the Python path and for the kernel."""
    built = []
    for solver in (DifferentialIK, NativeIK):
        config = Configuration(ROBOT, HOME)
        tasks = tasks_of(config)
        collision = CollisionAvoidance(ROBOT, obstacles) if obstacles is not None else None
        built.append((config, tasks, solver(config, tasks, limits, collision)))
    return built


def pose_tasks(config):
    frame = FrameTask(EE, [1.0, 1.0, 0.8], [1.0, 0.5, 1.0], gain=0.9, lm_damping=1.0)
    frame.set_target_from_configuration(config)
    return [frame, PostureTask(1e-3, target=HOME), DampingTask(1e-6)]


def wandering_target(start: pin.SE3, k: int) -> tuple[np.ndarray, np.ndarray]:
    """A target that sweeps down into the box, out past the reach and back (m, rotation)."""
    t = k * DT
    sweep = [0.4 * np.sin(0.7 * t), 0.1 * np.cos(3 * t) - 0.1, 0.2 * np.sin(2 * t) - 0.25]
    position = start.translation + np.array(sweep)
    rotation = start.rotation @ pin.exp3(np.array([0.4 * np.sin(t), 0.0, 0.6 * np.sin(0.7 * t)]))
    return position, rotation


def assert_same_step(a, b) -> None:
    assert a.status is b.status, (a, b)
    np.testing.assert_allclose(b.v, a.v, atol=AGREEMENT, rtol=0)
    assert b.info.collision_rows == a.info.collision_rows
    assert b.info.lookahead_rows == a.info.lookahead_rows
    assert b.info.relaxed == a.info.relaxed
    assert b.info.min_distance == pytest.approx(a.info.min_distance, abs=1e-12)
    assert b.info.active_joint_bounds == a.info.active_joint_bounds
    assert sorted(b.info.active_collision_pairs) == sorted(a.info.active_collision_pairs)
    assert bool(b.info.fallback_reason) == bool(a.info.fallback_reason)


@pytest.mark.parametrize("acceleration", [False, True])
def test_kernel_matches_the_python_path_step_by_step(acceleration) -> None:
    """3 s of a wandering target with self-collision and four obstacle primitives: the same QP (to
    1e-12), the same velocity (to AGREEMENT), the same active sets, along one shared trajectory."""
    limits = [VelocityLimit(ROBOT.limits), ConfigurationLimit(ROBOT.limits)]
    if acceleration:
        limits.append(AccelerationLimit(ROBOT.limits))
    (config_p, tasks_p, python), (config_n, tasks_n, native) = make_pair(
        pose_tasks, limits, [BOX, POST, BALL, PILL]
    )
    start = tasks_p[0].target
    rows_seen = relaxed_seen = active_seen = 0
    for k in range(3000):
        for tasks in (tasks_p, tasks_n):
            tasks[0].set_target(*wandering_target(start, k))
        if k % 250 == 0:
            H_p, g_p, box_p, G_p, h_p = python.compute_qp(config_p, DT)
            H_n, g_n, box_n, G_n, h_n = native.compute_qp(config_n, DT)
            np.testing.assert_allclose(H_n, H_p, rtol=1e-12, atol=1e-12)
            np.testing.assert_allclose(g_n, g_p, rtol=1e-12, atol=1e-12)
            # The acceleration box is relative to each solver's own previous velocity.
            np.testing.assert_allclose(box_n, box_p, atol=AGREEMENT)
            # The same rows, ordered by collision pair.
            order_p, order_n = np.argsort(python.collision.active_pairs), np.argsort(native.row_pairs)
            np.testing.assert_allclose(G_n[order_n], G_p[order_p], atol=1e-12)
            np.testing.assert_allclose(h_n[order_n], h_p[order_p], atol=1e-12)
        a, b = python.solve(config_p, DT), native.solve(config_n, DT)
        assert_same_step(a, b)
        rows_seen += a.info.collision_rows > 0
        relaxed_seen += a.info.relaxed
        active_seen += bool(a.info.active_collision_pairs)
        for config in (config_p, config_n):
            config.integrate_inplace(a.v, DT)
        np.testing.assert_allclose(native.previous_velocity, python.previous_velocity, atol=AGREEMENT)
    assert rows_seen > 300 and active_seen > 50
    if acceleration:
        assert relaxed_seen > 0


def test_kernel_handles_position_and_orientation_tasks_and_changed_weights() -> None:
    """Split position/orientation tasks, a posture target and weights changed mid-run."""

    def split_tasks(config):
        position = PositionTask(EE, 1.0)
        orientation = OrientationTask(EE, 0.5)
        position.set_target_from_configuration(config)
        orientation.set_target_from_configuration(config)
        return [position, orientation, PostureTask(1e-2, target=HOME), DampingTask(1e-4)]

    limits = [VelocityLimit(ROBOT.limits), ConfigurationLimit(ROBOT.limits)]
    (config_p, tasks_p, python), (config_n, tasks_n, native) = make_pair(split_tasks, limits)
    start = tasks_p[0].target
    for k in range(600):
        position, rotation = wandering_target(start, k)
        for tasks in (tasks_p, tasks_n):
            tasks[0].set_target(position)
            tasks[1].set_target(rotation)
            if k == 200:
                tasks[0].cost = [2.0, 1.0, 0.5]
                tasks[1].gain = 0.5
                tasks[2].set_target(HOME + 0.1)
            if k == 400:
                tasks[1].lm_damping = 0.0
                tasks[3].cost = 1e-2
        a, b = python.solve(config_p, DT), native.solve(config_n, DT)
        assert_same_step(a, b)
        for config in (config_p, config_n):
            config.integrate_inplace(a.v, DT)


def test_kernel_falls_back_like_the_python_path() -> None:
    """Wrist deep in a box with tiny velocity limits: both stop (v = 0) with the same status; turned
    away, both solve again."""
    wrist = Configuration(ROBOT, HOME).get_transform(ROBOT.frame_id(EE)).translation
    deep = Obstacle("deep", "box", pos=wrist, size=np.array([0.2, 0.2, 0.2]))

    def frame_only(config):
        frame = FrameTask(EE, 1.0, 1.0)
        frame.set_target_from_configuration(config)
        return [frame]

    (config_p, tasks_p, python), (config_n, tasks_n, native) = make_pair(
        frame_only, [VelocityLimit(ROBOT.limits, scale=1e-3)], [deep]
    )
    for ik in (python, native):
        ik.reset(np.full(6, 0.1))
    a, b = python.solve(config_p, DT), native.solve(config_n, DT)
    assert not a.ok
    assert_same_step(a, b)
    np.testing.assert_array_equal(native.previous_velocity, np.zeros(6))
    for config, tasks in ((config_p, tasks_p), (config_n, tasks_n)):
        config.update(HOME + [np.pi / 2, 0, 0, 0, 0, 0])
        tasks[0].set_target_from_configuration(config)
    assert python.solve(config_p, DT).ok and native.solve(config_n, DT).ok


def test_kernel_runs_its_own_kinematics() -> None:
    """The kernel reads q only: the configuration's Python kinematics are never computed for it."""
    config = Configuration(ROBOT, HOME)
    frame = FrameTask(EE, 1.0, 1.0)
    frame.set_target_from_configuration(config)
    ik = NativeIK(config, [frame], [VelocityLimit(ROBOT.limits)])
    target = frame.target
    frame.set_target(target.translation + [0.02, 0.0, 0.0], target.rotation)
    for _ in range(50):
        config.integrate_inplace(ik.solve(config, DT).v, DT)
    assert config._stale  # nothing read config.data since the last integration
    reached = config.get_transform(ROBOT.frame_id(EE)).translation
    assert np.linalg.norm(reached - target.translation - [0.02, 0.0, 0.0]) < 1e-9


class CustomTask(Task):
    def __init__(self) -> None:
        super().__init__(1, 1.0)

    def compute_error(self, configuration):
        return configuration.q[:1].copy()

    def compute_jacobian(self, configuration):
        return np.eye(1, configuration.model.nv)


def test_unsupported_parts_point_to_the_python_path() -> None:
    config = Configuration(ROBOT, HOME)
    with pytest.raises(TypeError, match="CustomTask needs wbc.ik.differential.DifferentialIK"):
        NativeIK(config, [CustomTask()])

    class ScaledVelocityLimit(VelocityLimit):
        pass

    with pytest.raises(TypeError, match="ScaledVelocityLimit needs wbc.ik.differential.DifferentialIK"):
        NativeIK(config, [DampingTask(1.0)], [ScaledVelocityLimit(ROBOT.limits)])


def test_kernel_rejects_bad_input_and_stays_usable() -> None:
    config = Configuration(ROBOT, HOME)
    frame = FrameTask(EE, 1.0, 1.0)
    ik = NativeIK(config, [frame, PostureTask(1e-3)], [VelocityLimit(ROBOT.limits)])
    with pytest.raises(ValueError, match="FrameTask: no target"):
        ik.solve(config, DT)
    frame.set_target_from_configuration(config)
    with pytest.raises(ValueError, match="PostureTask: no target"):
        ik.solve(config, DT)
    ik.tasks[1].set_target(HOME)
    for bad in (float("nan"), 0.0, -DT, float("inf")):
        with pytest.raises(ValueError, match="dt"):
            ik.solve(config, bad)
    with pytest.raises(ValueError, match="velocity"):
        ik.reset(np.array([np.nan] * 6))
    result = ik.solve(config, DT)
    assert result.status is IKStatus.SOLVED
    np.testing.assert_allclose(result.v, 0.0, atol=1e-9)


def test_kernel_refuses_malformed_buffers() -> None:
    """The kernel checks what it is handed (NativeIK hands it only well-formed data)."""
    from wbc.ik import _ik_kernel

    kernel = _ik_kernel.IKKernel(ROBOT.model.saveToString(), 1e-12, 1e-8, 100, 200, 1e-9, 1e-7)
    with pytest.raises(ValueError, match="target position must be a C-contiguous float64 array of 3"):
        kernel.add_frame_task(0, ROBOT.frame_id(EE), np.zeros(4), np.eye(3))
    with pytest.raises(ValueError, match="frame id 999"):
        kernel.add_frame_task(0, 999, np.zeros(3), np.eye(3))
    with pytest.raises(ValueError, match="a shape needs its sizes"):
        kernel.add_geometry("box", 0, np.zeros(2), 1, 0, np.eye(4))
    with pytest.raises(ValueError, match="parent joint 42"):
        kernel.add_geometry("box", 0, np.ones(3), 42, 0, np.eye(4))
    kernel.add_joint_task(4, np.zeros(0))
    kernel.finalize()
    with pytest.raises(ValueError, match="q must have nq = 6"):
        kernel.compute_qp(np.zeros(5), DT)

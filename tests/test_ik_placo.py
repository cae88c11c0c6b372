"""Our IK against placo's KinematicsSolver (C++, eiquadprog) on the A-2085-06 URDF.

placo always adds a floating base: it is masked (``mask_fbase``) and its 6 velocity entries are
dropped. placo's weights multiply squared errors, so weight = cost². Where the formulations are the
same — frame task split into world position error and world rotation error, posture task, Δq
regularisation, joint limits q + Δq ∈ [q_min, q_max], velocity limits |Δq| ≤ v_max dt — one step
agrees to 1e-6 rad/s. They differ in three places:

- placo's orientation rows are J_ω Δq ≈ −log₃(R R*ᵀ) (no Jlog), ours Jlog3ᵀ J_ω Δq, the exact
  first-order rate (checked against finite differences in test_tasks). At zero rotation error they
  coincide; with the full-rank 6-D task and no active limit the solution is the same anyway
  (A Δq = −b has one solution whatever the row weighting); with a rotation error and active limits
  they differ, and placo's step then equals our QP built with Jlog replaced by I.
- our error-scaled LM damping (``lm_damping``; 0 for the per-step comparison), which placo lacks;
- our joint-limit margin and gain (margin 0, gain 1 for the per-step comparison).

Both reach the same reachable targets to 0.1 mm / 0.05°, ours with its default lm_damping = 1 and margin.
"""

from __future__ import annotations

import numpy as np
import pinocchio as pin
import placo
import pytest

from robots.a2085 import HOME, JOINT_NAMES, URDF_PATH
from robots.configuration import Configuration
from robots.model import load_robot
from tasks import ConfigurationLimit, FrameTask, PostureTask, VelocityLimit
from wbc.ik.native import NativeIK

ROBOT = load_robot("a2085")
EE = "end_effector"
POSTURE_COST = 1e-3  # 1/rad; placo weight = cost²
REGULARIZATION = 1e-12  # placo's problem.regularization (on Δq²) = our ε


class Placo:
    """placo's KinematicsSolver with the same frame task, posture task and limits."""

    def __init__(self, q: np.ndarray, dt: float) -> None:
        self.robot = placo.RobotWrapper(str(URDF_PATH), placo.Flags.ignore_collisions)
        self.set_q(q)
        self.solver = placo.KinematicsSolver(self.robot)
        self.solver.mask_fbase(True)
        self.solver.dt = dt
        self.solver.enable_joint_limits(True)
        self.solver.enable_velocity_limits(True)
        self.solver.problem.regularization = REGULARIZATION
        self.frame = self.solver.add_frame_task(EE, self.robot.get_T_world_frame(EE))
        self.frame.configure("ee", "soft", 1.0, 1.0)
        posture = self.solver.add_joints_task()
        posture.set_joints(dict(zip(JOINT_NAMES, HOME, strict=True)))
        posture.configure("posture", "soft", POSTURE_COST**2)
        self.dt = dt

    def set_q(self, q: np.ndarray) -> None:
        for name, value in zip(JOINT_NAMES, q, strict=True):
            self.robot.set_joint(name, value)
        self.robot.update_kinematics()

    @property
    def q(self) -> np.ndarray:
        return np.array([self.robot.get_joint(name) for name in JOINT_NAMES])

    def set_target(self, pose: pin.SE3) -> None:
        self.frame.T_world_frame = pose.homogeneous

    def velocity(self) -> np.ndarray:
        """One step's joint velocity (the masked floating base dropped), without applying it."""
        return self.solver.solve(False)[6:] / self.dt

    def step(self) -> None:
        self.solver.solve(True)
        self.robot.update_kinematics()


def ours(q: np.ndarray, lm_damping: float, matched_limits: bool):
    config = Configuration(ROBOT, q)
    frame = FrameTask(EE, 1.0, 1.0, lm_damping=lm_damping)
    frame.set_target_from_configuration(config)
    limit = (
        ConfigurationLimit(ROBOT.limits, margin=0.0, gain=1.0)
        if matched_limits
        else ConfigurationLimit(ROBOT.limits)
    )
    ik = NativeIK(
        config, [frame, PostureTask(POSTURE_COST, target=HOME)], [VelocityLimit(ROBOT.limits), limit],
        regularization=REGULARIZATION,
    )  # fmt: skip
    return config, frame, ik


def offset_pose(config: Configuration, rng: np.random.Generator, position: float, angle: float) -> pin.SE3:
    pose = config.get_transform(ROBOT.frame_id(EE))
    axis = rng.normal(size=3)
    turn = pin.exp3(angle * axis / np.linalg.norm(axis))
    return pin.SE3(pose.rotation @ turn, pose.translation + position * rng.normal(size=3) / np.sqrt(3))


@pytest.mark.parametrize(
    ("dt", "position", "angle"),
    [(1e-3, 1e-4, 0.0), (1e-3, 0.01, 0.0), (1e-3, 0.1, 0.0), (1.0, 0.05, 0.3), (1.0, 0.02, 0.6)],
    ids=["small-step", "velocity-limited", "saturated", "free-rotation", "free-large-rotation"],
)
def test_one_step_matches_placo(dt, position, angle) -> None:
    """Same configuration, same target, same formulation: the same q̇ to 1e-6 rad/s, pressed
    against the velocity limits (position error only, where Jlog = I) or free (dt = 1 s leaves the
    velocity box inactive) with rotation errors up to 1.2 rad."""
    rng = np.random.default_rng(3)
    for _ in range(5):
        q = HOME + rng.uniform(-0.4, 0.4, 6)
        config, frame, ik = ours(q, lm_damping=0.0, matched_limits=True)
        reference = Placo(q, dt)
        pose = offset_pose(config, rng, position, angle)
        frame.set_target_transform(pose)
        reference.set_target(pose)
        np.testing.assert_allclose(ik.solve(config, dt).v, reference.velocity(), atol=1e-6)


def test_same_reachable_targets_are_reached() -> None:
    """Targets 5–15 cm and up to 30° away: both solvers, stepping at 1 kHz for 2 s from HOME (ours
    with its default lm_damping = 1 and joint-limit margin), end within 0.1 mm and 0.05° of them."""
    rng = np.random.default_rng(11)
    for _ in range(4):
        config, frame, ik = ours(HOME, lm_damping=1.0, matched_limits=False)
        reference = Placo(HOME, 1e-3)
        pose = offset_pose(config, rng, rng.uniform(0.05, 0.15), np.deg2rad(rng.uniform(5, 30)))
        frame.set_target_transform(pose)
        reference.set_target(pose)
        for _ in range(2000):
            config.integrate_inplace(ik.solve(config, 1e-3).v, 1e-3)
            reference.step()
        for q in (config.q, reference.q):
            reached = Configuration(ROBOT, q).get_transform(ROBOT.frame_id(EE))
            error = pin.log6(pose.actInv(reached))
            assert np.linalg.norm(reached.translation - pose.translation) < 1e-4
            assert np.rad2deg(np.linalg.norm(error.angular)) < 0.05


def placo_formulation_step(config: Configuration, pose: pin.SE3, dt: float) -> np.ndarray:
    """One step of our QP with placo's orientation rows (J_ω, no Jlog), solved by daqp."""
    import qpsolvers

    J = config.get_frame_jacobian(ROBOT.frame_id(EE), pin.LOCAL_WORLD_ALIGNED)
    current = config.get_transform(ROBOT.frame_id(EE))
    error = np.concatenate(
        [current.translation - pose.translation, pin.log3(current.rotation @ pose.rotation.T)]
    )
    posture = POSTURE_COST * np.eye(6)
    A = np.vstack([J, posture])
    b = np.concatenate([error, POSTURE_COST * (config.q - HOME)])
    H = A.T @ A + REGULARIZATION * np.eye(6)
    g = A.T @ b / dt
    velocity = ROBOT.limits.velocity
    lower = np.maximum(-velocity, (ROBOT.limits.position_lower - config.q) / dt)
    upper = np.minimum(velocity, (ROBOT.limits.position_upper - config.q) / dt)
    return qpsolvers.solve_qp(H, g, lb=lower, ub=upper, solver="daqp")


def test_orientation_rows_are_where_placo_differs() -> None:
    """A 0.2–1 rad rotation error, 10 ms steps pressed against some velocity limits: placo's step is
    the QP with J_ω orientation rows (to 1e-6), ours is not — it keeps the Jlog term — and where not
    every bound is active the steps differ."""
    rng = np.random.default_rng(5)
    differences = []
    for _ in range(4):
        q = HOME + rng.uniform(-0.4, 0.4, 6)
        config, frame, ik = ours(q, lm_damping=0.0, matched_limits=True)
        reference = Placo(q, 1e-2)
        pose = offset_pose(config, rng, 0.01, rng.uniform(0.2, 1.0))
        frame.set_target_transform(pose)
        reference.set_target(pose)
        placo_v = reference.velocity()
        np.testing.assert_allclose(placo_v, placo_formulation_step(config, pose, 1e-2), atol=1e-6)
        differences.append(np.max(np.abs(ik.solve(config, 1e-2).v - placo_v)))
    assert max(differences) > 1e-3

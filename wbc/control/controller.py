"""One control cycle of the teleoperation slave, top to bottom.

    master sample ─► retarget ─► IK (QP) ─► smooth (ruckig) ─► torque layer ─► command
                                                               contact wrench ─► force for the master

The IK integrates its own reference configuration q_ik (never the measured q: a tool pressed
against a wall must keep pushing), so the retargeter is anchored on the reference tool pose
FK(q_ik) — at start-up that is the measured pose exactly, and at every re-engagement it is where
the slave is being held, so no engagement moves the target. A watchdog turns a silent master into
a hold: the smoother brakes the reference to rest within its limits under the torque layer's
gravity compensation, and motion resumes only after the clutch has been released and pressed again.
A failing stage returns its safe output (IK: zero velocity; smoother: the last good reference;
torque layer: gravity hold); nothing raises into the loop.
"""

from __future__ import annotations

import enum
import time
from dataclasses import dataclass, field

import numpy as np
import pinocchio as pin

from retarget import FrameAlignment, OrientationMode, Pose, PoseRetargeter
from retarget.haptics import ForceRenderer
from robots.configuration import Configuration
from robots.finite import all_finite
from robots.interfaces import BUTTON_CLUTCH, ArmCommand, ArmState, MasterSample
from robots.model import RobotModel
from robots.obstacles import Obstacle
from tasks import CollisionAvoidance, ConfigurationLimit, DampingTask, FrameTask, PostureTask, VelocityLimit
from wbc.control.reflection import ContactEstimator
from wbc.control.settings import ControllerSettings
from wbc.control.smoothing import ReferenceSmoother
from wbc.control.torque import TorqueConfig, TorqueController
from wbc.control.watchdog import Watchdog
from wbc.ik.differential import IKStatus
from wbc.ik.native import NativeIK

STAGES = ("retarget", "ik", "smooth", "torque", "reflect")


class Mode(enum.IntEnum):
    """What the cycle is doing: following the master, or holding because the master went silent."""

    FOLLOW = 0
    HOLD = 1


@dataclass
class ControllerCounters:
    cycles: int = 0
    ik_fallbacks: int = 0
    smoother_errors: int = 0
    bad_states: int = 0
    watchdog_trips: int = 0
    wrench_estimated: int = 0


@dataclass
class CycleOutput:
    """What one cycle produces, refilled in place: the arm command, the force for the master (N, Touch
    frame, before the master's own passivity layer), and the cycle's diagnostics."""

    command: ArmCommand = field(default_factory=ArmCommand)
    master_force: np.ndarray = field(default_factory=lambda: np.zeros(3))
    target_position: np.ndarray = field(default_factory=lambda: np.zeros(3))
    target_rotation: np.ndarray = field(default_factory=lambda: np.eye(3))
    tool_position: np.ndarray = field(default_factory=lambda: np.zeros(3))
    tool_rotation: np.ndarray = field(default_factory=lambda: np.eye(3))
    wrench: np.ndarray = field(default_factory=lambda: np.zeros(6))
    flags: np.ndarray = field(default_factory=lambda: np.zeros(4))  # engaged, hold, ik ok, smoother ok
    compute_us: np.ndarray = field(default_factory=lambda: np.zeros(1))
    #: Time in each stage (µs): retarget, IK, smoothing, torque layer, force reflection.
    stage_us: np.ndarray = field(default_factory=lambda: np.zeros(len(STAGES)))

    @property
    def engaged(self) -> bool:
        return bool(self.flags[0])


class TeleopController:
    """Master samples + measured arm state → arm command + master force, one call per cycle."""

    def __init__(
        self,
        robot: RobotModel,
        settings: ControllerSettings | None = None,
        obstacles: tuple[Obstacle, ...] = (),
        position_command: bool = False,
    ) -> None:
        """``position_command``: the backend closes its own position/velocity loops (HEBI), so the
        command carries q, q̇ references and only the feed-forward effort; otherwise (MuJoCo) the
        full torque."""
        self.robot = robot
        self.settings = s = settings if settings is not None else ControllerSettings()
        self.position_command = position_command
        self.dt = s.dt
        limits = robot.limits.scaled(s.velocity_scale, s.acceleration_scale, s.jerk_scale)
        self.limits = limits
        self.alignment = FrameAlignment(
            rotation=s.rotation_matrix,
            position_scale=s.position_scale,
            orientation_mode=OrientationMode[s.orientation_mode.upper()],
        )
        self.retargeter = PoseRetargeter(self.alignment)
        self.reference = Configuration(robot)
        # Tool-frame forward kinematics of q_ik (the retargeter's anchor) and of the measured q.
        self._anchor = robot.model.createData()
        self._measured = robot.model.createData()
        self._tool = robot.frame_id(robot.tool_frame)
        self.pose_task = FrameTask(
            robot.tool_frame, s.position_cost, s.orientation_cost, lm_damping=s.lm_damping
        )
        self.posture_task = PostureTask(s.posture_cost)
        collision = None
        if s.self_collision or obstacles:
            collision = CollisionAvoidance(
                robot,
                obstacles,
                self_collision=s.self_collision,
                safety_distance=s.collision_safety_m,
                influence_distance=s.collision_influence_m,
            )
        self.ik = NativeIK(
            self.reference,
            [self.pose_task, self.posture_task, DampingTask(1e-6)],
            limits=[VelocityLimit(limits), ConfigurationLimit(limits)],
            collision=collision,
        )
        self.smoother = ReferenceSmoother(s.dt, limits)
        self.torque = TorqueController(
            robot, TorqueConfig(derivative_on_reference=s.derivative_on_reference), dt=s.dt
        )
        self.estimator = ContactEstimator(robot, self.torque)
        self.force = ForceRenderer(
            self.alignment, force_scale=s.force_scale, rate_limit=s.force_rate_limit, enabled=s.force_feedback
        )
        self.watchdog = Watchdog(s.watchdog_s)
        self.counters = ControllerCounters()
        self.output = CycleOutput()
        self.mode = Mode.FOLLOW
        self._await_release = False
        self._heard_master = False
        self._pose = Pose()
        self._no_clutch = MasterSample()

    # ------------------------------------------------------------------ lifecycle
    def reset(self, state: ArmState) -> None:
        """Seed every stage from the measured state: the first reference is where the arm is.

        The IK then solves one discarded step from there and is reset again: its first call ever
        first-touches its memory (0.2–0.4 ms in the paced session), which cycle 0 would otherwise pay
        inside its period."""
        self.reference.update(state.q)
        self.posture_task.set_target(state.q)
        tool = self._tool_pose(self._anchor, self.reference.q)
        self.pose_task.set_target(tool.translation, tool.rotation)
        self.ik.solve(self.reference, self.dt)
        self.ik.reset()
        self.smoother.reset(state.q)
        self.torque.reset()
        self.retargeter.reset()
        self.force.reset()
        self.watchdog.reset()
        self.mode = Mode.FOLLOW
        self._await_release = False
        self._heard_master = False

    # ------------------------------------------------------------------ the cycle
    def step(self, sample: MasterSample | None, state: ArmState, now: float) -> CycleOutput:
        """One cycle. ``sample`` is the newest valid master sample received since the last cycle (None
        if none arrived), ``state`` the measured arm state, ``now`` the loop's monotonic time (s)."""
        clock = time.perf_counter_ns
        start = clock()
        out = self.output
        stages = out.stage_us
        sample = self._supervise(sample, now)

        # Retarget, anchored on the reference tool pose.
        tool = self._tool_pose(self._anchor, self.reference.q)
        self._pose.position[:] = tool.translation
        self._pose.rotation[:] = tool.rotation
        target = self.retargeter.update(sample, self._pose)
        out.target_position[:] = target.position
        out.target_rotation[:] = target.rotation
        t_retarget = clock()

        # IK and smoothing (holding: brake the reference to rest instead).
        if self.mode is Mode.HOLD:
            t_ik = clock()
            reference = self.smoother.stop()
            ik_ok = True
        else:
            self.pose_task.set_target(target.position, target.rotation)
            result = self.ik.solve(self.reference, self.dt)
            ik_ok = result.status is IKStatus.SOLVED
            if not ik_ok:
                self.counters.ik_fallbacks += 1
            self.reference.integrate_inplace(result.v, self.dt)
            t_ik = clock()
            reference = self.smoother.update(
                self.reference.q, result.v if self.settings.track_ik_velocity else None
            )
        t_smooth = clock()
        if not reference.ok:
            self.counters.smoother_errors += 1

        # Torque layer.
        q_finite = all_finite(state.q)
        if not (q_finite and all_finite(state.dq)):
            self.counters.bad_states += 1
        command = out.command
        if self.position_command:
            command.tau[:] = self.torque.feedforward_effort(state.q, reference.dq, reference.ddq)
            command.q[:] = reference.q
            command.dq[:] = reference.dq
        else:
            command.tau[:] = self.torque.compute(state.q, state.dq, reference.q, reference.dq, reference.ddq)
        t_torque = clock()

        # Force reflection: sensed wrench, or estimated from joint torques.
        wrench = state.wrench
        if not (self.settings.use_wrist_sensor and all_finite(wrench)):
            wrench = self.estimator.update(state, reference.ddq)
            self.counters.wrench_estimated += 1
        out.wrench[:] = wrench
        buttons = sample.buttons if sample is not None else None
        out.master_force[:] = self.force.update(wrench, self.dt, buttons)
        t_reflect = clock()

        if q_finite:
            placement = self._tool_pose(self._measured, state.q)
            out.tool_position[:] = placement.translation
            out.tool_rotation[:] = placement.rotation
        out.flags[:] = (
            target.engaged and self.mode is Mode.FOLLOW,
            self.mode is Mode.HOLD,
            ik_ok,
            reference.ok,
        )
        self.counters.cycles += 1
        end = clock()
        stages[:] = (
            (t_retarget - start) * 1e-3,
            (t_ik - t_retarget) * 1e-3,
            (t_smooth - t_ik) * 1e-3,
            (t_torque - t_smooth) * 1e-3,
            (t_reflect - t_torque) * 1e-3,
        )
        out.compute_us[0] = (end - start) * 1e-3
        return out

    def _tool_pose(self, data: pin.Data, q: np.ndarray) -> pin.SE3:
        """FK(q) of the tool frame alone, in ``data``: joint placements and that one frame, no Jacobians
        (the native IK reads only q_ik, so with it nothing else computes the kinematics of q_ik)."""
        model = self.robot.model
        pin.forwardKinematics(model, data, q)
        return pin.updateFramePlacement(model, data, self._tool)

    def _supervise(self, sample: MasterSample | None, now: float) -> MasterSample | None:
        """Watchdog and re-engagement latch: the sample the retargeter may see this cycle."""
        if sample is not None:
            self.watchdog.feed(now)
            self._heard_master = True
        expired = self._heard_master and self.watchdog.check(now)
        if expired and self.mode is Mode.FOLLOW:
            self.mode = Mode.HOLD
            self.counters.watchdog_trips += 1
            self.retargeter.reset()
            self._await_release = True
        elif not expired and self.mode is Mode.HOLD:
            # Fresh samples again: restart the IK from where the braked reference came to rest.
            self.mode = Mode.FOLLOW
            self.reference.update(self.smoother.reference.q)
            self.ik.reset()
        if sample is not None and self._await_release:
            if sample.clutch:
                # Until the operator lets go of the clutch, the sample counts as "not engaged".
                self._no_clutch.copy_from(sample)
                self._no_clutch.buttons = sample.buttons & ~BUTTON_CLUTCH
                return self._no_clutch
            self._await_release = False
        return sample

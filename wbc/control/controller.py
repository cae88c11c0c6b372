"""One control cycle of the teleoperation slave, top to bottom.

    master sample ─► retarget ─► IK (QP) ─► smooth (ruckig) ─► torque layer ─► command
                                                               contact wrench ─► force for the master

The IK integrates its own reference configuration q_ik (never the measured q: a tool pressed
against a wall must keep pushing), and while the operator drives the arm that state *is* the joint
reference (:mod:`wbc.control.reference`): the QP holds it within the module velocity limits, the
position limits and, every cycle, the accelerations the modules' torque allows at the reference's
state, so nothing between the IK and the torque layer adds delay.

The IK runs only while the clutch is engaged. Otherwise — before the first engagement, after a
release, after a watchdog trip — the reference brakes to rest and holds still there, and q_ik stays
on it, so the retargeter's anchor FK(q_ik) is where the arm is held: no engagement moves the
target, and nothing (the posture regularisation, say) can make a held arm creep. A watchdog turns a
silent master into such a hold, and motion resumes only after the clutch has been released and
pressed again. A failing stage returns its safe output (IK: a brake; torque layer: gravity hold);
nothing raises into the loop.

Contact is what the arm measures, every cycle, engaged or not: the momentum observer's residual as a
wrench at the tool, less the payload it estimates while nothing touches (:mod:`wbc.control.
reflection`), or the wrist sensor's reading where the arm has one; the detector says when the tool
touches and the touched plane follows (:mod:`wbc.control.touch`); while a gripper opens, the controller
forgets the weight it held and the plane it touched through it, and weighs the tool afresh once open.
The guard presses that plane with the operator's force (:mod:`wbc.control.contact_guard`), the master
renders it (the plane goes out in the cycle's :attr:`CycleOutput.surface_normal` and
:attr:`CycleOutput.surface_offset`, in the stylus's coordinates), and the estimated payload joins the
torque layer's model.
"""

from __future__ import annotations

import enum
import time
from dataclasses import dataclass, field

import coal
import numpy as np
import pinocchio as pin

from retarget import FrameAlignment, OrientationMode, Pose, PoseRetargeter
from retarget.conditioning import ConditionedTarget, TargetConditioner
from retarget.gripper import GripperCommand
from retarget.haptics import ForceRenderer
from robots.configuration import Configuration
from robots.interfaces import BUTTON_CLUTCH, ArmCommand, ArmState, MasterSample
from robots.model import RobotModel
from robots.numerics.finite import all_finite
from robots.obstacles import Obstacle
from tasks import (
    AccelerationLimit,
    CollisionAvoidance,
    ConfigurationLimit,
    DampingTask,
    FrameTask,
    PostureTask,
    VelocityLimit,
)
from wbc.control.approach import ApproachLaw
from wbc.control.contact_guard import ContactGuard
from wbc.control.reference import BRAKE_JERK_TIME, JointReference
from wbc.control.reflection import ContactEstimator
from wbc.control.settings import ControllerSettings
from wbc.control.torque import TorqueController
from wbc.control.touch import ContactDetector
from wbc.control.watchdog import Watchdog
from wbc.ik.differential import IKStatus
from wbc.ik.native import NativeIK

STAGES = ("retarget", "ik", "reference", "torque", "reflect")
#: Every so many cycles the torque layer takes the payload's newest estimate into its model.
PAYLOAD_EVERY = 10


class Flag(enum.IntEnum):
    """The cycle's yes/no outputs by name: each one's index in :attr:`CycleOutput.flags` (1 yes, 0 no).
    The log records them under these names in lower case, but for ``reference_ok``."""

    ENGAGED = 0  #: the clutch is engaged and the controller follows the master
    HOLD = 1  #: the watchdog holds the arm (the master went silent)
    IK_OK = 2  #: the IK solved this cycle's step
    REFERENCE_OK = 3  #: the joint reference took this cycle's step
    GOVERNED = 4  #: the approach to a declared contact obstacle was slowed
    TOUCHING = 5  #: the tool touches something, as measured


class Mode(enum.IntEnum):
    """What the cycle is doing: following the master, or holding because the master went silent."""

    FOLLOW = 0
    HOLD = 1


@dataclass
class ControllerCounters:
    cycles: int = 0
    ik_fallbacks: int = 0
    reference_errors: int = 0
    bad_states: int = 0
    watchdog_trips: int = 0
    wrench_estimated: int = 0
    workspace_clamped: int = 0  # cycles whose target was moved into the workspace box


@dataclass
class CycleOutput:
    """What one cycle produces, refilled in place: the arm command, the force for the master (N, Touch
    frame, before the master's own passivity layer), and the cycle's diagnostics."""

    command: ArmCommand = field(default_factory=ArmCommand)
    master_force: np.ndarray = field(default_factory=lambda: np.zeros(3))
    target_position: np.ndarray = field(default_factory=lambda: np.zeros(3))
    target_rotation: np.ndarray = field(default_factory=lambda: np.eye(3))
    #: The position the IK was aimed at: the target conditioned, led, and limited near contact obstacles.
    ik_target_position: np.ndarray = field(default_factory=lambda: np.zeros(3))
    #: The normal force the press commands on the touched surface (N; 0 when none).
    press_force: np.ndarray = field(default_factory=lambda: np.zeros(1))
    #: The force the operator presses the slave's surface with, from the newest master sample (N).
    operator_force: np.ndarray = field(default_factory=lambda: np.zeros(1))
    #: The newest master sample's stylus pose as received (Touch frame): position (m) and rotation.
    master_position: np.ndarray = field(default_factory=lambda: np.zeros(3))
    master_rotation: np.ndarray = field(default_factory=lambda: np.eye(3))
    tool_position: np.ndarray = field(default_factory=lambda: np.zeros(3))
    tool_rotation: np.ndarray = field(default_factory=lambda: np.eye(3))
    #: The contact wrench the force reflection used (N, N·m; base axes, about the tool point).
    wrench: np.ndarray = field(default_factory=lambda: np.zeros(6))
    #: The contact wrench estimated from the joint efforts (N, N·m), whether or not a sensor was used.
    wrench_estimate: np.ndarray = field(default_factory=lambda: np.zeros(6))
    #: The undeclared payload's estimate: mass (kg) and centre of mass (m, tool frame).
    payload_estimate: np.ndarray = field(default_factory=lambda: np.zeros(4))
    #: The plane the tool touches, n·x = w in the stylus's coordinates (Touch frame; zero normal: none).
    surface_normal: np.ndarray = field(default_factory=lambda: np.zeros(3))
    surface_offset: np.ndarray = field(default_factory=lambda: np.zeros(1))
    #: The cycle's flags, indexed by :class:`Flag` (:meth:`flag` gives one by name).
    flags: np.ndarray = field(default_factory=lambda: np.zeros(len(Flag)))
    #: The accelerations the modules' torque allows at the reference's state this cycle (rad/s²).
    acceleration_limit: np.ndarray = field(default_factory=lambda: np.zeros(6))
    compute_us: np.ndarray = field(default_factory=lambda: np.zeros(1))
    #: Time in each stage (µs): retarget, IK, joint reference, torque layer, force reflection.
    stage_us: np.ndarray = field(default_factory=lambda: np.zeros(len(STAGES)))

    #: The gripper's command, 0 open to 1 closed (NaN: the arm has none), as in ``command.gripper``.
    gripper: np.ndarray = field(default_factory=lambda: np.full(1, np.nan))

    def flag(self, which: Flag) -> np.ndarray:
        """Flag ``which`` as a one-element view into :attr:`flags`: a live buffer to record or show."""
        return self.flags[which : which + 1]

    @property
    def engaged(self) -> bool:
        return bool(self.flags[Flag.ENGAGED])

    @classmethod
    def for_joints(cls, n: int) -> CycleOutput:
        """An output for an arm of ``n`` joints (the command's gripper entry is :attr:`gripper`)."""
        out = cls(
            command=ArmCommand(tau=np.zeros(n), q=np.full(n, np.nan), dq=np.full(n, np.nan)),
            acceleration_limit=np.zeros(n),
        )
        out.command.gripper = out.gripper
        return out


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
        limits = robot.limits.scaled(
            s.smoothing.velocity_scale, s.smoothing.acceleration_scale, s.smoothing.jerk_scale
        )
        self.limits = limits
        self.alignment = FrameAlignment(
            rotation=s.retarget.rotation_matrix,
            position_scale=s.retarget.position_scale,
            orientation_mode=OrientationMode[s.retarget.orientation_mode.upper()],
        )
        self.retargeter = PoseRetargeter(self.alignment)
        #: The IK's own configuration, q_ik (the joint reference q_ref is :attr:`joint_reference`'s).
        self.ik_configuration = Configuration(robot)
        # Tool-frame kinematics of q_ik (the retargeter's anchor); the measured q's are the estimator's.
        self._anchor = robot.model.createData()
        self._tool = robot.frame_id(robot.tool_frame)
        self.pose_task = FrameTask(
            robot.tool_frame,
            s.ik.position_cost,
            s.ik.orientation_cost,
            gain=s.ik.pose_gain,
            lm_damping=s.ik.lm_damping,
        )
        self.conditioner = TargetConditioner(
            s.dt, s.retarget.conditioning_delay_s, s.retarget.conditioning_time_constant_s
        )
        self.approach = ApproachLaw(s.dt, s.ik.pose_gain)
        self._no_acceleration = np.zeros(robot.nq)
        self.posture_task = PostureTask(s.ik.posture_cost)
        collision = None
        if s.ik.self_collision or obstacles:
            collision = CollisionAvoidance(
                robot,
                obstacles,
                self_collision=s.ik.self_collision,
                safety_distance=s.ik.collision_safety_m,
                influence_distance=s.ik.collision_influence_m,
            )
        self.acceleration_limit = AccelerationLimit(limits)
        self.ik = NativeIK(
            self.ik_configuration,
            [self.pose_task, self.posture_task, DampingTask(1e-6)],
            limits=[VelocityLimit(limits), ConfigurationLimit(limits), self.acceleration_limit],
            collision=collision,
        )
        self.joint_reference = JointReference(s.dt, limits, BRAKE_JERK_TIME / s.smoothing.jerk_scale)
        self.torque = TorqueController(robot, s.torque, dt=s.dt)
        self.estimator = ContactEstimator(robot, s.dt, s.contact.observer_gain, s.contact.max_payload_kg)
        self.detector = ContactDetector(s.dt, s.contact.touch_on_n, s.contact.touch_off_n)
        self.contact_guard = ContactGuard(
            obstacles,
            _tool_radius(robot),
            s.dt,
            touch_speed=s.contact.touch_speed,
            approach_rate=s.contact.approach_rate,
            model_tolerance=s.contact.model_tolerance_m,
            max_force=s.contact.max_force_n,
            preload=s.contact.preload_n,
            force_rate=s.contact.force_rate,
        )
        #: The declared payload's θ = (m, m c) (zeros: none), whose weight a wrist sensor reads too.
        self._declared_payload = robot.payload.parameters() if robot.payload is not None else np.zeros(4)
        self._sensor_contact = np.zeros(6)
        self._master_point = np.zeros(3)
        self.force = ForceRenderer(
            self.alignment,
            force_scale=s.force.scale,
            rate_limit=s.force.rate_limit,
            enabled=s.force.feedback,
            bandwidth=s.force.bandwidth_hz,
            tangential_scale=s.force.tangential_scale,
        )
        self.watchdog = Watchdog(s.watchdog.timeout_s)
        box = (s.retarget.workspace_min, s.retarget.workspace_max)
        self._workspace = None if box[0] is None else tuple(zip(*box, strict=True))  # (low, high) per axis
        self.counters = ControllerCounters()
        self.output = CycleOutput.for_joints(robot.nq)
        gripper = robot.arm.gripper if robot.arm is not None else None
        #: The gripper's command (None: the arm has none); it takes the second button when configured.
        self.gripper = GripperCommand(gripper, s.dt, s.gripper.mode) if gripper is not None else None
        self._aux_to_force = self.gripper is None or not s.gripper.button
        self.mode = Mode.FOLLOW
        self._await_release = False
        self._heard_master = False
        self._following = False
        self._pose = Pose()
        self._no_clutch = MasterSample()

    # ------------------------------------------------------------------ lifecycle
    def reset(self, state: ArmState) -> None:
        """Seed every stage from the measured state: the first reference is where the arm is, and the
        output's measured tool pose is the arm's (cycle 0's contact guard and anything that reads the
        output before the first cycle see the real tool, not the origin).

        The IK then solves one discarded step from there and is reset again: its first call ever
        first-touches its memory, which cycle 0 would otherwise pay inside its period."""
        self.ik_configuration.update(state.q)
        if all_finite(state.q):
            measured = self._tool_pose(self._anchor, state.q)
            self.output.tool_position[:] = measured.translation
            self.output.tool_rotation[:] = measured.rotation
        self.posture_task.set_target(state.q)
        tool = self._tool_pose(self._anchor, self.ik_configuration.q)
        self.pose_task.set_target(tool.translation, tool.rotation)
        self.ik.solve(self.ik_configuration, self.dt)
        self.ik.reset()
        self.joint_reference.reset(state.q)
        self.torque.reset()
        self.estimator.reset(state)
        self.detector.reset()
        self.contact_guard.reset()
        self.retargeter.reset()
        self.force.reset()
        self.watchdog.reset()
        if self.gripper is not None:
            self.gripper.reset()
            self.output.gripper[0] = 0.0
        self.mode = Mode.FOLLOW
        self._await_release = False
        self._heard_master = False
        self._following = False

    def _clamp_to_workspace(self, goal: ConditionedTarget, box: tuple[tuple[float, float], ...]) -> None:
        """Move the target into the workspace ``box`` ((low, high) per axis, robot base frame), stopping
        its velocity along each clamped axis: the operator may reach past the box, the tool stays
        inside. Scalar work on three axes, no arrays made per cycle."""
        position, clamped = goal.position, False
        for axis, (low, high) in enumerate(box):
            value = position[axis]
            if value < low or value > high:
                position[axis] = low if value < low else high
                goal.velocity[axis] = 0.0
                clamped = True
        self.counters.workspace_clamped += clamped

    # ------------------------------------------------------------------ the cycle
    def step(self, sample: MasterSample | None, state: ArmState, now: float) -> CycleOutput:
        """One cycle. ``sample`` is the newest valid master sample received since the last cycle (None
        if none arrived), ``state`` the measured arm state, ``now`` the loop's monotonic time (s)."""
        clock = time.perf_counter_ns
        start = clock()
        out = self.output
        stages = out.stage_us
        sample = self._supervise(sample, now)
        if sample is not None:
            out.operator_force[0] = sample.surface_force[0]
            out.master_position[:] = sample.position
            out.master_rotation[:] = sample.rotation

        # Contact as measured, at this cycle's state: the wrench on the tool, touching or not. While the
        # estimator weighs the payload (it starts free: the start check) nothing counts as a touch.
        contact = self._contact_wrench(state)
        expecting = self.contact_guard.expecting
        touching = self.detector.update(contact, expecting) and not self.estimator.payload.weighing
        estimator = self.estimator
        if estimator.valid:
            out.tool_position[:] = estimator.position
            out.tool_rotation[:] = estimator.rotation

        # Retarget, anchored on the reference tool pose.
        tool = self._tool_pose(self._anchor, self.ik_configuration.q)
        self._pose.position[:] = tool.translation
        self._pose.rotation[:] = tool.rotation
        accepted = self.retargeter.counters.accepted
        target = self.retargeter.update(sample, self._pose)
        out.target_position[:] = target.position
        out.target_rotation[:] = target.rotation
        engaged = target.engaged and self.mode is Mode.FOLLOW
        if engaged:
            if target.just_engaged or not self._following:
                t_master = sample.t if sample is not None else now
                self.conditioner.reset(t_master, now, target.position, target.rotation)
            elif self.retargeter.counters.accepted > accepted:
                self.conditioner.push(sample.t, now, target.position, target.rotation)
            goal = self.conditioner.update(now)
            if self._workspace is not None:
                self._clamp_to_workspace(goal, self._workspace)
            self.contact_guard.press(
                goal,
                out.tool_position,
                estimator.velocity,
                touching,
                contact[:3],
                out.operator_force[0] / self.force.force_scale,
            )
            self.approach.aim(tool.translation, tool.rotation, goal)
            self.contact_guard.govern(
                tool.translation, self.approach.position, self.approach.gain, out.tool_position
            )
        else:
            self.contact_guard.relax()  # nobody is pressing: the press force ramps down
        out.press_force[0] = self.contact_guard.force
        t_retarget = clock()

        # IK while following; otherwise brake to rest and hold, with q_ik on the held reference.
        joint_reference = self.joint_reference
        ik_ok = True
        if engaged:
            if not self._following:  # (re-)engaged: the IK starts from the held reference
                self.ik_configuration.update(joint_reference.reference.q)
                self.ik.reset(joint_reference.reference.dq)
                self._following = True
            self.pose_task.set_target(self.approach.position, self.approach.rotation)
            out.ik_target_position[:] = self.approach.position
            bounds = self.acceleration_limit.acceleration
            self.torque.acceleration_bounds(self.ik_configuration.q, joint_reference.reference.dq, bounds)
            if self.settings.smoothing.acceleration_scale != 1.0:
                bounds *= self.settings.smoothing.acceleration_scale
            result = self.ik.solve(self.ik_configuration, self.dt)
            ik_ok = result.status is IKStatus.SOLVED
            t_ik = clock()
            if ik_ok:
                self.ik_configuration.integrate_inplace(result.v, self.dt)
                reference = joint_reference.follow(self.ik_configuration.q, result.v)
            else:
                self.counters.ik_fallbacks += 1
            if not (ik_ok and reference.ok):
                self._following = False  # the next cycle restarts the IK from the braked reference
        else:
            self._following = False
            t_ik = clock()
        if not self._following:
            reference = joint_reference.brake(self.acceleration_limit.acceleration)
            self.ik_configuration.update(reference.q)
        out.acceleration_limit[:] = self.acceleration_limit.acceleration
        t_reference = clock()
        if not reference.ok:
            self.counters.reference_errors += 1

        # Torque layer, and the press's wrench through Jᵀ. While pressing the integrator stands still, and
        # the reference's acceleration feed-forward is dropped: a pressed tool is held by the contact, not
        # free to accelerate, and M q̈_ref of its sideways motion would only push the contact.
        pressing = self.contact_guard.pressing
        self.torque.hold_integral(pressing)
        ddq = self._no_acceleration if pressing else reference.ddq
        if not (all_finite(state.q) and all_finite(state.dq)):
            self.counters.bad_states += 1
        command = out.command
        self.torque.fill_command(
            command, self.position_command, reference.q, reference.dq, ddq, state.q, state.dq
        )
        if pressing and estimator.valid:  # τ += Jᵀ [−F n; 0]
            command.tau += estimator.jacobian.T @ self.contact_guard.press_wrench(out.tool_position)
            np.clip(command.tau, -self.limits.effort, self.limits.effort, out=command.tau)
        if self.counters.cycles % PAYLOAD_EVERY == 0:  # the estimated payload joins the torque layer's model
            self.torque.carry(self._tool, estimator.payload.held())
        t_torque = clock()

        # Force reflection of the measured contact; the touched plane for the master's own rendering.
        out.wrench[:] = contact
        surface = self.contact_guard.surface
        buttons = sample.buttons if sample is not None else None
        if self.gripper is not None:
            out.gripper[0] = self.gripper.update(buttons if self.settings.gripper.button else None)
            if self.gripper.opening:  # letting go: its weight and what the tool touched through it
                self.estimator.payload.reset()
                self.contact_guard.reset()
                self.detector.reset()
                self.torque.reset()
        normal = surface.normal if surface.active else None
        force_buttons = buttons if self._aux_to_force else None
        out.master_force[:] = self.force.update(contact, self.dt, force_buttons, normal, touching)
        plane = self.contact_guard.plane() if engaged else None
        if plane is not None:
            np.matmul(self.alignment.rotation.T, plane[1], out=out.surface_normal)
            point = self.retargeter.master_point(plane[0], self._master_point)
            out.surface_offset[0] = float(out.surface_normal @ point)
        else:
            out.surface_normal.fill(0.0)
            out.surface_offset[0] = 0.0
        out.wrench_estimate[:] = estimator.wrench
        out.payload_estimate[0] = estimator.payload.mass
        out.payload_estimate[1:] = estimator.payload.com
        t_reflect = clock()

        out.flags[:] = (  # in Flag's order
            engaged,
            self.mode is Mode.HOLD,
            ik_ok,
            reference.ok,
            engaged and self.contact_guard.governed,
            touching,
        )
        self.counters.cycles += 1
        end = clock()
        stages[:] = (
            (t_retarget - start) * 1e-3,
            (t_ik - t_retarget) * 1e-3,
            (t_reference - t_ik) * 1e-3,
            (t_torque - t_reference) * 1e-3,
            (t_reflect - t_torque) * 1e-3,
        )
        out.compute_us[0] = (end - start) * 1e-3
        return out

    def _contact_wrench(self, state: ArmState) -> np.ndarray:
        """The wrench on the tool this cycle (N, N·m; base axes, about the tool point): the wrist sensor's,
        less the payload's weight it also reads, where there is one and it is used; else the estimate
        from the joint efforts. The estimator runs either way (its payload fit and kinematics)."""
        estimate = self.estimator.update(state, self.detector.touching)
        if not (self.settings.force.use_wrist_sensor and all_finite(state.wrench)):
            self.counters.wrench_estimated += 1
            return estimate
        payload, sensed = self.estimator.payload, self._sensor_contact
        np.matmul(payload.regressor, self._declared_payload, out=sensed)
        sensed += payload.wrench
        np.subtract(state.wrench, sensed, out=sensed)
        return sensed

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
            # Fresh samples again; the IK restarts from the held reference at the next engagement.
            self.mode = Mode.FOLLOW
        if sample is not None and self._await_release:
            if sample.clutch:
                # Until the operator lets go of the clutch, the sample counts as "not engaged".
                self._no_clutch.copy_from(sample)
                self._no_clutch.buttons = sample.buttons & ~BUTTON_CLUTCH
                return self._no_clutch
            self._await_release = False
        return sample


def _tool_radius(robot: RobotModel) -> float:
    """The radius of the sphere on the robot's tool frame, the part that may touch contact obstacles."""
    tool = robot.frame_id(robot.tool_frame)
    for geom in robot.collision_model.geometryObjects:
        if geom.parentFrame == tool and isinstance(geom.geometry, coal.Sphere):
            return float(geom.geometry.radius)
    raise ValueError(f"robot {robot.name!r} has no sphere on its tool frame {robot.tool_frame!r}")

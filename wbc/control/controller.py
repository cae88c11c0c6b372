"""One control cycle of the teleoperation slave, top to bottom, in one compiled call.

    master sample ─► retarget ─► IK (QP) ─► joint reference ─► torque layer ─► command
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

The cycle is one call of ``wbc.control._cycle_kernel`` (wbc/control/_cycle_kernel.cpp, bound by
:mod:`wbc.control.cycle`) over the output's arrays, bound once: it steps the very IK and torque kernels
this controller's :class:`~wbc.ik.native.NativeIK` and :class:`~wbc.control.torque.TorqueController` built,
so nothing in Python runs per cycle but the call (and, on an arm with a gripper, its command,
:mod:`retarget.gripper`, whose opening the call is told of). The stages it runs are written out in
Python in their own modules (the equations, and the test oracle ``tests/oracle_cycle.py``, to which
``tests/test_cycle_kernel.py`` holds the kernel cycle by cycle); docs/architecture.md draws the map. A task of
your own joins a :class:`~wbc.ik.native.NativeIK` through its Python hook, a slower path this cycle does
not take.
"""

from __future__ import annotations

import enum
from dataclasses import dataclass, field

import coal
import numpy as np
import pinocchio as pin

from retarget import FrameAlignment, OrientationMode
from retarget.gripper import GripperCommand
from robots.configuration import Configuration
from robots.interfaces import ArmCommand, ArmState, MasterSample
from robots.model import RobotModel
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
from wbc.control import _cycle_kernel
from wbc.control.cycle import ForceControls, RetargetCounters, build_cycle
from wbc.control.reference import BRAKE_JERK_TIME, JointReference
from wbc.control.settings import ControllerSettings
from wbc.control.torque import TorqueController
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
        #: The IK's own configuration, q_ik (the joint reference q_ref is :attr:`joint_reference`'s).
        self.ik_configuration = Configuration(robot)
        # Tool-frame kinematics of q_ik at reset (the cycle's own are the kernel's).
        self._anchor = robot.model.createData()
        self._tool = robot.frame_id(robot.tool_frame)
        self.pose_task = FrameTask(
            robot.tool_frame,
            s.ik.position_cost,
            s.ik.orientation_cost,
            gain=s.ik.pose_gain,
            lm_damping=s.ik.lm_damping,
        )
        self.posture_task = PostureTask(s.ik.posture_cost, gain=s.ik.posture_gain)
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
        brake_jerk_time = BRAKE_JERK_TIME / s.smoothing.jerk_scale
        self._joint_reference = JointReference(s.dt, limits, brake_jerk_time)
        self.torque = TorqueController(robot, s.torque, dt=s.dt)
        self.output = out = CycleOutput.for_joints(robot.nq)
        gripper = robot.arm.gripper if robot.arm is not None else None
        #: The gripper's command (None: the arm has none); it takes the second button when configured.
        self.gripper = GripperCommand(gripper, s.dt, s.gripper.mode) if gripper is not None else None
        reference = self._joint_reference.reference
        # The pose task's buffers are the kernel's to fill each cycle; they hold a target before they are
        # handed out.
        tool = self._tool_pose(self._anchor, self.ik_configuration.q)
        self.pose_task.set_target(tool.translation, tool.rotation)
        pose_position, pose_rotation_t = self.pose_task.writable_target_buffers()
        buffers = {name: getattr(out, name) for name in _OUTPUT_BUFFERS}
        buffers.update(
            command_tau=out.command.tau,
            command_q=out.command.q,
            command_dq=out.command.dq,
            reference_q=self.ik_configuration.writable_q(),
            joint_q=reference.q,
            joint_dq=reference.dq,
            joint_ddq=reference.ddq,
            ik_acceleration=self.acceleration_limit.acceleration,
            pose_target_position=pose_position,
            pose_target_rotation_t=pose_rotation_t,
        )
        self._kernel = build_cycle(
            settings=s,
            model_text=robot.model.saveToString(),
            tool_frame=self._tool,
            tool_radius=_tool_radius(robot),
            alignment=self.alignment,
            limits=limits,
            brake_jerk_time=brake_jerk_time,
            position_command=position_command,
            aux_to_force=self.gripper is None or not s.gripper.button,
            declared_payload=robot.payload.parameters() if robot.payload is not None else np.zeros(4),
            obstacles=obstacles,
            ik_kernel=self.ik.kernel,
            torque_kernel=self.torque.kernel,
            buffers=buffers,
        )
        #: The force renderer's controls (scale, feedback) and state; and the sample gate's counts.
        self.force = ForceControls(self._kernel)
        self.retargeter = RetargetCounters(self._kernel)

    # ------------------------------------------------------------------ state
    @property
    def kernel(self) -> _cycle_kernel.CycleKernel:
        """The compiled cycle this controller drives (its counters, the values it holds: tests and
        benchmarks); :meth:`step` and :meth:`reset` are the way to run it."""
        return self._kernel

    @property
    def mode(self) -> Mode:
        """Following the master, or holding because it went silent."""
        return _MODES[self._kernel.mode]

    @property
    def counters(self) -> ControllerCounters:
        """The cycle's counts (a snapshot)."""
        counts = self._kernel.counters()
        return ControllerCounters(**{name: counts[name] for name in _cycle_kernel.COUNTERS})

    @property
    def joint_reference(self) -> JointReference:
        """The joint reference the cycle writes (its q, q̇, q̈ arrays are :attr:`JointReference.reference`'s),
        braking or not as the cycle left it; its next :meth:`JointReference.brake` (a park's) starts from
        there."""
        self._joint_reference.take_over(self._kernel.braking)
        return self._joint_reference

    # ------------------------------------------------------------------ lifecycle
    def reset(self, state: ArmState) -> None:
        """Seed every stage from the measured state: the first reference is where the arm is, and the
        output's measured tool pose is the arm's (cycle 0's contact guard and anything that reads the
        output before the first cycle see the real tool, not the origin).

        The IK then solves one discarded step from there and is reset again: its first call ever
        first-touches its memory, which cycle 0 would otherwise pay inside its period."""
        self.ik_configuration.update(state.q)
        self.posture_task.set_target(state.q)
        tool = self._tool_pose(self._anchor, self.ik_configuration.q)
        self.pose_task.set_target(tool.translation, tool.rotation)
        self.ik.solve(self.ik_configuration, self.dt)
        self.ik.reset()
        self.torque.reset()
        self._kernel.reset(state.q, state.dq)
        if self.gripper is not None:
            self.gripper.reset()
            self.output.gripper[0] = 0.0

    # ------------------------------------------------------------------ the cycle
    def step(self, sample: MasterSample | None, state: ArmState, now: float) -> CycleOutput:
        """One cycle. ``sample`` is the newest valid master sample received since the last cycle (None
        if none arrived), ``state`` the measured arm state, ``now`` the loop's monotonic time (s).
        One call of the compiled cycle (module docstring), which refills :attr:`output`; the gripper's
        command, where the arm has one, is set beside it, and while it opens the call lets go of what it
        held (the kernel's ``release``)."""
        releasing = False
        if self.gripper is not None:
            buttons = sample.buttons if sample is not None and self.settings.gripper.button else None
            self.output.gripper[0] = self.gripper.update(buttons)
            releasing = self.gripper.opening
        if sample is None:
            self._kernel.idle(state.q, state.dq, state.tau, state.wrench, now, releasing)
        else:
            self._kernel.step(
                sample.t,
                sample.buttons,
                sample.position,
                sample.rotation,
                sample.joint_angles,
                sample.surface_force,
                state.q,
                state.dq,
                state.tau,
                state.wrench,
                now,
                releasing,
            )
        self.ik_configuration.moved()
        return self.output

    def _tool_pose(self, data: pin.Data, q: np.ndarray) -> pin.SE3:
        """FK(q) of the tool frame alone, in ``data``: joint placements and that one frame, no Jacobians."""
        model = self.robot.model
        pin.forwardKinematics(model, data, q)
        return pin.updateFramePlacement(model, data, self._tool)


#: The output's arrays the kernel writes, by field name.
_OUTPUT_BUFFERS = (
    "master_force", "target_position", "target_rotation", "ik_target_position", "press_force",
    "operator_force",
    "master_position", "master_rotation", "tool_position", "tool_rotation", "wrench", "wrench_estimate",
    "payload_estimate", "surface_normal", "surface_offset", "flags", "acceleration_limit", "compute_us",
    "stage_us",
)  # fmt: skip
_MODES = {int(_cycle_kernel.Mode.__members__[mode.name]): mode for mode in Mode}


def _tool_radius(robot: RobotModel) -> float:
    """The radius of the sphere on the robot's tool frame, the part that may touch contact obstacles."""
    tool = robot.frame_id(robot.tool_frame)
    for geom in robot.collision_model.geometryObjects:
        if geom.parentFrame == tool and isinstance(geom.geometry, coal.Sphere):
            return float(geom.geometry.radius)
    raise ValueError(f"robot {robot.name!r} has no sphere on its tool frame {robot.tool_frame!r}")

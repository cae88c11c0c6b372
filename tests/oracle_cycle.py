"""The slave's control cycle written with the Python stages: the specification and the test oracle of the
compiled cycle (wbc/control/_cycle_kernel.cpp, run by wbc.control.controller.TeleopController).

:class:`OracleController` is the controller as it ran in Python, stage by stage — the sample gate and the
clutch (retarget/pose_retargeter.py), the conditioner (retarget/conditioning.py), the contact guard, the
approach law, the detector, the momentum observer, the payload fit and the contact estimator
(wbc/control/), the joint reference and its ruckig brake (wbc/control/reference.py), the force renderer
(retarget/haptics.py) — around the same IK and torque kernels. tests/test_cycle_kernel.py feeds it and the
compiled controller the same inputs, cycle by cycle, and holds their outputs together.
"""

from __future__ import annotations

import time

import numpy as np

from retarget import Pose, PoseRetargeter
from retarget.conditioning import ConditionedTarget, TargetConditioner
from retarget.haptics import ForceRenderer
from robots.interfaces import BUTTON_CLUTCH, ArmState, MasterSample
from robots.model import RobotModel
from robots.numerics.finite import all_finite
from robots.obstacles import Obstacle
from wbc.control.approach import ApproachLaw
from wbc.control.contact_guard import ContactGuard
from wbc.control.controller import (
    PAYLOAD_EVERY,
    ControllerCounters,
    CycleOutput,
    Mode,
    TeleopController,
    _tool_radius,
)
from wbc.control.reflection import ContactEstimator
from wbc.control.settings import ControllerSettings
from wbc.control.touch import ContactDetector
from wbc.control.watchdog import Watchdog
from wbc.ik.differential import IKStatus


class OracleController(TeleopController):
    """The cycle in Python: wbc.control.controller.TeleopController as it ran before its cycle was compiled,
    stage by stage through the Python stages (the module docstring). It is built as the compiled controller
    is (the same IK, torque layer and tasks; the kernel it also gets is never run) and adds the stages."""

    # The Python cycle keeps these itself; the compiled controller reads them from its kernel.
    mode = Mode.FOLLOW
    counters = None
    joint_reference = None

    def __init__(
        self,
        robot: RobotModel,
        settings: ControllerSettings | None = None,
        obstacles: tuple[Obstacle, ...] = (),
        position_command: bool = False,
    ) -> None:
        super().__init__(robot, settings, obstacles, position_command)
        s = self.settings
        self.retargeter = PoseRetargeter(self.alignment)
        self.conditioner = TargetConditioner(
            s.dt, s.retarget.conditioning_delay_s, s.retarget.conditioning_time_constant_s
        )
        self.approach = ApproachLaw(s.dt, s.ik.pose_gain)
        self._no_acceleration = np.zeros(robot.nq)
        self.joint_reference = self._joint_reference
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
        self.mode = Mode.FOLLOW
        self._await_release = False
        self._heard_master = False
        self._following = False
        self._pose = Pose()
        self._no_clutch = MasterSample()
        self._aux_to_force = self.gripper is None or not s.gripper.button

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

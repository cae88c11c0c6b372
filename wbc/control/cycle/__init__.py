"""The compiled cycle: its stages' C++ (the headers beside this file, one per Python stage) and its binding.
:func:`build_cycle` hands ``wbc.control._cycle_kernel`` (wbc/control/_cycle_kernel.cpp) the controller's
settings, its buffers and its IK and torque kernels, once; the views read the state the kernel keeps (the
force renderer's controls, the counters).

The kernel runs the whole slave cycle of :class:`wbc.control.controller.TeleopController` in one call.
Its stages are written out in Python too — :mod:`retarget.conditioning`, :mod:`wbc.control.approach`,
:mod:`wbc.control.contact_guard`, :mod:`wbc.control.touch`, :mod:`wbc.control.observer`,
:mod:`wbc.control.payload`, :mod:`wbc.control.reflection`, :mod:`wbc.control.reference`,
:mod:`retarget.haptics` — which state each equation and, assembled as ``tests/oracle_cycle.py``, are the
oracle the kernel is held to cycle by cycle. The settings reach the kernel from the settings tree here;
the stages' fixed constants are the kernel's own, exported as ``CONSTANTS`` by the name of the Python
constant each is, and ``tests/test_cycle_kernel.py`` holds every one to it.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from retarget import haptics, sample_gate
from retarget.alignment import FrameAlignment
from retarget.conditioning import TargetConditioner
from retarget.pose_retargeter import MODES
from retarget.sample_gate import Rejection, SampleCounters
from robots.limits import JointLimits
from robots.obstacles import Obstacle
from robots.touch import MAX_FORCE
from wbc.control import _cycle_kernel, touch
from wbc.control.observer import MomentumObserver
from wbc.control.reflection import DEFAULT_DAMPING
from wbc.control.settings import ControllerSettings

#: The kernel's codes of the obstacle shapes, paired by name (the orientation modes are the retargeter's:
#: one C++ enum, retarget/retarget.hpp, exported by retarget._retarget_kernel).
SHAPES = _cycle_kernel.ObstacleShape.__members__


def build_cycle(
    *,
    settings: ControllerSettings,
    model_text: str,
    tool_frame: int,
    tool_radius: float,
    alignment: FrameAlignment,
    limits: JointLimits,
    brake_jerk_time: float,
    position_command: bool,
    aux_to_force: bool,
    declared_payload: np.ndarray,
    obstacles: Sequence[Obstacle],
    ik_kernel: object,
    torque_kernel: object,
    buffers: dict[str, np.ndarray],
) -> _cycle_kernel.CycleKernel:
    """The kernel of one controller: its settings tree and the parts it was built with, the IK's and the
    torque layer's kernels, whether the second button toggles force feedback (``aux_to_force``; not where a
    gripper takes it), and the arrays the cycle writes (by name: the output's fields, the reference
    configuration's q, the joint reference's q, q̇, q̈, the IK's acceleration limit and pose target).
    ValueError on the settings the Python stages refuse (it builds them to ask)."""
    s = settings
    n = limits.dof
    # The stages' own checks, on the same values the kernel gets.
    conditioner = TargetConditioner(
        s.dt, s.retarget.conditioning_delay_s, s.retarget.conditioning_time_constant_s
    )
    observer_gain = MomentumObserver.check_gain(s.contact.observer_gain, n, s.dt)
    box = (s.retarget.workspace_min, s.retarget.workspace_max)
    config = {
        "dt": s.dt,
        "tool_frame": tool_frame,
        "position_command": position_command,
        "aux_to_force": aux_to_force,
        "rotation": alignment.rotation.ravel(),
        "position_scale": alignment.position_scale,
        "orientation_mode": int(MODES[alignment.orientation_mode]),
        "max_position_norm": sample_gate.MAX_POSITION_NORM,
        "max_joint_angle": sample_gate.MAX_JOINT_ANGLE,
        "rotation_tolerance": sample_gate.SAMPLE_ROTATION_TOLERANCE,
        "check_rotation": True,
        "conditioning_delay": s.retarget.conditioning_delay_s,
        "conditioning_time_constant": s.retarget.conditioning_time_constant_s,
        "max_extrapolation": conditioner.max_extrapolation,
        "pose_gain": s.ik.pose_gain,
        "has_workspace": box[0] is not None,
        "workspace_low": np.zeros(3) if box[0] is None else np.asarray(box[0], dtype=float),
        "workspace_high": np.zeros(3) if box[1] is None else np.asarray(box[1], dtype=float),
        "tool_radius": tool_radius,
        "touch_speed": s.contact.touch_speed,
        "approach_rate": s.contact.approach_rate,
        "model_tolerance": s.contact.model_tolerance_m,
        "max_force": s.contact.max_force_n,
        "preload": s.contact.preload_n,
        "force_rate": s.contact.force_rate,
        "touch_on": s.contact.touch_on_n,
        "touch_off": s.contact.touch_off_n,
        "touch_hold": touch.TOUCH_HOLD_S,
        "normal_time": touch.NORMAL_TIME_S,
        "observer_gain": observer_gain,
        "max_payload": s.contact.max_payload_kg,
        "wrench_damping": DEFAULT_DAMPING,
        "use_wrist_sensor": s.force.use_wrist_sensor,
        "declared_payload": declared_payload,
        "torque_share": s.torque.torque_share,
        "acceleration_floor": s.torque.acceleration_floor,
        "acceleration_scale": s.smoothing.acceleration_scale,
        "effort": limits.effort,
        "force_scale": s.force.scale,
        "rate_limit": s.force.rate_limit,
        "feedback": s.force.feedback,
        "bandwidth": s.force.bandwidth_hz,
        "tangential_scale": s.force.tangential_scale,
        "peak_force": MAX_FORCE,
        "ramp_time": haptics.RAMP_TIME,
        "watchdog_timeout": s.watchdog.timeout_s,
        "brake_jerk_time": brake_jerk_time,
        "position_lower": limits.position_lower,
        "position_upper": limits.position_upper,
        "velocity": limits.velocity,
        "acceleration": limits.acceleration,
        "jerk": limits.jerk,
    }
    contact = [
        (SHAPES[o.shape], np.asarray(o.pos, dtype=float), np.asarray(o.size, dtype=float), o.rotation.ravel())
        for o in obstacles
        if o.contact
    ]
    return _cycle_kernel.CycleKernel(ik_kernel, torque_kernel, model_text, config, buffers, contact)


class ForceControls:
    """``controller.force``: the force renderer's controls and state, kept by the compiled cycle (the law:
    :class:`retarget.haptics.ForceRenderer`, whose methods these are)."""

    def __init__(self, kernel: _cycle_kernel.CycleKernel) -> None:
        self._kernel = kernel
        self.peak_force = MAX_FORCE

    @property
    def force_scale(self) -> float:
        """k now (master N per slave N; it ramps to :attr:`force_scale_goal`)."""
        return self._kernel.force_scale

    @property
    def force_scale_goal(self) -> float:
        return self._kernel.force_scale_goal

    @property
    def enabled(self) -> bool:
        return self._kernel.force_enabled

    @property
    def gain(self) -> float:
        """The gate g (0–1)."""
        return self._kernel.force_gain

    @property
    def counters(self) -> haptics.ForceCounters:
        """Cycles in which each limit acted, inputs refused, toggles (a snapshot)."""
        c = self._kernel.counters()
        return haptics.ForceCounters(
            c["force_non_finite"], c["force_saturated"], c["force_rate_limited"], c["force_toggles"]
        )

    def set_force_scale(self, scale: float) -> None:
        """Make k go to ``scale`` (finite, > 0), linearly over the ramp time."""
        if not (isinstance(scale, int | float) and np.isfinite(scale) and scale > 0.0):
            raise ValueError(f"ForceRenderer.force_scale must be finite and > 0, got {scale!r}")
        self._kernel.set_force_scale(float(scale))

    def set_force_feedback(self, enabled: bool) -> None:
        """Force feedback on or off; the gate ramps there."""
        self._kernel.set_force_feedback(bool(enabled))


class RetargetCounters:
    """``controller.retargeter``: the sample gate's and the clutch's counts, kept by the compiled cycle."""

    def __init__(self, kernel: _cycle_kernel.CycleKernel) -> None:
        self._kernel = kernel

    @property
    def counters(self) -> SampleCounters:
        """Accepted, missing, per-reason rejections, engagements (a snapshot)."""
        c = self._kernel.counters()
        last = c["last_rejection"]
        counts = {field: c[field] for field in ("accepted", "missing", "engagements")}
        counts.update({reason.value: c[reason.value] for reason in Rejection})
        return SampleCounters(**counts, last_rejection=None if last is None else Rejection(last))

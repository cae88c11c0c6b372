"""Slave-side force reflection: the statics relation τ = Jᵀ F and its damped inverse.

J is the 6×n Jacobian of the tool point with base-frame axes (Pinocchio ``LOCAL_WORLD_ALIGNED``),
rows [v; ω]: the velocity of the tool-centre point and the angular velocity, both in the base frame.
Its dual is a wrench [f; m] applied *at the tool point* with base-frame axes — exactly
:attr:`robots.interfaces.ArmState.wrench` — and virtual work gives τ·q̇ = F·V with V = J q̇, so

    τ = Jᵀ F                                                       (statics)

For an arm without a wrist sensor the wrench is estimated from joint torques. The equation of motion
with the environment's wrench F acting on the tool is M q̈ + C q̇ + g + B q̇ = τ_motor + Jᵀ F, so the
external joint torque is

    τ_ext = τ_model − τ_measured,   τ_model = M(q) q̈ + C(q, q̇) q̇ + g(q) + B q̇

(the sign that makes F the environment's force on the tool; the opposite difference, τ_measured −
τ_model, is the wrench the arm exerts on the environment). Inverting Jᵀ F = τ_ext by damped least
squares, F = argmin ‖Jᵀ F − τ_ext‖² + λ² ‖F‖², the normal equations give

    F = (J Jᵀ + λ² I)⁻¹ J τ_ext  =  J (Jᵀ J + λ² I)⁻¹ τ_ext

(the two agree by the push-through identity; for the square 6×6 J of this arm both are one 6×6 SPD
solve, and λ → 0 gives J⁻ᵀ τ_ext). λ (units of J: m and 1) bounds the gain ‖F‖/‖τ_ext‖ ≤ 1/(2λ) near a
singularity, where a joint torque says nothing about the force along the lost direction.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import pinocchio as pin

from robots.configuration import Configuration
from robots.interfaces import ArmState
from robots.model import RobotModel
from wbc.control.torque import TorqueController

#: Default damping λ of the inverse (m): negligible against the arm's singular values (≈ 0.05–1)
#: away from singularities.
DEFAULT_DAMPING = 1e-3


def tool_jacobian(config: Configuration, frame: str | None = None) -> np.ndarray:
    """The 6×n Jacobian [v; ω] of the tool point (``frame``, default the robot's tool frame), base axes."""
    frame_id = config.robot.frame_id(frame if frame is not None else config.robot.tool_frame)
    return config.get_frame_jacobian(frame_id, pin.LOCAL_WORLD_ALIGNED)


def joint_torques_from_wrench(
    config: Configuration, wrench: np.ndarray, out: np.ndarray | None = None
) -> np.ndarray:
    """τ = Jᵀ F: the joint torques produced by the wrench ``F = [f; m]`` acting at the tool point (base
    axes) at the configuration's q (the torque the motors must supply to balance it is −Jᵀ F)."""
    jacobian = tool_jacobian(config)
    return np.matmul(jacobian.T, wrench, out=out)


def wrench_from_joint_torques(
    config: Configuration, tau_ext: np.ndarray, damping: float = DEFAULT_DAMPING
) -> np.ndarray:
    """F = (J Jᵀ + λ² I)⁻¹ J τ_ext: the tool-point wrench (base axes) that best explains the external
    joint torque ``tau_ext`` (module docstring; λ = ``damping``). A fresh 6-vector."""
    if not (math.isfinite(damping) and damping >= 0):
        raise ValueError(f"damping must be finite and ≥ 0, got {damping}")
    jacobian = tool_jacobian(config)
    normal = jacobian @ jacobian.T
    normal[np.diag_indices_from(normal)] += damping * damping
    return np.linalg.solve(normal, jacobian @ tau_ext)


@dataclass
class EstimatorCounters:
    """Cycles with non-finite input, and estimates rejected as beyond the plausibility bound."""

    bad_input: int = 0
    implausible: int = 0


class ContactEstimator:
    """Per-cycle contact wrench from joint torques, on preallocated buffers:

        τ_ext = τ_model(q, q̇, q̈) − τ_measured,   F = (J Jᵀ + λ² I)⁻¹ J τ_ext

    τ_model is the torque layer's :meth:`TorqueController.inverse_dynamics` (same model, armature and
    friction as the controller). q̈ defaults to zero (a quasi-static estimate; pass the reference
    acceleration when tracking fast motions). Non-finite input, or an estimate beyond ``force_limit``
    / ``torque_limit``, gives the safe output — a zero wrench — and is counted; ``valid`` tells which.
    """

    def __init__(
        self,
        robot: RobotModel,
        torque: TorqueController,
        damping: float = DEFAULT_DAMPING,
        force_limit: float = math.inf,
        torque_limit: float = math.inf,
    ) -> None:
        if not (math.isfinite(damping) and damping >= 0):
            raise ValueError(f"ContactEstimator.damping must be finite and ≥ 0, got {damping}")
        for name, value in (("force_limit", force_limit), ("torque_limit", torque_limit)):
            if not value > 0:
                raise ValueError(f"ContactEstimator.{name} must be > 0, got {value}")
        self.config = Configuration(robot)
        self.torque = torque
        self.damping = float(damping)
        self.force_limit = float(force_limit)
        self.torque_limit = float(torque_limit)
        self._frame_id = robot.frame_id(robot.tool_frame)
        n = robot.nq
        self.n = n
        self._zeros = np.zeros(n)
        self.tau_ext = np.zeros(n)
        self._jt = np.zeros(6)
        self._normal = np.zeros((6, 6))
        self._diag = np.diag_indices(6)
        self.wrench = np.zeros(6)
        self.valid = False
        self.counters = EstimatorCounters()

    def update(self, state: ArmState, ddq: np.ndarray | None = None) -> np.ndarray:
        """Refill and return :attr:`wrench` (N, N·m): the environment's wrench on the tool, base axes,
        about the tool point, estimated from ``state.q``, ``state.dq`` and ``state.tau``."""
        ddq = self._zeros if ddq is None else ddq
        if not all(math.isfinite(float(np.sum(x))) for x in (state.q, state.dq, state.tau, ddq)):
            return self._reject("bad_input")
        np.subtract(self.torque.inverse_dynamics(state.q, state.dq, ddq), state.tau, out=self.tau_ext)
        self.config.update(state.q)
        jacobian = self.config.get_frame_jacobian(self._frame_id, pin.LOCAL_WORLD_ALIGNED)
        np.matmul(jacobian, jacobian.T, out=self._normal)
        self._normal[self._diag] += self.damping * self.damping
        np.matmul(jacobian, self.tau_ext, out=self._jt)
        self.wrench[:] = np.linalg.solve(self._normal, self._jt)
        force, torque = self.wrench[:3], self.wrench[3:]
        if (
            float(np.dot(force, force)) > self.force_limit**2
            or float(np.dot(torque, torque)) > self.torque_limit**2
        ):
            return self._reject("implausible")
        self.valid = True
        return self.wrench

    def _reject(self, reason: str) -> np.ndarray:
        setattr(self.counters, reason, getattr(self.counters, reason) + 1)
        self.wrench.fill(0.0)
        self.valid = False
        return self.wrench

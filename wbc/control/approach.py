"""The pose the IK is asked to reach each cycle: the target's own motion ahead, plus a braking-aware approach.

The IK closes the share α (the pose task's gain) of the pose error e per step, so on its own it
trails a target moving at velocity u by u dt/α. Given the conditioned target's position p*, velocity
u and the pose p of FK(q_ik), the IK is aimed at

    p_aim = p + (dt/α) u + σ(|r|) r,     r = p* − p,     σ(d) = min(1, √(2 a d) · dt / (α d))

(and the same on rotations: r = log(R* Rᵀ), the angular velocity for u, the angular acceleration for
a, composed as R_aim = exp((dt/α) ω + σ r) R). The first term is the step the target itself makes,
so a steadily moving target is followed without lag; the second closes the remaining gap r. For a
small gap σ = 1 and the IK converges at its rate α per step. For a large one (a jump of the master,
the first cycles after a stall) the IK's speed toward the target is held to √(2 a |r|), the speed
from which an acceleration a stops it exactly there, so the tool approaches along the straight line
(the geodesic for rotations), arrives without overshooting and, with the QP's acceleration bounds,
never enters the limit cycle a high-gain loop with saturated acceleration falls into.
"""

from __future__ import annotations

import math

import numpy as np
import pinocchio as pin

from retarget.conditioning import ConditionedTarget

#: Deceleration the approach of a large gap plans with (m/s², rad/s²): well inside what the joints'
#: torque-feasible accelerations give at the tool over the workspace.
APPROACH_ACCELERATION = 2.0
APPROACH_ANGULAR_ACCELERATION = 20.0


class ApproachLaw:
    """See the module docstring: ``dt`` (s), the IK's pose ``gain`` α, the approach decelerations."""

    def __init__(
        self,
        dt: float,
        gain: float,
        acceleration: float = APPROACH_ACCELERATION,
        angular_acceleration: float = APPROACH_ANGULAR_ACCELERATION,
    ) -> None:
        self.dt = dt
        self.gain = gain
        self.lead = dt / gain
        self.acceleration = acceleration
        self.angular_acceleration = angular_acceleration
        self.position = np.zeros(3)
        self.rotation = np.eye(3)

    def _share(self, gap: float, deceleration: float) -> float:
        """σ(d) = min(1, √(2 a d) · dt / (α d))."""
        if gap <= 0.0:
            return 1.0
        return min(1.0, math.sqrt(2.0 * deceleration * gap) * self.dt / (self.gain * gap))

    def aim(self, position: np.ndarray, rotation: np.ndarray, target: ConditionedTarget) -> None:
        """Refill :attr:`position` and :attr:`rotation` with the pose to hand the IK, from the pose
        ``position``/``rotation`` of FK(q_ik) and the conditioned ``target``."""
        gap = target.position - position
        share = self._share(float(np.linalg.norm(gap)), self.acceleration)
        np.multiply(target.velocity, self.lead, out=self.position)
        self.position += position
        self.position += share * gap
        turn = pin.log3(target.rotation @ rotation.T)
        share = self._share(float(np.linalg.norm(turn)), self.angular_acceleration)
        turn *= share
        turn += self.lead * target.angular_velocity
        np.matmul(pin.exp3(turn), rotation, out=self.rotation)

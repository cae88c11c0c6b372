"""The joint reference the torque layer tracks: the IK's own state while following, a brake otherwise.

While the operator drives the arm, the reference *is* the differential IK's integrated state,

    q_ref = q_ik,   q̇_ref = v_k,   q̈_ref = (v_k − v_{k−1}) / dt

with no filter and no delay: the QP already keeps v within the module velocity limits, q inside its
position limits and v − v_{k−1} within the accelerations the modules' torque allows at the
reference's state (:meth:`wbc.control.torque.TorqueController.acceleration_bounds`), so every
sample it gives is one the arm can follow. A planner between the IK and the torque layer (the
ruckig smoother re-planning each cycle to arrive at rest at the newest IK point) trails a moving
target by about its stopping distance, and a human hand is always moving.

When the controller stops following (a clutch release, a watchdog trip, a failed IK step, a
rejected state) the reference brakes to rest within the acceleration the torque allows at that
moment and a jerk that reaches it in :data:`BRAKE_JERK_TIME`, on ruckig's velocity interface
(:meth:`wbc.control.smoothing.ReferenceSmoother.stop`), and then holds still where it came to rest:
a reference moving at q̇ cannot stop in one cycle without an acceleration q̇/dt the torque layer
would turn into a kick.
"""

from __future__ import annotations

import math
import operator
from collections import Counter

import numpy as np
import ruckig

from robots.limits import JointLimits
from wbc.control.smoothing import ReferenceSmoother, SmoothedReference

#: A brake reaches its deceleration within this time (s): the jerk limit is the acceleration bound over it.
BRAKE_JERK_TIME = 0.02


class JointReference:
    """The reference of the module docstring, refilled in place (:attr:`reference`)."""

    def __init__(self, dt: float, limits: JointLimits, jerk_time: float = BRAKE_JERK_TIME) -> None:
        """``jerk_time``: a brake reaches its deceleration within this time (s)."""
        self.dt = dt
        self.jerk_time = jerk_time
        self.limits = limits
        self.dof = limits.dof
        self._lower = limits.position_lower.tolist()
        self._upper = limits.position_upper.tolist()
        self._brake = ReferenceSmoother(dt, limits)
        self.reference = SmoothedReference(np.zeros(self.dof), np.zeros(self.dof), np.zeros(self.dof))
        self.braking = True
        self._reseed = False
        #: Following steps refused, by reason (the reference then brakes).
        self.rejects: Counter[str] = Counter()

    @property
    def errors(self) -> Counter[str]:
        """Ruckig errors of the brake, by result name."""
        return self._brake.errors

    def reset(self, q: np.ndarray) -> SmoothedReference:
        """Hold still at ``q`` (the measured joint positions)."""
        self._brake.reset(q)
        ref = self.reference
        ref.q[:] = q
        ref.dq[:] = 0.0
        ref.ddq[:] = 0.0
        ref.result, ref.ok = ruckig.Result.Finished, True
        self.braking = True
        return ref

    def follow(self, q: np.ndarray, v: np.ndarray) -> SmoothedReference:
        """Take the IK's step: position ``q`` (rad) reached with velocity ``v`` (rad/s) over the last dt.
        A step that is not finite or leaves the position limits is refused and counted, and the
        reference brakes instead."""
        values = q.tolist()
        if not (math.isfinite(sum(values)) and math.isfinite(float(np.sum(v)))):
            self.rejects["non_finite_step"] += 1
            return self.brake()
        if any(map(operator.lt, values, self._lower)) or any(map(operator.gt, values, self._upper)):
            self.rejects["step_outside_position_limits"] += 1
            return self.brake()
        ref = self.reference
        np.subtract(v, ref.dq, out=ref.ddq)
        ref.ddq /= self.dt
        ref.q[:] = q
        ref.dq[:] = v
        ref.result, ref.ok = ruckig.Result.Working, True
        self.braking = False
        return ref

    def take_over(self, braking: bool) -> None:
        """The reference was written by another (the compiled cycle, into these very arrays), ``braking``
        or not: the next :meth:`brake` starts afresh from it, as from a reference that was following."""
        self.braking = braking
        self._reseed = True

    def brake(self, acceleration: np.ndarray | None = None) -> SmoothedReference:
        """One cycle of braking to rest (then holding): the first call after following starts the
        brake from the current reference with ``acceleration`` (rad/s², default the limits' own) and a
        jerk reaching it in ``jerk_time``."""
        ref = self.reference
        if not self.braking or self._reseed:
            self._reseed = False
            a = np.array(self.limits.acceleration if acceleration is None else acceleration)
            self._brake.set_limits(
                JointLimits(
                    self.limits.position_lower,
                    self.limits.position_upper,
                    self.limits.velocity,
                    a,
                    a / self.jerk_time,
                    self.limits.effort,
                )
            )
            self._brake.reset(ref.q, ref.dq, ref.ddq)
            self.braking = True
        braked = self._brake.stop()
        ref.q[:], ref.dq[:], ref.ddq[:] = braked.q, braked.dq, braked.ddq
        ref.result, ref.ok = braked.result, braked.ok
        return ref

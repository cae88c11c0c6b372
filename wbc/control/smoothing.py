"""Jerk-limited joint reference smoothing with ruckig: the fix for the study's Fig. 16 jump.

The study's reference leapt from an uninitialised 0 to the Touch's pose when the first packet
arrived, and nothing limited its velocity, acceleration or jerk. :class:`ReferenceSmoother` sits
between the IK and the torque layer: seeded from the *measured* joint state, it turns whatever
target stream it is given (one new target per cycle) into a reference whose every sample obeys
the joint velocity, acceleration and jerk limits.
"""

from __future__ import annotations

import math
import operator
import re
from collections import Counter
from dataclasses import dataclass

import numpy as np
import ruckig

from robots.limits import JointLimits

_GOOD = (ruckig.Result.Working, ruckig.Result.Finished)
# Result codes the Python binding has no enum member for (it raises ValueError on them instead).
_UNNAMED_RESULTS = {-101: "ErrorTrajectoryDuration", -104: "ErrorZeroLimits"}


@dataclass
class SmoothedReference:
    """One smoothed joint reference: position (rad), velocity (rad/s), acceleration (rad/s²), refilled
    in place every cycle. ``result`` is the ruckig result of the cycle; ``ok`` is False when the
    cycle's target was rejected or ruckig failed (the reference is then a braking or held one)."""

    q: np.ndarray
    dq: np.ndarray
    ddq: np.ndarray
    result: ruckig.Result = ruckig.Result.Finished
    ok: bool = True


def _error_name(error: Exception) -> str:
    """Name of the ruckig result behind an exception the binding raised.

    The binding raises ``RuckigError`` for an invalid input ("... should be ...", "... exceeds ...")
    and for a failed calculation ("error in step 1" = ErrorExecutionTimeCalculation, "error in step 2"
    = ErrorSynchronizationCalculation), and ``ValueError("-101 is not a valid Result")`` for codes
    its enum lacks.
    """
    text = str(error)
    if isinstance(error, ValueError):
        match = re.search(r"(-\d+) is not a valid Result", text)
        code = int(match.group(1)) if match else 0
        return _UNNAMED_RESULTS.get(code, f"Error{code}")
    if "step 2" in text:
        return ruckig.Result.ErrorSynchronizationCalculation.name
    if "step 1" in text:
        return ruckig.Result.ErrorExecutionTimeCalculation.name
    return ruckig.Result.ErrorInvalidInput.name


class ReferenceSmoother:
    """Streams joint targets through ruckig (position interface, time-synchronised, target at rest).

    Every cycle ``update(q_target)`` replans the time-optimal jerk-limited trajectory from the
    current reference state to the target and returns its sample one ``dt`` later; the state is
    carried by ``pass_to_input``, never re-read from the (noisy) measurement, except at ``reset``.

    Bad cycles never pass a bad output on. A non-finite target, or one outside the position
    limits, is rejected with a counted reason and the last accepted target stays in force (the
    reference keeps moving smoothly towards it, or holds if it is there). A ruckig error is counted
    by result name and the reference *brakes*: a second ruckig instance on the velocity interface
    drives q̇ and q̈ to zero within the acceleration and jerk limits, and the next good update is
    re-seeded from that braking state. Braking rather than freezing at the last good sample with
    q̇ = q̈ = 0: a reference moving at q̇ cannot stop within one cycle without an acceleration
    q̇/dt (e.g. 1.5 rad/s in 1 ms = 1500 rad/s², 250 times joint 2's limit), which the torque layer
    would turn into a torque kick. At rest the two are the same, and then the output is exactly
    the last good one.
    """

    def __init__(self, dt: float, limits: JointLimits) -> None:
        if not (math.isfinite(dt) and dt > 0):
            raise ValueError(f"dt must be a positive number of seconds, got {dt}")
        self.dt = dt
        self.dof = limits.dof
        self._otg = ruckig.Ruckig(self.dof, dt)
        self._input = ruckig.InputParameter(self.dof)
        self._output = ruckig.OutputParameter(self.dof)
        self._stop_otg = ruckig.Ruckig(self.dof, dt)
        self._stop_input = ruckig.InputParameter(self.dof)
        self._stop_output = ruckig.OutputParameter(self.dof)
        self._stop_input.control_interface = ruckig.ControlInterface.Velocity
        self._stop_input.target_velocity = np.zeros(self.dof)
        self._stop_input.target_acceleration = np.zeros(self.dof)
        self._rest = [0.0] * self.dof
        self._seeded = False
        self._planned_duration = 0.0
        self.reference = SmoothedReference(np.zeros(self.dof), np.zeros(self.dof), np.zeros(self.dof))
        #: Ruckig errors by result name (e.g. ``"ErrorInvalidInput"``), and rejected targets by reason.
        self.errors: Counter[str] = Counter()
        self.rejects: Counter[str] = Counter()
        self.set_limits(limits)

    @property
    def planned_duration(self) -> float:
        """Duration (s) of the trajectory ruckig planned in the latest update: right after a target step,
        the jerk-limited minimum time of the move from the state one cycle earlier."""
        return self._planned_duration

    def set_limits(self, limits: JointLimits) -> None:
        """Use new velocity, acceleration, jerk and position limits from the next cycle on.

        The current state is projected into the new limits (ruckig errors out on a state it cannot
        bring back, pantor/ruckig#130): |q̇| ≤ v_max, and |q̈| ≤ a_max, tightened to √(2 j_max (v_max −
        |q̇|)) when q̈ pushes |q̇| further up, so that the velocity limit is still reachable in time.
        """
        if limits.dof != self.dof:
            raise ValueError(f"limits has {limits.dof} joints, the smoother {self.dof}")
        self.limits = limits
        self._lower = limits.position_lower.tolist()
        self._vmax = limits.velocity.tolist()
        self._upper = limits.position_upper.tolist()
        for params in (self._input, self._stop_input):
            params.max_velocity = limits.velocity
            params.max_acceleration = limits.acceleration
            params.max_jerk = limits.jerk
        if self._seeded:
            dq, ddq = self._project(
                np.array(self._input.current_velocity), np.array(self._input.current_acceleration)
            )
            self._input.current_velocity = dq
            self._input.current_acceleration = ddq

    def _project(self, dq: np.ndarray, ddq: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        vmax, amax, jmax = self.limits.velocity, self.limits.acceleration, self.limits.jerk
        dq = np.clip(dq, -vmax, vmax)
        headroom = np.sqrt(2 * jmax) * np.sqrt(vmax - np.abs(dq))
        bound = np.where(dq * ddq > 0, np.minimum(amax, headroom), amax)
        return dq, np.clip(ddq, -bound, bound)

    def _vector(self, name: str, value: np.ndarray | None) -> np.ndarray:
        array = np.zeros(self.dof) if value is None else np.asarray(value, dtype=float)
        if array.shape != (self.dof,):
            raise ValueError(f"{name} has shape {array.shape}, expected ({self.dof},)")
        if not np.all(np.isfinite(array)):
            raise ValueError(f"{name} must be finite, got {array}")
        return array

    def reset(
        self, q: np.ndarray, dq: np.ndarray | None = None, ddq: np.ndarray | None = None
    ) -> SmoothedReference:
        """Seed the reference from the measured joint state (velocity and acceleration default to rest,
        and are projected into the limits). The returned reference *is* the measured position, and
        the target is set to it, so the reference holds there until a target arrives."""
        q = self._vector("q", q)
        dq, ddq = self._project(self._vector("dq", dq), self._vector("ddq", ddq))
        self._input.current_position = q
        self._input.current_velocity = dq
        self._input.current_acceleration = ddq
        self._input.target_position = q
        self._seeded = True
        self._planned_duration = 0.0
        ref = self.reference
        ref.q[:], ref.dq[:], ref.ddq[:] = q, dq, ddq
        ref.result, ref.ok = ruckig.Result.Finished, True
        return ref

    def update(self, q_target: np.ndarray, dq_target: np.ndarray | None = None) -> SmoothedReference:
        """One cycle: accept ``q_target`` (rad) if it is finite and within the position limits, step the
        jerk-limited trajectory towards the accepted target, and return the reference one dt later.

        ``dq_target`` (rad/s, optional) is the target's own velocity, e.g. the IK's q̇: ruckig then
        plans to arrive at (q_target, dq_target) instead of at rest, so a target moving steadily is
        tracked without the braking-distance lag v²/2a + v·a/2j of a rest target. It is clipped to
        the velocity limits; without it (or if it is not finite) the target is at rest."""
        if not self._seeded:
            raise RuntimeError(
                "ReferenceSmoother.update before reset(): seed it from the measured state first"
            )
        if not (isinstance(q_target, np.ndarray) and q_target.shape == (self.dof,)):
            q_target = np.asarray(q_target, dtype=float)
            if q_target.shape != (self.dof,):
                raise ValueError(f"q_target has shape {q_target.shape}, expected ({self.dof},)")
        velocity = self._rest
        if dq_target is not None:
            values = np.asarray(dq_target, dtype=float).reshape(-1).tolist()
            if len(values) != self.dof:
                raise ValueError(f"dq_target has {len(values)} values, expected {self.dof}")
            if all(map(math.isfinite, values)):
                velocity = [max(-v, min(x, v)) for x, v in zip(values, self._vmax, strict=True)]
        # Ruckig's binding takes a list about ten times faster than an array.
        target = q_target.tolist()
        accepted = False
        if not all(map(math.isfinite, target)):
            self.rejects["non_finite_target"] += 1
        elif any(map(operator.lt, target, self._lower)) or any(map(operator.gt, target, self._upper)):
            self.rejects["target_outside_position_limits"] += 1
        else:
            self._input.target_position = target
            accepted = True
        if not accepted:
            velocity = self._rest
        self._input.target_velocity = velocity
        try:
            result = self._otg.update(self._input, self._output)
        except (ruckig.RuckigError, ValueError) as error:
            return self._fail(_error_name(error))
        if result not in _GOOD:
            return self._fail(result.name)
        out = self._output
        out.pass_to_input(self._input)
        self._planned_duration = out.trajectory.duration
        ref = self.reference
        ref.q[:], ref.dq[:], ref.ddq[:] = out.new_position, out.new_velocity, out.new_acceleration
        ref.result, ref.ok = result, accepted
        return ref

    def stop(self) -> SmoothedReference:
        """One cycle of braking to rest within the acceleration and jerk limits (velocity interface,
        target q̇ = q̈ = 0); ``result`` turns Finished once at rest. A later ``update`` resumes from here."""
        result = self._brake()
        self.reference.result, self.reference.ok = result, result in _GOOD
        return self.reference

    def _fail(self, name: str) -> SmoothedReference:
        self.errors[name] += 1
        self._brake()
        self.reference.result, self.reference.ok = ruckig.Result.Error, False
        return self.reference

    def _brake(self) -> ruckig.Result:
        """Step the velocity-interface stop from the current state and carry the state back into the
        position-interface input; if even that fails, hold the position at rest."""
        main, stop, out = self._input, self._stop_input, self._stop_output
        stop.current_position = main.current_position
        stop.current_velocity = main.current_velocity
        stop.current_acceleration = main.current_acceleration
        try:
            result = self._stop_otg.update(stop, out)
        except (ruckig.RuckigError, ValueError) as error:
            result = None
            self.errors["stop_" + _error_name(error)] += 1
        ref = self.reference
        if result in _GOOD:
            out.pass_to_input(stop)
            main.current_position = stop.current_position
            main.current_velocity = stop.current_velocity
            main.current_acceleration = stop.current_acceleration
            ref.q[:], ref.dq[:], ref.ddq[:] = out.new_position, out.new_velocity, out.new_acceleration
            return result
        if result is not None:
            self.errors["stop_" + result.name] += 1
        main.current_velocity = np.zeros(self.dof)
        main.current_acceleration = np.zeros(self.dof)
        ref.q[:] = main.current_position
        ref.dq[:] = 0.0
        ref.ddq[:] = 0.0
        return ruckig.Result.Error

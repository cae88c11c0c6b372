"""Joint limits as velocity boxes ``lower ≤ v ≤ upper`` for the next step of length dt.

Every box limit has ``velocity_bounds(configuration, dt, previous_velocity) -> bounds`` with
``bounds`` of shape (2, nv): row 0 the lower, row 1 the upper bound (rad/s), an array the limit
owns and refills in place (read it before the next call), with lower ≤ upper.

- :class:`VelocityLimit`:      −v_max ≤ v ≤ v_max (the module specs).
- :class:`ConfigurationLimit`: g (q_min + m − q)/dt ≤ v ≤ g (q_max − m − q)/dt (mink's
  ConfigurationLimit with margin m and gain g ∈ (0, 1]): one step closes at most the share g of
  the gap to the margin, so q never passes q_max − m (nor q_min + m) from inside.
- :class:`AccelerationLimit`:  v_prev − a_max dt ≤ v ≤ v_prev + a_max dt, i.e. |v − v_prev| ≤ a_max dt
  (``soft``: the solver drops it for a step whose QP is infeasible with it; its owner may refill
  a_max between solves).

The solver intersects the boxes in the order it is given them, clipping each new box into the
intersection so far, so that order is a priority: when two limits conflict (a joint moving fast
towards its position limit, say) the earlier one wins and the box is never empty.
"""

from __future__ import annotations

import numpy as np

from robots.configuration import Configuration
from robots.limits import JointLimits
from tasks.task import check_non_negative


def _check_scale(scale: float, name: str) -> float:
    scale = check_non_negative(scale, name)
    if scale == 0.0:
        raise ValueError(f"{name} must be positive")
    return scale


class VelocityLimit:
    """|v_i| ≤ v_max,i (rad/s), constant; ``scale`` multiplies the limits."""

    def __init__(self, limits: JointLimits, scale: float = 1.0) -> None:
        velocity = np.array(limits.velocity) * _check_scale(scale, "VelocityLimit.scale")
        self.bounds = np.stack([-velocity, velocity])
        self.bounds.setflags(write=False)

    def velocity_bounds(
        self, configuration: Configuration, dt: float, previous_velocity: np.ndarray
    ) -> np.ndarray:
        return self.bounds


class ConfigurationLimit:
    """Keep q inside [q_min + margin, q_max − margin] (rad): g (q_min + m − q)/dt ≤ v ≤ g (q_max − m − q)/dt.

    Default margin 0.05 rad (≈ 3°) and gain 0.95 (mink's default). Joints with nq ≠ nv are not
    supported (every joint here is revolute).
    """

    def __init__(self, limits: JointLimits, margin: float = 0.05, gain: float = 0.95) -> None:
        margin = check_non_negative(margin, "ConfigurationLimit.margin")
        gain = check_non_negative(gain, "ConfigurationLimit.gain")
        if not 0.0 < gain <= 1.0:
            raise ValueError(f"ConfigurationLimit.gain must be in (0, 1], got {gain}")
        if np.any(limits.position_upper - limits.position_lower <= 2 * margin):
            raise ValueError(f"ConfigurationLimit.margin {margin} rad leaves no room between the limits")
        self.margin = margin
        self.gain = gain
        self.q_bounds = np.stack([limits.position_lower + margin, limits.position_upper - margin])
        self.q_bounds.setflags(write=False)
        self._bounds = np.empty_like(self.q_bounds)

    def velocity_bounds(
        self, configuration: Configuration, dt: float, previous_velocity: np.ndarray
    ) -> np.ndarray:
        np.subtract(self.q_bounds, configuration.q, out=self._bounds)
        np.multiply(self._bounds, self.gain / dt, out=self._bounds)
        return self._bounds


class AccelerationLimit:
    """|v − v_prev| ≤ a_max dt (rad/s²), with v_prev the solver's previous output.

    ``acceleration`` is the limit's own buffer (one bound per joint); its owner may refill it in
    place between solves, and every solve reads it then (the controller refills it each cycle with
    the accelerations the modules' torque allows at the reference's state). Soft: when it conflicts
    with the collision rows or a position limit the solver drops it for that step."""

    soft = True

    def __init__(self, limits: JointLimits, scale: float = 1.0) -> None:
        self.acceleration = np.array(limits.acceleration) * _check_scale(scale, "AccelerationLimit.scale")
        self._bounds = np.empty((2, self.acceleration.size))

    def velocity_bounds(
        self, configuration: Configuration, dt: float, previous_velocity: np.ndarray
    ) -> np.ndarray:
        np.multiply(self.acceleration, dt, out=self._bounds[1])
        np.negative(self._bounds[1], out=self._bounds[0])
        self._bounds += previous_velocity
        return self._bounds

"""How a joint senses its effort: a spring between the drive and the link, read through its deflection.

A series-elastic module (HEBI's X-series) senses effort through a soft spring; a link-side torque
sensor (Franka's, a strain gauge on a stiff flexure) is the same thing with a stiff linear spring; a
torque estimated from the motor current is, to the controller, a noisier and less calibrated reading
of the same link-side torque once the drive's firmware has taken its friction model out. One
:class:`SpringSpec` per joint says which, and :mod:`sim.effort_sensor` turns it into readings.
"""

from __future__ import annotations

import math
from dataclasses import dataclass


@dataclass(frozen=True)
class SpringSpec:
    """One module's effort sensing: spring stiffness at rest ``k0`` and at full load ``k1`` (N·m/rad),
    the peak torque it is sized for ``peak`` (N·m), the deflection encoders' ``resolution`` (rad),
    the hysteresis half-width ``hysteresis`` (rad), the calibration's largest gain error
    ``gain_error`` (a fraction) and the default noise ``noise`` (N·m, one standard deviation)."""

    k0: float
    k1: float
    peak: float
    resolution: float
    hysteresis: float
    gain_error: float
    noise: float

    def __post_init__(self) -> None:
        for name in ("k0", "k1", "peak", "resolution"):
            if not (math.isfinite(getattr(self, name)) and getattr(self, name) > 0):
                raise ValueError(f"SpringSpec.{name} must be finite and > 0, got {getattr(self, name)}")
        for name in ("hysteresis", "gain_error", "noise"):
            if not (math.isfinite(getattr(self, name)) and getattr(self, name) >= 0):
                raise ValueError(f"SpringSpec.{name} must be finite and ≥ 0, got {getattr(self, name)}")
        if self.k1 < self.k0:
            raise ValueError(f"SpringSpec.k1 ({self.k1}) must be ≥ k0 ({self.k0}): the spring stiffens")

    @property
    def full_deflection(self) -> float:
        """δ_f = 2 τ_max / (k₀ + k₁): the deflection at the peak torque (rad)."""
        return 2.0 * self.peak / (self.k0 + self.k1)


#: Stiffness (N·m/rad) a torque sensor is modelled with: stiff enough that its deflection is no motion
#: the arm shows (< 0.01 rad at any torque here), the reading's resolution set through ``resolution``.
TORQUE_SENSOR_STIFFNESS = 1e4


def torque_sensor(peak: float, resolution_nm: float, gain_error: float, noise: float) -> SpringSpec:
    """A linear torque sensor (no hysteresis) as a :class:`SpringSpec`: k₀ = k₁ =
    :data:`TORQUE_SENSOR_STIFFNESS`, its deflection read to ``resolution_nm`` / k (N·m of torque per
    count), with the calibration's ``gain_error`` and white ``noise`` (N·m)."""
    k = TORQUE_SENSOR_STIFFNESS
    return SpringSpec(k, k, peak, resolution_nm / k, 0.0, gain_error, noise)

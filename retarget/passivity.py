"""Time-domain passivity observer and controller on the force-feedback port (Hannaford & Ryu 2002).

The port joins the haptic device to everything behind it (the network, the slave, its
environment), in impedance causality: the device's velocity v goes in, the force f the device
exerts on the operator's hand comes out, both in the Touch frame. Power flowing *into* the port
from the device side is −f·v (the operator does work when pushing against the force), so the
observer integrates the energy the port has absorbed:

    E(n) = −ΔT · Σ_{k≤n} f(k) · v(k)

The port is passive iff E(n) ≥ 0 for every n: it has never delivered to the operator more energy
than it absorbed from them. With delay in the loop, a perfectly passive remote wall is not passive
as seen from the master (the returning force lags the motion) and E drifts negative. The
controller then adds a variable damper to the commanded force f_c:

    E' = E(n−1) − ΔT · f_c · v
    α  = min(α_max, −E' / (ΔT · max(|v|², v_floor²)))   if E' < 0, else 0
    f  = f_c − α · v                                    (then |f| ≤ f_max, direction kept)
    E(n) = E(n−1) − ΔT · f · v                          (= E' + α|v|²ΔT when not saturated)

so the damper's dissipation is added back into the observer through the force actually applied.
The floor on |v|² keeps α finite near rest, and α_max is the Touch's largest stable damping
(≈ 4 N·s/m, CHAI3D). With either active the damper may fall short: against a 400 N/m wall behind a
50 ms round trip (an effective negative damping of K·T ≈ 20 N·s/m) the capped damper alone lets E
sink to ≈ −0.4 J. So a last step bounds the power the port may deliver this cycle by what it holds:

    if f·v > E⁺/ΔT:   f ← f − ((f·v − E⁺/ΔT) / |v|²) · v,     E⁺ = max(E(n−1), 0)

which only shrinks the component of f along v, and not past zero, so |f| never grows; it makes
E(n) = E⁺ ≥ 0 whenever E(n−1) ≥ 0 (and stops a deficit left from a disabled spell from growing).
Disabled, the observer still runs (its energy is a stability metric) but f = f_c (clamped to f_max).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from robots.touch import MAX_FORCE

#: Largest damping the Touch renders stably (N·s/m), CHAI3D's "Touch" specification.
MAX_DAMPING = 4.0
#: Velocity floor (m/s) in α's denominator.
VELOCITY_FLOOR = 1e-3


@dataclass
class PassivityCounters:
    """Cycles the damper acted, cycles it hit α_max, refused inputs."""

    activations: int = 0
    damping_capped: int = 0
    force_bounded: int = 0  # the capped damper fell short and the power along v was bounded
    non_finite: int = 0


class PassivityController:
    """Passivity observer plus (switchable) passivity controller for one force port (see module doc).

    ``dt`` is ΔT (s); ``max_damping`` α_max (N·s/m); ``velocity_floor`` v_floor (m/s); ``max_force``
    the norm the output is clamped to (N; the Touch's peak by default, so the applied force is the
    one observed).
    """

    def __init__(
        self,
        dt: float,
        enabled: bool = True,
        max_damping: float = MAX_DAMPING,
        velocity_floor: float = VELOCITY_FLOOR,
        max_force: float = MAX_FORCE,
    ) -> None:
        for name, value in (
            ("dt", dt),
            ("max_damping", max_damping),
            ("velocity_floor", velocity_floor),
            ("max_force", max_force),
        ):
            if not (math.isfinite(value) and value > 0.0):
                raise ValueError(f"PassivityController.{name} must be finite and > 0, got {value}")
        self.dt = float(dt)
        self.enabled = enabled
        self.max_damping = float(max_damping)
        self.velocity_floor = float(velocity_floor)
        self.max_force = float(max_force)
        self.counters = PassivityCounters()
        self.energy = 0.0  # E(n), J
        self.damping = 0.0  # α(n), N·s/m
        self.force = np.zeros(3)

    def reset(self) -> None:
        """Energy back to zero (e.g. on a new engagement), no damping, zero force."""
        self.energy = 0.0
        self.damping = 0.0
        self.force[:] = 0.0

    def update(self, force_command: np.ndarray, velocity: np.ndarray) -> np.ndarray:
        """Refill and return :attr:`force` (N) from the commanded force f_c and the device velocity v
        (m/s), both in the device frame. Non-finite input gives zero force and leaves E unchanged."""
        force = self.force
        fx, fy, fz = force_command.tolist()
        vx, vy, vz = velocity.tolist()
        if not all(map(math.isfinite, (fx, fy, fz, vx, vy, vz))):
            self.counters.non_finite += 1
            self.damping = 0.0
            force[:] = 0.0
            return force
        dt = self.dt
        v_sq = vx * vx + vy * vy + vz * vz
        alpha = 0.0
        if self.enabled:
            predicted = self.energy - dt * (fx * vx + fy * vy + fz * vz)
            if predicted < 0.0:
                alpha = -predicted / (dt * max(v_sq, self.velocity_floor**2))
                if alpha > self.max_damping:
                    alpha = self.max_damping
                    self.counters.damping_capped += 1
                fx, fy, fz = fx - alpha * vx, fy - alpha * vy, fz - alpha * vz
                self.counters.activations += 1
        norm = math.sqrt(fx * fx + fy * fy + fz * fz)
        if norm > self.max_force:
            shrink = self.max_force / norm
            fx, fy, fz = fx * shrink, fy * shrink, fz * shrink
        if self.enabled:
            excess = (fx * vx + fy * vy + fz * vz) - max(self.energy, 0.0) / dt
            if excess > 0.0:
                along = excess / v_sq
                fx, fy, fz = fx - along * vx, fy - along * vy, fz - along * vz
                self.counters.force_bounded += 1
        self.damping = alpha
        self.energy -= dt * (fx * vx + fy * vy + fz * vz)
        force[0], force[1], force[2] = fx, fy, fz
        return force

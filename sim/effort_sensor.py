"""What a series-elastic module reports as its effort: the spring's torque, read through its deflection.

An X-series module senses effort through a spring between its gearbox and its output: an encoder on
each side of the spring gives the deflection δ, and the firmware reports τ̂ = φ(δ) through a spring
law calibrated for that spring (HEBI: springs show hysteresis, newer ones are nonlinear and each is
calibrated; about 30–70 N·m/rad near zero load, 300–1000 at full load). There is no current loop
behind it and no wrist force sensor in front of it, so this reading is all the kit knows of the
forces on it.

The twin's joints are rigid, so the twin knows the torque the spring passes on to the link — what
is left of the actuator torque after the rotor's inertia I_a and the gearbox's friction B, both on
the motor side of the spring:

    τ_s = τ_actuator − I_a q̈ − B q̇

and turns it into the reading the module would give, joint by joint:

    δ    = φ⁻¹(τ_s)               a stiffening spring, φ(δ) = k₀ δ + a δ |δ|,  a = (k₁ − k₀) / (2 δ_f)
    δ_h  = play(δ, h)             hysteresis: a backlash of half-width h on the deflection
    δ_q  = Δ · round(δ_h / Δ)     the encoders' resolution Δ on the deflection
    τ̂    = (1 + ε) φ(δ_q) + n     the calibrated law with the calibration's gain error ε, and white noise
                                  n ~ N(0, σ²)

with δ_f = 2 τ_max / (k₀ + k₁), so that the spring carries the module's peak torque τ_max at δ_f with
a stiffness k₁ there. Quantisation is therefore coarsest at full load (k₁ Δ) and finest at rest
(k₀ Δ). The numbers a module uses are its :class:`robots.arms.springs.SpringSpec`; why they are what
they are is in ``docs/feel.md``.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from robots.arms.springs import SpringSpec


class SeriesElasticSensor:
    """The module docstring's reading for every joint of an arm, on preallocated buffers.

    ``springs`` gives each joint's :class:`SpringSpec`; ``noise`` overrides their noise (N·m, one value
    for all joints or one per joint; None keeps each spring's own); ``seed`` draws the calibration gain
    errors (uniform within ± ``gain_error``) and the noise.
    """

    def __init__(
        self, springs: Sequence[SpringSpec], noise: float | Sequence[float] | None = None, seed: int = 0
    ) -> None:
        n = len(springs)
        self.n = n
        self.k0 = np.array([s.k0 for s in springs])
        self._a = np.array([(s.k1 - s.k0) / (2.0 * s.full_deflection) for s in springs])
        self.resolution = np.array([s.resolution for s in springs])
        self.hysteresis = np.array([s.hysteresis for s in springs])
        if noise is None:
            sigma = np.array([s.noise for s in springs])
        else:
            sigma = np.broadcast_to(np.asarray(noise, dtype=float), (n,)).copy()
            if not np.all(np.isfinite(sigma)) or np.any(sigma < 0):
                raise ValueError(f"effort noise must be finite and ≥ 0 N·m, got {noise!r}")
        self.noise = sigma
        self._rng = np.random.default_rng(seed)
        bound = np.array([s.gain_error for s in springs])
        self.gain = 1.0 + bound * self._rng.uniform(-1.0, 1.0, n)
        self._held = np.zeros(n)  # the play operator's output deflection
        self._draw = np.zeros(n)
        self.reading = np.zeros(n)

    def reset(self, torque: np.ndarray) -> None:
        """Start the play operator at rest under ``torque`` (N·m): no hysteresis offset yet."""
        self._held[:] = self.deflection(torque)

    def deflection(self, torque: np.ndarray) -> np.ndarray:
        """δ = φ⁻¹(τ): the root of a δ² + k₀ δ = |τ| with the sign of τ (a fresh array)."""
        magnitude = np.abs(torque)
        a, k0 = self._a, self.k0
        with np.errstate(invalid="ignore", divide="ignore"):
            quadratic = 2.0 * magnitude / (k0 + np.sqrt(k0 * k0 + 4.0 * a * magnitude))
        return np.copysign(quadratic, torque)

    def spring_torque(self, deflection: np.ndarray) -> np.ndarray:
        """φ(δ) = k₀ δ + a δ |δ| (a fresh array)."""
        return deflection * (self.k0 + self._a * np.abs(deflection))

    def read(self, link_torque: np.ndarray) -> np.ndarray:
        """Refill and return :attr:`reading` (N·m): what the modules report for the spring torques
        ``link_torque`` (module docstring)."""
        deflection = self.deflection(link_torque)
        held, h = self._held, self.hysteresis
        np.clip(held, deflection - h, deflection + h, out=held)
        quantised = self.resolution * np.round(held / self.resolution)
        reading = self.reading
        reading[:] = self.gain * self.spring_torque(quantised)
        if self.noise.any():
            self._rng.standard_normal(out=self._draw)
            reading += self.noise * self._draw
        return reading

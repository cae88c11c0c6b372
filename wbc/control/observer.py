"""The external joint torque from what the arm measures: a generalised-momentum observer (De Luca et al.).

With the link-side dynamics M(q) q̈ + C(q, q̇) q̇ + g(q) = τ + τ_ext (τ the joint efforts the modules
measure, after their rotors and gearboxes), the generalised momentum p = M(q) q̇ obeys

    ṗ = τ + C(q, q̇)ᵀ q̇ − g(q) + τ_ext        (Ṁ = C + Cᵀ)

which needs no joint acceleration. The observer integrates the known part and compares:

    r(t) = K ( p(t) − p(0) − ∫₀ᵗ (τ + Cᵀ q̇ − g + r) ds )

so ṙ = K (τ_ext − r): r is τ_ext through a first-order low-pass of bandwidth K (rad/s) per joint, with
no differentiation of a measured signal. A step of τ_ext shows in r after 1/K; an impact (a jump of
p) shows at once as K times the momentum it takes. Discretely, at period Δt, with r from the cycle
before inside the sum (the form above with a one-cycle-old r, stable for K Δt < 2).

The model must be the one the efforts act on: the links' own inertia, plus a payload declared to be on
the tool (:meth:`robots.model.RobotModel.carrying`), without the rotors' reflected inertia or the
gearboxes' friction (the series-elastic modules measure their torque after both). Any other mismatch
— an undeclared payload, an effort sensor's bias — shows up in r, which is why the payload estimator
(:mod:`wbc.control.payload`) and the contact detector read it.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np
import pinocchio as pin

#: Observer bandwidth K (rad/s): 100 rad/s (16 Hz, a 10 ms time constant) passes a press's rise and keeps
#: the efforts' noise down to a fifth of its white level (docs/feel.md, "Contact without a model").
OBSERVER_GAIN = 100.0


class MomentumObserver:
    """r ≈ τ_ext (module docstring) for ``model`` at period ``dt`` with bandwidth ``gain`` (rad/s, one value
    or one per joint), on preallocated buffers."""

    def __init__(self, model: pin.Model, dt: float, gain: float | Sequence[float] = OBSERVER_GAIN) -> None:
        if not (math.isfinite(dt) and dt > 0):
            raise ValueError(f"MomentumObserver.dt must be > 0 s, got {dt}")
        n = model.nv
        self.model = model
        self.data = model.createData()
        self.dt = float(dt)
        self.gain = self.check_gain(gain, n, dt)
        self.n = n
        self.residual = np.zeros(n)
        self._integral = np.zeros(n)
        self._momentum = np.zeros(n)
        self._drift = np.zeros(n)
        self._started = False

    @staticmethod
    def check_gain(gain: float | Sequence[float], n: int, dt: float) -> np.ndarray:
        """``gain`` (one value or one per joint) as ``n`` values; ValueError unless each is in (0, 2/dt)
        rad/s, where the discrete observer is stable."""
        values = np.broadcast_to(np.asarray(gain, dtype=float), (n,)).copy()
        if not np.all(np.isfinite(values)) or np.any(values <= 0) or np.any(values * dt >= 2):
            raise ValueError(f"MomentumObserver.gain must be in (0, 2/dt) rad/s per joint, got {gain!r}")
        return values

    def reset(self, q: np.ndarray, dq: np.ndarray) -> None:
        """Start at (q, q̇) with r = 0: the momentum there is p(0)."""
        self._integral[:] = self._momentum_at(q, dq)
        self.residual.fill(0.0)
        self._started = True

    def update(self, q: np.ndarray, dq: np.ndarray, tau: np.ndarray) -> np.ndarray:
        """Refill and return :attr:`residual` (N·m) from the measured q, q̇ and efforts τ of this cycle.
        A non-finite input leaves r as it was (the cycle is skipped, not integrated)."""
        if not (np.isfinite(q).all() and np.isfinite(dq).all() and np.isfinite(tau).all()):
            return self.residual
        if not self._started:
            self.reset(q, dq)
            return self.residual
        model, data = self.model, self.data
        pin.computeCoriolisMatrix(model, data, q, dq)
        pin.computeGeneralizedGravity(model, data, q)
        drift = self._drift  # τ + Cᵀ q̇ − g + r
        np.matmul(data.C.T, dq, out=drift)
        drift += tau
        drift -= data.g
        drift += self.residual
        self._integral += self.dt * drift
        np.subtract(self._momentum_at(q, dq), self._integral, out=self.residual)
        self.residual *= self.gain
        return self.residual

    def _momentum_at(self, q: np.ndarray, dq: np.ndarray) -> np.ndarray:
        """p = M(q) q̇ (a buffer refilled on every call)."""
        np.matmul(pin.crba(self.model, self.data, q), dq, out=self._momentum)  # M whole (Pinocchio 3)
        return self._momentum

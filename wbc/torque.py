"""The torque layer: joint PID plus model feed-forward, the study's control law (34) for all six joints.

Per control cycle, with e = q_ref − q and ė = q̇_ref − q̇:

    τ = K_P e + K_I ∫e dt + K_D ė + g(q) + M(q) q̈_ref + C(q, q̇) q̇ + B q̇_ref

then saturated joint by joint at the module torque limits. The model terms come from one
Pinocchio ``rnea`` call, ``rnea(q, v, a) = M(q) a + C(q, v) v + g(q)``: with v = q̇ and a = q̈_ref
it gives gravity, acceleration and Coriolis compensation at once, O(n), cheaper than ``crba`` (O(n²))
plus a matrix product plus ``nonLinearEffects``. A switched-off term is dropped by passing v = 0
(no Coriolis), a = 0 (no acceleration) or by using a copy of the model with zero gravity.

The plant terms the rigid-body model does not hold are configurable: ``armature`` (reflected rotor
inertia, added to M's diagonal through Pinocchio's ``model.armature``) and ``viscous_friction`` B
(gearbox damping, compensated feed-forward with the *reference* velocity, so that the physical damping
on the measured velocity stays in the loop as a stabilising term). In MuJoCo both are part of the
simulated joint, so the defaults are the A-2085-06 twin's values; on the real HEBI arm the module's own
effort loop closes around its series-elastic torque sensor and hides both, so set them to zero there.

Anti-windup, three mechanisms. (1) Conditional integration: a joint's error is integrated only if its
output is not saturated, or if the error would drive the output back inside the limits — the
integrator never grows in the direction that pushes further into saturation (e·(τ_unsat − τ_sat) ≤ 0).
(2) An integration zone: only joints with |e| ≤ ``integral_zone`` integrate (or whose error unwinds
the integral), so a tool held back by a contact (a large, persistent e) never winds the integral up.
(3) A clamp |K_I ∫e| ≤ ``integral_limit``: a bounded share of the torque authority, so that after a
long blocked motion (a wall in the way) the integral term cannot command more than that share.

Bad input: a non-finite measured state (q or q̇) cannot be controlled against; the output is then
gravity compensation at the last good q (the arm is held where it was measured last, no feedback
on a state that is unknown), counted in ``counters.bad_state``. A non-finite reference with a good
state holds the last good reference position at rest (PD + gravity), counted in
``counters.bad_reference``. The integrator is frozen on bad cycles. The next good cycle is normal.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, fields

import numpy as np
import pinocchio as pin

from robots import a2085
from robots.model import RobotModel

# Defaults tuned for the A-2085-06 twin in MuJoCo at 1 kHz (tests/test_torque.py; README): stiffness near
# HEBI's position gains (A-2085-06.xml: 50 75 30 10 5 5 N·m/rad), giving ω_n ≈ 14–30 rad/s at the median
# joint inertia (armature included); damping K_D + B near critical (ζ ≈ 0.9–1.1) there; integral time
# K_P/K_I = 0.5 s, well below ω_n, so the integral only removes steady model errors (a payload).
DEFAULT_KP = (80.0, 120.0, 50.0, 10.0, 5.0, 5.0)  # N·m/rad
DEFAULT_KI = (160.0, 240.0, 100.0, 20.0, 10.0, 10.0)  # N·m/(rad·s)
DEFAULT_KD = (8.0, 14.0, 5.5, 0.6, 0.3, 0.25)  # N·m·s/rad
#: Largest |K_I ∫e| per joint: a fifth of the module's peak torque.
DEFAULT_INTEGRAL_SHARE = 0.2
#: A joint integrates only while |e| is below this (rad): the integral removes small steady model
#: errors in free motion, but a tool held back by a contact (errors of degrees) does not wind it up —
#: a wound-up integral would keep pushing after the contact ends and make the master/slave loop, which
#: feels it, oscillate.
DEFAULT_INTEGRAL_ZONE = 0.02


def _array(values: tuple[float, ...]) -> np.ndarray:
    return np.array(values, dtype=float)


@dataclass
class TorqueConfig:
    """Gains (per joint) and switches of the torque layer; see the module docstring for the law.

    ``integral_limit`` is the bound on |K_I ∫e| (N·m); None means ``DEFAULT_INTEGRAL_SHARE`` of the
    torque limit. ``armature`` and ``viscous_friction`` are the plant's reflected rotor inertia
    (kg·m²) and gearbox damping (N·m·s/rad); the defaults are the MuJoCo twin's.
    ``derivative_on_reference``: the damping acts on ė = q̇_ref − q̇ (best tracking); off, on −q̇ only
    (the study's law (34)), which keeps reference motion from turning into contact force — the
    better choice over a delayed link, where that force comes back late.
    """

    kp: np.ndarray = field(default_factory=lambda: _array(DEFAULT_KP))
    ki: np.ndarray = field(default_factory=lambda: _array(DEFAULT_KI))
    kd: np.ndarray = field(default_factory=lambda: _array(DEFAULT_KD))
    integral_limit: np.ndarray | None = None
    integral_zone: float | None = DEFAULT_INTEGRAL_ZONE
    armature: np.ndarray = field(default_factory=lambda: np.array([a.armature for a in a2085.ACTUATORS]))
    viscous_friction: np.ndarray = field(
        default_factory=lambda: np.array([a.damping for a in a2085.ACTUATORS])
    )
    gravity: bool = True
    acceleration: bool = True
    coriolis: bool = True
    friction: bool = True
    integral: bool = True
    derivative_on_reference: bool = True

    def __post_init__(self) -> None:
        for f in fields(self):
            value = getattr(self, f.name)
            if isinstance(value, bool) or value is None:
                continue
            array = np.array(value, dtype=float).reshape(-1)
            if not np.all(np.isfinite(array)) or np.any(array < 0):
                raise ValueError(f"TorqueConfig.{f.name} must be finite and ≥ 0, got {value!r}")
            setattr(self, f.name, array)

    def check(self, n: int) -> None:
        """ValueError naming the first per-joint field whose length is not ``n``."""
        for name in ("kp", "ki", "kd", "integral_limit", "armature", "viscous_friction"):
            value = getattr(self, name)
            if value is not None and value.shape != (n,):
                raise ValueError(f"TorqueConfig.{name} has shape {value.shape}, the arm has {n} joints")


@dataclass
class TorqueCounters:
    """Cycles with a non-finite state or reference, and cycles with at least one saturated joint."""

    bad_state: int = 0
    bad_reference: int = 0
    saturated: int = 0


def _finite(x: np.ndarray) -> bool:
    """True if every entry is finite: a NaN or ±inf makes x·x non-finite (so does an absurd |x| > 1e154,
    rightly refused too); one dot product, no temporary array."""
    return math.isfinite(x.dot(x))


class TorqueController:
    """τ = PID(e) + g + M q̈_ref + C q̇ + B q̇_ref, saturated, with anti-windup (module docstring).

    Build once per arm; :meth:`compute` runs every cycle on preallocated buffers and returns the same
    (read-only) array each time, refilled in place.
    """

    def __init__(self, robot: RobotModel, config: TorqueConfig | None = None, dt: float = 0.001) -> None:
        if not (math.isfinite(dt) and dt > 0):
            raise ValueError(f"dt must be a positive number of seconds, got {dt}")
        self.config = config if config is not None else TorqueConfig()
        n = robot.nq
        self.config.check(n)
        self.dt = float(dt)
        self.n = n
        self._shape = (n,)
        self.limit = np.array(robot.limits.effort, dtype=float)
        self._model = pin.Model(robot.model)
        self._model.armature[:] = self.config.armature
        self._data = self._model.createData()
        self._model_no_gravity = pin.Model(self._model)
        self._model_no_gravity.gravity.linear[:] = 0.0
        self._data_no_gravity = self._model_no_gravity.createData()
        self._zeros = np.zeros(n)
        self._tmp = np.zeros(n)
        self._integral = [0.0] * n  # ∫e dt, rad·s
        self._tau = np.zeros(n)
        self._tau_view = self._tau.view()
        self._tau_view.setflags(write=False)
        self._model_tau = np.zeros(n)
        self._last_q = np.zeros(n)
        self._last_q_ref = np.zeros(n)
        self._has_good_state = False
        self._has_good_reference = False
        limit = self.config.integral_limit
        limit = DEFAULT_INTEGRAL_SHARE * self.limit if limit is None else limit
        with np.errstate(divide="ignore", invalid="ignore"):
            self._integral_bound = np.where(self.config.ki > 0, limit / self.config.ki, 0.0)  # on ∫e
        # The per-cycle law runs on float lists (six joints: cheaper than a numpy call per term).
        self._limit_values = self.limit.tolist()
        self._integral_bound_values = self._integral_bound.tolist()
        #: Joints whose output was clipped at the torque limit in the latest cycle.
        self.saturated = np.zeros(n, dtype=bool)
        self.counters = TorqueCounters()

    def _saturate(self, x: list[float]) -> None:
        """τ = clip(x, −τ_max, τ_max), into the output buffer."""
        self._tau[:] = [
            limit if v > limit else (-limit if v < -limit else v)
            for v, limit in zip(x, self._limit_values, strict=True)
        ]

    # ------------------------------------------------------------------ model terms
    def _rnea(self, q: np.ndarray, v: np.ndarray, a: np.ndarray, gravity: bool) -> np.ndarray:
        if gravity:
            return pin.rnea(self._model, self._data, q, v, a)
        return pin.rnea(self._model_no_gravity, self._data_no_gravity, q, v, a)

    def inverse_dynamics(self, q: np.ndarray, dq: np.ndarray, ddq: np.ndarray) -> np.ndarray:
        """τ_model = M(q) q̈ + C(q, q̇) q̇ + g(q) + B q̇ (armature in M): the torque the modelled arm needs
        for the motion (q, q̇, q̈), whatever the switches say. The contact estimator subtracts it."""
        np.copyto(self._model_tau, self._rnea(q, dq, ddq, gravity=True))
        np.multiply(self.config.viscous_friction, dq, out=self._tmp)
        self._model_tau += self._tmp
        return self._model_tau

    def gravity(self, q: np.ndarray) -> np.ndarray:
        """g(q), the torque that holds the arm still at q (a fresh array; not for the 1 kHz loop)."""
        return pin.computeGeneralizedGravity(self._model, self._data, np.asarray(q, dtype=float)).copy()

    def _model_terms(self, q: np.ndarray, v: np.ndarray, ddq_ref: np.ndarray) -> list[float]:
        """rnea(q, v, q̈_ref) with the model terms as switched (v: the velocity Coriolis uses)."""
        c = self.config
        if not (c.gravity or c.coriolis or c.acceleration):
            return [0.0] * self.n
        v = v if c.coriolis else self._zeros
        a = ddq_ref if c.acceleration else self._zeros
        return self._rnea(q, v, a, c.gravity).tolist()

    def _friction(self) -> list[float]:
        """B, or zeros with the friction term switched off."""
        return self.config.viscous_friction.tolist() if self.config.friction else [0.0] * self.n

    def feedforward_effort(self, q: np.ndarray, dq_ref: np.ndarray, ddq_ref: np.ndarray) -> np.ndarray:
        """The effort to send beside HEBI's position/velocity set-points (the module closes the PID):

            τ_ff = g(q) + M(q) q̈_ref + C(q, q̇_ref) q̇_ref + B q̇_ref      (terms as switched)

        Coriolis uses the reference velocity here, as HEBI's DynamicsCompensationEffort does, so the
        effort depends on the measured q only. Bad input as in :meth:`compute`: a non-finite q gives
        gravity at the last good q, a non-finite reference gravity at q (HEBI holds its own set-point).
        Returns a buffer refilled on every call."""
        self._check("q", q)
        self._check("dq_ref", dq_ref)
        self._check("ddq_ref", ddq_ref)
        if not _finite(q):
            self.counters.bad_state += 1
            return self._safe_hold()
        np.copyto(self._last_q, q)
        self._has_good_state = True
        if not (_finite(dq_ref) and _finite(ddq_ref)):
            self.counters.bad_reference += 1
            dq_ref = ddq_ref = self._zeros
        model_terms = self._model_terms(q, dq_ref, ddq_ref)
        self._saturate(
            [t + b * d for t, b, d in zip(model_terms, self._friction(), dq_ref.tolist(), strict=True)]
        )
        return self._tau_view

    # ------------------------------------------------------------------ the control law
    def reset(self) -> None:
        """Clear the integrator and the last-good memory (e.g. on engage)."""
        self._integral = [0.0] * self.n
        self._has_good_state = False
        self._has_good_reference = False
        self.saturated.fill(False)

    @property
    def integral_torque(self) -> np.ndarray:
        """K_I ∫e dt, the integral term's current torque (a fresh array)."""
        return self.config.ki * np.array(self._integral)

    def _check(self, name: str, x: np.ndarray) -> None:
        if getattr(x, "shape", None) != self._shape:
            raise ValueError(f"{name} must be an array of shape ({self.n},), got {getattr(x, 'shape', x)!r}")

    def _safe_hold(self) -> np.ndarray:
        """Gravity compensation at the last good q (zero torque before any good state)."""
        if self._has_good_state:
            self._saturate(pin.computeGeneralizedGravity(self._model, self._data, self._last_q).tolist())
        else:
            self._tau.fill(0.0)
        self.saturated.fill(False)
        return self._tau_view

    def compute(
        self, q: np.ndarray, dq: np.ndarray, q_ref: np.ndarray, dq_ref: np.ndarray, ddq_ref: np.ndarray
    ) -> np.ndarray:
        """One cycle of the law in the module docstring: the saturated joint torque (N·m)."""
        for name, x in (("q", q), ("dq", dq), ("q_ref", q_ref), ("dq_ref", dq_ref), ("ddq_ref", ddq_ref)):
            if getattr(x, "shape", None) != self._shape:
                self._check(name, x)
        if not (_finite(q) and _finite(dq)):
            self.counters.bad_state += 1
            return self._safe_hold()
        np.copyto(self._last_q, q)
        self._has_good_state = True
        if not (_finite(q_ref) and _finite(dq_ref) and _finite(ddq_ref)):
            self.counters.bad_reference += 1
            if not self._has_good_reference:
                np.copyto(self._last_q_ref, q)
            q_ref, dq_ref, ddq_ref = self._last_q_ref, self._zeros, self._zeros
            integrate = False
        else:
            np.copyto(self._last_q_ref, q_ref)
            self._has_good_reference = True
            integrate = self.config.integral

        c = self.config
        n, dt = self.n, self.dt
        model_terms, friction = self._model_terms(q, dq, ddq_ref), self._friction()
        kp, kd, limits, bounds = c.kp.tolist(), c.kd.tolist(), self._limit_values, self._integral_bound_values
        ki = c.ki.tolist() if c.integral else [0.0] * n
        dq_ref = dq_ref.tolist()
        dq_ref_d = dq_ref if c.derivative_on_reference else [0.0] * n  # ė = q̇_ref − q̇, or −q̇
        zone = math.inf if c.integral_zone is None else c.integral_zone
        integral = self._integral
        tau = [0.0] * n
        saturated = [False] * n
        for i, (qi, dqi, qri, x) in enumerate(
            zip(q.tolist(), dq.tolist(), q_ref.tolist(), integral, strict=True)
        ):
            e = qri - qi
            feedforward = model_terms[i] + friction[i] * dq_ref[i]
            u = kp[i] * e + kd[i] * (dq_ref_d[i] - dqi) + feedforward + ki[i] * x
            limit = limits[i]
            tau[i] = t = limit if u > limit else (-limit if u < -limit else u)
            # Anti-windup (module docstring): integrate unless e pushes a saturated output further out,
            # and only inside the zone or when unwinding; then clamp |∫e|.
            if integrate:
                if (u - t) * e <= 0.0 and (abs(e) <= zone or e * x < 0.0):
                    x += e * dt
                bound = bounds[i]
                integral[i] = bound if x > bound else (-bound if x < -bound else x)
            saturated[i] = t != u
        self._tau[:] = tau
        self.saturated[:] = saturated
        if True in saturated:
            self.counters.saturated += 1
        return self._tau_view

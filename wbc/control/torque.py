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
from dataclasses import dataclass, fields

import numpy as np
import pinocchio as pin

from robots import a2085
from robots.errors import ConfigurationError
from robots.interfaces import ArmCommand
from robots.model import RobotModel
from robots.payload import Payload
from wbc.control import _torque_kernel

# Defaults for the A-2085-06 twin in MuJoCo at 1 kHz (tests/test_torque.py checks them): stiffness near
# HEBI's position gains (A-2085-06.xml: 50 75 30 10 5 5 N·m/rad), giving ω_n ≈ 14–30 rad/s at the median
# joint inertia (armature included); damping K_D + B near critical (ζ ≈ 0.9–1.1) there; integral time
# K_P/K_I = 0.5 s, well below ω_n, so the integral only removes steady model errors (a payload).
DEFAULT_KP = (80.0, 120.0, 50.0, 10.0, 5.0, 5.0)  # N·m/rad
DEFAULT_KI = (160.0, 240.0, 100.0, 20.0, 10.0, 10.0)  # N·m/(rad·s)
DEFAULT_KD = (8.0, 14.0, 5.5, 0.6, 0.3, 0.25)  # N·m·s/rad
#: Largest |K_I ∫e| per joint: a fifth of the module's peak torque.
DEFAULT_INTEGRAL_SHARE = 0.2
#: Share of each module's peak torque that the reference's own motion (M q̈_ref + C q̇ q̇ + g + B q̇) may
#: ask; the rest is left to the feedback terms and to what the model does not know.
DEFAULT_TORQUE_SHARE = 0.8
#: Every joint may always accelerate (to brake, above all) with this share of its peak torque over its
#: inertia, even where gravity and Coriolis leave less.
DEFAULT_ACCELERATION_FLOOR = 0.1
#: A joint integrates only while |e| is below this (rad): the integral removes small steady model
#: errors in free motion, but a tool held back by a contact (errors of degrees) does not wind it up —
#: a wound-up integral would keep pushing after the contact ends and make the master/slave loop, which
#: feels it, oscillate.
DEFAULT_INTEGRAL_ZONE = 0.02


Vector = tuple[float, ...]


@dataclass(frozen=True)
class TorqueSettings:
    """Gains (per joint) and switches of the torque layer (``controller.torque`` of the settings tree);
    see the module docstring for the law. Per-joint values are stored as tuples (arrays are accepted).

    ``integral_limit`` is the bound on |K_I ∫e| (N·m); None means ``DEFAULT_INTEGRAL_SHARE`` of the
    torque limit. ``integral_zone`` (rad; None: everywhere) is where a joint integrates.
    ``armature`` and ``viscous_friction`` are the plant's reflected rotor inertia (kg·m²) and gearbox
    damping (N·m·s/rad); the defaults are the MuJoCo twin's. ``derivative_on_reference``: the damping
    acts on ė = q̇_ref − q̇ (best tracking); off, on −q̇ only (the study's law (34)), which keeps
    reference motion from turning into contact force — the better choice over a delayed link, where
    that force comes back late. ``torque_share`` and ``acceleration_floor`` shape the torque-feasible
    acceleration bounds (:meth:`TorqueController.acceleration_bounds`).
    """

    kp: Vector = DEFAULT_KP
    ki: Vector = DEFAULT_KI
    kd: Vector = DEFAULT_KD
    integral_limit: Vector | None = None
    integral_zone: float | None = DEFAULT_INTEGRAL_ZONE
    armature: Vector = tuple(a.armature for a in a2085.ACTUATORS)
    viscous_friction: Vector = tuple(a.damping for a in a2085.ACTUATORS)
    gravity: bool = True
    acceleration: bool = True
    coriolis: bool = True
    friction: bool = True
    integral: bool = True
    derivative_on_reference: bool = True
    torque_share: float = DEFAULT_TORQUE_SHARE
    acceleration_floor: float = DEFAULT_ACCELERATION_FLOOR

    def __post_init__(self) -> None:
        for f in fields(self):
            value = getattr(self, f.name)
            if isinstance(value, bool) or value is None:
                continue
            array = np.array(value, dtype=float).reshape(-1)
            if not np.all(np.isfinite(array)) or np.any(array < 0):
                raise ConfigurationError(f"controller.torque.{f.name} must be finite and ≥ 0, got {value!r}")
            if isinstance(value, tuple | list | np.ndarray):
                object.__setattr__(self, f.name, tuple(float(v) for v in array))
        if not 0 < self.torque_share <= 1:
            raise ConfigurationError(
                f"controller.torque.torque_share must be in (0, 1], got {self.torque_share}"
            )

    def check(self, n: int) -> None:
        """ValueError naming the first per-joint field whose length is not ``n``."""
        for name in ("kp", "ki", "kd", "integral_limit", "armature", "viscous_friction"):
            value = getattr(self, name)
            if value is not None and len(value) != n:
                raise ConfigurationError(
                    f"controller.torque.{name} has {len(value)} values, the arm has {n} joints"
                )


@dataclass
class TorqueCounters:
    """Cycles with a non-finite state or reference, and cycles with at least one saturated joint."""

    bad_state: int = 0
    bad_reference: int = 0
    saturated: int = 0


class TorqueController:
    """τ = PID(e) + g + M q̈_ref + C q̇ + B q̇_ref, saturated, with anti-windup (module docstring).

    Build once per arm; the configuration is read then (gains and switches are fixed for the
    controller's life). :meth:`compute` runs every cycle in one call of the compiled law
    (``wbc.control._torque_kernel``, wbc/control/_torque_kernel.cpp) and returns the same (read-only)
    array each time, refilled in place.
    """

    def __init__(self, robot: RobotModel, config: TorqueSettings | None = None, dt: float = 0.001) -> None:
        if not (math.isfinite(dt) and dt > 0):
            raise ValueError(f"dt must be a positive number of seconds, got {dt}")
        self.config = config if config is not None else TorqueSettings()
        c = self.config
        n = robot.nq
        c.check(n)
        self.dt = float(dt)
        self.n = n
        self.limit = np.array(robot.limits.effort, dtype=float)
        model = pin.Model(robot.model)
        model.armature[:] = c.armature
        ki = np.array(c.ki)
        limit = (
            DEFAULT_INTEGRAL_SHARE * self.limit if c.integral_limit is None else np.array(c.integral_limit)
        )
        with np.errstate(divide="ignore", invalid="ignore"):
            integral_bound = np.where(ki > 0, limit / ki, 0.0)  # the clamp on ∫e
        self._model = model
        self._ki = ki
        self._share, self._floor = c.torque_share, c.acceleration_floor
        self._kernel = _torque_kernel.TorqueKernel(
            model.saveToString(),
            self.dt,
            np.array(c.kp),
            ki,
            np.array(c.kd),
            self.limit,
            integral_bound,
            np.array(c.viscous_friction),
            gravity=c.gravity,
            acceleration=c.acceleration,
            coriolis=c.coriolis,
            friction=c.friction,
            integral=c.integral,
            derivative_on_reference=c.derivative_on_reference,
            integral_zone=math.inf if c.integral_zone is None else c.integral_zone,
        )
        self._tau = np.zeros(n)
        self._tau_view = self._tau.view()
        self._tau_view.setflags(write=False)
        self._model_tau = np.zeros(n)
        #: Joints whose output was clipped at the torque limit in the latest cycle.
        self.saturated = np.zeros(n, dtype=bool)
        self._kernel.bind_outputs(self._tau, self.saturated)
        self.counters = TorqueCounters()

    @property
    def kernel(self) -> _torque_kernel.TorqueKernel:
        """The compiled law this controller drives, for the compiled cycle (:mod:`wbc.control.cycle`), which
        calls it in its place: cycles it computes are not in :attr:`counters`."""
        return self._kernel

    def _count(self, flags: int) -> None:
        """Add a cycle's kernel flags to the counters."""
        counters = self.counters
        counters.bad_state += bool(flags & _torque_kernel.BAD_STATE)
        counters.bad_reference += bool(flags & _torque_kernel.BAD_REFERENCE)
        counters.saturated += bool(flags & _torque_kernel.SATURATED)

    # ------------------------------------------------------------------ model terms
    def inverse_dynamics(self, q: np.ndarray, dq: np.ndarray, ddq: np.ndarray) -> np.ndarray:
        """τ_model = M(q) q̈ + C(q, q̇) q̇ + g(q) + B q̇ (armature in M): the torque the modelled arm needs
        for the motion (q, q̇, q̈), whatever the switches say. The contact estimator subtracts it.
        Returns a buffer refilled on every call."""
        self._kernel.inverse_dynamics(q, dq, ddq, self._model_tau)
        return self._model_tau

    def acceleration_bounds(
        self,
        q: np.ndarray,
        dq: np.ndarray,
        out: np.ndarray,
    ) -> float:
        """The joint accelerations the modules' torque allows at (q, q̇), into ``out`` (rad/s²):

            h = rnea(q, q̇, 0) + B q̇,   b_j = share·τ_j − |h_j|,   w_j = max(b_j, 0) / M_jj
            s = min(1, min_j b_j / Σ_i |M_ji| w_i),   a_j = max(s w_j, floor·τ_j / M_jj)

        (M with the armature). Every q̈ with |q̈_i| ≤ s w_i then needs |M q̈ + h|_j ≤ share·τ_j on every
        joint at once, whatever the signs: the worst case of a box is Σ_i |M_ji| a_i. Each joint gets
        the same fraction s of what it could do alone. The floor keeps a joint able to brake where
        gravity and Coriolis already take its whole share (s = 0). ``share`` and ``floor`` are the
        settings' ``torque_share`` and ``acceleration_floor``. Returns s."""
        return self._kernel.acceleration_bounds(q, dq, self._share, self._floor, out)

    def gravity(self, q: np.ndarray) -> np.ndarray:
        """g(q), the torque that holds the arm still at q (a fresh array)."""
        g = np.zeros(self.n)
        self._kernel.gravity(np.asarray(q, dtype=float), g)
        return g

    def feedforward_effort(self, q: np.ndarray, dq_ref: np.ndarray, ddq_ref: np.ndarray) -> np.ndarray:
        """The effort to send beside HEBI's position/velocity set-points (the module closes the PID):

            τ_ff = g(q) + M(q) q̈_ref + C(q, q̇_ref) q̇_ref + B q̇_ref      (terms as switched)

        Coriolis uses the reference velocity here, as HEBI's DynamicsCompensationEffort does, so the
        effort depends on the measured q only. Bad input as in :meth:`compute`: a non-finite q gives
        gravity at the last good q, a non-finite reference gravity at q (HEBI holds its own set-point).
        Returns a buffer refilled on every call."""
        flags = self._kernel.feedforward(q, dq_ref, ddq_ref)
        if flags:
            self._count(flags)
        return self._tau_view

    # ------------------------------------------------------------------ the control law
    def carry(self, frame_id: int, payload: Payload | None) -> None:
        """Take ``payload`` (at the tool frame ``frame_id``; None: none) into the model beyond what it was
        built with — gravity, inertia, Coriolis all carry it from the next cycle: a payload estimated
        online (:mod:`wbc.control.payload`). It replaces the one carried before."""
        frame = self._model.frames[frame_id]
        inertia = frame.placement.act(payload.inertia) if payload is not None else pin.Inertia.Zero()
        self._kernel.set_extra_inertia(
            frame.parentJoint, inertia.mass, inertia.lever, np.ascontiguousarray(inertia.inertia).ravel()
        )

    def reset(self) -> None:
        """Clear the integrator and the last-good memory (e.g. on engage)."""
        self._kernel.reset()

    def hold_integral(self, hold: bool) -> None:
        """Freeze the integrator at its value (``hold``) or let it integrate again: the controller holds it
        while a contact holds the tool back, so it never winds up against the contact."""
        self._kernel.set_integrating(not hold)

    @property
    def integral_torque(self) -> np.ndarray:
        """K_I ∫e dt, the integral term's current torque (a fresh array)."""
        return self._ki * self._kernel.integral_state()

    def compute(
        self, q: np.ndarray, dq: np.ndarray, q_ref: np.ndarray, dq_ref: np.ndarray, ddq_ref: np.ndarray
    ) -> np.ndarray:
        """One cycle of the law in the module docstring: the saturated joint torque (N·m).

        Raises ValueError naming the first argument that is not an array of one value per joint."""
        flags = self._kernel.compute(q, dq, q_ref, dq_ref, ddq_ref)
        if flags:
            self._count(flags)
        return self._tau_view

    def fill_command(
        self,
        command: ArmCommand,
        position_command: bool,
        q_ref: np.ndarray,
        dq_ref: np.ndarray,
        ddq_ref: np.ndarray,
        q: np.ndarray | None = None,
        dq: np.ndarray | None = None,
    ) -> ArmCommand:
        """Write the arm's command for the reference (q_ref, q̇_ref, q̈_ref) at the measured (q, q̇): the one
        place where the backend's kind decides what it is sent.

        - A torque-controlled backend (MuJoCo): τ = :meth:`compute`, the full law.
        - A backend that closes its own position and velocity loops (``position_command``, HEBI): the
          set-points q_ref, q̇_ref and τ = :meth:`feedforward_effort` at the measured q.

        ``q`` None: the arm's feedback is lost, so nothing can be fed back; τ is then the feed-forward
        effort at q_ref (the modules of a position-commanded arm hold their own set-point)."""
        if position_command:
            command.tau[:] = self.feedforward_effort(q_ref if q is None else q, dq_ref, ddq_ref)
            command.q[:] = q_ref
            command.dq[:] = dq_ref
        elif q is None:
            command.tau[:] = self.feedforward_effort(q_ref, dq_ref, ddq_ref)
        else:
            command.tau[:] = self.compute(q, dq, q_ref, dq_ref, ddq_ref)
        return command

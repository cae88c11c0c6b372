"""A simulated Geomagic Touch held by a scripted operator: a :class:`robots.interfaces.MasterDevice`.

The operator's hand follows a script of timed waypoints (:class:`Waypoint`: stylus-tip position in
mm and roll/pitch/yaw in degrees, both in the Touch base frame — x right, y up, z toward the user —
and a button bit mask). Between waypoints the hand position is interpolated linearly and the
stylus rotation by quaternion slerp; the buttons hold the value of the last waypoint at or before
t. Before the first waypoint the hand rests at it; after the last it rests at the last.

The stylus tip is a point mass m (the Touch's ≈ 45 g apparent mass) tied to the hand by a
spring-damper and pushed by the force the device renders:

    m·p̈ = k·(h − p) + b·(ḣ − ṗ) + f,     |f| ≤ 3.3 N (saturated like the device)

with the force held over each servo period (as the device holds it). In the tracking error
e = h − p the equation is m·ë + b·ė + k·e = m·ḧ − f, and between waypoints ḧ = 0, so
e′ = e + f/k obeys the homogeneous equation and is advanced **exactly** by its transition matrix
Φ(τ) = exp(A·τ), A = [[0, 1], [−k/m, −b/m]] (steps are split at waypoint times, where ḣ jumps).
Semi-implicit Euler would be the simpler choice, but at 1 kHz with this grip (b·dt/m ≈ 0.16) it
misses the continuous peak tracking error by ≈ 20 %, and the exact update is only a few scalar
operations more. Default grip: k = 300 N/m, critically damped (b ≈ 7.3 N·s/m, ω ≈ 82 rad/s), so a
0.1 m/s change of hand velocity lags the tip by at most 0.45 mm.

Consequences: in steady state the rendered force displaces the tip by f/k; with f = 0 only the
hand's velocity jumps Δvᵢ (at the waypoints, the start from rest included) excite e, and with
critical damping (b = 2√(k·m), ω = √(k/m)) superposition gives exactly

    e(t) = Σᵢ Δvᵢ·(t − tᵢ)·exp(−ω·(t − tᵢ)),   ‖e(t)‖ ≤ Σᵢ ‖Δvᵢ‖·(t − tᵢ)·exp(−ω·(t − tᵢ)) ≤ Σᵢ ‖Δvᵢ‖ / (e·ω).

The stylus orientation follows the script directly (the Touch renders no torques). The joint
angles are the device's: θ1..θ3 from :meth:`TouchModel.inverse_position` of the gimbal centre
p + tip_offset·R[:, 2], and the gimbal angles θ4..θ6 solved exactly from R (see
:func:`gimbal_angles`), so the model's forward kinematics reproduce the tip pose. Angles beyond
the device's ranges are clamped (hard stops): the tip is then put where the clamped angles place
it, its velocity is the motion actually made, and the step is counted.
"""

from __future__ import annotations

import bisect
import math
import operator
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from robots.interfaces import MasterSample
from robots.numerics import quaternion
from robots.numerics.finite import all_finite
from robots.numerics.mat3 import Vec3
from robots.touch import MAX_FORCE, REPORTED_ORIGIN, SERVO_RATE, TouchModel

#: Apparent mass at the stylus tip (kg), datasheet ≈ 45 g.
TIP_MASS = 0.045
#: Default stiffness of the operator's grip (N/m): a relaxed human hand holding a pen, 200–500 N/m.
HAND_STIFFNESS = 300.0
#: The position resolution the device reports at (m): the Touch's nominal > 450 dpi (0.055 mm).
DEVICE_RESOLUTION = 0.055e-3
#: Gimbal offsets of the simulated unit (rad). The study's pitch range θ5 ∈ [−150°, −7°] excludes 0,
#: so a real unit's pitch zero is not the kinematic zero; the simulated unit takes the offset that
#: centres that range on the kinematic zero (θ5 + 78.5° ∈ [−71.5°, 71.5°]), so the identity stylus
#: orientation (stylus along the base z axis, tip away from the user) is mid-range on all three
#: gimbals. This is an assumption about a unit, not a measured calibration.
SIMULATED_GIMBAL_OFFSETS = (0.0, math.radians(78.5), 0.0)


def simulated_unit() -> TouchModel:
    """The Touch model the simulator uses by default: the device's reported origin (absolute HD
    frame, origin mid-workspace) and :data:`SIMULATED_GIMBAL_OFFSETS`."""
    return TouchModel(origin=np.array(REPORTED_ORIGIN), gimbal_offsets=np.array(SIMULATED_GIMBAL_OFFSETS))


@dataclass(frozen=True)
class Waypoint:
    """One scripted operator pose: at time ``t`` (s) the stylus tip is at ``pos_mm`` (mm) with
    orientation ``rpy_deg`` = (roll, pitch, yaw) in degrees, R = Rz(yaw)·Ry(pitch)·Rx(roll) about
    the Touch base axes, and the buttons read ``buttons`` (bit 0 = clutch)."""

    t: float
    pos_mm: tuple[float, float, float] = (0.0, 0.0, 0.0)
    rpy_deg: tuple[float, float, float] = (0.0, 0.0, 0.0)
    buttons: int = 0

    def __post_init__(self) -> None:
        if not (_is_number(self.t) and math.isfinite(self.t) and self.t >= 0.0):
            raise ValueError(f"Waypoint.t must be a finite number ≥ 0 (s), got {self.t!r}")
        for name in ("pos_mm", "rpy_deg"):
            value = getattr(self, name)
            if len(value) != 3 or not all(_is_number(v) and math.isfinite(v) for v in value):
                raise ValueError(f"Waypoint.{name} must be 3 finite numbers, got {value!r}")
            object.__setattr__(self, name, tuple(float(v) for v in value))
        if isinstance(self.buttons, bool) or not isinstance(self.buttons, int) or self.buttons < 0:
            raise ValueError(f"Waypoint.buttons must be a non-negative int bit mask, got {self.buttons!r}")
        object.__setattr__(self, "t", float(self.t))


def rpy_matrix(roll: float, pitch: float, yaw: float) -> np.ndarray:
    """R = Rz(yaw)·Ry(pitch)·Rx(roll) (rad): roll about x, then pitch about y, then yaw about z,
    all about the fixed base axes."""
    cr, sr = math.cos(roll), math.sin(roll)
    cp, sp = math.cos(pitch), math.sin(pitch)
    cy, sy = math.cos(yaw), math.sin(yaw)
    return np.array(
        [
            [cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr],
            [sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr],
            [-sp, cp * sr, cp * cr],
        ]
    )


def gimbal_angles(model: TouchModel, joint_angles: np.ndarray, rotation: np.ndarray) -> np.ndarray:
    """Reported gimbal angles (θ4, θ5, θ6) that give stylus orientation ``rotation`` at the base
    joints ``joint_angles``, inverting ``model.orientation``:

        R = Ry(−θ1)·Rx(−θ3)·Ry(g4)·Rx(−g5)·Rz(−g6),   gk = θk + offset_k

    M = Rx(θ3)·Ry(θ1)·R = Ry(a)·Rx(b)·Rz(c) with a = g4, b = −g5, c = −g6, so b = asin(−M₁₂),
    a = atan2(M₀₂, M₂₂), c = atan2(M₁₀, M₁₁) — the branch with |g5| ≤ 90°.
    """
    angles = _gimbal_values(model.gimbal_offsets.tolist(), joint_angles, rotation.ravel().tolist())
    return np.array(angles)


def _gimbal_values(
    offsets: Sequence[float], joint_angles: Sequence[float], r: Sequence[float]
) -> tuple[float, float, float]:
    """:func:`gimbal_angles` on floats: ``r`` is the rotation's nine entries row-major."""
    c1, s1 = math.cos(joint_angles[0]), math.sin(joint_angles[0])
    c3, s3 = math.cos(joint_angles[2]), math.sin(joint_angles[2])
    # rows of Ry(θ1)·R: A0 = c1·R0 + s1·R2, A1 = R1, A2 = −s1·R0 + c1·R2; then M = Rx(θ3)·A
    m02 = c1 * r[2] + s1 * r[8]
    a20, a21, a22 = -s1 * r[0] + c1 * r[6], -s1 * r[1] + c1 * r[7], -s1 * r[2] + c1 * r[8]
    m10, m11, m12 = c3 * r[3] - s3 * a20, c3 * r[4] - s3 * a21, c3 * r[5] - s3 * a22
    m22 = s3 * r[5] + c3 * a22
    b = math.atan2(-m12, math.hypot(m10, m11))
    a = math.atan2(m02, m22)
    c = math.atan2(m10, m11)
    return (a - offsets[0], -b - offsets[1], -c - offsets[2])


class OperatorScript:
    """The scripted hand: waypoints → hand position (m), velocity (m/s), rotation and buttons at t."""

    def __init__(self, waypoints: Sequence[Waypoint]) -> None:
        if not waypoints:
            raise ValueError("the operator script needs at least one waypoint")
        for i, (a, b) in enumerate(zip(waypoints, waypoints[1:], strict=False)):
            if b.t < a.t:
                raise ValueError(f"waypoints[{i + 1}].t must be ≥ the previous waypoint's t ({b.t} < {a.t})")
        self.waypoints = tuple(waypoints)
        self._times = [w.t for w in waypoints]
        self._positions = np.array([w.pos_mm for w in waypoints]) * 1e-3
        quaternions = [quaternion.from_matrix(rpy_matrix(*np.radians(w.rpy_deg))) for w in waypoints]
        for i in range(1, len(quaternions)):  # shortest arcs: consecutive quaternions in one hemisphere
            if np.dot(quaternions[i - 1], quaternions[i]) < 0.0:
                quaternions[i] = -quaternions[i]
        self._quaternions = np.array(quaternions)
        # Per-cycle lookups on floats: waypoint positions, segment velocities, quaternions, slerp arcs.
        self._position_values = [tuple(p) for p in self._positions.tolist()]
        self._velocity_values = [
            tuple(((self._positions[i + 1] - self._positions[i]) / (t1 - t0)).tolist())
            if t1 > t0
            else (0.0,) * 3
            for i, (t0, t1) in enumerate(zip(self._times, self._times[1:], strict=False))
        ]
        self._quaternion_values = [tuple(q) for q in self._quaternions.tolist()]
        self._arcs = []
        for q0, q1 in zip(self._quaternions, self._quaternions[1:], strict=False):
            theta = math.acos(min(1.0, float(np.dot(q0, q1))))
            self._arcs.append((theta, math.sin(theta)))

    @property
    def velocity_jumps(self) -> list[tuple[float, np.ndarray]]:
        """(tᵢ, Δvᵢ) for every change of the hand velocity (m/s), the start from rest included."""
        jumps = []
        previous = np.zeros(3)
        for i, t in enumerate(self._times):
            if i + 1 < len(self._times) and self._times[i + 1] > t:
                velocity = (self._positions[i + 1] - self._positions[i]) / (self._times[i + 1] - t)
            else:
                velocity = np.zeros(3)
            if np.any(velocity != previous):
                jumps.append((t, velocity - previous))
            previous = velocity
        return jumps

    def breakpoints(self, t0: float, t1: float) -> list[float]:
        """Waypoint times strictly inside (t0, t1): where the hand velocity may jump."""
        return self._times[bisect.bisect_right(self._times, t0) : bisect.bisect_left(self._times, t1)]

    def sample(self, t: float, position: np.ndarray, velocity: np.ndarray, rotation: np.ndarray) -> int:
        """Fill the hand's position, velocity and rotation at ``t`` in place; return the buttons."""
        self.hand(t, position, velocity)
        return self.orientation(t, rotation)

    def orientation(self, t: float, rotation: np.ndarray) -> int:
        """Fill the stylus rotation at ``t`` in place; return the buttons."""
        times = self._times
        i = bisect.bisect_right(times, t) - 1
        if i < 0 or i + 1 >= len(times):  # before the first or after the last waypoint: at rest on it
            quaternion.to_matrix(self._quaternion_values[max(i, 0)], rotation)
            return self.waypoints[max(i, 0)].buttons
        s = (t - times[i]) / (times[i + 1] - times[i])
        theta, sin_theta = self._arcs[i]
        q0, q1 = self._quaternion_values[i], self._quaternion_values[i + 1]
        quaternion.to_matrix(quaternion.slerp(q0, q1, theta, sin_theta, s), rotation)
        return self.waypoints[i].buttons

    def hand(self, t: float, position: np.ndarray, velocity: np.ndarray) -> int:
        """Fill the hand's position (m) and velocity (m/s) at ``t``; return the index of the last
        waypoint at or before t (−1 before the first). At a waypoint time the velocity is that of
        the segment starting there (right-continuous)."""
        i, p, v = self.hand_state(t)
        position[:] = p
        velocity[:] = v
        return i

    def hand_state(self, t: float) -> tuple[int, Vec3, Vec3]:
        """:meth:`hand` as floats: (waypoint index, hand position, hand velocity)."""
        times = self._times
        i = bisect.bisect_right(times, t) - 1
        if i < 0 or i + 1 >= len(times):
            return i, self._position_values[max(i, 0)], (0.0, 0.0, 0.0)
        vx, vy, vz = self._velocity_values[i]
        px, py, pz = self._position_values[i]
        elapsed = t - times[i]
        return i, (vx * elapsed + px, vy * elapsed + py, vz * elapsed + pz), (vx, vy, vz)


@dataclass
class TouchSimCounters:
    """Steps that hit a joint stop or the reach limit; force writes that exceeded the peak force."""

    clamped_steps: int = 0
    saturated_forces: int = 0


class SimulatedTouch:
    """The simulated master (see the module docstring). Call :meth:`step` once per servo period;
    :meth:`read` returns the sample refilled in place (copy it to keep it)."""

    def __init__(
        self,
        waypoints: Sequence[Waypoint],
        model: TouchModel | None = None,
        hand_stiffness: float = HAND_STIFFNESS,
        hand_damping: float | None = None,
        tip_mass: float = TIP_MASS,
        max_force: float = MAX_FORCE,
        resolution: float = 0.0,
    ) -> None:
        """``resolution`` (m): the reported tip position is rounded to it per axis, as a device's encoders
        quantise it (0, the default: exact; :data:`DEVICE_RESOLUTION` for the Touch's own); the tip's
        dynamics stay continuous."""
        if not (_is_number(resolution) and math.isfinite(resolution) and resolution >= 0):
            raise ValueError(f"resolution must be a finite number ≥ 0 (m), got {resolution!r}")
        self.resolution = float(resolution)
        for name, value in (
            ("hand_stiffness", hand_stiffness),
            ("tip_mass", tip_mass),
            ("max_force", max_force),
        ):
            if not (_is_number(value) and math.isfinite(value) and value > 0):
                raise ValueError(f"{name} must be a positive finite number, got {value!r}")
        if hand_damping is None:
            hand_damping = 2.0 * math.sqrt(hand_stiffness * tip_mass)  # critical damping
        if not (_is_number(hand_damping) and math.isfinite(hand_damping) and hand_damping >= 0):
            raise ValueError(f"hand_damping must be a finite number ≥ 0, got {hand_damping!r}")
        self.script = OperatorScript(waypoints)
        self.model = model if model is not None else simulated_unit()
        self.stiffness = float(hand_stiffness)
        self.damping = float(hand_damping)
        self.mass = float(tip_mass)
        self.max_force = float(max_force)
        self.counters = TouchSimCounters()
        self._lower = self.model.joint_ranges[:, 0].tolist()
        self._upper = self.model.joint_ranges[:, 1].tolist()
        self._gimbal_offsets = self.model.gimbal_offsets.tolist()
        self._force = np.zeros(3)
        self._force_offset: Vec3 = (0.0, 0.0, 0.0)  # f/k
        self._phi_key: tuple[float, ...] = ()
        self._phi = (1.0, 0.0, 0.0, 1.0)
        self._closed = False
        self._sample = MasterSample()
        self._reported = MasterSample()
        sample = self._sample
        sample.buttons = self.script.sample(0.0, sample.position, np.zeros(3), sample.rotation)
        self._joints: Vec3 = (0.0, 0.0, 0.0)
        self._update_kinematics(None, None)

    @property
    def natural_frequency(self) -> float:
        """ω = √(k/m) (rad/s) of the tip on the hand spring."""
        return math.sqrt(self.stiffness / self.mass)

    @property
    def rendered_force(self) -> np.ndarray:
        """The force the device currently renders (N, after saturation); a read-only view."""
        view = self._force.view()
        view.setflags(write=False)
        return view

    def read(self) -> MasterSample | None:
        """The current sample (tip position m, rotation, joint/gimbal angles rad, tip velocity m/s —
        of the tip, not of the gimbal centre — buttons, t s), or None once closed."""
        if self._closed:
            return None
        if self.resolution == 0.0:
            return self._sample
        reported, step = self._reported, self.resolution
        reported.copy_from(self._sample)
        x, y, z = self._sample.position.tolist()
        reported.position[:] = (round(x / step) * step, round(y / step) * step, round(z / step) * step)
        return reported

    def write_force(self, force: np.ndarray) -> None:
        """Render ``force`` (N, Touch base frame) from the next step on; a force above the peak
        force is scaled down to it (direction kept) and counted."""
        self._check_open()
        f = np.asarray(force, dtype=float)
        if f.shape != (3,) or not all_finite(f):
            raise ValueError(f"force must be 3 finite numbers (N), got {force!r}")
        fx, fy, fz = f.tolist()
        magnitude = math.sqrt(fx * fx + fy * fy + fz * fz)
        if magnitude > self.max_force:
            self.counters.saturated_forces += 1
            shrink = self.max_force / magnitude
            fx, fy, fz = fx * shrink, fy * shrink, fz * shrink
        rendered = self._force
        rendered[0], rendered[1], rendered[2] = fx, fy, fz
        k = self.stiffness
        self._force_offset = (fx / k, fy / k, fz / k)

    def step(self, dt: float = 1.0 / SERVO_RATE) -> MasterSample:
        """Advance the hand, the tip dynamics and the kinematics by ``dt`` (s); returns the sample."""
        self._check_open()
        if not ((type(dt) is float or _is_number(dt)) and math.isfinite(dt) and dt > 0):
            raise ValueError(f"dt must be a positive finite number (s), got {dt!r}")
        sample = self._sample
        t0, t1 = sample.t, sample.t + dt
        previous = sample.position.tolist()
        tip, tip_velocity = previous, sample.velocity.tolist()
        start = t0
        for end in [*self.script.breakpoints(t0, t1), t1]:
            tip, tip_velocity = self._advance(start, end - start, tip, tip_velocity)
            start = end
        position, velocity = sample.position, sample.velocity
        position[0], position[1], position[2] = tip
        velocity[0], velocity[1], velocity[2] = tip_velocity
        sample.t = t1
        sample.buttons = self.script.orientation(t1, sample.rotation)
        self._update_kinematics(previous, dt)
        return sample

    def _advance(
        self, t: float, tau: float, tip: Sequence[float], velocity: Sequence[float]
    ) -> tuple[Vec3, Vec3]:
        """Exact update over [t, t + τ] with the hand on one segment: e′ = h − p + f/k, ė = ḣ − v,
        (e′, ė) ← Φ(τ)·(e′, ė), then p = h(t + τ) − e′ + f/k and v = ḣ − ė; returns (p, v)."""
        _, (hx, hy, hz), (ux, uy, uz) = self.script.hand_state(t)
        ox, oy, oz = self._force_offset
        px, py, pz = tip
        vx, vy, vz = velocity
        ex, ey, ez = hx - px + ox, hy - py + oy, hz - pz + oz
        rx, ry, rz = ux - vx, uy - vy, uz - vz
        f11, f12, f21, f22 = self._transition(tau)
        qx, qy, qz = ex * f11 + f12 * rx, ey * f11 + f12 * ry, ez * f11 + f12 * rz  # e′(t + τ)
        rx, ry, rz = rx * f22 + f21 * ex, ry * f22 + f21 * ey, rz * f22 + f21 * ez  # ė(t + τ)
        # p = h + ḣ·τ − e′ + f/k
        new_tip = (ux * tau + hx - qx + ox, uy * tau + hy - qy + oy, uz * tau + hz - qz + oz)
        return new_tip, (ux - rx, uy - ry, uz - rz)

    def _transition(self, tau: float) -> tuple[float, float, float, float]:
        """Φ(τ) = exp(A·τ) for A = [[0, 1], [−ω², −2ζω]] (ω² = k/m, 2ζω = b/m), by
        exp(A·τ) = e^{sτ}·[C·I + S·(A − s·I)], s = −ζω, q² = s² − ω², C = cosh qτ, S = sinh(qτ)/q
        (cos / sin for q² < 0; C = 1, S = τ for q = 0), row-major. The last one is reused while τ,
        k, b and m stay the same (every regular servo step)."""
        key = (tau, self.stiffness, self.damping, self.mass)
        if key == self._phi_key:
            return self._phi
        w2 = self.stiffness / self.mass
        zw = self.damping / (2.0 * self.mass)
        q2 = zw * zw - w2
        if q2 > 1e-12 * w2:
            q = math.sqrt(q2)
            c, sn = math.cosh(q * tau), math.sinh(q * tau) / q
        elif q2 < -1e-12 * w2:
            q = math.sqrt(-q2)
            c, sn = math.cos(q * tau), math.sin(q * tau) / q
        else:
            c, sn = 1.0, tau
        decay = math.exp(-zw * tau)
        self._phi_key = key
        self._phi = (decay * (c + sn * zw), decay * sn, -decay * sn * w2, decay * (c - sn * zw))
        return self._phi

    def close(self) -> None:
        """Stop the device: it renders no force and produces no samples afterwards."""
        self._closed = True
        self._force[:] = 0.0
        self._force_offset = (0.0, 0.0, 0.0)

    # --- internals ------------------------------------------------------------------------------

    def _update_kinematics(self, previous: Sequence[float] | None, dt: float | None) -> None:
        """Joint and gimbal angles of the current tip pose; hard stops where they leave the ranges
        (``previous``: the tip position before this step of ``dt``, for the velocity of the motion made)."""
        sample = self._sample
        r = sample.rotation.ravel().tolist()
        px, py, pz = sample.position.tolist()
        d = self.model.tip_offset  # gimbal centre p + tip_offset·R[:, 2] (the tip is along −z)
        try:
            joints = self.model.base_angles((px + d * r[2], py + d * r[5], pz + d * r[8]))
        except ValueError:  # out of reach: the arm stays where it was
            joints = self._joints
            reachable = False
        else:
            reachable = True
        gimbals = _gimbal_values(self._gimbal_offsets, joints, r)
        if reachable and self._inside_ranges(joints, gimbals):
            self._joints = joints
        else:
            self.counters.clamped_steps += 1
            clamped_joints, clamped_gimbals = self.model.clamp_to_ranges(joints, gimbals)
            self._joints = tuple(clamped_joints.tolist())
            gimbals = tuple(clamped_gimbals.tolist())
            tip, rotation = self.model.forward(clamped_joints, clamped_gimbals)
            sample.position[:] = tip
            sample.rotation[:] = rotation
            if dt is not None:
                np.subtract(tip, previous, out=sample.velocity)
                sample.velocity /= dt
        sample.joint_angles[:] = self._joints
        sample.gimbal_angles[:] = gimbals

    def _inside_ranges(self, joints: Sequence[float], gimbals: Sequence[float]) -> bool:
        angles = (*joints, *gimbals)
        return all(map(operator.le, self._lower, angles)) and all(map(operator.le, angles, self._upper))

    def _check_open(self) -> None:
        if self._closed:
            raise RuntimeError("SimulatedTouch is closed")


def _is_number(value: object) -> bool:
    return isinstance(value, int | float | np.floating | np.integer) and not isinstance(value, bool)

"""Kinematics and facts of the 3D Systems (Geomagic) Touch / Phantom Omni haptic master.

Frames and conventions are those of the OpenHaptics HD API (the device edge), but in SI units:

- Base frame: x right, y up, z toward the user (metres; the device itself reports mm).
- ``joint_angles`` (θ1, θ2, θ3), rad, as ``HD_CURRENT_JOINT_ANGLES`` reports them: θ1 base (turns
  about y), θ2 shoulder, θ3 elbow **absolute** (measured against the ground through the
  parallelogram drive; the relative elbow angle is θ3 − θ2).
- ``gimbal_angles`` (θ4, θ5, θ6), rad, as ``HD_CURRENT_GIMBAL_ANGLES`` reports them (yaw, pitch,
  roll potentiometers). Their zeros are unit-dependent, so :class:`TouchModel` adds configurable
  offsets before using them.
- The HD position is the **gimbal centre**; the stylus tip lies ``tip_offset`` = 39 mm along −z of
  the stylus frame.

Forward kinematics are those of Harders et al. (2009) as implemented by Ubitrack
(``PhantomForwardKinematics``), with l1 = l2 = 133.35 mm.
"""

from __future__ import annotations

import math
from collections.abc import Iterator, Sequence
from dataclasses import dataclass, field

import numpy as np

#: Upper-arm and forearm lengths (m), Ubitrack's Phantom Omni defaults (133.35 mm).
LINK_LENGTH_1 = 0.13335
LINK_LENGTH_2 = 0.13335
#: Gimbal centre → stylus tip distance along −z of the stylus frame (m), as in sawSensablePhantom.
TIP_OFFSET = 0.039

#: Peak force with the arms orthogonal (N), datasheet.
MAX_FORCE = 3.3
#: Continuous (24 h) force (N), datasheet.
MAX_CONTINUOUS_FORCE = 0.88
#: Force-feedback workspace width × height × depth (m), datasheet (> 160 × 120 × 70 mm).
WORKSPACE_SIZE = (0.160, 0.120, 0.070)
#: Minimum stiffness along x, y, z (N/m), datasheet (> 1.26, 2.31, 1.02 N/mm).
STIFFNESS = (1260.0, 2310.0, 1020.0)
#: Stiffness CHAI3D renders the "Touch" model with at most (N/m) — a stable rendering bound.
RENDERING_STIFFNESS = 400.0
#: Servo (scheduler) rate of OpenHaptics (Hz).
SERVO_RATE = 1000.0

JOINT_NAMES = (
    "joint 1 (base θ1)",
    "joint 2 (shoulder θ2)",
    "joint 3 (elbow θ3, absolute)",
    "joint 4 (gimbal yaw θ4)",
    "joint 5 (gimbal pitch θ5)",
    "joint 6 (gimbal roll θ6)",
)

#: Joint ranges (rad, one [lower, upper] row per joint θ1..θ6) from the study's Table 2, taken as
#: the angles the device reports. The study's gimbal-5 range (−150…−7°) excludes 0, so its pitch
#: potentiometer zero differs from the kinematic zero used here: measure it on each unit.
JOINT_RANGES = np.deg2rad(
    np.array(
        [
            [-57.0, 55.0],
            [-12.0, 90.0],
            [-67.0, 48.0],
            [-142.0, 145.0],
            [-150.0, -7.0],
            [-149.0, 149.0],
        ]
    )
)
JOINT_RANGES.setflags(write=False)

#: HD position (m) a Touch reports when its base joint angles read zero: (0, −110, −35) mm. Seen on a
#: real unit (bharatm11/Geomagic_Touch_ROS_Drivers issue #4: pose (0, 0.035, −0.11) m in the driver's
#: (x, −z, y) remap with joints 0) and equal to Ubitrack's "Phantom Omni Defaults" origin offset.
#: Pass it as ``TouchModel(origin=...)`` to reproduce the device's absolute positions.
REPORTED_ORIGIN = (0.0, -0.110, -0.035)

#: ASSUMED home (inkwell) pose. No trustworthy published reading of the joint/gimbal angles with the
#: stylus in the inkwell was found. Assumption: the base joints at zero (upper arm horizontal toward
#: the user, forearm hanging down; the gimbal centre low and toward the base, where the inkwell is,
#: at :data:`REPORTED_ORIGIN` on a real unit) and the stylus vertical (pitch −90°, inside the
#: study's gimbal-5 range). Which stylus end points down depends on the unit's pitch zero.
HOME_JOINT_ANGLES = (0.0, 0.0, 0.0)
HOME_GIMBAL_ANGLES = (0.0, -math.pi / 2.0, 0.0)


def _vector3(value: object, name: str) -> np.ndarray:
    """``value`` as a finite float (3,) array, or ValueError naming ``name``."""
    try:
        a = np.asarray(value, dtype=float)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"{name} must be 3 numbers, got {value!r}") from exc
    if a.shape != (3,):
        raise ValueError(f"{name} must have shape (3,), got {a.shape}")
    if not np.all(np.isfinite(a)):
        raise ValueError(f"{name} must be finite, got {a}")
    return a


def _wrap(angle: float) -> float:
    """``angle`` wrapped into [−π, π]."""
    return math.remainder(angle, 2.0 * math.pi)


def _rot_x(a: float) -> np.ndarray:
    c, s = math.cos(a), math.sin(a)
    return np.array([[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]])


def _rot_y(a: float) -> np.ndarray:
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])


def _rot_z(a: float) -> np.ndarray:
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


@dataclass(eq=False)
class TouchModel:
    """Kinematic model of one Touch unit (SI).

    ``origin`` is the Ubitrack origin offset (cx, cy, cz) in m: the gimbal centre at zero joint
    angles (use :data:`REPORTED_ORIGIN` for a real unit's absolute frame). ``gimbal_offsets`` are
    added to the reported gimbal angles before the orientation is computed. ``joint_ranges`` is a
    6×2 array of [lower, upper] bounds (rad) on the reported angles.
    """

    l1: float = LINK_LENGTH_1
    l2: float = LINK_LENGTH_2
    origin: np.ndarray = field(default_factory=lambda: np.zeros(3))
    gimbal_offsets: np.ndarray = field(default_factory=lambda: np.zeros(3))
    tip_offset: float = TIP_OFFSET
    joint_ranges: np.ndarray = field(default_factory=lambda: JOINT_RANGES.copy())

    def __post_init__(self) -> None:
        for name in ("l1", "l2"):
            value = float(getattr(self, name))
            if not (math.isfinite(value) and value > 0.0):
                raise ValueError(f"TouchModel.{name} must be a positive length in m, got {value}")
            setattr(self, name, value)
        self.tip_offset = float(self.tip_offset)
        if not math.isfinite(self.tip_offset):
            raise ValueError(f"TouchModel.tip_offset must be finite, got {self.tip_offset}")
        self.origin = _vector3(self.origin, "TouchModel.origin").copy()
        self.gimbal_offsets = _vector3(self.gimbal_offsets, "TouchModel.gimbal_offsets").copy()
        ranges = np.array(self.joint_ranges, dtype=float)
        if ranges.shape != (6, 2) or not np.all(np.isfinite(ranges)) or np.any(ranges[:, 0] >= ranges[:, 1]):
            raise ValueError("TouchModel.joint_ranges must be a finite 6×2 array of [lower, upper] rows")
        self.joint_ranges = ranges

    # --- forward kinematics -------------------------------------------------------------------

    def gimbal_centre(self, joint_angles: np.ndarray, out: np.ndarray | None = None) -> np.ndarray:
        """Gimbal-centre position (m), the Harders/Ubitrack FK with r = l1·cos θ2 + l2·sin θ3::

        x = cx − r·sin θ1
        y = cy + l1·sin θ2 − l2·cos θ3 + l2
        z = cz + r·cos θ1 − l1
        """
        t1, t2, t3 = _vector3(joint_angles, "joint_angles")
        r = self.l1 * math.cos(t2) + self.l2 * math.sin(t3)
        p = np.empty(3) if out is None else out
        p[0] = self.origin[0] - r * math.sin(t1)
        p[1] = self.origin[1] + self.l1 * math.sin(t2) - self.l2 * math.cos(t3) + self.l2
        p[2] = self.origin[2] + r * math.cos(t1) - self.l1
        return p

    def orientation(self, joint_angles: np.ndarray, gimbal_angles: np.ndarray) -> np.ndarray:
        """Stylus orientation (3×3, columns = stylus axes in the base frame).

        With the gimbal offsets applied (θk ← θk + offset), Ubitrack's m0..m8 expansion equals the
        product ``R = Ry(−θ1)·Rx(−θ3)·Ry(θ4)·Rx(−θ5)·Rz(−θ6)`` (θ2 drops out: the parallelogram keeps
        the forearm's orientation a function of the absolute θ3 alone). Identity at zero angles.
        """
        t1, _, t3 = _vector3(joint_angles, "joint_angles")
        t4, t5, t6 = _vector3(gimbal_angles, "gimbal_angles") + self.gimbal_offsets
        return _rot_y(-t1) @ _rot_x(-t3) @ _rot_y(t4) @ _rot_x(-t5) @ _rot_z(-t6)

    def tip_position(self, joint_angles: np.ndarray, gimbal_angles: np.ndarray) -> np.ndarray:
        """Stylus tip (m): p_tip = p_gimbal − tip_offset·R[:, 2]."""
        return self.forward(joint_angles, gimbal_angles)[0]

    def forward(self, joint_angles: np.ndarray, gimbal_angles: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(stylus tip position (m), stylus orientation R), see :meth:`tip_position`."""
        rotation = self.orientation(joint_angles, gimbal_angles)
        tip = self.gimbal_centre(joint_angles)
        tip -= self.tip_offset * rotation[:, 2]
        return tip, rotation

    # --- differential kinematics and statics -------------------------------------------------

    def position_jacobian(self, joint_angles: np.ndarray, out: np.ndarray | None = None) -> np.ndarray:
        """J = ∂p_gimbal/∂(θ1, θ2, θ3) (m/rad), with r = l1·c2 + l2·s3::

        J = [ −r·c1    l1·s2·s1   −l2·c3·s1 ]
            [  0       l1·c2       l2·s3    ]
            [ −r·s1   −l1·s2·c1    l2·c3·c1 ]
        """
        t1, t2, t3 = _vector3(joint_angles, "joint_angles")
        s1, c1 = math.sin(t1), math.cos(t1)
        s2, c2 = math.sin(t2), math.cos(t2)
        s3, c3 = math.sin(t3), math.cos(t3)
        r = self.l1 * c2 + self.l2 * s3
        j = np.empty((3, 3)) if out is None else out
        j[0, 0], j[0, 1], j[0, 2] = -r * c1, self.l1 * s2 * s1, -self.l2 * c3 * s1
        j[1, 0], j[1, 1], j[1, 2] = 0.0, self.l1 * c2, self.l2 * s3
        j[2, 0], j[2, 1], j[2, 2] = -r * s1, -self.l1 * s2 * c1, self.l2 * c3 * c1
        return j

    def tip_jacobian(self, joint_angles: np.ndarray, gimbal_angles: np.ndarray) -> np.ndarray:
        """∂p_tip/∂(θ1, θ2, θ3) (m/rad) at fixed gimbal angles. With z_s = R[:, 2] and d = tip_offset,
        p_tip = p_gimbal − d·z_s; R = Ry(−θ1)·Rx(−θ3)·… gives ∂z_s/∂θ1 = −ŷ × z_s and
        ∂z_s/∂θ3 = −u × z_s with u = Ry(−θ1)·x̂ = (cos θ1, 0, sin θ1); z_s does not depend on θ2::

            J_tip = J + d·[ ŷ × z_s,  0,  u × z_s ]
        """
        j = self.position_jacobian(joint_angles)
        z_s = self.orientation(joint_angles, gimbal_angles)[:, 2]
        t1 = float(joint_angles[0])
        j[:, 0] += self.tip_offset * np.cross([0.0, 1.0, 0.0], z_s)
        j[:, 2] += self.tip_offset * np.cross([math.cos(t1), 0.0, math.sin(t1)], z_s)
        return j

    def joint_torques(
        self, joint_angles: np.ndarray, force: np.ndarray, out: np.ndarray | None = None
    ) -> np.ndarray:
        """Torques (N·m) on θ1..θ3 that render ``force`` (N, base frame) at the gimbal centre:
        τ = Jᵀ·F (the statics relation; θ3's torque acts on the absolute elbow drive)."""
        f = _vector3(force, "force")
        j = self.position_jacobian(joint_angles)
        tau = np.empty(3) if out is None else out
        np.dot(j.T, f, out=tau)
        return tau

    # --- inverse kinematics -------------------------------------------------------------------

    def inverse_position(self, position: np.ndarray, check_ranges: bool = True) -> np.ndarray:
        """Base joint angles (θ1, θ2, θ3) that put the gimbal centre at ``position`` (m).

        Closed form. With d = p − origin: θ1 = atan2(−dx, dz + l1) and r = √(dx² + (dz + l1)²); in the
        arm plane (r, h = dy − l2) = l1·(cos a, sin a) + l2·(cos b, sin b) with a = θ2, b = θ3 − π/2 —
        a planar two-link arm with elbow γ = b − a = ∓acos((r² + h² − l1² − l2²)/(2·l1·l2)) and
        a = atan2(h, r) − atan2(l2·sin γ, l1 + l2·cos γ). The Touch's usual branch is r > 0, γ < 0
        (γ = −π/2 at zero); the others (elbow flipped; wrist behind the base axis, r < 0, θ1 + π) are
        returned only when the usual one leaves :attr:`joint_ranges` and they do not.

        Raises ValueError when the point is out of reach, or (``check_ranges``) when no solution lies
        inside :attr:`joint_ranges` (naming the joint the Touch's branch violates).
        """
        position = _vector3(position, "position")
        if not check_ranges:
            return np.array(self.base_angles(position.tolist()))
        candidates = self._inverse_branches(position)
        for angles in candidates:
            if self._range_violation(angles) is None:
                return angles
        raise ValueError(self._range_violation(candidates[0]))

    def base_angles(self, centre: Sequence[float]) -> tuple[float, float, float]:
        """The Touch's usual branch of :meth:`inverse_position` (r > 0, γ < 0; no range check) for the
        gimbal centre ``centre`` (m, three floats), as floats. ValueError when out of reach."""
        return next(self._branches(centre))

    def _inverse_branches(self, position: np.ndarray) -> list[np.ndarray]:
        return [np.array(angles) for angles in self._branches(position.tolist())]

    def _branches(self, centre: Sequence[float]) -> Iterator[tuple[float, float, float]]:
        """The closed-form solutions of :meth:`inverse_position`, the usual branch first; raises
        ValueError (on the first ``next``) when ``centre`` is out of reach."""
        x, y, z = centre
        ox, oy, oz = self.origin.tolist()
        dx, dy, dz = x - ox, y - oy, z - oz
        z = dz + self.l1
        r = math.hypot(dx, z)
        h = dy - self.l2
        cos_gamma = (r * r + h * h - self.l1**2 - self.l2**2) / (2.0 * self.l1 * self.l2)
        if r < 1e-9 or not -1.0 <= cos_gamma <= 1.0:
            raise ValueError(
                f"position {np.array(centre)} m is out of the Touch's reach "
                f"(distance from the shoulder {math.hypot(r, h):.4f} m, links {self.l1} + {self.l2} m)"
            )
        for reach in (r, -r):  # wrist in front of the base axis (r > 0), or behind it
            theta1 = math.atan2(-dx / reach, z / reach)
            for gamma in (-math.acos(cos_gamma), math.acos(cos_gamma)):
                a = math.atan2(h, reach) - math.atan2(
                    self.l2 * math.sin(gamma), self.l1 + self.l2 * math.cos(gamma)
                )
                yield (theta1, _wrap(a), _wrap(a + gamma + math.pi / 2.0))

    def inverse_tip_position(
        self,
        tip: np.ndarray,
        gimbal_angles: np.ndarray,
        check_ranges: bool = True,
        tolerance: float = 1e-13,
        max_iterations: int = 30,
    ) -> np.ndarray:
        """Base joint angles that put the stylus tip at ``tip`` (m) for the given gimbal angles.

        Newton steps θ ← θ − J_tip⁻¹·(p_tip(θ) − tip) with :meth:`tip_jacobian` until ‖error‖ <
        ``tolerance`` m, started from each closed-form branch for the gimbal centre
        p_tip + tip_offset·R(θ⁰)[:, 2] (θ⁰ solving p_tip as if it were the centre); the first solution
        inside :attr:`joint_ranges` wins (or the first found, without ``check_ranges``). θ1 is singular
        as the wrist nears the base axis (r → 0). Raises ValueError when out of reach, when Newton
        does not converge, or (``check_ranges``) when no solution found lies inside the ranges.
        """
        tip = _vector3(tip, "tip")
        gimbal_angles = _vector3(gimbal_angles, "gimbal_angles")
        guess = self._preferred_branch(tip, check_ranges)
        centre = tip + self.tip_offset * self.orientation(guess, gimbal_angles)[:, 2]
        solutions = []
        for start in self._inverse_branches(centre):
            solution = self._newton_tip(tip, gimbal_angles, start, tolerance, max_iterations)
            if solution is None:
                continue
            if not check_ranges or self._range_violation(solution) is None:
                return solution
            solutions.append(solution)
        if not solutions:
            raise ValueError(f"inverse_tip_position did not converge for tip {tip} m")
        raise ValueError(self._range_violation(solutions[0]))

    def _newton_tip(
        self, tip: np.ndarray, gimbal_angles: np.ndarray, start: np.ndarray, tolerance: float, iterations: int
    ) -> np.ndarray | None:
        angles = start
        for _ in range(iterations):
            error = self.tip_position(angles, gimbal_angles) - tip
            if float(np.linalg.norm(error)) < tolerance:
                return np.array([_wrap(a) for a in angles])
            try:
                angles = angles - np.linalg.solve(self.tip_jacobian(angles, gimbal_angles), error)
            except np.linalg.LinAlgError:
                return None
        return None

    def _preferred_branch(self, position: np.ndarray, use_ranges: bool) -> np.ndarray:
        candidates = self._inverse_branches(position)
        if use_ranges:
            for angles in candidates:
                if self._range_violation(angles) is None:
                    return angles
        return candidates[0]

    # --- joint ranges -------------------------------------------------------------------------

    def check_joint_ranges(self, joint_angles: np.ndarray, gimbal_angles: np.ndarray | None = None) -> None:
        """Raise ValueError naming the first joint (and its value) outside :attr:`joint_ranges`.
        Checks θ1..θ3, and θ4..θ6 when ``gimbal_angles`` is given."""
        angles = _vector3(joint_angles, "joint_angles")
        if gimbal_angles is not None:
            angles = np.concatenate([angles, _vector3(gimbal_angles, "gimbal_angles")])
        violation = self._range_violation(angles)
        if violation is not None:
            raise ValueError(violation)

    def _range_violation(self, angles: np.ndarray) -> str | None:
        """A message naming the first of ``angles`` (θ1, θ2, … in order) outside its range, or None."""
        for i, value in enumerate(angles):
            lower, upper = self.joint_ranges[i]
            if not lower <= value <= upper:
                return (
                    f"{JOINT_NAMES[i]} = {value:.4f} rad ({math.degrees(value):.1f}°) is outside "
                    f"[{lower:.4f}, {upper:.4f}] rad "
                    f"([{math.degrees(lower):.1f}, {math.degrees(upper):.1f}]°)"
                )
        return None

    def clamp_to_ranges(
        self, joint_angles: np.ndarray, gimbal_angles: np.ndarray | None = None
    ) -> tuple[np.ndarray, np.ndarray | None]:
        """The angles clipped into :attr:`joint_ranges` (new arrays; inputs untouched), as
        (joint_angles, gimbal_angles or None) — what a simulated device's hard stops do."""
        joints = np.clip(
            _vector3(joint_angles, "joint_angles"), self.joint_ranges[:3, 0], self.joint_ranges[:3, 1]
        )
        if gimbal_angles is None:
            return joints, None
        gimbals = np.clip(
            _vector3(gimbal_angles, "gimbal_angles"), self.joint_ranges[3:, 0], self.joint_ranges[3:, 1]
        )
        return joints, gimbals

    # --- device-edge unit helpers ---------------------------------------------------------------

    @staticmethod
    def mm_to_m(value_mm: np.ndarray) -> np.ndarray:
        """Device millimetres (positions, mm/s velocities) → metres."""
        return np.asarray(value_mm, dtype=float) * 1e-3

    @staticmethod
    def m_to_mm(value_m: np.ndarray) -> np.ndarray:
        """Metres → device millimetres."""
        return np.asarray(value_m, dtype=float) * 1e3

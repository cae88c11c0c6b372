"""The gate every master sample passes before it may move a target: finite, plausible, newer.

A rejected sample never reaches the retargeter's state; the reason is counted so it ends up in
the session's metrics.
"""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass

from retarget import _retarget_kernel
from robots.interfaces import MasterSample

#: |p| bound (m) on the stylus position in the Touch base frame: the usable workspace is
#: ≈ 160 × 120 × 70 mm around an origin near its middle, so anything past 0.5 m is corrupt.
MAX_POSITION_NORM = 0.5
#: |θ| bound (rad) on the three base joint angles; no Touch joint turns more than half a turn.
MAX_JOINT_ANGLE = math.pi
#: Tolerance on the stylus rotation (max |RᵀR − I| entry, |det − 1|). OpenHaptics transforms carry
#: small rounding errors (CHAI3D re-orthonormalises them), so this is looser than the frame check.
SAMPLE_ROTATION_TOLERANCE = 1e-4


class Rejection(enum.Enum):
    """Why a master sample was refused."""

    NON_FINITE = "non_finite"  # NaN or inf in t, position, rotation or joint angles
    OUT_OF_RANGE = "out_of_range"  # |p| or |θ| beyond a plausible device bound
    BAD_ROTATION = "bad_rotation"  # rotation not orthonormal with det +1
    STALE = "stale"  # timestamp older than the last accepted one
    DUPLICATE = "duplicate"  # timestamp equal to the last accepted one


@dataclass
class SampleCounters:
    """Per-reason counts of what the gate saw, plus engagements of the clutch."""

    accepted: int = 0
    missing: int = 0  # update() called with no sample
    non_finite: int = 0
    out_of_range: int = 0
    bad_rotation: int = 0
    stale: int = 0
    duplicate: int = 0
    engagements: int = 0
    last_rejection: Rejection | None = None

    @property
    def rejected(self) -> int:
        """All rejections, whatever the reason."""
        return self.non_finite + self.out_of_range + self.bad_rotation + self.stale + self.duplicate

    def count(self, reason: Rejection) -> None:
        """Add one rejection for ``reason``."""
        setattr(self, reason.value, getattr(self, reason.value) + 1)
        self.last_rejection = reason


class SampleGate:
    """Accepts a sample iff every used field is finite and plausible and its time is strictly newer.

    Checked: ``t``; ``position`` (|p| ≤ ``max_position_norm``); ``rotation`` (a proper rotation within
    ``rotation_tolerance``) when ``check_rotation``; ``joint_angles`` (|θ_i| ≤ ``max_joint_angle``).
    """

    def __init__(
        self,
        max_position_norm: float = MAX_POSITION_NORM,
        max_joint_angle: float = MAX_JOINT_ANGLE,
        rotation_tolerance: float = SAMPLE_ROTATION_TOLERANCE,
        check_rotation: bool = True,
    ) -> None:
        for name, value in (
            ("max_position_norm", max_position_norm),
            ("max_joint_angle", max_joint_angle),
            ("rotation_tolerance", rotation_tolerance),
        ):
            if not (math.isfinite(value) and value > 0.0):
                raise ValueError(f"SampleGate.{name} must be finite and > 0, got {value}")
        self.max_position_norm = float(max_position_norm)
        self.max_joint_angle = float(max_joint_angle)
        self.rotation_tolerance = float(rotation_tolerance)
        self.check_rotation = check_rotation
        self.counters = SampleCounters()
        self._last_t = -math.inf

    def reset(self) -> None:
        """Forget the last timestamp (a new session may restart its clock); counters are kept."""
        self._last_t = -math.inf

    def admit(self, sample: MasterSample) -> bool:
        """True and count it accepted, or False and count the reason; remembers the accepted time."""
        reason = self._rejection(sample)
        if reason is not None:
            self.counters.count(reason)
            return False
        self._last_t = sample.t
        self.counters.accepted += 1
        return True

    def _rejection(self, sample: MasterSample) -> Rejection | None:
        code = _retarget_kernel.rejection(
            sample.t,
            self._last_t,
            sample.position,
            sample.rotation,
            sample.joint_angles,
            self.max_position_norm,
            self.max_joint_angle,
            self.rotation_tolerance,
            self.check_rotation,
        )
        return REJECTIONS[code]


_KERNEL_REJECTIONS = _retarget_kernel.Rejection.__members__
#: The kernel's codes (retarget/_retarget_kernel.cpp), paired with Rejection by member name; ADMITTED is None.
REJECTIONS: dict[int, Rejection | None] = {
    int(_KERNEL_REJECTIONS["ADMITTED"]): None,
    **{int(_KERNEL_REJECTIONS[reason.name]): reason for reason in Rejection},
}

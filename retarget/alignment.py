"""How the master's frame and motion map onto the slave's: one rotation, one scale, one orientation mode.

The Touch's base frame is x right, y up, z toward the operator; the robot base frame is z up. With
the operator facing the robot from behind (looking along the robot's +x), pushing the stylus away
(Touch −z) moves the tool away (robot +x), lifting it (Touch +y) lifts the tool (robot +z), and so
Touch +x (the operator's right) is robot −y::

    R_rm · (0, 0, −1) = (1, 0, 0),  R_rm · (0, 1, 0) = (0, 0, 1)
    ⇒ R_rm · (1, 0, 0) = R_rm e_y × R_rm e_z = (0, 0, 1) × (−1, 0, 0) = (0, −1, 0)

    R_rm = [[0, 0, −1], [−1, 0, 0], [0, 1, 0]]    (det = +1)

Position scale. The Touch's usable force-feedback workspace is ≈ 160 × 120 × 70 mm (W × H × D).
With s = 2.5 it spans 0.40 × 0.30 × 0.175 m at the slave: a box that fits inside the dexterous part
of the A-2085-06's ≈ 0.7 m reach (two 0.325 m links plus the wrist) without driving the arm into its
stretched-out singularity from one stroke, while clutching (indexing) reaches the rest. The Touch's
≈ 0.055 mm resolution becomes ≈ 0.14 mm at the tool, and a 1 mm hand tremor 2.5 mm — still fine
for a 15 mm tool sphere; larger scales (≈ 4, the whole reach in one stroke) amplify tremor and
make a scaled-down force feel spongy. The teleop app's scenarios use the same 2.5.
"""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass, field

import numpy as np

from robots.numerics.mat3 import Mat3
from robots.numerics.rotations import ROTATION_TOLERANCE, rotation_defect

#: Touch base frame → robot base frame for an operator standing behind the robot (see module doc).
OPERATOR_BEHIND_ROBOT = np.array([[0.0, 0.0, -1.0], [-1.0, 0.0, 0.0], [0.0, 1.0, 0.0]])
#: Slave displacement per master displacement (see module doc for the workspace argument).
DEFAULT_POSITION_SCALE = 2.5


class OrientationMode(enum.Enum):
    """Which part of the master's orientation the slave follows."""

    #: Full 6-D: the tool turns exactly as the stylus turns (mapped into the robot frame).
    FULL = "full"
    #: Position only: the tool keeps the orientation it had when the clutch engaged.
    POSITION = "position"
    #: Position plus the tool's z axis (its pointing direction); twist about that axis is held.
    TOOL_AXIS = "tool_axis"


@dataclass(frozen=True)
class FrameAlignment:
    """The fixed map from master motion (Touch frame) to slave motion (robot base frame).

    ``rotation`` is R_rm (robot ← master); ``position_scale`` is s; ``orientation_mode`` says
    which rotation the retargeter follows. Its maps are of increments, never of absolute poses.
    """

    rotation: np.ndarray = field(default_factory=OPERATOR_BEHIND_ROBOT.copy)
    position_scale: float = DEFAULT_POSITION_SCALE
    orientation_mode: OrientationMode = OrientationMode.FULL
    #: R_rm's entries row-major as floats (see :mod:`robots.numerics.mat3`), for the per-cycle maps.
    rotation_entries: Mat3 = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        rotation = np.array(self.rotation, dtype=float)
        if rotation.shape != (3, 3):
            raise ValueError(f"FrameAlignment.rotation must be 3×3, got shape {rotation.shape}")
        if not np.all(np.isfinite(rotation)):
            raise ValueError("FrameAlignment.rotation must be finite")
        defect = rotation_defect(rotation)
        if defect > ROTATION_TOLERANCE:
            raise ValueError(
                f"FrameAlignment.rotation is not a proper rotation (orthonormal, det +1): defect {defect:.3g}"
            )
        scale = float(self.position_scale)
        if not (math.isfinite(scale) and scale > 0.0):
            raise ValueError(
                f"FrameAlignment.position_scale must be finite and > 0, got {self.position_scale}"
            )
        if not isinstance(self.orientation_mode, OrientationMode):
            raise TypeError(
                f"FrameAlignment.orientation_mode must be an OrientationMode, got {self.orientation_mode!r}"
            )
        rotation.setflags(write=False)
        object.__setattr__(self, "rotation", rotation)
        object.__setattr__(self, "rotation_entries", tuple(rotation.ravel().tolist()))
        object.__setattr__(self, "position_scale", scale)

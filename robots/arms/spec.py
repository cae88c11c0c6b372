"""What an arm is beyond its kinematic tree: its joints, home, tool, drive, effort sensing and gripper.

Pinocchio's model holds the links, joints and inertias of a description; :class:`ArmSpec` holds the
rest that the controller, the twin and the recorder read, so that nothing above ``robots/`` names a
particular arm: which joints the controller drives (``joint_names``, in the model's order), where it
starts (``home``), the flange (``ee_frame``) and the tool point (``tool_frame``, a sphere of
``tool_radius`` that may touch contact obstacles), the drive's reflected rotor inertia (``armature``)
and viscous friction (``damping``) that the twin simulates, how each joint senses its effort
(``springs``, :mod:`robots.arms.springs`), how late a command acts (``actuation_delay_s``), the gripper if
it has one, the link pairs its SRDF says never collide (``disabled_pairs``), and the controller
settings that suit it (``controller``, a settings block applied under a scenario's own).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

from robots.arms.springs import SpringSpec


@dataclass(frozen=True)
class GripperSpec:
    """A parallel gripper: finger ``joints`` (prismatic, m; the first is driven, the others follow it
    as the description's mimic joints do), each travelling from ``closed_m`` to ``open_m``; it closes
    with at most ``force_n`` per finger at up to ``speed_mps``, driven by a position servo of
    ``stiffness`` (N/m) and ``damping`` (N·s/m) per finger. The controller's model holds the fingers
    at ``open_m`` (their few grams moving a few centimetres are far below what the payload estimator
    resolves)."""

    joints: tuple[str, ...]
    open_m: float
    closed_m: float
    force_n: float
    speed_mps: float
    stiffness: float
    damping: float

    def __post_init__(self) -> None:
        if not self.joints:
            raise ValueError("gripper: at least one finger joint")
        for name in ("open_m", "closed_m", "force_n", "speed_mps", "stiffness", "damping"):
            if not math.isfinite(getattr(self, name)) or getattr(self, name) < 0:
                raise ValueError(f"gripper.{name} must be finite and ≥ 0, got {getattr(self, name)}")
        if self.open_m <= self.closed_m:
            raise ValueError(f"gripper.open_m ({self.open_m}) must exceed closed_m ({self.closed_m})")

    def opening(self, command: float) -> float:
        """The finger position (m) a command in [0, 1] asks for: 0 open, 1 closed (clamped)."""
        c = min(max(command, 0.0), 1.0) if math.isfinite(command) else 0.0
        return self.open_m + c * (self.closed_m - self.open_m)


@dataclass(frozen=True)
class ArmSpec:
    """The module docstring's facts of one arm (SI units; one entry per driven joint)."""

    name: str
    label: str
    joint_names: tuple[str, ...]
    home: tuple[float, ...]
    ee_frame: str
    tool_frame: str
    tool_radius: float
    urdf: str
    armature: tuple[float, ...]
    damping: tuple[float, ...]
    springs: tuple[SpringSpec, ...]
    actuation_delay_s: float
    gripper: GripperSpec | None = None
    disabled_pairs: frozenset[frozenset[str]] = frozenset()
    controller: dict[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        n = len(self.joint_names)
        for name in ("home", "armature", "damping", "springs"):
            if len(getattr(self, name)) != n:
                raise ValueError(
                    f"arm {self.name!r}: {name} has {len(getattr(self, name))} entries, {n} joints"
                )

    @property
    def dof(self) -> int:
        return len(self.joint_names)

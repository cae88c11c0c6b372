"""The data that crosses stage boundaries, and the two device interfaces.

Everything is SI (m, rad, N, N·m, s). Devices convert at their own edge.

- A **master device** (the OpenHaptics Touch, the simulated Touch, the UDP link's receiving end)
  produces :class:`MasterSample` and accepts a force to render.
- A **backend** (the MuJoCo world, the HEBI arm) produces :class:`ArmState` and accepts an
  :class:`ArmCommand`.

The samples are plain data classes holding preallocated arrays, so a producer can refill one in
place every cycle instead of allocating.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Protocol, runtime_checkable

import numpy as np

#: Stylus button bit that engages the clutch (OpenHaptics ``HD_DEVICE_BUTTON_1``).
BUTTON_CLUTCH = 1
#: Second stylus button, free for the application (the teleop app toggles force feedback with it).
BUTTON_AUX = 2


def _zeros(n: int) -> np.ndarray:
    return np.zeros(n)


@dataclass
class MasterSample:
    """One reading of the master, in the master's own base frame (Touch: x right, y up, z to the user).

    ``position`` is the stylus tip in metres; ``rotation`` the stylus orientation (3×3, columns are
    the stylus axes); ``joint_angles`` the three base joints and ``gimbal_angles`` the three gimbal
    joints (rad, OpenHaptics conventions: the third base angle is absolute). ``t`` is the sender's
    monotonic clock in seconds. ``surface_force`` is the force (N, ≥ 0) with which the operator presses
    the surface the slave touches, as the master renders it (:mod:`retarget.local_surface`): 0 from a
    device alone, filled in by the master's station.
    """

    t: float = 0.0
    position: np.ndarray = field(default_factory=lambda: _zeros(3))
    rotation: np.ndarray = field(default_factory=lambda: np.eye(3))
    joint_angles: np.ndarray = field(default_factory=lambda: _zeros(3))
    gimbal_angles: np.ndarray = field(default_factory=lambda: _zeros(3))
    velocity: np.ndarray = field(default_factory=lambda: _zeros(3))
    surface_force: np.ndarray = field(default_factory=lambda: _zeros(1))
    buttons: int = 0

    @property
    def clutch(self) -> bool:
        """True while the clutch button is held (engaged)."""
        return bool(self.buttons & BUTTON_CLUTCH)

    def copy_from(self, other: MasterSample) -> None:
        """Copy ``other`` into this sample without allocating."""
        self.t = other.t
        self.position[:] = other.position
        self.rotation[:] = other.rotation
        self.joint_angles[:] = other.joint_angles
        self.gimbal_angles[:] = other.gimbal_angles
        self.velocity[:] = other.velocity
        self.surface_force[:] = other.surface_force
        self.buttons = other.buttons


@dataclass
class ArmState:
    """Measured joint state of the slave.

    ``tau`` is the measured joint torque (N·m; the actuator's effort, or the simulator's applied
    actuator torque). ``wrench`` is the force and torque (N, N·m) that the environment exerts on
    the tool, expressed in the robot base frame at the tool-centre point, ``[f; m]``; NaN when the
    arm has no wrist sensor. ``gripper`` is the gripper's opening, one finger's travel from closed
    (m); NaN when the arm has none.
    """

    t: float = 0.0
    q: np.ndarray = field(default_factory=lambda: _zeros(6))
    dq: np.ndarray = field(default_factory=lambda: _zeros(6))
    tau: np.ndarray = field(default_factory=lambda: _zeros(6))
    wrench: np.ndarray = field(default_factory=lambda: np.full(6, np.nan))
    gripper: np.ndarray = field(default_factory=lambda: np.full(1, np.nan))


@dataclass
class ArmCommand:
    """A command to the slave.

    ``tau`` is the joint torque to apply (torque-controlled backends such as MuJoCo) or the
    feed-forward effort (HEBI). ``q`` and ``dq`` are position and velocity set-points for backends
    that close their own loops (HEBI); NaN means "no set-point". ``gripper`` is the gripper's command,
    0 open to 1 closed (NaN: none; an arm without a gripper ignores it).
    """

    tau: np.ndarray = field(default_factory=lambda: _zeros(6))
    q: np.ndarray = field(default_factory=lambda: np.full(6, np.nan))
    dq: np.ndarray = field(default_factory=lambda: np.full(6, np.nan))
    gripper: np.ndarray = field(default_factory=lambda: np.full(1, np.nan))


@runtime_checkable
class MasterDevice(Protocol):
    """A haptic master: the real Touch, the simulated Touch or the receiving end of the UDP link."""

    def read(self) -> MasterSample | None:
        """The newest sample, or None if there is none yet."""
        ...

    def write_force(self, force: np.ndarray) -> None:
        """Render ``force`` (N, 3-vector in the master's base frame) at the stylus."""
        ...

    def close(self) -> None:
        """Stop the device; it renders no force afterwards."""
        ...


@runtime_checkable
class Backend(Protocol):
    """A slave arm: the MuJoCo world or the HEBI arm, indistinguishable to the controller."""

    @property
    def dt(self) -> float:
        """Control period in seconds."""
        ...

    def read(self) -> ArmState:
        """The current measured state."""
        ...

    def write(self, command: ArmCommand) -> None:
        """Apply ``command`` until the next write."""
        ...

    def close(self) -> None:
        """Stop commanding the arm."""
        ...

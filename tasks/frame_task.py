"""Frame tasks: drive a frame's position and/or orientation to a target pose in the base frame.

The pose error is split into its two physical parts, both expressed in the base (world) axes:

    e_p = p − p*                         (m)
    e_R = log₃(R R*ᵀ)                    (rad, the rotation vector taking the target to the frame)

With the frame Jacobian in world-aligned axes ``[ṗ; ω] = J v`` (pinocchio ``LOCAL_WORLD_ALIGNED``),
ė_p = J_p v and, since d/dt(R R*ᵀ) = [ω]× R R*ᵀ is a left perturbation, ė_R = Jl⁻¹(e_R) ω with the
inverse left Jacobian Jl⁻¹(φ) = Jr⁻¹(φ)ᵀ = ``pin.Jlog3(exp φ)ᵀ``. So position cost weighs metres
and orientation cost weighs radians, separately (placo's frame task also decouples the two; pink
and mink weigh the coupled ``log6`` instead, which is the same at the target).
"""

from __future__ import annotations

import numpy as np
import pinocchio as pin

from robots.configuration import Configuration, check_vector
from robots.numerics import _mat3_kernel
from robots.numerics.rotations import ROTATION_TOLERANCE
from tasks.task import Task, check_cost, check_rotation

_WORLD_ALIGNED = pin.LOCAL_WORLD_ALIGNED


def _pose_parts(transform: pin.SE3 | np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(translation, rotation) of an ``SE3`` or a 4×4 homogeneous matrix; ValueError if malformed."""
    if isinstance(transform, pin.SE3):
        return np.array(transform.translation), np.array(transform.rotation)
    matrix = np.asarray(transform, dtype=float)
    if matrix.shape != (4, 4):
        raise ValueError(
            f"target transform must be a pinocchio.SE3 or a 4×4 matrix, got shape {matrix.shape}"
        )
    if not np.all(np.isfinite(matrix)) or np.any(matrix[3] != (0.0, 0.0, 0.0, 1.0)):
        raise ValueError(f"target transform must be finite with last row (0, 0, 0, 1), got {matrix}")
    return matrix[:3, 3].copy(), matrix[:3, :3].copy()


class _FrameTaskBase(Task):
    """Shared part of the frame tasks: the frame name, its id once bound, and a cached view of the
    frame placement in the configuration's data (rebound if a different configuration is used)."""

    def __init__(self, frame: str, dim: int, cost: np.ndarray, gain: float, lm_damping: float) -> None:
        if not isinstance(frame, str) or not frame:
            raise ValueError(f"frame must be a non-empty frame name, got {frame!r}")
        super().__init__(dim, cost, gain, lm_damping)
        self.frame = frame
        self._model: pin.Model | None = None
        self._frame_id = -1
        self._data: pin.Data | None = None
        self._position_view = np.zeros(3)
        self._rotation_view = np.eye(3)
        self._target_position = np.zeros(3)
        self._target_rotation_t = np.eye(3)  # R*ᵀ, so that R R*ᵀ is one product
        self._has_target = False

    def bind(self, model: pin.Model) -> None:
        """Resolve the frame name; ValueError naming the known frames if the model lacks it."""
        if not model.existFrame(self.frame):
            known = ", ".join(f.name for f in model.frames)
            raise ValueError(f"{type(self).__name__}: unknown frame {self.frame!r}; the model has: {known}")
        self._model = model
        self._frame_id = model.getFrameId(self.frame)
        self._data = None

    @property
    def frame_id(self) -> int:
        return self._frame_id

    @property
    def has_target(self) -> bool:
        return self._has_target

    @property
    def target_buffers(self) -> tuple[np.ndarray, np.ndarray]:
        """Read-only views of the target p* (3,) and R*ᵀ (3 × 3, row-major): the arrays every
        ``set_target`` refills in place, so a compiled solver binds them once and reads the current
        target at each solve."""
        views = self._target_position.view(), self._target_rotation_t.view()
        for view in views:
            view.setflags(write=False)
        return views

    def writable_target_buffers(self) -> tuple[np.ndarray, np.ndarray]:
        """The target buffers themselves (p* and R*ᵀ, as :attr:`target_buffers`), for a compiled cycle
        that sets the target in place every cycle with ``set_target``'s checks (:mod:`wbc.control.cycle`);
        a target must have been set once."""
        if not self._has_target:
            raise ValueError(f"{type(self).__name__}({self.frame!r}): no target set; call set_target first")
        return self._target_position, self._target_rotation_t

    def _prepare(self, configuration: Configuration) -> None:
        """Bind to the configuration's model and data on first use; fail if no target was set."""
        if self._model is not configuration.model:
            self.bind(configuration.model)
        if self._data is not configuration.data:
            placement = configuration.data.oMf[self._frame_id]
            self._position_view = placement.translation  # views that follow every kinematics update
            self._rotation_view = placement.rotation
            self._data = configuration.data
        if not self._has_target:
            raise ValueError(f"{type(self).__name__}({self.frame!r}): no target set; call set_target first")

    def set_target_from_configuration(self, configuration: Configuration) -> None:
        """Target the frame's current pose in ``configuration``."""
        if self._model is not configuration.model:
            self.bind(configuration.model)
        self.set_target_transform(configuration.get_transform(self._frame_id))

    def set_target_transform(self, transform: pin.SE3 | np.ndarray) -> None:
        """Set the target from an ``SE3`` or 4×4 matrix (base frame); ValueError if not a proper pose."""
        position, rotation = _pose_parts(transform)
        self._store_target(
            check_vector(position, 3, "target position"), check_rotation(rotation, "target rotation")
        )

    def _store_target(self, position: np.ndarray | None, rotation: np.ndarray | None) -> None:
        if position is not None:
            self._target_position[:] = position
        if rotation is not None:
            self._target_rotation_t[:] = rotation.T
        self._has_target = True

    @property
    def target(self) -> pin.SE3:
        """The target pose (a copy)."""
        return pin.SE3(self._target_rotation_t.T.copy(), self._target_position.copy())

    def _frame_jacobian(self, configuration: Configuration) -> np.ndarray:
        return pin.getFrameJacobian(configuration.model, configuration.data, self._frame_id, _WORLD_ALIGNED)


class FrameTask(_FrameTaskBase):
    """Full pose task: ``e = [p − p*; log₃(R R*ᵀ)]`` (6-D, base axes), position cost in 1/m and
    orientation cost in 1/rad (each a scalar or three values).

    ``lm_damping`` defaults to 1: the Levenberg–Marquardt term that keeps the joints from chattering at
    an unreachable target (as pink's ``FrameTask.lm_damping``, "helps when targets are infeasible";
    tests/test_ik.py shows the chatter without it).
    """

    def __init__(
        self,
        frame: str,
        position_cost: float | np.ndarray,
        orientation_cost: float | np.ndarray,
        gain: float = 1.0,
        lm_damping: float = 1.0,
    ) -> None:
        cost = np.concatenate(
            [check_cost(position_cost, 3, "FrameTask.position_cost"),
             check_cost(orientation_cost, 3, "FrameTask.orientation_cost")]
        )  # fmt: skip
        super().__init__(frame, 6, cost, gain, lm_damping)

    def set_target(self, position: np.ndarray, rotation: np.ndarray) -> None:
        """Target position (3,) in m and rotation (3×3) in the base frame; ValueError (target unchanged)
        unless finite and a proper rotation. A target arrives every cycle, so a valid one is checked and
        stored in one compiled call (``store_pose``, the checks of ``check_vector`` and ``check_rotation``);
        those two say what is wrong with an invalid one."""
        stored = _mat3_kernel.store_pose(
            position, rotation, self._target_position, self._target_rotation_t, ROTATION_TOLERANCE
        )
        if stored:
            self._has_target = True
            return
        self._store_target(
            check_vector(position, 3, "FrameTask target position"),
            check_rotation(rotation, "FrameTask target rotation"),
        )

    def compute_error(self, configuration: Configuration) -> np.ndarray:
        self._prepare(configuration)
        error = np.empty(6)
        error[:3] = self._position_view - self._target_position
        error[3:] = pin.log3(self._rotation_view @ self._target_rotation_t)
        return error

    def compute_jacobian(self, configuration: Configuration) -> np.ndarray:
        self._prepare(configuration)
        J = self._frame_jacobian(configuration)
        J[3:] = pin.Jlog3(self._rotation_view @ self._target_rotation_t).T @ J[3:]
        return J


class PositionTask(_FrameTaskBase):
    """Position-only task: ``e = p − p*`` (m, base axes), ``J = J_p`` (world-aligned linear rows)."""

    def __init__(
        self, frame: str, cost: float | np.ndarray, gain: float = 1.0, lm_damping: float = 1.0
    ) -> None:
        super().__init__(frame, 3, cost, gain, lm_damping)

    def set_target(self, position: np.ndarray) -> None:
        """Target position (3,) in m, base frame; ValueError (target unchanged) unless finite."""
        self._store_target(check_vector(position, 3, "PositionTask target position"), None)

    def compute_error(self, configuration: Configuration) -> np.ndarray:
        self._prepare(configuration)
        return self._position_view - self._target_position

    def compute_jacobian(self, configuration: Configuration) -> np.ndarray:
        self._prepare(configuration)
        return self._frame_jacobian(configuration)[:3].copy()


class OrientationTask(_FrameTaskBase):
    """Orientation-only task: ``e = log₃(R R*ᵀ)`` (rad, base axes), ``J = Jlog3(R R*ᵀ)ᵀ J_ω``."""

    def __init__(
        self, frame: str, cost: float | np.ndarray, gain: float = 1.0, lm_damping: float = 1.0
    ) -> None:
        super().__init__(frame, 3, cost, gain, lm_damping)

    def set_target(self, rotation: np.ndarray) -> None:
        """Target rotation (3×3, base frame); ValueError (target unchanged) unless a proper rotation."""
        self._store_target(None, check_rotation(rotation, "OrientationTask target rotation"))

    def compute_error(self, configuration: Configuration) -> np.ndarray:
        self._prepare(configuration)
        return pin.log3(self._rotation_view @ self._target_rotation_t)

    def compute_jacobian(self, configuration: Configuration) -> np.ndarray:
        self._prepare(configuration)
        J = self._frame_jacobian(configuration)
        return pin.Jlog3(self._rotation_view @ self._target_rotation_t).T @ J[3:]

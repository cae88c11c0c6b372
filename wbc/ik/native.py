"""The compiled fast path of the differential IK: the QP of :mod:`wbc.ik.differential`, built and
solved in C++.

:class:`NativeIK` takes the same tasks, limits and collision avoidance as
:class:`~wbc.ik.differential.DifferentialIK` and gives the same answer: tests/test_native_ik.py holds the two
to ``AGREEMENT`` = 5e-8 rad/s, about proxqp's own tolerance, with the same statuses and fallbacks.
One ``solve`` is one call into ``wbc.ik._ik_kernel`` (wbc/ik/_ik_kernel.cpp): forward kinematics and
Jacobians (Pinocchio), distances and witness points (coal), the stacked task rows, the velocity box,
the damper rows, the warm-started proxqp solve and the look-ahead check of the step, all without
returning to Python. It reads
``configuration.q`` only: the kernel runs its own kinematics, so the configuration need not be
updated for it.

It covers the built-in parts — ``FrameTask``, ``PositionTask``, ``OrientationTask``, ``PostureTask``,
``DampingTask``; ``VelocityLimit``, ``ConfigurationLimit``, ``AccelerationLimit``; ``CollisionAvoidance``
with box, sphere, cylinder and capsule geoms — and refuses anything else with a TypeError that points
to ``DifferentialIK`` (a task of your own runs there, on the same QP). Task targets are read straight
from the tasks' buffers at every solve; changed costs, gains or damping are picked up at the next solve.
"""

from __future__ import annotations

from collections.abc import Sequence

import coal
import numpy as np
import pinocchio as pin  # noqa: F401 — loads the Pinocchio and coal libraries the kernel links

from robots.configuration import Configuration
from tasks.collision import (
    GJK_TOLERANCE,
    LOOKAHEAD_ROUNDS,
    LOOKAHEAD_ROWS,
    LOOKAHEAD_TOLERANCE,
    MIN_ROW_NORM,
    CollisionAvoidance,
)
from tasks.frame_task import FrameTask, OrientationTask, PositionTask
from tasks.limits import AccelerationLimit, ConfigurationLimit, VelocityLimit
from tasks.posture_task import DampingTask, PostureTask
from tasks.task import Task
from wbc.ik import _ik_kernel
from wbc.ik.differential import (
    ACTIVE_TOLERANCE,
    COLD_ITERATIONS,
    PRIMAL_INFEASIBILITY,
    WARM_ITERATIONS,
    BoxLimit,
    IKInfo,
    IKResult,
    IKStatus,
    check_dt,
    check_problem,
)

#: Kernel codes (wbc/ik/_ik_kernel.cpp enums) of the supported parts.
_FRAME_TASKS = {FrameTask: 0, PositionTask: 1, OrientationTask: 2}
_JOINT_TASKS = {PostureTask: 3, DampingTask: 4}
_STATUSES = (IKStatus.SOLVED, IKStatus.INFEASIBLE, IKStatus.SOLVER_FAILED, IKStatus.NON_FINITE)
_NO_ARRAY = np.zeros(0)
#: How closely NativeIK's velocity matches DifferentialIK's on the same QP (equal to 1e-12), rad/s.
#: proxqp stops at eps_abs = 1e-8, so where the two take different iteration paths (a thin relaxed
#: box: 2 against 4 iterations) they agree to about that, not to rounding: measured 1e-13 on all but
#: one step of 6000, 7.6e-9 on that one.
AGREEMENT = 5e-8


def _shape(geometry: coal.CollisionGeometry) -> tuple[int, np.ndarray]:
    """Kernel code and sizes of a coal primitive (box: full extents; cylinder, capsule: radius, length)."""
    if isinstance(geometry, coal.Box):
        return 0, 2.0 * np.asarray(geometry.halfSide, dtype=float)
    if isinstance(geometry, coal.Sphere):
        return 1, np.array([geometry.radius])
    if isinstance(geometry, coal.Cylinder):
        return 2, np.array([geometry.radius, 2.0 * geometry.halfLength])
    if isinstance(geometry, coal.Capsule):
        return 3, np.array([geometry.radius, 2.0 * geometry.halfLength])
    raise TypeError(
        f"NativeIK handles box, sphere, cylinder and capsule geoms, not {type(geometry).__name__}; "
        "use wbc.ik.differential.DifferentialIK"
    )


class _KernelInfo(IKInfo):
    """IKInfo whose active sets the kernel reported: a bit mask of the joints on a velocity bound and
    the names of the pairs whose damper rows are active."""

    __slots__ = ("_joint_mask", "_active_pairs")

    def __init__(
        self, iterations: int, rows: int, min_distance: float, reason: str, relaxed: bool, lookahead_rows: int
    ) -> None:
        super().__init__(iterations, rows, min_distance, reason, relaxed, lookahead_rows=lookahead_rows)
        self._joint_mask = 0
        self._active_pairs: tuple[str, ...] = ()

    @property
    def active_joint_bounds(self) -> tuple[int, ...]:
        mask = self._joint_mask
        return tuple(j for j in range(mask.bit_length()) if mask >> j & 1)

    @property
    def active_collision_pairs(self) -> tuple[str, ...]:
        return self._active_pairs


class NativeIK:
    """The differential IK of :class:`~wbc.ik.differential.DifferentialIK` (same arguments but
    ``qp_solver``: the kernel always uses proxqp), compiled; see the module docstring."""

    def __init__(
        self,
        configuration: Configuration,
        tasks: Sequence[Task],
        limits: Sequence[BoxLimit] = (),
        collision: CollisionAvoidance | None = None,
        regularization: float = 1e-12,
        eps_abs: float = 1e-8,
    ) -> None:
        check_problem(configuration, tasks, limits, regularization, eps_abs)
        model = configuration.model
        self.model = model
        self.tasks = tuple(tasks)
        self.limits = tuple(limits)
        self.collision = collision
        self.nv = model.nv
        self.n_rows = collision.max_rows + LOOKAHEAD_ROWS if collision is not None else 0
        kernel = _ik_kernel.IKKernel(
            model.saveToString(), regularization, eps_abs, WARM_ITERATIONS, COLD_ITERATIONS,
            PRIMAL_INFEASIBILITY, ACTIVE_TOLERANCE,
        )  # fmt: skip
        for task in self.tasks:
            kind = type(task)
            if kind in _FRAME_TASKS:
                kernel.add_frame_task(
                    _FRAME_TASKS[kind], task.frame_id, task._target_position, task._target_rotation_t
                )
            elif kind in _JOINT_TASKS:
                kernel.add_joint_task(_JOINT_TASKS[kind], getattr(task, "_target", _NO_ARRAY))
            else:
                raise TypeError(
                    f"NativeIK runs the built-in tasks only; {kind.__name__} needs "
                    "wbc.ik.differential.DifferentialIK"
                )
        for limit in self.limits:
            kind = type(limit)
            if kind is VelocityLimit:
                kernel.add_limit(0, False, limit.bounds, _NO_ARRAY, 1.0)
            elif kind is ConfigurationLimit:
                kernel.add_limit(1, False, limit.q_bounds, _NO_ARRAY, limit.gain)
            elif kind is AccelerationLimit:
                kernel.add_limit(2, True, np.zeros((2, 0)), limit.acceleration, 1.0)
            else:
                raise TypeError(
                    f"NativeIK runs the built-in limits only; {kind.__name__} needs "
                    "wbc.ik.differential.DifferentialIK"
                )
        if collision is not None:
            self._add_collision(kernel, collision)
        kernel.finalize()
        self._kernel = kernel
        self._revision = -1
        self._targets_ready = False
        self._v = np.zeros(self.nv)
        self._box = np.zeros((2, self.nv))  # the last step's velocity box
        kernel.bind_outputs(self._v, self._box)

    @staticmethod
    def _add_collision(kernel: _ik_kernel.IKKernel, collision: CollisionAvoidance) -> None:
        """Hand the kernel every geom (robot and obstacles), the pairs, their joint masks and motion
        bounds, and the damper constants: the same pairs as ``collision``, with their own state."""
        for geom in collision.geometry_model.geometryObjects:
            shape, size = _shape(geom.geometry)
            kernel.add_geometry(
                geom.name, shape, size, geom.parentJoint, geom.parentFrame, geom.placement.homogeneous
            )
        masks = collision._masks
        kernel.set_collision(
            list(collision.pairs), masks[0], masks[1], collision._approach, collision.safety_distance,
            collision.influence_distance, collision.approach_speed, collision.max_rows, GJK_TOLERANCE,
            MIN_ROW_NORM, LOOKAHEAD_ROUNDS, LOOKAHEAD_ROWS, LOOKAHEAD_TOLERANCE,
        )  # fmt: skip

    @property
    def row_pairs(self) -> np.ndarray:
        """The collision pair (index into ``collision.pairs``) of each of the last step's rows."""
        return np.array(self._kernel.row_pairs(), dtype=np.intp)

    @property
    def previous_velocity(self) -> np.ndarray:
        """The last velocity returned (a copy); the acceleration limit is relative to it."""
        return self._kernel.previous_velocity()

    def reset(self, velocity: np.ndarray | None = None) -> None:
        """Forget the previous step: set the velocity the acceleration limit starts from (default 0)."""
        if velocity is None:
            self._kernel.reset(np.zeros(self.nv))
            return
        velocity = np.asarray(velocity, dtype=float)
        if velocity.shape != (self.nv,) or not np.all(np.isfinite(velocity)):
            raise ValueError(f"velocity must be {self.nv} finite numbers, got {velocity!r}")
        self._kernel.reset(velocity)

    def compute_qp(
        self, configuration: Configuration, dt: float
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """The QP of the next step without solving it, ``(H, g, box, G, h)`` (see DifferentialIK)."""
        check_dt(dt)
        self._prepare(configuration)
        return self._kernel.compute_qp(configuration.q, dt)

    def solve(self, configuration: Configuration, dt: float) -> IKResult:
        """The joint velocity for the next ``dt`` seconds from ``configuration.q``."""
        check_dt(dt)
        self._prepare(configuration)
        status, iterations, rows, min_distance, relaxed, extra, joints, active_rows = self._kernel.solve(
            configuration.q, dt
        )
        if status:
            info = _KernelInfo(iterations, rows, min_distance, self._kernel.fallback_reason, relaxed, extra)
            return IKResult(np.zeros(self.nv), _STATUSES[status], info)
        info = _KernelInfo(iterations, rows, min_distance, "", relaxed, extra)
        info._joint_mask = joints
        if active_rows:
            pairs = self._kernel.row_pairs()
            names = self.collision.pair_names
            info._active_pairs = tuple(names[pairs[k]] for k in range(rows) if active_rows >> k & 1)
        return IKResult(self._v.copy(), IKStatus.SOLVED, info)

    def _prepare(self, configuration: Configuration) -> None:
        """Check the model, re-send changed task weights, and (until they all have one) the targets."""
        if configuration.model is not self.model:
            raise ValueError("configuration belongs to a different model than this solver")
        if Task.revision != self._revision:
            for index, task in enumerate(self.tasks):
                self._kernel.set_task_weights(index, task.cost, task.gain, task.lm_damping)
            self._revision = Task.revision
        if not self._targets_ready:
            for task in self.tasks:
                if not (isinstance(task, DampingTask) or task._has_target):
                    raise ValueError(f"{type(task).__name__}: no target set; call set_target first")
            self._targets_ready = True

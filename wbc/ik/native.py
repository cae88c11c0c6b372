"""The differential IK (:mod:`wbc.ik.differential`), built and solved in C++: :class:`NativeIK`.

One ``solve`` is one call into ``wbc.ik._ik_kernel`` (wbc/ik/_ik_kernel.cpp): forward kinematics and
Jacobians (Pinocchio), distances and witness points (coal), the stacked task rows, the velocity box,
the damper rows, the warm-started proxqp solve and the look-ahead check of the step, all without
returning to Python.

The built-in parts are computed in the kernel: ``FrameTask``, ``PositionTask``, ``OrientationTask``,
``PostureTask``, ``DampingTask``; ``VelocityLimit``, ``ConfigurationLimit``, ``AccelerationLimit``;
``CollisionAvoidance`` with box, sphere, cylinder and capsule geoms. For them the kernel reads
``configuration.q`` only and runs its own kinematics, so the configuration need not be updated for it.
Task targets are read straight from the tasks' buffers (:attr:`tasks.FrameTask.target_buffers`,
:attr:`tasks.PostureTask.target_buffer`) at every solve; a task's changed cost, gain or damping is
re-sent at the next solve (its :attr:`tasks.Task.revision` moved).

Parts written in Python join the same QP (the hook):

- a task — any other :class:`tasks.Task`, subclasses of the built-ins included — adds its weighted rows:
  before each kernel call its ``fill_weighted_rows(configuration, A, b)`` (by default A = W J from
  ``compute_jacobian``, b = α W e from ``compute_error``, μ = λ‖b‖²) writes into buffers the kernel
  stacks with its own rows;
- a box limit (``velocity_bounds(configuration, dt, previous_velocity)``, optionally ``soft``) adds its
  box, intersected in its place in the limits' priority order;
- an inequality limit (``compute_qp_inequalities(configuration, dt)`` → ``(G, h)``, see
  :class:`wbc.ik.differential.InequalityLimit`) adds its rows G v ≤ h after the collision rows.

Those read the configuration's kinematics (``configuration.data``, computed once per q), and are
evaluated once per ``solve``, before the kernel runs: an error they raise leaves the solver unchanged.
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
    InequalityLimit,
    check_dt,
    check_problem,
    read_box,
    read_inequalities,
)

_TASK_KINDS = _ik_kernel.TaskKind.__members__
_LIMIT_KINDS = _ik_kernel.LimitKind.__members__
_SHAPE_KINDS = _ik_kernel.ShapeKind.__members__
#: The built-in parts the kernel computes itself, each paired with the kernel's code of its class name.
FRAME_TASKS = {kind: _TASK_KINDS[kind.__name__] for kind in (FrameTask, PositionTask, OrientationTask)}
JOINT_TASKS = {kind: _TASK_KINDS[kind.__name__] for kind in (PostureTask, DampingTask)}
BOX_LIMITS = {
    kind: _LIMIT_KINDS[kind.__name__] for kind in (VelocityLimit, ConfigurationLimit, AccelerationLimit)
}
SHAPES = {kind: _SHAPE_KINDS[kind.__name__] for kind in (coal.Box, coal.Sphere, coal.Cylinder, coal.Capsule)}
#: The kernel's status codes, paired with IKStatus by member name.
STATUSES = {int(_ik_kernel.Status.__members__[status.name]): status for status in IKStatus}
_NO_ARRAY = np.zeros(0)


def _shape(geometry: coal.CollisionGeometry) -> tuple[_ik_kernel.ShapeKind, np.ndarray]:
    """Kernel code and sizes of a coal primitive (box: full extents; cylinder, capsule: radius, length)."""
    kind = SHAPES.get(type(geometry))
    if kind is None:
        raise TypeError(
            f"NativeIK handles box, sphere, cylinder and capsule geoms, not {type(geometry).__name__}"
        )
    if isinstance(geometry, coal.Box):
        return kind, 2.0 * np.asarray(geometry.halfSide, dtype=float)
    if isinstance(geometry, coal.Sphere):
        return kind, np.array([geometry.radius])
    return kind, np.array([geometry.radius, 2.0 * geometry.halfLength])


class NativeIK:
    """The differential IK for one robot (see the module docstring and :mod:`wbc.ik.differential`).

    ``tasks``: the objective. ``limits``: box limits in priority order (earlier wins a conflict; put the
    velocity limit first) and inequality limits. ``collision``: velocity-damper rows.
    ``regularization`` ε keeps H positive definite; ``eps_abs`` is proxqp's accuracy.
    """

    def __init__(
        self,
        configuration: Configuration,
        tasks: Sequence[Task],
        limits: Sequence[BoxLimit | InequalityLimit] = (),
        collision: CollisionAvoidance | None = None,
        regularization: float = 1e-12,
        eps_abs: float = 1e-8,
    ) -> None:
        capacities = check_problem(configuration, tasks, limits, regularization, eps_abs)
        model = configuration.model
        self.model = model
        self.tasks = tuple(tasks)
        self.limits = tuple(limits)
        self.collision = collision
        self.nv = nv = model.nv
        self.n_rows = collision.max_rows + LOOKAHEAD_ROWS if collision is not None else 0
        kernel = _ik_kernel.IKKernel(
            model.saveToString(), regularization, eps_abs, WARM_ITERATIONS, COLD_ITERATIONS,
            PRIMAL_INFEASIBILITY, ACTIVE_TOLERANCE,
        )  # fmt: skip
        # The built-in tasks (index, task) whose weights the kernel holds, and the buffers of the parts
        # written in Python, filled before each kernel call.
        self._weighted: list[tuple[int, Task]] = []
        self._custom_tasks: list[tuple[Task, np.ndarray, np.ndarray, np.ndarray]] = []
        self._custom_boxes: list[tuple[BoxLimit, np.ndarray]] = []
        self._custom_rows: list[tuple[InequalityLimit, np.ndarray, np.ndarray]] = []
        for index, task in enumerate(self.tasks):
            kind = type(task)
            if kind in FRAME_TASKS:
                kernel.add_frame_task(FRAME_TASKS[kind], task.frame_id, *task.target_buffers)
            elif kind in JOINT_TASKS:
                target = task.target_buffer if kind is PostureTask else _NO_ARRAY
                kernel.add_joint_task(JOINT_TASKS[kind], target)
            else:
                rows, offsets, damping = np.zeros((task.dim, nv)), np.zeros(task.dim), np.zeros(1)
                kernel.add_custom_task(rows, offsets, damping)
                self._custom_tasks.append((task, rows, offsets, damping))
                continue
            self._weighted.append((index, task))
        for limit, capacity in zip(self.limits, capacities, strict=True):
            kind = type(limit)
            if kind is VelocityLimit:
                kernel.add_limit(BOX_LIMITS[kind], False, limit.bounds, _NO_ARRAY, 1.0)
            elif kind is ConfigurationLimit:
                kernel.add_limit(BOX_LIMITS[kind], False, limit.q_bounds, _NO_ARRAY, limit.gain)
            elif kind is AccelerationLimit:
                kernel.add_limit(BOX_LIMITS[kind], True, np.zeros((2, 0)), limit.acceleration, 1.0)
            elif capacity == 0:
                bounds = np.zeros((2, nv))
                kernel.add_custom_limit(bool(getattr(limit, "soft", False)), bounds)
                self._custom_boxes.append((limit, bounds))
            else:
                G, h = np.zeros((capacity, nv)), np.full(capacity, np.inf)
                kernel.add_inequality_rows(G, h)
                self._custom_rows.append((limit, G, h))
        if collision is not None:
            self._add_collision(kernel, collision)
        kernel.finalize()
        self._kernel = kernel
        self._python_parts = bool(self._custom_tasks or self._custom_boxes or self._custom_rows)
        self._revisions = [-1] * len(self.tasks)
        self._weight_changes = -1  # Task.weight_changes when the revisions were last read
        self._targets_ready = False
        self._v = np.zeros(nv)
        self._box = np.zeros((2, nv))  # the last step's velocity box
        self._previous = np.zeros(nv)  # the velocity the next step's acceleration limit starts from
        self._previous_view = self._previous.view()  # what the custom box limits are shown of it
        self._previous_view.setflags(write=False)
        kernel.bind_outputs(self._v, self._box, self._previous)

    @staticmethod
    def _add_collision(kernel: _ik_kernel.IKKernel, collision: CollisionAvoidance) -> None:
        """Hand the kernel every geom (robot and obstacles), the pairs, their joint masks and motion
        bounds, and the damper constants: the same pairs as ``collision``, with their own state."""
        for geom in collision.geometry_model.geometryObjects:
            shape, size = _shape(geom.geometry)
            kernel.add_geometry(
                geom.name, shape, size, geom.parentJoint, geom.parentFrame, geom.placement.homogeneous
            )
        first, second = collision.pair_masks
        kernel.set_collision(
            list(collision.pairs), first, second, collision.approach_bounds, collision.safety_distance,
            collision.influence_distance, collision.approach_speed, collision.max_rows, GJK_TOLERANCE,
            MIN_ROW_NORM, LOOKAHEAD_ROUNDS, LOOKAHEAD_ROWS, LOOKAHEAD_TOLERANCE,
        )  # fmt: skip

    @property
    def kernel(self) -> _ik_kernel.IKKernel:
        """The compiled kernel this solver drives, for timing its bare ``solve(q, dt)`` (benchmarks): the
        solver owns its set-up, so calling anything else on it leaves the solver undefined."""
        return self._kernel

    @property
    def row_pairs(self) -> np.ndarray:
        """The collision pair (index into ``collision.pairs``) of each of the last step's rows."""
        return np.array(self._kernel.row_pairs(), dtype=np.intp)

    @property
    def previous_velocity(self) -> np.ndarray:
        """The last velocity returned (a copy); the acceleration limit is relative to it."""
        return self._previous.copy()

    def reset(self, velocity: np.ndarray | None = None) -> None:
        """Forget the previous step: set the velocity the acceleration limit starts from (default 0),
        e.g. the measured q̇ when teleoperation engages."""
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
        """The QP of the next step without solving it, as fresh arrays ``(H, g, box, G, h)``:
        minimise ½vᵀHv + gᵀv s.t. box[0] ≤ v ≤ box[1], G v ≤ h (only the rows in use: the collision
        rows, then the inequality limits' rows)."""
        check_dt(dt)
        self._prepare(configuration, dt)
        return self._kernel.compute_qp(configuration.q, dt)

    def solve(self, configuration: Configuration, dt: float, integrate: bool = False) -> IKResult:
        """The joint velocity for the next ``dt`` seconds from ``configuration.q``; with ``integrate``,
        the configuration moves by it in the same call (``configuration.integrate_inplace(v, dt)``, to the
        bit: q + v dt; unmoved unless solved), as placo's ``solve(True)``."""
        check_dt(dt)
        self._prepare(configuration, dt)
        if integrate:
            outcome = self._kernel.solve(configuration.writable_q(), dt, True)
            configuration.moved()
        else:
            outcome = self._kernel.solve(configuration.q, dt)
        status, iterations, rows, min_distance, relaxed, extra, joints, active_rows = outcome
        if status:
            info = IKInfo(iterations, rows, min_distance, self._kernel.fallback_reason, relaxed, extra)
            return IKResult(np.zeros(self.nv), STATUSES[status], info)
        pairs: tuple[str, ...] = ()
        if active_rows:
            row_pairs = self._kernel.row_pairs()
            names = self.collision.pair_names
            pairs = tuple(names[row_pairs[k]] for k in range(rows) if active_rows >> k & 1)
        info = IKInfo(iterations, rows, min_distance, "", relaxed, extra, joints, pairs)
        return IKResult(self._v.copy(), IKStatus.SOLVED, info)

    def _prepare(self, configuration: Configuration, dt: float) -> None:
        """Check the model and the targets, re-send the weights of the built-in tasks whose revision
        moved, and fill the buffers of the parts written in Python."""
        if configuration.model is not self.model:
            raise ValueError("configuration belongs to a different model than this solver")
        if Task.weight_changes != self._weight_changes:
            self._weight_changes = Task.weight_changes
            revisions = self._revisions
            for index, task in self._weighted:
                if task.revision != revisions[index]:
                    self._kernel.set_task_weights(index, task.cost, task.gain, task.lm_damping)
                    revisions[index] = task.revision
        if not self._targets_ready:
            for task in self.tasks:
                if not task.has_target:
                    raise ValueError(f"{type(task).__name__}: no target set; call set_target first")
            self._targets_ready = True
        if not self._python_parts:
            return
        for task, rows, offsets, damping in self._custom_tasks:
            damping[0] = task.fill_weighted_rows(configuration, rows, offsets)
        for limit, bounds in self._custom_boxes:
            read_box(limit, configuration, dt, self._previous_view, bounds)
        for limit, G, h in self._custom_rows:
            read_inequalities(limit, configuration, dt, G, h)

"""The differential-IK problem: one small QP per control cycle turns task targets into a joint velocity.

Each cycle solves, over the joint velocity v (Δq = v dt),

    minimise   ½ vᵀ H v + (c/dt)ᵀ v        H = Σ_tasks (JᵀW²J + μ I) + ε I,  c = Σ_tasks α JᵀW²e
    subject to lower ≤ v ≤ upper          (joint velocity, position and acceleration limits: one box)
               G v ≤ h                    (collision velocity dampers: up to ``max_rows`` rows, and up to
                                           LOOKAHEAD_ROWS more from the look-ahead check; then the rows
                                           of any inequality limit)

(the tasks' objective in Δq, ½ΔqᵀHΔq + cᵀΔq, divided by dt²). :class:`wbc.ik.native.NativeIK` builds
and solves it in one call of the compiled kernel; ``tests/oracle_ik.py`` builds the same QP in numpy
as a test oracle. This module holds what the two share: the solver settings, the result types, the
limit protocols and the checks of a problem.

With rows in it (collision dampers, inequality limits), the QP is built once and updated in place
every cycle: a ``proxqp`` dense QP with box constraints and a fixed number of general inequality rows
(unused rows are 0·v ≤ +inf), warm-started from the previous solution, eps_abs = 1e-8: proxqp's
default 1e-5 lets the solution miss its optimum and its box (the velocity limits) by that slack, while
1e-8 needs one iteration per cycle where 1e-9 needs two. With none, the box-only QP is solved exactly
by an active set warm-started from the previous working set (wbc/ik/box_qp.hpp).

A solved step is checked against the exact geometry at q ⊕ v dt before it is returned; a pair that
would end it under the safety distance (one witness point does not see a corner turning in) gets a
row linearised there and the QP is solved again (tasks/collision.py, "The look-ahead check").

Soft limits (``AccelerationLimit``, ``soft = True``) yield first: if the QP is infeasible with them
(a collision row or the position limit asks for more deceleration than a_max dt), it is solved
again without them and ``info.relaxed`` says so. A failed solve never moves the arm: the result is
v = 0 with a status saying why, and the next call starts afresh. Bad input (a non-positive dt, a
task without a target, a limit giving the wrong shapes) raises ValueError before anything is changed.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from enum import Enum
from typing import Protocol

import numpy as np

from robots.configuration import Configuration
from tasks.collision import CollisionAvoidance
from tasks.task import Task

#: Iteration budget of the warm-started solve (it needs 1–10 when the step is feasible).
WARM_ITERATIONS = 100
#: Iteration budget of the cold re-solve after a failed warm one (feasible steps need 10–40).
COLD_ITERATIONS = 200
#: proxqp's infeasibility tolerance. Its default 1e-4, and even 1e-6, call thin but feasible steps (a
#: narrow acceleration or velocity box against a collision row) infeasible; at 1e-9 they solve, and
#: a truly infeasible step ends at the iteration budget instead (slower, but rare).
PRIMAL_INFEASIBILITY = 1e-9
#: Constraint-satisfaction tolerance used to flag active constraints and to accept a solution.
ACTIVE_TOLERANCE = 1e-7


class BoxLimit(Protocol):
    """A velocity box (see :mod:`tasks.limits`): a (2, nv) array, row 0 lower, row 1 upper (rad/s).

    A box limit may set ``soft = True``: it then yields to the others when the QP is infeasible."""

    def velocity_bounds(
        self, configuration: Configuration, dt: float, previous_velocity: np.ndarray
    ) -> np.ndarray: ...


class InequalityLimit(Protocol):
    """Linear inequality rows ``G v ≤ h`` on the joint velocity (mink's ``compute_qp_inequalities``).

    ``compute_qp_inequalities(configuration, dt)`` returns ``(G, h)`` — G of shape (m, nv), h of shape
    (m,), or ``(None, None)`` for no rows this cycle — with m at most the limit's ``max_rows`` attribute
    if it has one, else at most the m of its first call (made when a solver is built). Rows it leaves
    out of a cycle are 0·v ≤ +inf; h may hold +inf, never NaN."""

    def compute_qp_inequalities(
        self, configuration: Configuration, dt: float
    ) -> tuple[np.ndarray | None, np.ndarray | None]: ...


class IKStatus(Enum):
    """Outcome of one solve; every status but SOLVED returns v = 0."""

    SOLVED = "solved"
    INFEASIBLE = "infeasible"  # the constraints admit no velocity (e.g. a collision row that cannot be met)
    SOLVER_FAILED = "solver_failed"  # the QP solver stopped without a solution
    NON_FINITE = "non_finite"  # NaN/inf in the objective (a task), a limit or the solver's answer


class IKInfo:
    """Diagnostics of one solve: solver ``iterations``, the number of ``collision_rows``, the closest
    distance among those pairs (``min_distance``, inf if none), the ``fallback_reason`` of a failed
    solve, whether the soft (acceleration) limits had to be ``relaxed`` to find a step, how many
    ``lookahead_rows`` the look-ahead check added (they count in ``collision_rows``), the joints whose
    velocity sits on a box bound (``active_joint_bounds``, from the bit mask ``joint_mask``) and the
    collision pairs (``"geom_a|geom_b"``) whose rows hold with equality (``active_collision_pairs``),
    both to ACTIVE_TOLERANCE."""

    __slots__ = ("iterations", "collision_rows", "min_distance", "fallback_reason", "relaxed",
                 "lookahead_rows", "joint_mask", "active_collision_pairs")  # fmt: skip

    def __init__(
        self,
        iterations: int,
        collision_rows: int = 0,
        min_distance: float = math.inf,
        fallback_reason: str = "",
        relaxed: bool = False,
        lookahead_rows: int = 0,
        joint_mask: int = 0,
        active_collision_pairs: tuple[str, ...] = (),
    ) -> None:
        self.iterations = iterations
        self.collision_rows = collision_rows
        self.min_distance = min_distance
        self.fallback_reason = fallback_reason
        self.relaxed = relaxed
        self.lookahead_rows = lookahead_rows
        self.joint_mask = joint_mask
        self.active_collision_pairs = active_collision_pairs

    @property
    def active_joint_bounds(self) -> tuple[int, ...]:
        """Indices of the joints whose velocity sits on its box bound (to ACTIVE_TOLERANCE)."""
        mask = self.joint_mask
        return tuple(j for j in range(mask.bit_length()) if mask >> j & 1)

    def __repr__(self) -> str:
        return (
            f"IKInfo(iterations={self.iterations}, collision_rows={self.collision_rows}, "
            f"min_distance={self.min_distance:.4g}, active_joint_bounds={self.active_joint_bounds}, "
            f"active_collision_pairs={self.active_collision_pairs}, lookahead_rows={self.lookahead_rows}, "
            f"relaxed={self.relaxed}, "
            f"fallback_reason={self.fallback_reason!r})"
        )


@dataclass(slots=True)
class IKResult:
    """The joint velocity (rad/s) to apply for dt, the status, and diagnostics."""

    v: np.ndarray
    status: IKStatus
    info: IKInfo

    @property
    def ok(self) -> bool:
        return self.status is IKStatus.SOLVED


def check_problem(
    configuration: Configuration,
    tasks: Sequence[Task],
    limits: Sequence[BoxLimit | InequalityLimit],
    regularization: float,
    eps_abs: float,
) -> tuple[int, ...]:
    """Validate a solver's problem and bind its tasks to the model; ValueError (or TypeError for an
    object that is no task or limit) naming what is wrong. Returns each limit's row capacity: 0 for a
    box limit, the most rows an inequality limit may give (see :class:`InequalityLimit`)."""
    if not tasks:
        raise ValueError("the IK needs at least one task")
    if not (math.isfinite(regularization) and regularization >= 0):
        raise ValueError(f"regularization must be finite and non-negative, got {regularization}")
    if not (math.isfinite(eps_abs) and 0 < eps_abs <= 1e-8):
        raise ValueError(f"eps_abs must be in (0, 1e-8], got {eps_abs}")
    model = configuration.model
    for task in tasks:
        if not isinstance(task, Task):
            raise TypeError(f"{type(task).__name__} is not a task: subclass tasks.Task")
        task.bind(model)
    capacities = []
    for limit in limits:
        name = type(limit).__name__
        if isinstance(limit, CollisionAvoidance):
            raise TypeError("CollisionAvoidance goes in the solver's collision argument, not in limits")
        if hasattr(limit, "velocity_bounds"):
            bounds = np.asarray(limit.velocity_bounds(configuration, 1.0, np.zeros(model.nv)))
            if bounds.shape != (2, model.nv):
                raise ValueError(
                    f"{name}.velocity_bounds must give shape (2, {model.nv}), got {bounds.shape}"
                )
            capacities.append(0)
        elif hasattr(limit, "compute_qp_inequalities"):
            capacity = getattr(limit, "max_rows", None)
            if capacity is None:
                G, _ = limit.compute_qp_inequalities(configuration, 1.0)
                capacity = 0 if G is None else len(G)
            if not (isinstance(capacity, int) and capacity >= 1):
                raise ValueError(
                    f"{name}: an inequality limit needs at least one row (max_rows), got {capacity}"
                )
            capacities.append(capacity)
        else:
            raise TypeError(f"{name} is not a limit: give it velocity_bounds or compute_qp_inequalities")
    return tuple(capacities)


def read_box(
    limit: BoxLimit, configuration: Configuration, dt: float, previous_velocity: np.ndarray, out: np.ndarray
) -> None:
    """``limit``'s box for this step into ``out`` (2, nv); ValueError naming the limit on a wrong shape."""
    bounds = limit.velocity_bounds(configuration, dt, previous_velocity)
    if np.shape(bounds) != out.shape:
        raise ValueError(
            f"{type(limit).__name__}.velocity_bounds must give shape {out.shape}, got {np.shape(bounds)}"
        )
    out[:] = bounds


def read_inequalities(
    limit: InequalityLimit, configuration: Configuration, dt: float, G: np.ndarray, h: np.ndarray
) -> None:
    """``limit``'s rows for this step into ``G`` (capacity × nv) and ``h`` (capacity,), the rows it does
    not use set to 0·v ≤ +inf; ValueError naming the limit if it gives the wrong shapes or too many rows."""
    rows, bound = limit.compute_qp_inequalities(configuration, dt)
    count = 0
    if rows is not None:
        rows, bound = np.asarray(rows, dtype=float), np.asarray(bound, dtype=float)
        count = len(rows)
        if rows.shape != (count, G.shape[1]) or bound.shape != (count,) or count > len(h):
            raise ValueError(
                f"{type(limit).__name__}.compute_qp_inequalities must give G (m, {G.shape[1]}) and h (m,) "
                f"with m ≤ {len(h)}, got {rows.shape} and {bound.shape}"
            )
        G[:count] = rows
        h[:count] = bound
    G[count:] = 0.0
    h[count:] = math.inf


def check_dt(dt: float) -> None:
    """ValueError unless ``dt`` is a positive finite number of seconds."""
    try:
        valid = 0.0 < dt < math.inf  # False for NaN
    except TypeError:
        valid = False
    if not valid:
        raise ValueError(f"dt must be a positive finite number of seconds, got {dt!r}")

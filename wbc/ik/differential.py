"""Whole-arm differential IK: one small QP per control cycle turns task targets into a joint velocity.

Each cycle solves, over the joint velocity v (Δq = v dt),

    minimise   ½ vᵀ H v + (c/dt)ᵀ v        H = Σ_tasks (JᵀW²J + μ I) + ε I,  c = Σ_tasks α JᵀW²e
    subject to lower ≤ v ≤ upper          (joint velocity, position and acceleration limits: one box)
               G v ≤ h                    (collision velocity dampers: up to ``max_rows`` rows, and up to
                                           LOOKAHEAD_ROWS more from the look-ahead check)

(the tasks' objective in Δq, ½ΔqᵀHΔq + cᵀΔq, divided by dt²). The QP is built once and updated in
place every cycle:

- fast path (``qp_solver=None``): a ``proxsuite.proxqp.dense.QP`` with box constraints and a fixed
  number of general inequality rows (unused rows are 0·v ≤ +inf), warm-started from the previous
  solution, eps_abs = 1e-8 (peers.md: 1e-5 costs 7× accuracy and overshoots velocity limits; 1e-8
  needs one iteration per cycle where 1e-9 needs two);
- generic path (``qp_solver="daqp"``, ``"proxqp"``, ``"quadprog"``, …): the same matrices through
  ``qpsolvers.solve_problem``.

A solved step is checked against the exact geometry at q ⊕ v dt before it is returned; a pair that
would end it under the safety distance (one witness point does not see a corner turning in) gets a
row linearised there and the QP is solved again (tasks/collision.py, "The look-ahead check").

Soft limits (``AccelerationLimit``, ``soft = True``) yield first: if the QP is infeasible with them
(a collision row or the position limit asks for more deceleration than a_max dt), it is solved
again without them and ``info.relaxed`` says so. A failed solve never moves the arm: the result is
v = 0 with a status saying why, and the next call starts afresh. Bad input (a non-positive dt, a
task without a target) raises ValueError before anything is changed.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from enum import Enum
from typing import Protocol

import numpy as np
import pinocchio as pin
import qpsolvers
from proxsuite import proxqp

from robots.configuration import Configuration
from tasks.collision import LOOKAHEAD_ROUNDS, LOOKAHEAD_ROWS, CollisionAvoidance
from tasks.task import Task, diagonal_view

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
    """A velocity box (see :mod:`tasks.limits`): a (2, nv) array, row 0 lower, row 1 upper (rad/s)."""

    def velocity_bounds(
        self, configuration: Configuration, dt: float, previous_velocity: np.ndarray
    ) -> np.ndarray: ...


class IKStatus(Enum):
    """Outcome of one solve; every status but SOLVED returns v = 0."""

    SOLVED = "solved"
    INFEASIBLE = "infeasible"  # the constraints admit no velocity (e.g. a collision row that cannot be met)
    SOLVER_FAILED = "solver_failed"  # the QP solver stopped without a solution
    NON_FINITE = "non_finite"  # NaN/inf in the objective (a task) or in the solver's answer


class IKInfo:
    """Diagnostics of one solve: solver ``iterations``, the number of ``collision_rows``, the closest
    distance among those pairs (``min_distance``, inf if none), the ``fallback_reason`` of a failed
    solve, whether the soft (acceleration) limits had to be ``relaxed`` to find a step, how many
    ``lookahead_rows`` the look-ahead check added (they count in ``collision_rows``), and — computed
    on first access from a snapshot of the solution, the box and the rows — the joints at a velocity
    bound and the collision pairs (``"geom_a|geom_b"``) whose rows are active."""

    __slots__ = ("iterations", "collision_rows", "min_distance", "fallback_reason", "relaxed",
                 "lookahead_rows", "_v", "_box", "_rows", "_pairs", "_names")  # fmt: skip

    def __init__(
        self,
        iterations: int,
        collision_rows: int = 0,
        min_distance: float = math.inf,
        fallback_reason: str = "",
        relaxed: bool = False,
        v: np.ndarray | None = None,
        box: np.ndarray | None = None,
        rows: np.ndarray | None = None,
        pairs: np.ndarray | None = None,
        names: tuple[str, ...] = (),
        lookahead_rows: int = 0,
    ) -> None:
        self.iterations = iterations
        self.collision_rows = collision_rows
        self.min_distance = min_distance
        self.fallback_reason = fallback_reason
        self.relaxed = relaxed
        self.lookahead_rows = lookahead_rows
        self._v, self._box = v, box  # solution and [lower; upper]
        self._rows = rows  # [G v; h] of the collision rows
        self._pairs, self._names = pairs, names

    @property
    def active_joint_bounds(self) -> tuple[int, ...]:
        """Indices of the joints whose velocity sits on its box bound (to ACTIVE_TOLERANCE)."""
        if self._v is None:
            return ()
        lower, upper, tol = self._box[0], self._box[1], ACTIVE_TOLERANCE
        at_bound = (self._v <= lower + tol * (1 + np.abs(lower))) | (
            self._v >= upper - tol * (1 + np.abs(upper))
        )
        return tuple(int(i) for i in np.flatnonzero(at_bound))

    @property
    def active_collision_pairs(self) -> tuple[str, ...]:
        """Names of the collision pairs whose damper row holds with equality (to ACTIVE_TOLERANCE)."""
        if self._rows is None:
            return ()
        Gv, h = self._rows
        active = Gv >= h - ACTIVE_TOLERANCE * (1 + np.abs(h))
        return tuple(self._names[p] for p in self._pairs[active].tolist())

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


class DifferentialIK:
    """The QP differential IK for one robot (see the module docstring).

    ``limits`` are box limits in priority order (earlier wins a conflict; put the velocity limit
    first). ``collision`` adds velocity-damper rows. ``regularization`` ε keeps H positive definite.
    ``qp_solver`` None is the fast path; a qpsolvers name selects the generic path.
    """

    def __init__(
        self,
        configuration: Configuration,
        tasks: Sequence[Task],
        limits: Sequence[BoxLimit] = (),
        collision: CollisionAvoidance | None = None,
        qp_solver: str | None = None,
        regularization: float = 1e-12,
        eps_abs: float = 1e-8,
    ) -> None:
        if qp_solver is not None and qp_solver not in qpsolvers.available_solvers:
            raise ValueError(
                f"unknown qp_solver {qp_solver!r}; installed: {', '.join(qpsolvers.available_solvers)}"
            )
        model = configuration.model
        check_problem(configuration, tasks, limits, regularization, eps_abs)
        self.model = model
        self.tasks = tuple(tasks)
        self.limits = tuple(limits)
        self._hard_limits = tuple(limit for limit in self.limits if not getattr(limit, "soft", False))
        self.collision = collision
        self.qp_solver = qp_solver
        self.regularization = regularization
        self.eps_abs = eps_abs
        n = model.nv
        self.nv = n
        self.n_rows = collision.max_rows + LOOKAHEAD_ROWS if collision is not None else 0

        # Stacked weighted task rows: ½‖A Δq + b‖² summed over the tasks.
        offsets = np.cumsum([0] + [task.dim for task in self.tasks])
        self._A = np.zeros((int(offsets[-1]), n))
        self._b = np.zeros(int(offsets[-1]))
        self._task_rows = tuple(
            (task, self._A[lo:hi], self._b[lo:hi])
            for task, lo, hi in zip(self.tasks, offsets, offsets[1:], strict=False)
        )
        self._H = np.zeros((n, n))
        self._H_diagonal = diagonal_view(self._H)
        self._c = np.zeros(n)
        self._box = np.empty((2, n))
        self._lower, self._upper = self._box[0], self._box[1]
        self._clip = np.empty((2, n))
        self._G = np.zeros((self.n_rows, n))
        self._h = np.full(self.n_rows, np.inf)
        self._l = np.full(self.n_rows, -np.inf)
        self._rows_used = 0
        self._previous_velocity = np.zeros(n)
        self._v = np.zeros(n)
        self._Gv = np.empty(self.n_rows)
        self._row_low = np.empty((self.n_rows, n))
        self._row_high = np.empty((self.n_rows, n))
        self._lookahead_pairs = np.empty(LOOKAHEAD_ROWS, dtype=np.intp)

        # Two QPs built once: with the collision rows, and box-only for the (usual) cycles with no pair
        # inside the influence distance, which so skip the rows' cost in every proxqp update.
        self._qp_rows = self._make_qp(self.n_rows) if self.n_rows else None
        self._qp_box = self._make_qp(0)

    def _make_qp(self, n_rows: int) -> proxqp.dense.QP:
        n, eps_abs = self.nv, self.eps_abs
        qp = proxqp.dense.QP(n, 0, n_rows, True)
        settings = qp.settings
        settings.eps_abs = eps_abs
        settings.eps_rel = 0.0
        settings.eps_primal_inf = PRIMAL_INFEASIBILITY
        settings.eps_dual_inf = PRIMAL_INFEASIBILITY
        settings.max_iter = WARM_ITERATIONS
        settings.verbose = False
        settings.compute_timings = False
        settings.initial_guess = proxqp.InitialGuess.WARM_START_WITH_PREVIOUS_RESULT
        eye = np.eye(n)
        bound = np.ones(n)
        if n_rows:
            qp.init(eye, np.zeros(n), None, None, self._G, self._l, self._h, -bound, bound)
        else:
            qp.init(eye, np.zeros(n), None, None, None, None, None, -bound, bound)
        qp.solve()
        return qp

    @property
    def previous_velocity(self) -> np.ndarray:
        """The last velocity returned (a copy); the acceleration limit is relative to it."""
        return self._previous_velocity.copy()

    def reset(self, velocity: np.ndarray | None = None) -> None:
        """Forget the previous step: set the velocity the acceleration limit starts from (default 0),
        e.g. the measured q̇ when teleoperation engages."""
        if velocity is None:
            self._previous_velocity[:] = 0.0
            return
        velocity = np.asarray(velocity, dtype=float)
        if velocity.shape != (self.nv,) or not np.all(np.isfinite(velocity)):
            raise ValueError(f"velocity must be {self.nv} finite numbers, got {velocity!r}")
        self._previous_velocity[:] = velocity

    def compute_qp(
        self, configuration: Configuration, dt: float
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """The QP of the next step without solving it, as fresh arrays ``(H, g, box, G, h)``:
        minimise ½vᵀHv + gᵀv s.t. box[0] ≤ v ≤ box[1], G v ≤ h (only the rows in use)."""
        check_dt(dt)
        if not self._build_objective(configuration, dt):
            raise ValueError("the task objective is not finite")
        self._intersect_boxes(configuration, dt, self.limits)
        rows = self._build_rows(configuration) if self.n_rows else 0
        return self._H.copy(), self._c.copy(), self._box.copy(), self._G[:rows].copy(), self._h[:rows].copy()

    def solve(self, configuration: Configuration, dt: float) -> IKResult:
        """The joint velocity for the next ``dt`` seconds from ``configuration`` (the tasks read its
        kinematics, which it computes for its current q on first use)."""
        check_dt(dt)
        if configuration.model is not self.model:
            raise ValueError("configuration belongs to a different model than this solver")
        if not self._build_objective(configuration, dt):
            return self._fallback(IKStatus.NON_FINITE, "the task objective is not finite", 0, 0)
        self._intersect_boxes(configuration, dt, self.limits)
        rows = self._build_rows(configuration) if self.n_rows else 0
        if rows and not math.isfinite(float(self._G[:rows].sum()) + float(self._h[:rows].sum())):
            return self._fallback(IKStatus.NON_FINITE, "a collision row is not finite", 0, rows)

        status, reason, iterations, relaxed = self._solve_within_limits(configuration, dt, rows, False)
        extra = 0
        if status is IKStatus.SOLVED and rows:
            status, reason, iterations, relaxed, extra = self._look_ahead(
                configuration, dt, rows, iterations, relaxed
            )
        rows += extra
        if status is not IKStatus.SOLVED:
            return self._fallback(status, reason, iterations, rows, relaxed, extra)

        v = self._v
        self._previous_velocity[:] = v
        v = v.copy()
        if rows:
            pairs = self.collision.active_pairs
            if extra:
                pairs = np.concatenate([pairs, self._lookahead_pairs[:extra]])
            info = IKInfo(
                iterations, rows, float(self.collision.distances.min()), "", relaxed, v, self._box.copy(),
                np.stack([self._Gv[:rows], self._h[:rows]]), pairs.copy(), self.collision.pair_names, extra,
            )  # fmt: skip
        else:
            info = IKInfo(iterations, 0, math.inf, "", relaxed, v, self._box.copy())
        return IKResult(v, IKStatus.SOLVED, info)

    def _solve_within_limits(
        self, configuration: Configuration, dt: float, rows: int, relaxed: bool
    ) -> tuple[IKStatus, str, int, bool]:
        """Solve the QP with the first ``rows`` collision rows: ``(status, reason, iterations, relaxed)``.
        The soft limits yield (``relaxed``) when a row cannot be met in the box or the QP fails with
        them; a solution is clipped into the box and checked against the rows (``Gv`` holds G v)."""
        soft = len(self._hard_limits) < len(self.limits)
        if rows and self._rows_unreachable(rows):
            # Some row cannot be met anywhere in the box: drop the soft limits, or stop if that is not enough.
            if soft and not relaxed:
                self._intersect_boxes(configuration, dt, self._hard_limits)
                relaxed = True
            if not soft or self._rows_unreachable(rows):
                reason = "a collision row cannot be met within the velocity box"
                return IKStatus.INFEASIBLE, reason, 0, relaxed
        status, reason, iterations = self._solve_qp(rows)
        if status in _RETRY and soft and not relaxed:
            # Soft limits (acceleration) yield to the hard ones and the collision rows: solve again without.
            self._intersect_boxes(configuration, dt, self._hard_limits)
            status, reason, more = self._solve_qp(rows, warm=False)
            iterations += more
            relaxed = True
        if status is not IKStatus.SOLVED:
            return status, reason, iterations, relaxed

        v = self._v
        np.minimum(v, self._upper, out=v)  # remove sub-tolerance overshoot of the box
        np.maximum(v, self._lower, out=v)
        if rows:
            Gv = self._Gv[:rows]
            np.dot(self._G[:rows], v, out=Gv)
            worst = float((Gv - self._h[:rows]).max())
            if worst > ACTIVE_TOLERANCE * (1.0 + float(np.abs(self._h[:rows]).max())):
                reason = f"solution violates a collision row by {worst:.3g}"
                return IKStatus.SOLVER_FAILED, reason, iterations, relaxed
        return IKStatus.SOLVED, "", iterations, relaxed

    def _look_ahead(
        self, configuration: Configuration, dt: float, rows: int, iterations: int, relaxed: bool
    ) -> tuple[IKStatus, str, int, bool, int]:
        """The look-ahead check of the solved step (tasks/collision.py): while some pair would end the
        step under the safety distance, add its row linearised at q ⊕ v dt and solve again. Returns
        ``(status, reason, iterations, relaxed, extra rows)``; a step still short after
        ``LOOKAHEAD_ROUNDS`` rounds, or out of extra rows, is INFEASIBLE."""
        collision = self.collision
        q = configuration.q
        extra = rounds = 0
        while True:
            q_next = pin.integrate(self.model, q, self._v * dt)
            late = collision.check_step(q_next)
            if not late:
                return IKStatus.SOLVED, "", iterations, relaxed, extra
            filled: list[int] = []
            if rounds < LOOKAHEAD_ROUNDS and extra < LOOKAHEAD_ROWS:
                start = rows + extra
                filled = collision.lookahead_rows(
                    q_next, self._v, dt, late[: LOOKAHEAD_ROWS - extra], self._G[start:], self._h[start:]
                )
            if not filled:
                names = ", ".join(collision.pair_names[collision.active_pairs[k]] for k in late)
                reason = f"the step would bring {names} under the safety distance"
                return IKStatus.INFEASIBLE, reason, iterations, relaxed, extra
            self._lookahead_pairs[extra : extra + len(filled)] = collision.active_pairs[filled]
            extra += len(filled)
            rounds += 1
            self._rows_used = rows + extra
            status, reason, more, relaxed = self._solve_within_limits(
                configuration, dt, rows + extra, relaxed
            )
            iterations += more
            if status is not IKStatus.SOLVED:
                return status, reason, iterations, relaxed, extra

    def _build_objective(self, configuration: Configuration, dt: float) -> bool:
        """H = AᵀA + (Σμ + ε) I and g = Aᵀb / dt from the stacked task rows; False if not finite."""
        mu = self.regularization
        for task, A, b in self._task_rows:
            mu += task.fill_weighted_rows(configuration, A, b)
        A = self._A
        np.dot(A.T, A, out=self._H)
        np.dot(A.T, self._b, out=self._c)
        self._H_diagonal += mu
        np.multiply(self._c, 1.0 / dt, out=self._c)
        # Any NaN/inf in A reaches diag(H) = Σ A² + μ > 0, any in b reaches c: one product sees both.
        return math.isfinite(self._c.dot(self._H_diagonal))

    def _rows_unreachable(self, rows: int) -> bool:
        """True if some collision row i is violated at every point of the box: min over the box of
        G_i v, Σ_j min(G_ij lower_j, G_ij upper_j), exceeds h_i (a certificate of infeasibility that
        costs three products and spares the QP solver its slow infeasibility detection)."""
        G = self._G[:rows]
        np.multiply(G, self._lower, out=self._row_low[:rows])
        np.multiply(G, self._upper, out=self._row_high[:rows])
        np.minimum(self._row_low[:rows], self._row_high[:rows], out=self._row_low[:rows])
        return bool((self._row_low[:rows].sum(axis=1) > self._h[:rows] + ACTIVE_TOLERANCE).any())

    def _solve_qp(self, rows: int, warm: bool = True) -> tuple[IKStatus, str, int]:
        return self._solve_fast(warm) if self.qp_solver is None else self._solve_generic(rows)

    def _intersect_boxes(self, configuration: Configuration, dt: float, limits: tuple[BoxLimit, ...]) -> None:
        """The box = the limits' boxes intersected in priority order: each new box is clipped into the
        box so far, so a conflicting lower-priority limit collapses onto the nearest edge instead of
        emptying the box."""
        box = self._box
        if not limits:
            box[0] = -np.inf
            box[1] = np.inf
            return
        box[:] = limits[0].velocity_bounds(configuration, dt, self._previous_velocity)
        for limit in limits[1:]:
            bounds = limit.velocity_bounds(configuration, dt, self._previous_velocity)
            np.minimum(bounds, self._upper, out=self._clip)
            np.maximum(self._clip, self._lower, out=box)

    def _build_rows(self, configuration: Configuration) -> int:
        """Collision rows into G, h; rows left over from the previous cycle become 0·v ≤ +inf."""
        rows = self.collision.compute_rows(configuration, self._G, self._h)
        if rows < self._rows_used:
            self._G[rows : self._rows_used] = 0.0
            self._h[rows : self._rows_used] = np.inf
        self._rows_used = rows
        return rows

    def _solve_fast(self, warm: bool = True) -> tuple[IKStatus, str, int]:
        """Update the proxqp QP in place and solve it warm (at most ``WARM_ITERATIONS``). A failed warm
        solve is redone from scratch — ``init`` with the same data (same sizes, so no new solver) and
        a cold solve with the full iteration budget — and so is every solve after a failure
        (``warm=False``), whose warm start would be the wreck of the failed one."""
        qp = self._qp_rows if self._rows_used else self._qp_box
        rows = self.n_rows if self._rows_used else 0
        iterations = 0
        if warm:
            if rows:
                qp.update(
                    H=self._H,
                    g=self._c,
                    C=self._G,
                    l=self._l,
                    u=self._h,
                    l_box=self._lower,
                    u_box=self._upper,
                )
            else:
                qp.update(H=self._H, g=self._c, l_box=self._lower, u_box=self._upper)
            qp.solve()
            iterations = qp.results.info.iter
        if not warm or qp.results.info.status != _SOLVED:
            settings = qp.settings
            settings.max_iter = COLD_ITERATIONS
            settings.initial_guess = proxqp.InitialGuess.NO_INITIAL_GUESS
            if rows:
                qp.init(self._H, self._c, None, None, self._G, self._l, self._h, self._lower, self._upper)
            else:
                qp.init(self._H, self._c, None, None, None, None, None, self._lower, self._upper)
            qp.solve()
            settings.max_iter = WARM_ITERATIONS
            settings.initial_guess = proxqp.InitialGuess.WARM_START_WITH_PREVIOUS_RESULT
            iterations += qp.results.info.iter
        results = qp.results
        status = results.info.status
        if status == _SOLVED:
            x = results.x
            if not math.isfinite(x.dot(x)):
                return IKStatus.NON_FINITE, "proxqp returned a non-finite solution", iterations
            self._v[:] = x
            return IKStatus.SOLVED, "", iterations
        if status == proxqp.QPSolverOutput.PROXQP_PRIMAL_INFEASIBLE:
            return IKStatus.INFEASIBLE, "proxqp: primal infeasible", iterations
        return IKStatus.SOLVER_FAILED, f"proxqp: {status.name}", iterations

    def _solve_generic(self, rows: int) -> tuple[IKStatus, str, int]:
        problem = qpsolvers.Problem(
            P=self._H,
            q=self._c,
            G=self._G[:rows] if rows else None,
            h=self._h[:rows] if rows else None,
            lb=self._lower,
            ub=self._upper,
        )
        # qpsolvers' proxqp calls the one-shot proxqp.dense.solve, which cannot set eps_primal_inf: with
        # its default 1e-4 it may call a thin feasible problem (a narrow acceleration box against a
        # collision row) infeasible. The fast path and daqp do not.
        options = {}
        if self.qp_solver == "proxqp":
            options = {"eps_abs": self.eps_abs, "eps_rel": 0.0}
        try:
            solution = qpsolvers.solve_problem(problem, solver=self.qp_solver, **options)
        except Exception as error:  # noqa: BLE001 — any backend failure must become a safe stop
            return IKStatus.SOLVER_FAILED, f"{self.qp_solver}: {error}", 0
        if not solution.found or solution.x is None:
            return IKStatus.INFEASIBLE, f"{self.qp_solver}: no solution found", 0
        if not np.all(np.isfinite(solution.x)):
            return IKStatus.NON_FINITE, f"{self.qp_solver} returned a non-finite solution", 0
        self._v[:] = solution.x
        return IKStatus.SOLVED, "", 0

    def _fallback(
        self, status: IKStatus, reason: str, iterations: int, rows: int, relaxed: bool = False, extra: int = 0
    ) -> IKResult:
        """The safe answer: do not move (v = 0); the next step starts from rest."""
        self._previous_velocity[:] = 0.0
        info = IKInfo(iterations, rows, self._min_distance(rows), reason, relaxed, lookahead_rows=extra)
        return IKResult(np.zeros(self.nv), status, info)

    def _min_distance(self, rows: int) -> float:
        return float(self.collision.distances.min()) if rows else math.inf


def check_problem(
    configuration: Configuration,
    tasks: Sequence[Task],
    limits: Sequence[BoxLimit],
    regularization: float,
    eps_abs: float,
) -> None:
    """Validate a solver's problem and bind its tasks to the model; ValueError naming what is wrong."""
    if not tasks:
        raise ValueError("the IK needs at least one task")
    if not (math.isfinite(regularization) and regularization >= 0):
        raise ValueError(f"regularization must be finite and non-negative, got {regularization}")
    if not (math.isfinite(eps_abs) and 0 < eps_abs <= 1e-8):
        raise ValueError(f"eps_abs must be in (0, 1e-8], got {eps_abs}")
    model = configuration.model
    for task in tasks:
        task.bind(model)
    for limit in limits:
        bounds = np.asarray(limit.velocity_bounds(configuration, 1.0, np.zeros(model.nv)))
        if bounds.shape != (2, model.nv):
            name = type(limit).__name__
            raise ValueError(f"{name}.velocity_bounds must give shape (2, {model.nv}), got {bounds.shape}")


_SOLVED = proxqp.QPSolverOutput.PROXQP_SOLVED
_RETRY = (IKStatus.INFEASIBLE, IKStatus.SOLVER_FAILED)


def check_dt(dt: float) -> None:
    """ValueError unless ``dt`` is a positive finite number of seconds."""
    try:
        valid = 0.0 < dt < math.inf  # False for NaN
    except TypeError:
        valid = False
    if not valid:
        raise ValueError(f"dt must be a positive finite number of seconds, got {dt!r}")

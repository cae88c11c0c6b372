"""The test oracle of the IK: the QP of :mod:`wbc.ik.differential` built in numpy, step for step.

:class:`OracleIK` takes what :class:`wbc.ik.native.NativeIK` takes and builds the same QP from the
tasks' and limits' own Python code — ``fill_weighted_rows`` (A = W ``compute_jacobian``, b = α W
``compute_error``), ``velocity_bounds``, ``compute_qp_inequalities`` and :class:`tasks.CollisionAvoidance`'s
rows, look-ahead check and culling — through Pinocchio, coal and proxqp's Python bindings. The
compiled kernel computes the built-in parts in C++ instead, so the two are independent
implementations of one QP, held to the same answer (``AGREEMENT``) by tests/test_native_ik.py.

Two ways to solve: ``qp_solver=None`` solves as the kernel does, with other code — a QP with rows by a
warm-started ``proxqp.dense.QP`` updated in place with the kernel's settings, iteration budgets and
re-solves (so the two agree to proxqp's own tolerance, with the same statuses), a box-only QP exactly by
daqp's dual active set (the kernel's own primal active set, wbc/ik/box_qp.hpp, is exact too: the two
agree to rounding); a qpsolvers name (``"daqp"``, ``"proxqp"``, …) hands the same matrices to
``qpsolvers.solve_problem``, a second, unrelated QP solver.

The rows of G, as in the kernel: the collision rows in use (the damper rows, then the look-ahead
rows), then, from ``n_collision_rows`` on, the inequality limits' rows.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np
import pinocchio as pin
import qpsolvers
from proxsuite import proxqp

from robots.configuration import Configuration
from tasks.collision import LOOKAHEAD_ROUNDS, LOOKAHEAD_ROWS, CollisionAvoidance
from tasks.task import Task, diagonal_view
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
    read_inequalities,
)

#: How closely NativeIK's velocity matches OracleIK's on the same QP (equal to 1e-12), rad/s: proxqp
#: stops at eps_abs = 1e-8, so where the two take different iteration paths (a thin relaxed box: 2
#: against 4 iterations) they agree to about that, not to rounding (docs/ik.md).
AGREEMENT = 5e-8
#: The same on a box-only QP, solved exactly on both sides (rad/s): rounding on the scale of the solution.
EXACT_AGREEMENT = 1e-9

_SOLVED = proxqp.QPSolverOutput.PROXQP_SOLVED
_RETRY = (IKStatus.INFEASIBLE, IKStatus.SOLVER_FAILED)


class OracleIK:
    """The differential IK in numpy (see the module docstring); ``qp_solver`` None is proxqp as in the
    kernel, a qpsolvers name the generic path."""

    def __init__(
        self,
        configuration: Configuration,
        tasks: Sequence[Task],
        limits: Sequence[BoxLimit | InequalityLimit] = (),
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
        capacities = check_problem(configuration, tasks, limits, regularization, eps_abs)
        self.model = model
        self.tasks = tuple(tasks)
        self.limits = tuple(limits)
        self._boxes = tuple(limit for limit, rows in zip(limits, capacities, strict=True) if rows == 0)
        self._hard_limits = tuple(limit for limit in self._boxes if not getattr(limit, "soft", False))
        self.collision = collision
        self.qp_solver = qp_solver
        self.regularization = regularization
        self.eps_abs = eps_abs
        n = model.nv
        self.nv = n
        self.n_collision_rows = collision.max_rows + LOOKAHEAD_ROWS if collision is not None else 0
        self.n_rows = self.n_collision_rows + sum(capacities)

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
        self._rows_used = 0  # collision rows in use
        self._previous_velocity = np.zeros(n)
        self._v = np.zeros(n)
        self._Gv = np.empty(self.n_rows)
        self._lookahead_pairs = np.empty(LOOKAHEAD_ROWS, dtype=np.intp)
        # The inequality limits' rows: views into the tail of G, h.
        self._row_limits = []
        start = self.n_collision_rows
        for limit, rows in zip(limits, capacities, strict=True):
            if rows:
                self._row_limits.append((limit, self._G[start : start + rows], self._h[start : start + rows]))
                start += rows
        self._tail = slice(self.n_collision_rows, self.n_rows)

        # The QP with the rows, built once; the cycles with no row solve the box-only QP exactly.
        self._qp_rows = self._make_qp(self.n_rows) if self.n_rows else None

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
        bound = np.ones(n)
        qp.init(np.eye(n), np.zeros(n), None, None, self._G, self._l, self._h, -bound, bound)
        qp.solve()
        return qp

    @property
    def previous_velocity(self) -> np.ndarray:
        """The last velocity returned (a copy); the acceleration limit is relative to it."""
        return self._previous_velocity.copy()

    def reset(self, velocity: np.ndarray | None = None) -> None:
        """Forget the previous step: set the velocity the acceleration limit starts from (default 0)."""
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
        """The QP of the next step without solving it, as fresh arrays ``(H, g, box, G, h)`` (only the
        rows in use)."""
        check_dt(dt)
        self._read_inequalities(configuration, dt)
        if not self._build_objective(configuration, dt):
            raise ValueError("the task objective is not finite")
        self._intersect_boxes(configuration, dt, self._boxes)
        rows = self._build_rows(configuration) if self.collision is not None else 0
        used = self._in_use(rows)
        return self._H.copy(), self._c.copy(), self._box.copy(), self._G[used], self._h[used]

    def solve(self, configuration: Configuration, dt: float) -> IKResult:
        """The joint velocity for the next ``dt`` seconds from ``configuration`` (the tasks read its
        kinematics, which it computes for its current q on first use)."""
        check_dt(dt)
        if configuration.model is not self.model:
            raise ValueError("configuration belongs to a different model than this solver")
        self._read_inequalities(configuration, dt)
        if not self._build_objective(configuration, dt):
            return self._fallback(IKStatus.NON_FINITE, "the task objective is not finite", 0, 0)
        if not self._intersect_boxes(configuration, dt, self._boxes):
            return self._fallback(IKStatus.NON_FINITE, "a velocity limit is not finite", 0, 0)
        rows = self._build_rows(configuration) if self.collision is not None else 0
        if rows and not math.isfinite(float(self._G[:rows].sum()) + float(self._h[:rows].sum())):
            return self._fallback(IKStatus.NON_FINITE, "a collision row is not finite", 0, rows)
        tail_G, tail_h = self._G[self._tail], self._h[self._tail]
        if not math.isfinite(float(tail_G.sum())) or np.isnan(tail_h).any():
            return self._fallback(IKStatus.NON_FINITE, "an inequality row is not finite", 0, rows)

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
        lower, upper, tol = self._lower, self._upper, ACTIVE_TOLERANCE
        with np.errstate(invalid="ignore"):  # an infinite bound: inf − inf, never active
            at_bound = (v <= lower + tol * (1 + np.abs(lower))) | (v >= upper - tol * (1 + np.abs(upper)))
        joint_mask = sum(1 << int(j) for j in np.flatnonzero(at_bound))
        if rows:
            pairs = self.collision.active_pairs
            if extra:
                pairs = np.concatenate([pairs, self._lookahead_pairs[:extra]])
            Gv, h = self._Gv[:rows], self._h[:rows]
            active = Gv >= h - tol * (1 + np.abs(h))
            names = tuple(self.collision.pair_names[p] for p in pairs[active].tolist())
            distance = float(self.collision.distances.min())
            info = IKInfo(iterations, rows, distance, "", relaxed, extra, joint_mask, names)
        else:
            info = IKInfo(iterations, 0, math.inf, "", relaxed, 0, joint_mask)
        return IKResult(v, IKStatus.SOLVED, info)

    def _in_use(self, rows: int) -> np.ndarray:
        """Indices of the rows of G in use: the first ``rows`` collision rows and the limits' rows."""
        return np.r_[0:rows, self.n_collision_rows : self.n_rows]

    def _read_inequalities(self, configuration: Configuration, dt: float) -> None:
        for limit, G, h in self._row_limits:
            read_inequalities(limit, configuration, dt, G, h)

    def _solve_within_limits(
        self, configuration: Configuration, dt: float, rows: int, relaxed: bool
    ) -> tuple[IKStatus, str, int, bool]:
        """Solve the QP with the first ``rows`` collision rows and the limits' rows: ``(status, reason,
        iterations, relaxed)``. The soft limits yield (``relaxed``) when a row cannot be met in the box or
        the QP fails with them; a solution is clipped into the box and checked against the rows."""
        soft = len(self._hard_limits) < len(self._boxes)
        used = self._in_use(rows)
        if len(used) and self._rows_unreachable(used):
            # Some row cannot be met anywhere in the box: drop the soft limits, or stop if that is not enough.
            if soft and not relaxed:
                self._intersect_boxes(configuration, dt, self._hard_limits)
                relaxed = True
            if not soft or self._rows_unreachable(used):
                reason = "a collision or limit row cannot be met within the velocity box"
                return IKStatus.INFEASIBLE, reason, 0, relaxed
        status, reason, iterations = self._solve_qp(used)
        if status in _RETRY and soft and not relaxed:
            # Soft limits (acceleration) yield to the hard ones and the rows: solve again without.
            self._intersect_boxes(configuration, dt, self._hard_limits)
            status, reason, more = self._solve_qp(used, warm=False)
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
        tail_h = self._h[self._tail]
        excess = self._G[self._tail] @ v - tail_h
        violated = np.flatnonzero(excess > ACTIVE_TOLERANCE * (1.0 + np.abs(tail_h)))
        if violated.size:
            reason = f"solution violates a limit row by {excess[violated[0]]:.3g}"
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

    def _rows_unreachable(self, used: np.ndarray) -> bool:
        """True if some row i in use is violated at every point of the box: min over the box of G_i v,
        Σ_j min(G_ij lower_j, G_ij upper_j), exceeds h_i (a certificate of infeasibility)."""
        G = self._G[used]
        with np.errstate(invalid="ignore"):  # 0 · inf: a free joint in an unused row, NaN, never beyond h
            lowest = np.minimum(G * self._lower, G * self._upper).sum(axis=1)
        return bool((lowest > self._h[used] + ACTIVE_TOLERANCE).any())

    def _solve_qp(self, used: np.ndarray, warm: bool = True) -> tuple[IKStatus, str, int]:
        return self._solve_fast(warm) if self.qp_solver is None else self._solve_generic(used)

    def _intersect_boxes(self, configuration: Configuration, dt: float, limits: tuple[BoxLimit, ...]) -> bool:
        """The box = the limits' boxes intersected in priority order: each new box is clipped into the
        box so far, so a conflicting lower-priority limit collapses onto the nearest edge instead of
        emptying the box. False if a limit's box holds a NaN."""
        box = self._box
        if not limits:
            box[0] = -np.inf
            box[1] = np.inf
            return True
        bounds = limits[0].velocity_bounds(configuration, dt, self._previous_velocity)
        box[:] = bounds
        finite = not np.isnan(bounds).any()
        for limit in limits[1:]:
            bounds = limit.velocity_bounds(configuration, dt, self._previous_velocity)
            finite = finite and not np.isnan(bounds).any()
            np.minimum(bounds, self._upper, out=self._clip)
            np.maximum(self._clip, self._lower, out=box)
        return finite

    def _build_rows(self, configuration: Configuration) -> int:
        """Collision rows into G, h; rows left over from the previous cycle become 0·v ≤ +inf."""
        rows = self.collision.compute_rows(configuration, self._G, self._h)
        if rows < self._rows_used:
            self._G[rows : self._rows_used] = 0.0
            self._h[rows : self._rows_used] = np.inf
        self._rows_used = rows
        return rows

    def _solve_fast(self, warm: bool = True) -> tuple[IKStatus, str, int]:
        """With rows: update the proxqp QP in place and solve it warm (at most ``WARM_ITERATIONS``); a
        failed warm solve is redone from scratch — ``init`` with the same data and a cold solve with the
        full iteration budget — and so is every solve after a failure (``warm=False``). Box-only: daqp,
        exactly (iterations are the kernel's own count and are not mirrored: 0)."""
        if not (self._rows_used or self.n_rows > self.n_collision_rows):
            return self._solve_box()
        qp = self._qp_rows
        iterations = 0
        if warm:
            qp.update(H=self._H, g=self._c, C=self._G, l=self._l, u=self._h,
                      l_box=self._lower, u_box=self._upper)  # fmt: skip
            qp.solve()
            iterations = qp.results.info.iter
        if not warm or qp.results.info.status != _SOLVED:
            settings = qp.settings
            settings.max_iter = COLD_ITERATIONS
            settings.initial_guess = proxqp.InitialGuess.NO_INITIAL_GUESS
            qp.init(self._H, self._c, None, None, self._G, self._l, self._h, self._lower, self._upper)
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

    def _solve_box(self) -> tuple[IKStatus, str, int]:
        """The box-only QP by daqp (a dual active set: exact, like the kernel's primal one)."""
        if not np.all(self._lower <= self._upper):
            return IKStatus.INFEASIBLE, "the velocity box is empty", 0
        problem = qpsolvers.Problem(P=self._H, q=self._c, lb=self._lower, ub=self._upper)
        solution = qpsolvers.solve_problem(problem, solver="daqp")
        if not solution.found or not np.all(np.isfinite(solution.x)):
            return IKStatus.SOLVER_FAILED, "daqp: no solution found", 0
        self._v[:] = solution.x
        return IKStatus.SOLVED, "", 0

    def _solve_generic(self, used: np.ndarray) -> tuple[IKStatus, str, int]:
        problem = qpsolvers.Problem(
            P=self._H,
            q=self._c,
            G=self._G[used] if len(used) else None,
            h=self._h[used] if len(used) else None,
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
        distance = float(self.collision.distances.min()) if rows else math.inf
        info = IKInfo(iterations, rows, distance, reason, relaxed, extra)
        return IKResult(np.zeros(self.nv), status, info)

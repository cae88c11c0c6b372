"""The task contract every IK objective follows (mink/pink style).

A task is a residual ``e(q) ∈ Rᵐ`` that should go to zero, with its Jacobian ``J(q) = ∂e/∂q``
(``e(q ⊕ δ) ≈ e(q) + J δ``). For one control step of length dt the solver looks for the joint
displacement ``Δq = v dt`` that makes the task error shrink by the factor ``1 − α`` (α = ``gain``):
``J Δq = −α e``. In least squares, with the cost vector ``w`` (W = diag(w)), that is

    minimise  ½ ‖A Δq + b‖² + ½ μ ‖Δq‖²,    A = W J,  b = α W e,  μ = λ ‖b‖²

whose quadratic form is ``H = AᵀA + μ I = JᵀW²J + μ I`` and ``c = Aᵀb = α JᵀW² e``. The last term is the
Levenberg–Marquardt damping of pink (``lm_damping`` λ): it grows with the weighted error, so a
target out of reach (large, persistent error) damps the step and the arm comes to rest instead of
chattering at its velocity limits near the stretched-out singularity, while a reached target
(error → 0) is not damped at all.

Writing your own task: subclass :class:`Task`, set ``dim`` through ``super().__init__``, and
implement :meth:`Task.compute_error` and :meth:`Task.compute_jacobian`; bind frame names to the
model in :meth:`Task.bind` if you need them. The solver (:class:`wbc.ik.native.NativeIK`) then
stacks the task's rows, :meth:`Task.fill_weighted_rows`, with those of the built-in tasks in its one
compiled QP, once per solve; override :meth:`Task.fill_weighted_rows` only to write the same rows
faster. See ``examples/custom_task.py``.

Every change of a task's cost, gain or damping moves its own :attr:`Task.revision`, so a solver that
holds copies of them re-sends that task's only, and the class-wide :attr:`Task.weight_changes`, so
that it need not look at each task while none changed.
"""

from __future__ import annotations

import math

import numpy as np
import pinocchio as pin

from robots.configuration import Configuration
from robots.numerics.rotations import ROTATION_TOLERANCE, rotation_defect


def check_cost(cost: float | np.ndarray, dim: int, name: str) -> np.ndarray:
    """``cost`` (a scalar or ``dim`` values) as a read-only array of shape (dim,); ValueError if any
    entry is negative or not finite."""
    array = np.asarray(cost, dtype=float)
    if array.ndim == 0:
        array = np.full(dim, float(array))
    if array.shape != (dim,):
        raise ValueError(f"{name} must be a scalar or {dim} values, got shape {array.shape}")
    if not np.all(np.isfinite(array)) or np.any(array < 0):
        raise ValueError(f"{name} must be finite and non-negative, got {cost!r}")
    array.setflags(write=False)
    return array


def diagonal_view(matrix: np.ndarray) -> np.ndarray:
    """A writable view of the diagonal of a C-contiguous square matrix."""
    return matrix.reshape(-1)[:: matrix.shape[0] + 1]


def check_non_negative(value: float, name: str) -> float:
    """``value`` as a float; ValueError naming it if it is negative or not finite."""
    value = float(value)
    if not math.isfinite(value) or value < 0:
        raise ValueError(f"{name} must be finite and non-negative, got {value!r}")
    return value


def check_rotation(rotation: np.ndarray, name: str = "rotation") -> np.ndarray:
    """``rotation`` as a 3×3 float array; ValueError unless it is finite, orthonormal (every entry of
    RᵀR − I within ``ROTATION_TOLERANCE``) and has det +1. Checked on Python floats: a target
    arrives every cycle."""
    rotation = np.asarray(rotation, dtype=float)
    if rotation.shape != (3, 3):
        raise ValueError(f"{name} must be a 3×3 matrix, got shape {rotation.shape}")
    if not rotation_defect(rotation) <= ROTATION_TOLERANCE:
        raise ValueError(f"{name} must be a finite rotation matrix (orthonormal, det +1), got {rotation}")
    return rotation


class Task:
    """A weighted task residual ``e(q)`` (dimension ``dim``), driven to zero with gain α.

    ``cost`` weighs each error component (units: 1/[error]); ``gain`` α ∈ [0, 1] is the share of
    the error removed per step (1 = dead-beat); ``lm_damping`` λ ≥ 0 is the error-scaled
    Levenberg–Marquardt damping (see the module docstring).
    """

    #: Every task's weight changes, counted together (class-wide; read it as ``Task.weight_changes``).
    weight_changes: int = 0

    def __init__(
        self, dim: int, cost: float | np.ndarray, gain: float = 1.0, lm_damping: float = 0.0
    ) -> None:
        self.dim = dim
        self._revision = 0
        self._gain = 1.0
        self._cost = check_cost(cost, dim, f"{type(self).__name__}.cost")
        self.gain = gain
        self.lm_damping = lm_damping

    @property
    def revision(self) -> int:
        """A counter this task bumps at every change of its cost, gain or damping (read-only), so that a
        solver holding copies of them (:class:`wbc.ik.native.NativeIK`) knows when to read them again."""
        return self._revision

    @property
    def has_target(self) -> bool:
        """Whether the task can be evaluated: True unless it needs a target and none was set yet."""
        return True

    @property
    def cost(self) -> np.ndarray:
        return self._cost

    @cost.setter
    def cost(self, value: float | np.ndarray) -> None:
        self._set_cost(check_cost(value, self.dim, f"{type(self).__name__}.cost"))

    @property
    def gain(self) -> float:
        return self._gain

    @gain.setter
    def gain(self, value: float) -> None:
        value = check_non_negative(value, f"{type(self).__name__}.gain")
        if value > 1.0:
            raise ValueError(f"{type(self).__name__}.gain must be in [0, 1], got {value}")
        self._gain = value
        self._set_cost(self._cost)

    def _set_cost(self, cost: np.ndarray) -> None:
        """Store a checked cost vector and the per-component product α w used by the fast paths."""
        self._cost = cost
        self._weighted_gain = cost * self._gain
        self._revision += 1
        Task.weight_changes += 1

    @property
    def lm_damping(self) -> float:
        return self._lm_damping

    @lm_damping.setter
    def lm_damping(self, value: float) -> None:
        self._lm_damping = check_non_negative(value, f"{type(self).__name__}.lm_damping")
        self._revision += 1
        Task.weight_changes += 1

    def bind(self, model: pin.Model) -> None:
        """Resolve names (frames, joints) against ``model``; ValueError if one is unknown.

        The solver calls this once at construction. The default task needs no names."""

    def _prepare(self, configuration: Configuration) -> None:
        """Bind to the configuration's model if needed (subclasses with names or sizes override)."""

    def compute_error(self, configuration: Configuration) -> np.ndarray:
        """The task error ``e(q)``, shape (dim,)."""
        raise NotImplementedError

    def compute_jacobian(self, configuration: Configuration) -> np.ndarray:
        """The task Jacobian ``J = ∂e/∂q`` (shape (dim, nv)), such that ``e(q ⊕ δ) ≈ e(q) + J δ``."""
        raise NotImplementedError

    def compute_qp_objective(self, configuration: Configuration) -> tuple[np.ndarray, np.ndarray]:
        """``(H, c)`` of ½ ΔqᵀHΔq + cᵀΔq: H = AᵀA + μI, c = Aᵀb with A = WJ, b = αWe, μ = λ‖b‖²."""
        self._prepare(configuration)
        A = np.empty((self.dim, configuration.model.nv))
        b = np.empty(self.dim)
        mu = self.fill_weighted_rows(configuration, A, b)
        H = A.T @ A
        diagonal_view(H)[:] += mu
        return H, A.T @ b

    def fill_weighted_rows(self, configuration: Configuration, A: np.ndarray, b: np.ndarray) -> float:
        """Write A = W J into ``A`` (dim × nv) and b = α W e into ``b`` (dim,); return μ = λ‖b‖².

        The solver stacks every task's rows and forms H = AᵀA + Σμ I, c = Aᵀb once."""
        np.multiply(self.compute_jacobian(configuration), self._cost[:, None], out=A)
        np.multiply(self.compute_error(configuration), self._weighted_gain, out=b)
        return self._lm_damping * float(b @ b)

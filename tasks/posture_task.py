"""Joint-space tasks: a posture to return to, and plain velocity regularisation.

PostureTask:  e = q ⊖ q* (``pin.difference(q*, q)``, rad), J = I.
DampingTask:  e = 0, J = I, so its objective is ½ w² ‖Δq‖² — it penalises joint motion itself.

Both have constant weighted rows A = diag(w); only the posture error changes per cycle.
"""

from __future__ import annotations

import numpy as np
import pinocchio as pin

from robots.configuration import Configuration, check_vector
from tasks.task import Task, check_cost


class _JointSpaceTask(Task):
    """A task of dimension nv whose cost may be given before the model is known (scalar or per joint)."""

    def __init__(self, cost: float | np.ndarray, gain: float, lm_damping: float) -> None:
        cost_array = np.asarray(cost, dtype=float)
        dim = 1 if cost_array.ndim == 0 else cost_array.size
        super().__init__(dim, cost, gain, lm_damping)
        self._cost_spec = cost
        self._model: pin.Model | None = None

    def bind(self, model: pin.Model) -> None:
        """Size the cost to the model's nv; ValueError if a per-joint cost has the wrong length."""
        self.dim = model.nv
        self._set_cost(check_cost(self._cost_spec, model.nv, f"{type(self).__name__}.cost"))
        self._model = model

    @Task.cost.setter
    def cost(self, value: float | np.ndarray) -> None:
        self._cost_spec = value
        if self._model is None:
            check_cost(value, self.dim, f"{type(self).__name__}.cost")
        else:
            self.bind(self._model)

    def _prepare(self, configuration: Configuration) -> None:
        if self._model is not configuration.model:
            self.bind(configuration.model)

    def compute_jacobian(self, configuration: Configuration) -> np.ndarray:
        self._prepare(configuration)
        return np.eye(configuration.model.nv)


class PostureTask(_JointSpaceTask):
    """Pull the joints towards a target posture q*: ``e = q ⊖ q*`` (rad), J = I; cost in 1/rad."""

    def __init__(
        self,
        cost: float | np.ndarray,
        gain: float = 1.0,
        lm_damping: float = 0.0,
        target: np.ndarray | None = None,
    ) -> None:
        super().__init__(cost, gain, lm_damping)
        self._target: np.ndarray | None = None  # written in place once sized (a compiled solver reads it)
        self._has_target = False
        if target is not None:
            self.set_target(target)

    def set_target(self, q: np.ndarray) -> None:
        """Target posture (nq,); ValueError (target unchanged) unless finite and of the model's size."""
        q = np.asarray(q, dtype=float)
        size = self._model.nq if self._model is not None else q.size
        q = check_vector(q, size, "PostureTask target")
        if self._target is not None and self._target.shape == q.shape:
            self._target[:] = q
        else:
            self._target = q.copy()
        self._has_target = True

    @property
    def has_target(self) -> bool:
        return self._has_target

    @property
    def target_buffer(self) -> np.ndarray:
        """A read-only view of the target q* (nq,) once the task is bound to a model (``bind``): the array
        every later ``set_target`` refills in place, so a compiled solver binds it once and reads the
        current target at each solve."""
        if self._model is None or self._target is None:
            raise ValueError("PostureTask.target_buffer: bind the task to a model first")
        view = self._target.view()
        view.setflags(write=False)
        return view

    def set_target_from_configuration(self, configuration: Configuration) -> None:
        """Target the posture of ``configuration``."""
        self._prepare(configuration)
        self.set_target(configuration.q)

    def bind(self, model: pin.Model) -> None:
        super().bind(model)
        if self._target is not None and self._target.shape != (model.nq,):
            raise ValueError(
                f"PostureTask target has shape {self._target.shape}, the model has nq = {model.nq}"
            )
        if self._target is None:
            self._target = np.zeros(model.nq)

    def compute_error(self, configuration: Configuration) -> np.ndarray:
        self._prepare(configuration)
        if not self._has_target:
            raise ValueError("PostureTask: no target set; call set_target first")
        return pin.difference(configuration.model, self._target, configuration.q)


class DampingTask(_JointSpaceTask):
    """Velocity regularisation: minimise ½ w² ‖Δq‖² (e = 0, J = I); cost w in 1/rad."""

    def __init__(self, cost: float | np.ndarray) -> None:
        super().__init__(cost, gain=0.0, lm_damping=0.0)

    def compute_error(self, configuration: Configuration) -> np.ndarray:
        self._prepare(configuration)
        return np.zeros(configuration.model.nv)

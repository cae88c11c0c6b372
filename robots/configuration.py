"""The configuration: a robot model, a joint vector and the kinematics cached for it.

Modelled on mink/pink: tasks and limits read frame poses and Jacobians from a configuration that
was updated once per control cycle, so the forward kinematics run once however many tasks there are.
"""

from __future__ import annotations

import math

import numpy as np
import pinocchio as pin

from robots.model import RobotModel


def check_vector(value: np.ndarray, size: int, name: str = "q") -> np.ndarray:
    """``value`` as a float array of shape (size,), or ValueError naming ``name`` if its shape is wrong
    or it is not finite (with ‖value‖ < 1e154, far beyond any angle or position in metres: finiteness
    is tested cheaply as ``value·value`` not overflowing)."""
    value = np.asarray(value, dtype=float)
    if value.shape != (size,):
        raise ValueError(f"{name} must have shape ({size},), got {value.shape}")
    if not math.isfinite(value.dot(value)):
        raise ValueError(f"{name} must be finite, got {value}")
    return value


class Configuration:
    """Joint configuration ``q`` of a :class:`RobotModel` with its kinematics.

    :meth:`update` sets q; the kinematics (frame placements ``oMf``, joint placements and Jacobians)
    are computed once, on the first read of :attr:`data` after it, so :meth:`get_transform` and
    :meth:`get_frame_jacobian` cost no more forward kinematics, and a solver that runs its own
    (:class:`wbc.ik.native.NativeIK`) costs none in Python.
    """

    def __init__(self, robot: RobotModel, q: np.ndarray | None = None) -> None:
        self.robot = robot
        self.model = robot.model
        self._data = robot.model.createData()
        self.collision_model = robot.collision_model
        self.collision_data = pin.GeometryData(robot.collision_model)
        self._q = np.zeros(robot.model.nq)
        self._q_view = self._q.view()
        self._q_view.setflags(write=False)
        self._stale = True
        self._step = np.zeros(robot.model.nv)
        # q ⊕ δ is q + δ when every joint has nq = nv (revolute with limits, prismatic).
        self._vector_space = all(joint.nq == joint.nv for joint in robot.model.joints)
        self.update(pin.neutral(robot.model) if q is None else q)

    @property
    def q(self) -> np.ndarray:
        """The current joint vector (a read-only view)."""
        return self._q_view

    @property
    def data(self) -> pin.Data:
        """Pinocchio data with forward kinematics, frame placements and joint Jacobians for ``q``."""
        if self._stale:
            pin.computeJointJacobians(self.model, self._data, self._q)
            pin.updateFramePlacements(self.model, self._data)
            self._stale = False
        return self._data

    def update(self, q: np.ndarray) -> None:
        """Set ``q`` (its kinematics follow on the next read of :attr:`data`)."""
        if not (isinstance(q, np.ndarray) and q.shape == self._q.shape and math.isfinite(q.dot(q))):
            q = check_vector(q, self.model.nq)  # the slow path names what is wrong
        self._q[:] = q
        self._stale = True

    def writable_q(self) -> np.ndarray:
        """The joint vector's own buffer, for a compiled stage that moves q in place (the controller's cycle,
        :mod:`wbc.control.cycle`); :meth:`moved` after each write makes the kinematics follow."""
        return self._q

    def moved(self) -> None:
        """q was written in place (:meth:`writable_q`): the kinematics follow on the next read of
        :attr:`data`."""
        self._stale = True

    def get_transform(self, frame_id: int) -> pin.SE3:
        """Placement of a frame in the base frame, ``oMf`` (not copied: read it before the next update)."""
        return self.data.oMf[frame_id]

    def get_frame_jacobian(self, frame_id: int, reference: pin.ReferenceFrame = pin.LOCAL) -> np.ndarray:
        """The 6×nv frame Jacobian ``[v; ω] = J q̇``, in ``reference`` (LOCAL: the frame's own axes)."""
        return pin.getFrameJacobian(self.model, self.data, frame_id, reference)

    def integrate(self, v: np.ndarray, dt: float) -> np.ndarray:
        """``q ⊕ v dt``: the configuration reached by moving at joint velocity ``v`` for ``dt``."""
        return pin.integrate(self.model, self._q, v * dt)

    def integrate_inplace(self, v: np.ndarray, dt: float) -> None:
        """Move the configuration by ``v dt``; ValueError (q unchanged) unless v is finite."""
        if not self._vector_space:
            self.update(self.integrate(v, dt))
            return
        step = self._step
        np.multiply(v, dt, out=step)
        if not math.isfinite(step.dot(step)):
            raise ValueError(f"joint velocity must be finite, got {v}")
        self._q += step
        self._stale = True

"""Write your own IK task: keep the tool axis pointing straight down while the tip follows a target.

A task is a residual e(q) that the solver drives to zero, plus its Jacobian J = ∂e/∂q. Subclass
``tasks.Task``, pass its dimension and cost to ``super().__init__``, implement ``compute_error`` and
``compute_jacobian``, and resolve any frame name in ``bind``. That is all the solver needs: the
compiled solver (``NativeIK``, the one the controller runs) evaluates the task in Python once per
solve and weighs it as ½‖W(J Δq + α e)‖² in the same QP as the built-in ones, which it computes in C++.

Here: the tool's z axis z_t (third column of its rotation) should equal −z (down):

    e = z_t − (0, 0, −1),        ė = ω × z_t = −[z_t]× ω    ⇒    J = −[z_t]× J_ω

with J_ω the world-aligned angular Jacobian of the tool frame. The tip follows a 5 cm square with a
PositionTask (no orientation task), so without the new task nothing would hold the tool upright.

Run: ``python examples/custom_task.py`` — it prints the tool tilt from vertical (deg) and the tip
tracking error (mm) with and without the task, and checks the Jacobian against finite differences.
"""

from __future__ import annotations

import numpy as np
import pinocchio as pin

from wbc import (
    HOME,
    Configuration,
    ConfigurationLimit,
    DampingTask,
    NativeIK,
    PositionTask,
    PostureTask,
    Task,
    VelocityLimit,
    load_robot,
)

DOWN = np.array([0.0, 0.0, -1.0])


class ToolAxisTask(Task):
    """Keep a frame's z axis along a fixed world direction: e = z_frame − axis, J = −[z_frame]× J_ω."""

    def __init__(self, frame: str, axis: np.ndarray, cost: float, gain: float = 1.0) -> None:
        super().__init__(3, cost, gain)
        self.frame = frame
        self.axis = np.asarray(axis, dtype=float) / np.linalg.norm(axis)
        self.frame_id = -1

    def bind(self, model: pin.Model) -> None:
        if not model.existFrame(self.frame):
            raise ValueError(f"ToolAxisTask: unknown frame {self.frame!r}")
        self.frame_id = model.getFrameId(self.frame)

    def compute_error(self, configuration: Configuration) -> np.ndarray:
        return configuration.get_transform(self.frame_id).rotation[:, 2] - self.axis

    def compute_jacobian(self, configuration: Configuration) -> np.ndarray:
        z = configuration.get_transform(self.frame_id).rotation[:, 2]
        J = configuration.get_frame_jacobian(self.frame_id, pin.LOCAL_WORLD_ALIGNED)
        return -pin.skew(z) @ J[3:]


def tilt_deg(configuration: Configuration, frame_id: int) -> float:
    z = configuration.get_transform(frame_id).rotation[:, 2]
    return float(np.degrees(np.arccos(np.clip(z @ DOWN, -1.0, 1.0))))


def run(with_axis_task: bool, seconds: float = 4.0, dt: float = 1e-3) -> tuple[float, float]:
    """Follow the square; return the worst tool tilt (deg) and worst tip error (mm) after 0.5 s."""
    robot = load_robot("a2085")
    config = Configuration(robot, HOME)
    tip = PositionTask(robot.tool_frame, 1.0)
    start = config.get_transform(robot.frame_id(robot.tool_frame)).translation.copy()
    tasks: list[Task] = [tip, PostureTask(1e-2, target=HOME), DampingTask(1e-6)]
    if with_axis_task:
        tasks.append(ToolAxisTask(robot.tool_frame, DOWN, cost=1.0))
    ik = NativeIK(config, tasks, [VelocityLimit(robot.limits), ConfigurationLimit(robot.limits)])
    corners = start + np.array([[0, 0, 0], [0.05, 0, 0], [0.05, 0.05, 0], [0, 0.05, 0]])
    worst_tilt = worst_error = 0.0
    tool = robot.frame_id(robot.tool_frame)
    for k in range(int(seconds / dt)):
        t = k * dt
        side, fraction = divmod(t, 1.0)  # one side of the square per second
        a, b = corners[int(side) % 4], corners[(int(side) + 1) % 4]
        target = a + fraction * (b - a)
        tip.set_target(target)
        result = ik.solve(config, dt)
        config.integrate_inplace(result.v, dt)
        if t > 0.5:
            worst_tilt = max(worst_tilt, tilt_deg(config, tool))
            error = np.linalg.norm(config.get_transform(tool).translation - target)
            worst_error = max(worst_error, 1e3 * error)
    return worst_tilt, worst_error


def jacobian_check() -> float:
    """Largest difference between ToolAxisTask's Jacobian and central finite differences."""
    robot = load_robot("a2085")
    task = ToolAxisTask(robot.tool_frame, DOWN, 1.0)
    task.bind(robot.model)
    q = HOME + np.array([0.2, -0.1, 0.3, 0.1, -0.2, 0.4])
    config = Configuration(robot, q)
    analytic = task.compute_jacobian(config)
    numeric = np.empty_like(analytic)
    for i in range(robot.model.nv):
        step = np.zeros(robot.model.nv)
        step[i] = 1e-6
        config.update(pin.integrate(robot.model, q, step))
        plus = task.compute_error(config)
        config.update(pin.integrate(robot.model, q, -step))
        numeric[:, i] = (plus - task.compute_error(config)) / 2e-6
    return float(np.max(np.abs(analytic - numeric)))


def main() -> None:
    print(f"Jacobian vs finite differences: max |ΔJ| = {jacobian_check():.2e}")
    robot = load_robot()
    home_tilt = tilt_deg(Configuration(robot, HOME), robot.frame_id(robot.tool_frame))
    print(f"HOME tool tilt from vertical: {home_tilt:.2f}°")
    for with_task in (False, True):
        tilt, error = run(with_task)
        label = "with ToolAxisTask   " if with_task else "without ToolAxisTask"
        print(f"{label}: worst tool tilt {tilt:6.3f}°, worst tip error {error:6.3f} mm")


if __name__ == "__main__":
    main()

"""The compiled IK (wbc.ik.native.NativeIK) against its test oracle (tests/oracle_ik.OracleIK): two
independent implementations of one QP — numpy + Pinocchio/coal/proxqp through their Python bindings,
and C++ against the same libraries' C++ API — must build the same QP and return the same velocity,
status and diagnostics, step after step, on streams that exercise every limit, the collision rows,
the relaxation of the acceleration limit and the fallbacks. Then the hook through which tasks and
limits written in Python join the compiled QP, the codes the kernel shares with Python, and the
per-task revisions that decide what is re-sent to the kernel."""

from __future__ import annotations

import numpy as np
import pinocchio as pin
import pytest
import qpsolvers
from oracle_ik import AGREEMENT, EXACT_AGREEMENT, OracleIK

from robots.a2085 import HOME
from robots.configuration import Configuration
from robots.model import load_robot
from robots.obstacles import Obstacle
from tasks import (
    AccelerationLimit,
    CollisionAvoidance,
    ConfigurationLimit,
    DampingTask,
    FrameTask,
    OrientationTask,
    PositionTask,
    PostureTask,
    Task,
    VelocityLimit,
)
from wbc.ik.differential import IKStatus
from wbc.ik.native import NativeIK

ROBOT = load_robot("a2085")
EE = "end_effector"
DT = 1e-3
BOX = Obstacle("box", "box", pos=np.array([0.5, -0.1, -0.04]), size=np.array([0.3, 0.4, 0.1]))
POST = Obstacle("post", "cylinder", pos=np.array([0.35, 0.25, 0.2]), size=np.array([0.04, 0.4]))
BALL = Obstacle("ball", "sphere", pos=np.array([0.3, -0.3, 0.35]), size=np.array([0.05]))
PILL = Obstacle("pill", "capsule", pos=np.array([0.2, 0.35, 0.45]), size=np.array([0.03, 0.2]))


def make_pair(tasks_of, limits, obstacles=None):
    """The same problem twice: (configuration, tasks, solver) for the oracle and for the kernel."""
    built = []
    for solver in (OracleIK, NativeIK):
        config = Configuration(ROBOT, HOME)
        tasks = tasks_of(config)
        collision = CollisionAvoidance(ROBOT, obstacles) if obstacles is not None else None
        built.append((config, tasks, solver(config, tasks, limits, collision)))
    return built


def pose_tasks(config):
    frame = FrameTask(EE, [1.0, 1.0, 0.8], [1.0, 0.5, 1.0], gain=0.9, lm_damping=1.0)
    frame.set_target_from_configuration(config)
    return [frame, PostureTask(1e-3, target=HOME), DampingTask(1e-6)]


def wandering_target(start: pin.SE3, k: int) -> tuple[np.ndarray, np.ndarray]:
    """A target that sweeps down into the box, out past the reach and back (m, rotation)."""
    t = k * DT
    sweep = [0.4 * np.sin(0.7 * t), 0.1 * np.cos(3 * t) - 0.1, 0.2 * np.sin(2 * t) - 0.25]
    position = start.translation + np.array(sweep)
    rotation = start.rotation @ pin.exp3(np.array([0.4 * np.sin(t), 0.0, 0.6 * np.sin(0.7 * t)]))
    return position, rotation


def assert_same_step(a, b) -> None:
    assert a.status is b.status, (a, b)
    np.testing.assert_allclose(b.v, a.v, atol=AGREEMENT, rtol=0)
    assert b.info.collision_rows == a.info.collision_rows
    assert b.info.lookahead_rows == a.info.lookahead_rows
    assert b.info.relaxed == a.info.relaxed
    assert b.info.min_distance == pytest.approx(a.info.min_distance, abs=1e-12)
    assert b.info.active_joint_bounds == a.info.active_joint_bounds
    assert sorted(b.info.active_collision_pairs) == sorted(a.info.active_collision_pairs)
    assert bool(b.info.fallback_reason) == bool(a.info.fallback_reason)


@pytest.mark.parametrize("acceleration", [False, True])
def test_kernel_matches_the_oracle_step_by_step(acceleration) -> None:
    """3 s of a wandering target with self-collision and four obstacle primitives: the same QP (to
    1e-12), the same velocity (to AGREEMENT), the same active sets, along one shared trajectory."""
    limits = [VelocityLimit(ROBOT.limits), ConfigurationLimit(ROBOT.limits)]
    if acceleration:
        limits.append(AccelerationLimit(ROBOT.limits))
    (config_p, tasks_p, oracle), (config_n, tasks_n, native) = make_pair(
        pose_tasks, limits, [BOX, POST, BALL, PILL]
    )
    start = tasks_p[0].target
    rows_seen = relaxed_seen = active_seen = 0
    for k in range(3000):
        for tasks in (tasks_p, tasks_n):
            tasks[0].set_target(*wandering_target(start, k))
        if k % 250 == 0:
            H_p, g_p, box_p, G_p, h_p = oracle.compute_qp(config_p, DT)
            H_n, g_n, box_n, G_n, h_n = native.compute_qp(config_n, DT)
            np.testing.assert_allclose(H_n, H_p, rtol=1e-12, atol=1e-12)
            np.testing.assert_allclose(g_n, g_p, rtol=1e-12, atol=1e-12)
            # The acceleration box is relative to each solver's own previous velocity.
            np.testing.assert_allclose(box_n, box_p, atol=AGREEMENT)
            # The same rows, ordered by collision pair.
            order_p, order_n = np.argsort(oracle.collision.active_pairs), np.argsort(native.row_pairs)
            np.testing.assert_allclose(G_n[order_n], G_p[order_p], atol=1e-12)
            np.testing.assert_allclose(h_n[order_n], h_p[order_p], atol=1e-12)
        a, b = oracle.solve(config_p, DT), native.solve(config_n, DT)
        assert_same_step(a, b)
        rows_seen += a.info.collision_rows > 0
        relaxed_seen += a.info.relaxed
        active_seen += bool(a.info.active_collision_pairs)
        for config in (config_p, config_n):
            config.integrate_inplace(a.v, DT)
        np.testing.assert_allclose(native.previous_velocity, oracle.previous_velocity, atol=AGREEMENT)
    assert rows_seen > 300 and active_seen > 50
    if acceleration:
        assert relaxed_seen > 0


def test_kernel_handles_position_and_orientation_tasks_and_changed_weights() -> None:
    """Split position/orientation tasks, a posture target and weights changed mid-run."""

    def split_tasks(config):
        position = PositionTask(EE, 1.0)
        orientation = OrientationTask(EE, 0.5)
        position.set_target_from_configuration(config)
        orientation.set_target_from_configuration(config)
        return [position, orientation, PostureTask(1e-2, target=HOME), DampingTask(1e-4)]

    limits = [VelocityLimit(ROBOT.limits), ConfigurationLimit(ROBOT.limits)]
    (config_p, tasks_p, oracle), (config_n, tasks_n, native) = make_pair(split_tasks, limits)
    start = tasks_p[0].target
    for k in range(600):
        position, rotation = wandering_target(start, k)
        for tasks in (tasks_p, tasks_n):
            tasks[0].set_target(position)
            tasks[1].set_target(rotation)
            if k == 200:
                tasks[0].cost = [2.0, 1.0, 0.5]
                tasks[1].gain = 0.5
                tasks[2].set_target(HOME + 0.1)
            if k == 400:
                tasks[1].lm_damping = 0.0
                tasks[3].cost = 1e-2
        a, b = oracle.solve(config_p, DT), native.solve(config_n, DT)
        assert_same_step(a, b)
        for config in (config_p, config_n):
            config.integrate_inplace(a.v, DT)


def test_kernel_falls_back_like_the_oracle() -> None:
    """Wrist deep in a box with tiny velocity limits: both stop (v = 0) with the same status; turned
    away, both solve again."""
    wrist = Configuration(ROBOT, HOME).get_transform(ROBOT.frame_id(EE)).translation
    deep = Obstacle("deep", "box", pos=wrist, size=np.array([0.2, 0.2, 0.2]))

    def frame_only(config):
        frame = FrameTask(EE, 1.0, 1.0)
        frame.set_target_from_configuration(config)
        return [frame]

    (config_p, tasks_p, oracle), (config_n, tasks_n, native) = make_pair(
        frame_only, [VelocityLimit(ROBOT.limits, scale=1e-3)], [deep]
    )
    for ik in (oracle, native):
        ik.reset(np.full(6, 0.1))
    a, b = oracle.solve(config_p, DT), native.solve(config_n, DT)
    assert not a.ok
    assert_same_step(a, b)
    np.testing.assert_array_equal(native.previous_velocity, np.zeros(6))
    for config, tasks in ((config_p, tasks_p), (config_n, tasks_n)):
        config.update(HOME + [np.pi / 2, 0, 0, 0, 0, 0])
        tasks[0].set_target_from_configuration(config)
    assert oracle.solve(config_p, DT).ok and native.solve(config_n, DT).ok


def test_kernel_runs_its_own_kinematics() -> None:
    """The kernel reads q only: the configuration's Python kinematics are never computed for it."""
    config = Configuration(ROBOT, HOME)
    frame = FrameTask(EE, 1.0, 1.0)
    frame.set_target_from_configuration(config)
    ik = NativeIK(config, [frame], [VelocityLimit(ROBOT.limits)])
    target = frame.target
    frame.set_target(target.translation + [0.02, 0.0, 0.0], target.rotation)
    for _ in range(50):
        config.integrate_inplace(ik.solve(config, DT).v, DT)
    assert config._stale  # nothing read config.data since the last integration
    reached = config.get_transform(ROBOT.frame_id(EE)).translation
    assert np.linalg.norm(reached - target.translation - [0.02, 0.0, 0.0]) < 1e-9


class ToolHeightTask(Task):
    """A task of our own, in Python: the tool's height, e = z − z* (m), J = the z row of the world-aligned
    frame Jacobian."""

    def __init__(self, height: float) -> None:
        super().__init__(1, 2.0, gain=0.5, lm_damping=0.1)
        self.height = height
        self.frame_id = -1
        self.broken = False  # then the error is NaN (a broken sensor, say)

    def bind(self, model) -> None:
        self.frame_id = model.getFrameId(EE)

    def compute_error(self, configuration):
        z = configuration.get_transform(self.frame_id).translation[2]
        return np.array([np.nan if self.broken else z - self.height])

    def compute_jacobian(self, configuration):
        return configuration.get_frame_jacobian(self.frame_id, pin.LOCAL_WORLD_ALIGNED)[2:3].copy()


class SlowWrist:
    """A box limit of our own: |v_j| ≤ 0.3 rad/s on the three wrist joints, the others free."""

    def __init__(self) -> None:
        self.bounds = np.array([[-np.inf] * 3 + [-0.3] * 3, [np.inf] * 3 + [0.3] * 3])

    def velocity_bounds(self, configuration, dt, previous_velocity):
        return self.bounds


class HeightFloor:
    """An inequality limit of our own: keep the tool above z_min, closing at most the share γ of the gap
    per step: −J_z v ≤ γ (z − z_min) / dt (one row; room for two, so the second is padding)."""

    max_rows = 2

    def __init__(self, floor: float, gain: float = 0.5) -> None:
        self.floor, self.gain = floor, gain
        self.broken = False

    def compute_qp_inequalities(self, configuration, dt):
        frame = ROBOT.frame_id(EE)
        z = configuration.get_transform(frame).translation[2]
        G = -configuration.get_frame_jacobian(frame, pin.LOCAL_WORLD_ALIGNED)[2:3]
        h = np.array([np.nan if self.broken else self.gain * (z - self.floor) / dt])
        return G, h


FLOOR = 0.08  # m: 7 cm under the tool at HOME, above where the wandering target goes


def custom_tasks(config):
    return [*pose_tasks(config), ToolHeightTask(0.12)]


def test_custom_parts_join_the_compiled_qp_like_the_oracles() -> None:
    """A task, a box limit and an inequality limit written in Python, beside the built-ins, the
    collision rows and the acceleration limit: the same QP (the inequality row after the collision
    rows) and the same steps as the oracle, along one trajectory; the floor and the wrist box hold
    and are reached."""
    limits = [VelocityLimit(ROBOT.limits), SlowWrist(), ConfigurationLimit(ROBOT.limits), HeightFloor(FLOOR),
              AccelerationLimit(ROBOT.limits)]  # fmt: skip
    (config_p, tasks_p, oracle), (config_n, tasks_n, native) = make_pair(custom_tasks, limits, [BOX, POST])
    start = tasks_p[0].target
    lowest, fastest_wrist = np.inf, 0.0
    for k in range(2000):
        for tasks in (tasks_p, tasks_n):
            tasks[0].set_target(*wandering_target(start, k))
        if k % 200 == 0:
            H_p, g_p, box_p, G_p, h_p = oracle.compute_qp(config_p, DT)
            H_n, g_n, box_n, G_n, h_n = native.compute_qp(config_n, DT)
            np.testing.assert_allclose(H_n, H_p, rtol=1e-12, atol=1e-12)
            np.testing.assert_allclose(g_n, g_p, rtol=1e-12, atol=1e-12)
            np.testing.assert_allclose(box_n, box_p, atol=AGREEMENT)
            np.testing.assert_allclose(G_n[-2:], G_p[-2:], atol=1e-12)  # the floor's two rows, last
            np.testing.assert_allclose(h_n[-2:], h_p[-2:], atol=1e-12)
            assert h_n[-1] == np.inf and not G_n[-1].any()
        a, b = oracle.solve(config_p, DT), native.solve(config_n, DT)
        assert_same_step(a, b)
        assert a.ok
        for config in (config_p, config_n):
            config.integrate_inplace(a.v, DT)
        lowest = min(lowest, config_n.get_transform(ROBOT.frame_id(EE)).translation[2])
        fastest_wrist = max(fastest_wrist, float(np.abs(b.v[3:]).max()))
    assert FLOOR - 1e-6 < lowest < FLOOR + 1e-3  # held, and pressed against
    assert 0.3 - 1e-6 < fastest_wrist <= 0.3 + 1e-9


def test_a_subclass_of_a_builtin_task_runs_through_the_hook() -> None:
    """A FrameTask subclass may override its equations, so it is evaluated in Python (once per solve),
    and without overrides it steps exactly as the compiled built-in does."""

    class CountingFrameTask(FrameTask):
        calls = 0

        def compute_error(self, configuration):
            self.calls += 1
            return super().compute_error(configuration)

    runs = []
    for kind in (FrameTask, CountingFrameTask):
        config = Configuration(ROBOT, HOME)
        frame = kind(EE, [1.0, 1.0, 0.8], [1.0, 0.5, 1.0], gain=0.9)
        frame.set_target_from_configuration(config)
        ik = NativeIK(config, [frame, PostureTask(1e-3, target=HOME)], [VelocityLimit(ROBOT.limits)])
        start, velocities = frame.target, []
        for k in range(300):
            frame.set_target(*wandering_target(start, k))
            result = ik.solve(config, DT)
            config.integrate_inplace(result.v, DT)
            velocities.append(result.v)
        runs.append(np.array(velocities))
    assert frame.calls == 300
    np.testing.assert_allclose(runs[1], runs[0], atol=AGREEMENT)


class RandomRows(Task):
    """A task whose rows are drawn afresh at every solve: A (8 × 6), b, with a spread of scales."""

    def __init__(self, rng: np.random.Generator) -> None:
        super().__init__(8, 1.0)
        self.rng = rng
        self.A, self.b = np.zeros((8, 6)), np.zeros(8)

    def draw(self) -> None:
        scales = 10.0 ** self.rng.uniform(-2, 1, 6)
        self.A[:] = self.rng.standard_normal((8, 6)) * scales
        self.b[:] = 1e-3 * self.rng.standard_normal(8)

    def fill_weighted_rows(self, configuration, A, b):
        A[:], b[:] = self.A, self.b
        return 0.0


class RandomBox:
    """A box limit of our own, drawn by the test: some sides infinite, some joints pinned."""

    def __init__(self) -> None:
        self.bounds = np.zeros((2, 6))

    def velocity_bounds(self, configuration, dt, previous_velocity):
        return self.bounds


def test_a_box_only_qp_is_solved_exactly() -> None:
    """With no row in the QP the kernel solves it by its active set (wbc/ik/box_qp.hpp): on random
    problems — ill-scaled rows, boxes that cut the unconstrained optimum on several sides, infinite
    sides, pinned joints, boxes that drift slowly (the warm start's case) or jump (a stale working set) —
    the same velocity as daqp's to 1e-9, and the optimality conditions hold on their own: v in the box,
    ∇ = H v + g zero on the free joints, ≥ 0 at a lower bound, ≤ 0 at an upper."""
    rng = np.random.default_rng(7)
    config = Configuration(ROBOT, HOME)
    rows, box = RandomRows(rng), RandomBox()
    native = NativeIK(config, [rows, DampingTask(1e-6)], [box])
    held = 0
    for k in range(600):
        if k % 20 == 0:  # a new problem; between, the same one drifting
            rows.draw()
            centre = 0.5 * rng.standard_normal(6)
            width = rng.uniform(0.01, 1.0, 6)
        centre += 1e-3 * rng.standard_normal(6)
        box.bounds[:] = centre - width, centre + width
        box.bounds[0, rng.random(6) < 0.15] = -np.inf
        box.bounds[1, rng.random(6) < 0.15] = np.inf
        pinned = rng.random(6) < 0.05
        box.bounds[:, pinned] = centre[pinned]
        H, g, lower_upper, _, _ = native.compute_qp(config, DT)
        result = native.solve(config, DT)
        assert result.ok
        exact = qpsolvers.solve_qp(H, g, lb=lower_upper[0], ub=lower_upper[1], solver="daqp")
        np.testing.assert_allclose(result.v, exact, atol=EXACT_AGREEMENT * (1 + np.abs(exact).max()), rtol=0)
        v, (lower, upper) = result.v, lower_upper
        assert np.all(lower <= v) and np.all(v <= upper)
        gradient = H @ v + g
        at_lower, at_upper = v == lower, v == upper
        free = ~(at_lower | at_upper)
        scale = 1e-9 * (1 + np.abs(g).max() + np.abs(H).max() * np.abs(v).max())
        assert np.all(np.abs(gradient[free]) <= scale)
        assert np.all(gradient[at_lower & ~at_upper] >= -scale)
        assert np.all(gradient[at_upper & ~at_lower] <= scale)
        held += int(np.count_nonzero(~free))
    assert held > 1000  # the boxes bind: on average about two joints a step


class VelocityRows:
    """The velocity limit written as inequality rows: [I; −I] v ≤ [v_max; v_max]."""

    def compute_qp_inequalities(self, configuration, dt):
        return np.vstack([np.eye(6), -np.eye(6)]), np.concatenate([ROBOT.limits.velocity] * 2)


def test_inequality_rows_bind_like_the_box_they_spell() -> None:
    """A 10 cm jump of the target saturates the velocities. With the velocity limit written as twelve
    rows G v ≤ h, every step is the optimum of the QP with the built-in velocity box (that solver's
    ``compute_qp``, solved exactly by daqp, an unrelated active-set solver) to 1e-6 rad/s."""
    config = Configuration(ROBOT, HOME)
    solvers = []
    for limit in (VelocityLimit(ROBOT.limits), VelocityRows()):
        frame = FrameTask(EE, 1.0, 1.0)
        frame.set_target_from_configuration(config)
        target = frame.target
        frame.set_target(target.translation + [0.0, 0.1, -0.05], target.rotation)
        solvers.append(NativeIK(config, [frame, PostureTask(1e-3, target=HOME)], [limit]))
    boxed, rowed = solvers
    saturated = 0
    for _ in range(300):
        H, g, box, G, h = boxed.compute_qp(config, DT)
        assert len(h) == 0
        exact = qpsolvers.solve_qp(H, g, lb=box[0], ub=box[1], solver="daqp")
        result = rowed.solve(config, DT)
        assert result.ok
        np.testing.assert_allclose(result.v, exact, atol=1e-6)
        saturated += bool(np.isclose(np.abs(exact), ROBOT.limits.velocity, rtol=1e-9).any())
        config.integrate_inplace(result.v, DT)
    assert saturated > 30


def test_broken_custom_parts_stop_the_arm_or_raise_and_harm_nothing() -> None:
    """NaN from a custom task, box or row: v = 0 and NON_FINITE, then the next clean step solves. A
    custom part giving the wrong shapes, or raising: a ValueError naming it before the kernel runs, and
    the solver steps on exactly as a twin that never saw it."""
    solvers = []
    for _ in range(2):
        config = Configuration(ROBOT, HOME)
        frame = FrameTask(EE, 1.0, 1.0)
        frame.set_target_from_configuration(config)
        height, wrist, floor = ToolHeightTask(0.12), SlowWrist(), HeightFloor(FLOOR)
        limits = [VelocityLimit(ROBOT.limits), wrist, floor, AccelerationLimit(ROBOT.limits)]
        solvers.append((config, height, wrist, floor, NativeIK(config, [frame, height], limits)))
    config, height, wrist, floor, ik = solvers[0]
    twin_config, *_, twin = solvers[1]
    for part in (height, floor):
        part.broken = True
        result = ik.solve(config, DT)
        assert result.status is IKStatus.NON_FINITE and result.info.fallback_reason
        np.testing.assert_array_equal(result.v, np.zeros(6))
        part.broken = False
    wrist.bounds[0, 0] = np.nan
    assert ik.solve(config, DT).status is IKStatus.NON_FINITE
    wrist.bounds[0, 0] = -np.inf
    for solver, configuration in ((ik, config), (twin, twin_config)):
        assert solver.solve(configuration, DT).ok  # the first step of each from rest

    good_bounds, good_rows = wrist.bounds, floor.compute_qp_inequalities
    wrist.bounds = np.zeros(6)
    with pytest.raises(ValueError, match=r"SlowWrist.velocity_bounds must give shape \(2, 6\)"):
        ik.solve(config, DT)
    wrist.bounds = good_bounds
    floor.compute_qp_inequalities = lambda configuration, dt: (np.zeros((3, 6)), np.zeros(3))
    with pytest.raises(ValueError, match="HeightFloor.compute_qp_inequalities must give .* m ≤ 2"):
        ik.solve(config, DT)
    floor.compute_qp_inequalities = good_rows
    height.compute_error = lambda configuration: np.zeros(2)
    with pytest.raises(ValueError):
        ik.solve(config, DT)
    del height.compute_error
    for _ in range(20):
        a, b = ik.solve(config, DT), twin.solve(twin_config, DT)
        np.testing.assert_array_equal(a.v, b.v)
        config.integrate_inplace(a.v, DT)
        twin_config.integrate_inplace(b.v, DT)


def test_what_is_no_task_or_limit_is_refused_by_name() -> None:
    config = Configuration(ROBOT, HOME)
    with pytest.raises(TypeError, match="dict is not a task"):
        NativeIK(config, [{}])
    with pytest.raises(TypeError, match="str is not a limit"):
        NativeIK(config, [DampingTask(1.0)], ["velocity"])
    with pytest.raises(TypeError, match="CollisionAvoidance goes in the solver's collision argument"):
        NativeIK(config, [DampingTask(1.0)], [CollisionAvoidance(ROBOT, [BOX])])

    class NoRows:
        def compute_qp_inequalities(self, configuration, dt):
            return None, None

    with pytest.raises(ValueError, match="NoRows: an inequality limit needs at least one row"):
        NativeIK(config, [DampingTask(1.0)], [NoRows()])


def test_codes_shared_with_the_kernel_are_paired_by_name() -> None:
    """Every status, task, limit and shape kind the Python side uses is the kernel's code of the same
    name (so reordering an enum on either side cannot remap one), and the kernel has no other."""
    from wbc.ik import _ik_kernel, native

    kernel_statuses = _ik_kernel.Status.__members__
    assert set(kernel_statuses) == {status.name for status in IKStatus}
    assert {code: status.name for code, status in native.STATUSES.items()} == {
        int(member): name for name, member in kernel_statuses.items()
    }
    tables = ((native.FRAME_TASKS | native.JOINT_TASKS, _ik_kernel.TaskKind, {"Custom"}),
              (native.BOX_LIMITS, _ik_kernel.LimitKind, {"Custom"}),
              (native.SHAPES, _ik_kernel.ShapeKind, set()))  # fmt: skip
    for table, kinds, hooks in tables:
        for kind, code in table.items():
            assert code is kinds.__members__[kind.__name__]
        assert set(kinds.__members__) == {kind.__name__ for kind in table} | hooks
    kernel = _ik_kernel.IKKernel(ROBOT.model.saveToString(), 1e-12, 1e-8, 100, 200, 1e-9, 1e-7)
    with pytest.raises(TypeError):
        kernel.add_joint_task(4, np.zeros(0))  # a bare number is no kind


class RecordingKernel:
    """The kernel, with the indices of the tasks whose weights were sent to it recorded."""

    def __init__(self, kernel) -> None:
        self.kernel, self.sent = kernel, []

    def set_task_weights(self, index, *weights) -> None:
        self.sent.append(index)
        self.kernel.set_task_weights(index, *weights)

    def __getattr__(self, name):
        return getattr(self.kernel, name)


def test_a_task_revision_is_its_own_so_only_that_task_is_resent() -> None:
    """Changing one task's weight moves its revision alone; the solver re-sends that task only, and the
    new weight is in force (the step equals that of a solver built with it)."""
    config = Configuration(ROBOT, HOME)
    frame, posture = FrameTask(EE, 1.0, 1.0), PostureTask(1e-3, target=HOME)
    frame.set_target(config.get_transform(ROBOT.frame_id(EE)).translation + [0.0, 0.02, 0.0], np.eye(3))
    ik = NativeIK(config, [frame, posture, DampingTask(1e-6)], [VelocityLimit(ROBOT.limits)])
    ik.solve(config, DT)
    recorder = ik._kernel = RecordingKernel(ik._kernel)
    ik.solve(config, DT)
    assert recorder.sent == []
    revisions = frame.revision, posture.revision
    posture.cost = 0.5
    assert (frame.revision, posture.revision) == (revisions[0], revisions[1] + 1)
    ik.solve(config, DT)
    assert recorder.sent == [1]
    frame.gain = 0.5
    frame.lm_damping = 0.2
    result = ik.solve(config, DT)
    assert recorder.sent == [1, 0]

    fresh_frame, fresh_posture = (
        FrameTask(EE, 1.0, 1.0, gain=0.5, lm_damping=0.2),
        PostureTask(0.5, target=HOME),
    )
    fresh_frame.set_target_transform(frame.target)
    fresh = NativeIK(config, [fresh_frame, fresh_posture, DampingTask(1e-6)], [VelocityLimit(ROBOT.limits)])
    np.testing.assert_allclose(result.v, fresh.solve(config, DT).v, atol=AGREEMENT)


def test_a_solve_that_integrates_moves_the_configuration_as_integrate_inplace_would() -> None:
    """``solve(..., integrate=True)`` is ``solve`` then ``configuration.integrate_inplace(v, dt)`` to the
    bit, with the kinematics following; a step that fails (here a NaN from a custom box) leaves q where
    it was."""
    configs, solvers, tasks = [], [], []
    box = RandomBox()
    box.bounds[0], box.bounds[1] = -1.0, 1.0
    for _ in range(2):
        config = Configuration(ROBOT, HOME)
        frame = FrameTask(EE, 1.0, 1.0)
        frame.set_target_from_configuration(config)
        configs.append(config)
        tasks.append(frame)
        limits = [VelocityLimit(ROBOT.limits), box]
        solvers.append(NativeIK(config, [frame, PostureTask(1e-3, target=HOME)], limits))
    start = tasks[0].target
    for k in range(200):
        for frame in tasks:
            frame.set_target(*wandering_target(start, 10 * k))
        two_calls = solvers[0].solve(configs[0], DT)
        configs[0].integrate_inplace(two_calls.v, DT)
        one_call = solvers[1].solve(configs[1], DT, integrate=True)
        assert one_call.ok and np.array_equal(one_call.v, two_calls.v)
        assert np.array_equal(configs[1].q, configs[0].q)
        frame_id = ROBOT.frame_id(EE)
        assert np.array_equal(configs[1].get_transform(frame_id).np, configs[0].get_transform(frame_id).np)
    box.bounds[0, 2] = np.nan
    before = configs[1].q.copy()
    failed = solvers[1].solve(configs[1], DT, integrate=True)
    assert failed.status is IKStatus.NON_FINITE and np.array_equal(configs[1].q, before)


def test_kernel_rejects_bad_input_and_stays_usable() -> None:
    config = Configuration(ROBOT, HOME)
    frame = FrameTask(EE, 1.0, 1.0)
    ik = NativeIK(config, [frame, PostureTask(1e-3)], [VelocityLimit(ROBOT.limits)])
    with pytest.raises(ValueError, match="FrameTask: no target"):
        ik.solve(config, DT)
    frame.set_target_from_configuration(config)
    with pytest.raises(ValueError, match="PostureTask: no target"):
        ik.solve(config, DT)
    ik.tasks[1].set_target(HOME)
    for bad in (float("nan"), 0.0, -DT, float("inf")):
        with pytest.raises(ValueError, match="dt"):
            ik.solve(config, bad)
    with pytest.raises(ValueError, match="velocity"):
        ik.reset(np.array([np.nan] * 6))
    result = ik.solve(config, DT)
    assert result.status is IKStatus.SOLVED
    np.testing.assert_allclose(result.v, 0.0, atol=1e-9)


def test_kernel_refuses_malformed_buffers() -> None:
    """The kernel checks what it is handed (NativeIK hands it only well-formed data)."""
    from wbc.ik._ik_kernel import ShapeKind, TaskKind

    from wbc.ik import _ik_kernel

    kernel = _ik_kernel.IKKernel(ROBOT.model.saveToString(), 1e-12, 1e-8, 100, 200, 1e-9, 1e-7)
    with pytest.raises(ValueError, match="target position must be a C-contiguous float64 array of 3"):
        kernel.add_frame_task(TaskKind.FrameTask, ROBOT.frame_id(EE), np.zeros(4), np.eye(3))
    with pytest.raises(ValueError, match="frame id 999"):
        kernel.add_frame_task(TaskKind.FrameTask, 999, np.zeros(3), np.eye(3))
    with pytest.raises(ValueError, match="add_frame_task takes a frame task kind"):
        kernel.add_frame_task(TaskKind.PostureTask, ROBOT.frame_id(EE), np.zeros(3), np.eye(3))
    with pytest.raises(ValueError, match="a shape needs its sizes"):
        kernel.add_geometry("box", ShapeKind.Box, np.zeros(2), 1, 0, np.eye(4))
    with pytest.raises(ValueError, match="parent joint 42"):
        kernel.add_geometry("box", ShapeKind.Box, np.ones(3), 42, 0, np.eye(4))
    with pytest.raises(ValueError, match="custom task rows must have shape"):
        kernel.add_custom_task(np.zeros((2, 5)), np.zeros(2), np.zeros(1))
    with pytest.raises(ValueError, match="inequality rows must have shape"):
        kernel.add_inequality_rows(np.zeros((0, 6)), np.zeros(0))
    with pytest.raises(ValueError, match="custom limit bounds must be a C-contiguous float64 array of 12"):
        kernel.add_custom_limit(False, np.zeros((2, 5)))
    kernel.add_joint_task(TaskKind.DampingTask, np.zeros(0))
    kernel.finalize()
    with pytest.raises(ValueError, match="q must have nq = 6"):
        kernel.compute_qp(np.zeros(5), DT)

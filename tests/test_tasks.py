"""Tasks and limits: Jacobians against finite differences, QP objectives against their equations,
collision rows against the distance change coal measures, and input validation."""

from __future__ import annotations

import coal
import numpy as np
import pinocchio as pin
import pytest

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
    self_collision_pairs,
)
from tasks.collision import LOOKAHEAD_TOLERANCE

ROBOT = load_robot("a2085")
RNG = np.random.default_rng(7)


def random_configurations(count: int) -> list[np.ndarray]:
    return [HOME + RNG.uniform(-1.0, 1.0, 6) for _ in range(count)]


def numeric_jacobian(task: Task, q: np.ndarray, step: float = 1e-6) -> np.ndarray:
    """Central differences of the task error along each tangent direction, q ⊕ ±h e_i (pin.integrate)."""
    config = Configuration(ROBOT, q)
    columns = []
    for i in range(ROBOT.model.nv):
        delta = np.zeros(ROBOT.model.nv)
        delta[i] = step
        config.update(pin.integrate(ROBOT.model, q, delta))
        plus = task.compute_error(config)
        config.update(pin.integrate(ROBOT.model, q, -delta))
        minus = task.compute_error(config)
        columns.append((plus - minus) / (2 * step))
    return np.array(columns).T


def random_target(task: Task) -> None:
    """A target 0.1–0.4 m and up to ~2.5 rad away from HOME's end effector, so Jlog3 ≠ I."""
    config = Configuration(ROBOT, HOME + RNG.uniform(-1.2, 1.2, 6))
    pose = config.get_transform(ROBOT.frame_id("end_effector"))
    if isinstance(task, FrameTask):
        task.set_target(pose.translation, pose.rotation)
    elif isinstance(task, PositionTask):
        task.set_target(pose.translation)
    elif isinstance(task, OrientationTask):
        task.set_target(pose.rotation)
    elif isinstance(task, PostureTask):
        task.set_target(config.q)


# Tasks whose error depends on q. DampingTask has none: its residual is the step itself (W Δq), so it
# has no error to differentiate; its objective is checked in test_damping_task_penalises_the_step.
CONFIGURATION_TASKS = [
    lambda: FrameTask("end_effector", 1.0, 1.0),
    lambda: FrameTask("tool_tip", [1.0, 2.0, 3.0], [0.5, 0.7, 0.9], gain=0.5, lm_damping=0.3),
    lambda: PositionTask("end_effector", 2.0),
    lambda: OrientationTask("end_effector", [1.0, 0.1, 3.0]),
    lambda: PostureTask(np.linspace(0.1, 1.0, 6)),
]
TASKS = [*CONFIGURATION_TASKS, lambda: DampingTask(0.3)]


def test_damping_task_penalises_the_step() -> None:
    """DampingTask: H = w² I, c = 0 at any configuration."""
    task = DampingTask([0.1, 0.2, 0.3, 0.4, 0.5, 0.6])
    H, c = task.compute_qp_objective(Configuration(ROBOT, random_configurations(1)[0]))
    np.testing.assert_allclose(H, np.diag([0.1, 0.2, 0.3, 0.4, 0.5, 0.6]) ** 2)
    np.testing.assert_array_equal(c, np.zeros(6))


@pytest.mark.parametrize("make_task", CONFIGURATION_TASKS)
def test_jacobian_matches_finite_differences(make_task) -> None:
    task = make_task()
    task.bind(ROBOT.model)
    for q in random_configurations(4):
        random_target(task)
        config = Configuration(ROBOT, q)
        analytic = task.compute_jacobian(config)
        numeric = numeric_jacobian(task, q)
        assert analytic.shape == (task.dim, 6)
        np.testing.assert_allclose(analytic, numeric, atol=2e-7)


@pytest.mark.parametrize("make_task", TASKS)
def test_qp_objective_is_weighted_least_squares(make_task) -> None:
    """H = JᵀW²J + λ‖αWe‖² I and c = α JᵀW² e."""
    task = make_task()
    task.bind(ROBOT.model)
    random_target(task)
    config = Configuration(ROBOT, random_configurations(1)[0])
    J, e, w = task.compute_jacobian(config), task.compute_error(config), task.cost
    W2 = np.diag(w**2)
    mu = task.lm_damping * np.sum((task.gain * w * e) ** 2)
    H, c = task.compute_qp_objective(config)
    np.testing.assert_allclose(H, J.T @ W2 @ J + mu * np.eye(6), atol=1e-12)
    np.testing.assert_allclose(c, task.gain * J.T @ W2 @ e, atol=1e-12)


def test_frame_task_error_is_position_and_rotation_vector() -> None:
    """e = [p − p*; log3(R R*ᵀ)]: a target 3 cm below and turned 0.4 rad about world z."""
    config = Configuration(ROBOT, HOME)
    pose = config.get_transform(ROBOT.frame_id("end_effector"))
    task = FrameTask("end_effector", 1.0, 1.0)
    turn = pin.exp3(np.array([0.0, 0.0, 0.4]))
    task.set_target(pose.translation - [0, 0, 0.03], turn.T @ pose.rotation)
    np.testing.assert_allclose(task.compute_error(config), [0, 0, 0.03, 0, 0, 0.4], atol=1e-12)


def test_damping_grows_with_error() -> None:
    """lm_damping adds λ‖αWe‖² to H's diagonal: zero at the target, large far from it."""
    config = Configuration(ROBOT, HOME)
    task = FrameTask("end_effector", 1.0, 1.0, lm_damping=2.0)
    task.set_target_from_configuration(config)
    H_at, _ = task.compute_qp_objective(config)
    J = task.compute_jacobian(config)
    np.testing.assert_allclose(H_at, J.T @ J, atol=1e-12)
    task.set_target(config.get_transform(task.frame_id).translation + [0.3, 0, 0], np.eye(3))
    H_far, _ = task.compute_qp_objective(config)
    e = task.compute_error(config)
    mu = 2.0 * e @ e
    J = task.compute_jacobian(config)
    np.testing.assert_allclose(np.diag(H_far - J.T @ J), np.full(6, mu), rtol=1e-10)


@pytest.mark.parametrize(
    "bad_rotation",
    [np.diag([1.0, 1.0, -1.0]), np.eye(3) * 1.01, np.full((3, 3), np.nan), np.eye(2)],
    ids=["det-1", "not-orthonormal", "nan", "wrong-shape"],
)
def test_bad_rotation_is_rejected_and_target_kept(bad_rotation) -> None:
    task = FrameTask("end_effector", 1.0, 1.0)
    task.set_target([0.3, 0.0, 0.2], np.eye(3))
    before = task.target
    with pytest.raises(ValueError, match="rotation"):
        task.set_target([0.1, 0.1, 0.1], bad_rotation)
    if bad_rotation.shape == (3, 3):
        with pytest.raises(ValueError, match="rotation"):
            task.set_target_transform(pin.SE3(bad_rotation, np.zeros(3)))
    assert task.target.isApprox(before)


@pytest.mark.parametrize("bad_position", [[np.nan, 0, 0], [np.inf, 0, 0], [0.0, 0.0]])
def test_bad_position_is_rejected_and_target_kept(bad_position) -> None:
    task = FrameTask("end_effector", 1.0, 1.0)
    task.set_target([0.3, 0.0, 0.2], np.eye(3))
    with pytest.raises(ValueError, match="position"):
        task.set_target(bad_position, np.eye(3))
    np.testing.assert_array_equal(task.target.translation, [0.3, 0.0, 0.2])


def test_bad_homogeneous_matrix_is_rejected() -> None:
    task = FrameTask("end_effector", 1.0, 1.0)
    matrix = np.eye(4)
    matrix[3, 0] = 1.0
    with pytest.raises(ValueError, match="last row"):
        task.set_target_transform(matrix)
    matrix = np.eye(4)
    matrix[:3, 3] = [0.1, 0.2, 0.3]
    task.set_target_transform(matrix)
    np.testing.assert_array_equal(task.target.translation, [0.1, 0.2, 0.3])


@pytest.mark.parametrize(
    "make",
    [
        lambda: FrameTask("end_effector", -1.0, 1.0),
        lambda: FrameTask("end_effector", 1.0, [1.0, -0.1, 1.0]),
        lambda: FrameTask("end_effector", 1.0, 1.0, gain=-0.1),
        lambda: FrameTask("end_effector", 1.0, 1.0, gain=1.5),
        lambda: FrameTask("end_effector", 1.0, 1.0, lm_damping=-1.0),
        lambda: FrameTask("end_effector", np.nan, 1.0),
        lambda: PositionTask("end_effector", [1.0, 1.0]),
        lambda: PostureTask(-1e-3),
        lambda: DampingTask(-1.0),
        lambda: FrameTask("", 1.0, 1.0),
    ],
)
def test_negative_or_malformed_weights_raise(make) -> None:
    with pytest.raises(ValueError):
        make()


def test_weight_setters_validate_and_keep_old_value() -> None:
    task = FrameTask("end_effector", 1.0, 1.0)
    with pytest.raises(ValueError, match="gain"):
        task.gain = -1.0
    with pytest.raises(ValueError, match="cost"):
        task.cost = [1, 1, 1, 1, 1, -1]
    assert task.gain == 1.0
    np.testing.assert_array_equal(task.cost, np.ones(6))


def test_unknown_frame_is_rejected_when_bound() -> None:
    with pytest.raises(ValueError, match="unknown frame 'gripper'"):
        FrameTask("gripper", 1.0, 1.0).bind(ROBOT.model)


def test_missing_target_is_a_clear_error() -> None:
    config = Configuration(ROBOT, HOME)
    with pytest.raises(ValueError, match="no target"):
        FrameTask("end_effector", 1.0, 1.0).compute_error(config)
    with pytest.raises(ValueError, match="no target"):
        PostureTask(1.0).compute_error(config)


def test_posture_target_of_wrong_size_is_rejected() -> None:
    task = PostureTask(1.0)
    task.bind(ROBOT.model)
    with pytest.raises(ValueError, match="shape"):
        task.set_target(np.zeros(5))
    with pytest.raises(ValueError, match="finite"):
        task.set_target(np.full(6, np.nan))


# ---------------------------------------------------------------------------------------------- limits


def test_configuration_limit_keeps_q_inside_the_margin() -> None:
    """One step at either bound lands exactly g of the way to the margin-shrunk limit."""
    limits = ROBOT.limits
    limit = ConfigurationLimit(limits, margin=0.1, gain=0.5)
    q = np.array([3.0, -3.0, 0.0, 1.0, -1.0, 2.9])
    config = Configuration(ROBOT, q)
    bounds = limit.velocity_bounds(config, 0.01, np.zeros(6))
    np.testing.assert_allclose(q + bounds[1] * 0.01, q + 0.5 * (np.pi - 0.1 - q))
    np.testing.assert_allclose(q + bounds[0] * 0.01, q + 0.5 * (-np.pi + 0.1 - q))
    assert np.all(bounds[0] <= bounds[1])


def test_velocity_and_acceleration_limits() -> None:
    limits = ROBOT.limits
    config = Configuration(ROBOT, HOME)
    np.testing.assert_array_equal(
        VelocityLimit(limits, scale=0.5).velocity_bounds(config, 1e-3, np.zeros(6)),
        [-0.5 * limits.velocity, 0.5 * limits.velocity],
    )
    previous = np.linspace(-1, 1, 6)
    bounds = AccelerationLimit(limits).velocity_bounds(config, 2e-3, previous)
    np.testing.assert_allclose(
        bounds, [previous - 2e-3 * limits.acceleration, previous + 2e-3 * limits.acceleration]
    )
    with pytest.raises(ValueError):
        ConfigurationLimit(limits, margin=4.0)
    with pytest.raises(ValueError):
        ConfigurationLimit(limits, gain=0.0)
    with pytest.raises(ValueError):
        VelocityLimit(limits, scale=-1.0)


# ------------------------------------------------------------------------------------------- collision

BOX = Obstacle("box", "box", pos=np.array([0.45, -0.1, 0.02]), size=np.array([0.2, 0.3, 0.1]))


def geom_names(pairs, model: pin.GeometryModel) -> set[tuple[str, str]]:
    return {(model.geometryObjects[a].name, model.geometryObjects[b].name) for a, b in pairs}


def test_pair_list_follows_the_rules() -> None:
    """Self pairs ≥ 2 joints apart; keep-out obstacles against every moving geom; contact obstacles
    against every moving geom but the tool tip."""
    contact = Obstacle(
        "plate", "box", pos=np.array([0.5, 0, -0.2]), size=np.array([0.3, 0.3, 0.02]), contact=True
    )
    avoidance = CollisionAvoidance(ROBOT, [BOX, contact])
    names = geom_names(avoidance.pairs, avoidance.geometry_model)
    robot_geoms = ROBOT.collision_model.geometryObjects
    chain_index = {g.name: g.parentJoint for g in robot_geoms}  # serial chain: joint index = depth
    self_pairs = {(a, b) for a, b in names if not b.startswith("obstacle:")}
    assert self_pairs == {
        (a.name, b.name)
        for i, a in enumerate(robot_geoms)
        for b in robot_geoms[i + 1 :]
        if abs(chain_index[a.name] - chain_index[b.name]) >= 2
    }
    assert ("tool_tip_0", "link_1_0") in names or ("link_1_0", "tool_tip_0") in names
    moving = {g.name for g in robot_geoms if g.parentJoint > 0}
    assert {a for a, b in names if b == "obstacle:box"} == moving
    assert {a for a, b in names if b == "obstacle:plate"} == moving - {"tool_tip_0"}
    assert len(self_collision_pairs(ROBOT)) == len(self_pairs)


def test_every_obstacle_of_many_pairs_with_every_moving_geom() -> None:
    """Adding obstacles grows the geometry model's vector of objects (it may move in memory): the pair
    rules still read each robot geom's own joint, for the twelfth obstacle as for the first."""
    boxes = [
        Obstacle(f"box{k}", "box", pos=np.array([0.3 + 0.05 * k, 0.4, 0.3]), size=np.full(3, 0.02))
        for k in range(12)
    ]
    avoidance = CollisionAvoidance(ROBOT, boxes)
    names = geom_names(avoidance.pairs, avoidance.geometry_model)
    moving = {g.name for g in ROBOT.collision_model.geometryObjects if g.parentJoint > 0}
    for box in boxes:
        assert {a for a, b in names if b == f"obstacle:{box.name}"} == moving


def coal_distance(model: pin.GeometryModel, data: pin.GeometryData, a: int, b: int) -> float:
    request, result = coal.DistanceRequest(), coal.DistanceResult()
    request.gjk_tolerance = 1e-12
    ga, gb = model.geometryObjects[a], model.geometryObjects[b]
    Ta, Tb = data.oMg[a], data.oMg[b]
    return coal.distance(
        ga.geometry, coal.Transform3s(Ta.rotation, Ta.translation), gb.geometry,
        coal.Transform3s(Tb.rotation, Tb.translation), request, result,
    )  # fmt: skip


def test_collision_rows_predict_the_distance_rate() -> None:
    """Unscaled, G v = −ḋ: a small step along v changes coal's distance by −(G v) ε (signs and
    witness-point Jacobians), and h = ξ (d − d_s)/(d_i − d_s)."""
    avoidance = CollisionAvoidance(ROBOT, [BOX], influence_distance=0.08)
    # Wrist folded close to the box and the shoulder, turned off the axis-aligned poses where box faces
    # or edges lie parallel (there the distance has one-sided derivatives only). Some pairs penetrate.
    q0 = np.array([0.35, 1.0, 2.3, 2.1, -1.3, 0.4])
    config = Configuration(ROBOT, q0)
    G, h = avoidance.compute_qp_inequalities(config)
    assert len(h) >= 10 and np.min(avoidance.distances) < 0
    rows_pairs = [avoidance.pairs[p] for p in avoidance.active_pairs]
    d_i, d_s, xi = avoidance.influence_distance, avoidance.safety_distance, avoidance.approach_speed
    scale = avoidance.row_norms
    np.testing.assert_allclose(np.linalg.norm(G, axis=1), 1.0)
    np.testing.assert_allclose(h * scale, xi * (avoidance.distances - d_s) / (d_i - d_s))
    gm, gd = avoidance.geometry_model, pin.GeometryData(avoidance.geometry_model)
    data = ROBOT.model.createData()
    eps = 1e-6
    for _ in range(5):
        v = RNG.normal(size=6)
        rates = []
        for sign in (1, -1):
            pin.updateGeometryPlacements(
                ROBOT.model, data, gm, gd, pin.integrate(ROBOT.model, q0, sign * eps * v)
            )
            rates.append([coal_distance(gm, gd, a, b) for a, b in rows_pairs])
        d_dot = (np.array(rates[0]) - np.array(rates[1])) / (2 * eps)
        np.testing.assert_allclose((G @ v) * scale, -d_dot, atol=2e-5)


def test_lookahead_rows_linearise_the_distance_at_the_step_end() -> None:
    """check_step flags exactly the pairs coal puts under min(d_s, d) at q⁺ = q ⊕ v dt, and each look-ahead
    row is the damper written at q⁺: G_k = −∇d(q⁺)/‖∇d‖ (central differences of coal's distance) and
    h_k ‖∇d‖ = −∇d·v + (d⁺ − d + ξ dt (d − d_s)/(d_i − d_s))/dt, which the step v itself violates."""
    avoidance = CollisionAvoidance(ROBOT, [BOX], influence_distance=0.08)
    q0 = np.array([0.35, 1.0, 2.3, 2.1, -1.3, 0.4])  # as above: off the parallel-face poses
    avoidance.compute_qp_inequalities(Configuration(ROBOT, q0))
    d = avoidance.distances.copy()
    pairs = [avoidance.pairs[p] for p in avoidance.active_pairs]
    d_s = avoidance.safety_distance
    rate = avoidance.approach_speed / (avoidance.influence_distance - d_s)
    gm, gd = avoidance.geometry_model, pin.GeometryData(avoidance.geometry_model)
    data = ROBOT.model.createData()

    def distances(q: np.ndarray) -> np.ndarray:
        pin.updateGeometryPlacements(ROBOT.model, data, gm, gd, q)
        return np.array([coal_distance(gm, gd, a, b) for a, b in pairs])

    dt, eps, flagged = 1e-3, 1e-6, 0
    for _ in range(6):
        v = RNG.normal(size=6) * 3.0
        q_next = pin.integrate(ROBOT.model, q0, v * dt)
        d_next = distances(q_next)
        late = avoidance.check_step(q_next)
        assert late == [k for k in range(len(d)) if d_next[k] < min(d_s, d[k]) - LOOKAHEAD_TOLERANCE]
        G, h = np.zeros((len(late), 6)), np.zeros(len(late))
        filled = avoidance.lookahead_rows(q_next, v, dt, late, G, h)
        assert filled == late
        flagged += len(late)
        plus = [distances(pin.integrate(ROBOT.model, q_next, eps * e)) for e in np.eye(6)]
        minus = [distances(pin.integrate(ROBOT.model, q_next, -eps * e)) for e in np.eye(6)]
        gradient = ((np.array(plus) - np.array(minus)) / (2 * eps)).T[late]
        norms = np.linalg.norm(gradient, axis=1)
        np.testing.assert_allclose(G, -gradient / norms[:, None], atol=1e-6)
        target = d[late] - rate * dt * (d[late] - d_s)
        expected = -gradient @ v + (d_next[late] - target) / dt
        np.testing.assert_allclose(h * norms, expected, rtol=1e-6, atol=1e-6)
        assert np.all(G @ v > h)
    assert flagged > 0


def test_collision_parameters_are_validated() -> None:
    with pytest.raises(ValueError, match="influence_distance"):
        CollisionAvoidance(ROBOT, [BOX], safety_distance=0.05, influence_distance=0.02)
    with pytest.raises(ValueError, match="non-negative"):
        CollisionAvoidance(ROBOT, [BOX], approach_speed=-1.0)
    with pytest.raises(ValueError, match="unique"):
        CollisionAvoidance(ROBOT, [BOX, BOX])
    with pytest.raises(ValueError, match="no collision pairs"):
        CollisionAvoidance(ROBOT, [], self_collision=False)

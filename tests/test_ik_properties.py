"""Property tests: random streams of targets (reachable and not, jumping and gliding) never drive the
arm past its joint position or velocity limits, never bring two geoms closer than the safety
distance (to the look-ahead check's 0.1 µm), and never produce NaN. Clearances are measured by an
independent, uncalled full coal distance computation over every pair that may collide, not by the
solver's culled pair list."""

from __future__ import annotations

import coal
import numpy as np
import pinocchio as pin
import pytest
from hypothesis import HealthCheck, example, given, settings
from hypothesis import strategies as st
from oracle_ik import AGREEMENT, OracleIK

from robots.a2085 import HOME
from robots.configuration import Configuration
from robots.model import load_robot
from robots.obstacles import Obstacle
from tasks import (
    DEFAULT_SAFETY_DISTANCE,
    AccelerationLimit,
    CollisionAvoidance,
    ConfigurationLimit,
    DampingTask,
    FrameTask,
    PostureTask,
    VelocityLimit,
)
from tasks.collision import LOOKAHEAD_TOLERANCE
from wbc.ik.differential import IKStatus
from wbc.ik.native import NativeIK

ROBOT = load_robot("a2085")
MODEL = ROBOT.model
DT = 1e-3
BOX = Obstacle("box", "box", pos=np.array([0.45, -0.1, -0.05]), size=np.array([0.2, 0.3, 0.1]))
PLATE = Obstacle("plate", "box", pos=np.array([0.0, 0.45, 0.1]), size=np.array([0.3, 0.1, 0.3]), contact=True)
OBSTACLES = [BOX, PLATE]


class Clearance:
    """Signed distances of every pair that must stay apart, straight from coal: robot geoms at least
    two joints apart in the chain, and every moving geom against each obstacle except the tool tip
    against the contact plate."""

    def __init__(self) -> None:
        self.geoms = ROBOT.collision_model.geometryObjects
        self.data = MODEL.createData()
        self.geometry_data = pin.GeometryData(ROBOT.collision_model)
        n = len(self.geoms)
        self.self_pairs = [
            (i, j) for i in range(n) for j in range(i + 1, n)
            if abs(self.geoms[i].parentJoint - self.geoms[j].parentJoint) >= 2
        ]  # fmt: skip
        tool = MODEL.getFrameId(ROBOT.tool_frame)
        self.obstacle_pairs = []
        for obstacle in OBSTACLES:
            sx, sy, sz = obstacle.size
            shape = coal.Box(sx, sy, sz)
            placement = coal.Transform3s(obstacle.rotation, obstacle.pos)
            for k, geom in enumerate(self.geoms):
                if geom.parentJoint == 0 or (obstacle.contact and geom.parentFrame == tool):
                    continue
                self.obstacle_pairs.append((k, shape, placement))
        self.request, self.result = coal.DistanceRequest(), coal.DistanceResult()

    def minimum(self, q: np.ndarray) -> float:
        pin.updateGeometryPlacements(MODEL, self.data, ROBOT.collision_model, self.geometry_data, q)
        frames = [coal.Transform3s(T.rotation, T.translation) for T in self.geometry_data.oMg]
        shapes = [g.geometry for g in self.geoms]
        distance = coal.distance
        request, result = self.request, self.result
        best = min(
            distance(shapes[i], frames[i], shapes[j], frames[j], request, result) for i, j in self.self_pairs
        )
        for k, shape, placement in self.obstacle_pairs:
            best = min(best, distance(shapes[k], frames[k], shape, placement, request, result))
        return best


CLEARANCE = Clearance()
LIMITS = ROBOT.limits


def target_pose(kind: str, seed: int) -> pin.SE3:
    rng = np.random.default_rng(seed)
    rotation = pin.exp3(rng.normal(size=3))
    if kind == "reachable":  # the pose of a random configuration
        q = rng.uniform(LIMITS.position_lower, LIMITS.position_upper)
        return Configuration(ROBOT, q).get_transform(MODEL.getFrameId("end_effector")).copy()
    direction = rng.normal(size=3)
    return pin.SE3(rotation, direction / np.linalg.norm(direction) * rng.uniform(1.0, 1.6))  # out of reach


segments = st.lists(
    st.tuples(
        st.sampled_from(["reachable", "unreachable"]),
        st.integers(0, 2**31),
        st.integers(30, 250),  # steps
        st.booleans(),  # True: jump to the target; False: glide to it over the segment
    ),
    min_size=2,
    max_size=4,
)


#: A stream hypothesis found (CI, before the look-ahead check): the wrist housing's face nearly parallel
#: to the box, the solver turned it about the witness point at 9.4 rad/s and a corner came 0.05 mm
#: inside the safety distance in one step.
CORNER_TURNING_IN = [("reachable", 96, 153, False), ("reachable", 1, 169, False)]


@pytest.mark.parametrize("solver", [OracleIK, NativeIK], ids=["oracle", "native"])
@settings(max_examples=12, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(stream=segments, acceleration=st.booleans())
@example(stream=CORNER_TURNING_IN, acceleration=False)
def test_random_target_streams_respect_every_limit(solver, stream, acceleration) -> None:
    config = Configuration(ROBOT, HOME)
    frame = FrameTask("end_effector", 1.0, 1.0)
    frame.set_target_from_configuration(config)
    limits = [VelocityLimit(LIMITS), ConfigurationLimit(LIMITS)]
    if acceleration:
        limits.append(AccelerationLimit(LIMITS))
    ik = solver(
        config,
        [frame, PostureTask(1e-3, target=HOME), DampingTask(1e-6)],
        limits,
        CollisionAvoidance(ROBOT, OBSTACLES),
    )
    start = frame.target
    worst_clearance = np.inf
    for kind, seed, steps, jump in stream:
        goal = target_pose(kind, seed)
        for k in range(steps):
            if jump:
                frame.set_target_transform(goal)
            else:
                frame.set_target_transform(pin.SE3.Interpolate(start, goal, (k + 1) / steps))
            result = ik.solve(config, DT)
            v = result.v
            assert np.all(np.isfinite(v))
            assert np.all(np.abs(v) <= LIMITS.velocity * (1 + 1e-12))
            config.integrate_inplace(v, DT)
            q = config.q
            assert np.all(q >= LIMITS.position_lower) and np.all(q <= LIMITS.position_upper)
            worst_clearance = min(worst_clearance, CLEARANCE.minimum(q))
        start = goal
    floor = DEFAULT_SAFETY_DISTANCE - LOOKAHEAD_TOLERANCE
    assert worst_clearance >= floor, f"clearance {worst_clearance:.6f} m"


def lockstep(stream):
    """The oracle and the native solver on the same problem, stepped together along ``stream`` (both
    integrate the oracle's step): yields (oracle result, native result, q after the step)."""
    solvers, configs, frames = [], [], []
    for solver in (OracleIK, NativeIK):
        config = Configuration(ROBOT, HOME)
        frame = FrameTask("end_effector", 1.0, 1.0)
        frame.set_target_from_configuration(config)
        tasks = [frame, PostureTask(1e-3, target=HOME), DampingTask(1e-6)]
        limits = [VelocityLimit(LIMITS), ConfigurationLimit(LIMITS)]
        solvers.append(solver(config, tasks, limits, CollisionAvoidance(ROBOT, OBSTACLES)))
        configs.append(config)
        frames.append(frame)
    start = frames[0].target
    for kind, seed, steps, _ in stream:
        goal = target_pose(kind, seed)
        for k in range(steps):
            for frame in frames:
                frame.set_target_transform(pin.SE3.Interpolate(start, goal, (k + 1) / steps))
            oracle, native = (ik.solve(config, DT) for ik, config in zip(solvers, configs, strict=True))
            for config in configs:
                config.integrate_inplace(oracle.v, DT)
            yield oracle, native, configs[0].q
        start = goal


def test_the_lookahead_check_catches_a_corner_turning_in() -> None:
    """On CORNER_TURNING_IN both solvers, in lockstep, add a look-ahead row on the same step, agree on
    every step, and keep the clearance; the one-witness-point rows alone let the corner 0.05 mm in."""
    worst, lookahead_steps = np.inf, 0
    for oracle, native, q in lockstep(CORNER_TURNING_IN):
        assert oracle.ok and native.ok
        np.testing.assert_allclose(native.v, oracle.v, atol=AGREEMENT)
        assert native.info.lookahead_rows == oracle.info.lookahead_rows
        lookahead_steps += oracle.info.lookahead_rows > 0
        worst = min(worst, CLEARANCE.minimum(q))
    assert lookahead_steps > 0
    assert worst >= DEFAULT_SAFETY_DISTANCE - LOOKAHEAD_TOLERANCE


def test_a_step_the_lookahead_cannot_repair_is_refused(monkeypatch) -> None:
    """With no repair rounds allowed, both solvers refuse the corner's step alike (v = 0, naming the
    pair) instead of returning it, and the clearance holds all the same."""
    monkeypatch.setattr("oracle_ik.LOOKAHEAD_ROUNDS", 0)
    monkeypatch.setattr("wbc.ik.native.LOOKAHEAD_ROUNDS", 0)
    worst, refused = np.inf, 0
    for oracle, native, q in lockstep(CORNER_TURNING_IN):
        assert oracle.status is native.status
        np.testing.assert_allclose(native.v, oracle.v, atol=AGREEMENT)
        if not oracle.ok:
            refused += 1
            assert oracle.status is IKStatus.INFEASIBLE and not oracle.v.any()
            for result in (oracle, native):
                assert "J6_housing_0|obstacle:box under the safety" in result.info.fallback_reason
        worst = min(worst, CLEARANCE.minimum(q))
    assert refused > 0
    assert worst >= DEFAULT_SAFETY_DISTANCE - LOOKAHEAD_TOLERANCE

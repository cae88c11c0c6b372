"""What an operator feels: limits that are the arm's, a reference without added delay, a conditioned
target, a press that holds steady, a hold that holds, and the packaged scenarios' bounds."""

from __future__ import annotations

import dataclasses
import itertools
import math

import coal
import numpy as np
import pinocchio as pin
import pytest

from retarget.conditioning import ConditionedTarget, TargetConditioner
from robots import a2085
from robots.interfaces import BUTTON_CLUTCH, ArmState, MasterSample
from robots.model import load_robot
from robots.obstacles import Obstacle
from sim.scenario import Scenario, load_scenario
from sim.world import MujocoWorld, StartInsideObstacleError, Table
from wbc.control.approach import ApproachLaw
from wbc.control.contact_guard import GOVERN_LEAD, SURFACE_GRACE_S, TOUCHING, ContactGuard
from wbc.control.controller import Mode, TeleopController
from wbc.control.reference import JointReference
from wbc.control.settings import ControllerSettings, IKSettings
from wbc.control.torque import DEFAULT_TORQUE_SHARE, TorqueController
from wbc.runtime.session import run_sim

DT = 1e-3
SCENARIOS = a2085.URDF_PATH.parents[1] / "sim" / "scenarios"


@pytest.fixture(scope="module")
def robot():
    return load_robot()


# --------------------------------------------------------------------------- limits that are the arm's


def test_the_torque_at_the_acceleration_bounds_stays_within_the_modules_share(robot):
    """Over sampled configurations and velocities, every corner of the acceleration box the torque layer
    allows needs, by an independent rnea (armature, gearbox friction), at most the share of each
    module's peak torque — and some corner needs all of it on some joint (the bound is tight)."""
    torque = TorqueController(robot)
    model = pin.Model(robot.model)
    model.armature[:] = torque.config.armature
    data = model.createData()
    friction = torque.config.viscous_friction
    peak = robot.limits.effort
    rng = np.random.default_rng(7)
    bounds = np.zeros(6)
    corners = np.array(list(itertools.product((-1.0, 1.0), repeat=6)))
    tight = 0
    for _ in range(60):
        q = rng.uniform(-np.pi, np.pi, 6)
        dq = rng.uniform(-0.5, 0.5, 6) * robot.limits.velocity
        scale = torque.acceleration_bounds(q, dq, bounds)
        if scale == 0.0:
            continue  # gravity and Coriolis alone exceed the share here: only the braking floor is left
        demand = np.array([pin.rnea(model, data, q, dq, c * bounds) + friction * dq for c in corners])
        ratio = np.abs(demand) / (DEFAULT_TORQUE_SHARE * peak)
        assert ratio.max() <= 1.0 + 1e-9
        tight += ratio.max() > 1.0 - 1e-9
    assert tight >= 50


def test_the_arm_may_accelerate_more_than_the_old_fixed_limits_where_its_torque_allows(robot):
    """At rest at home the X8-16 shoulder gets more than twice the 6 rad/s² once chosen for it."""
    bounds = np.zeros(6)
    TorqueController(robot).acceleration_bounds(a2085.HOME, np.zeros(6), bounds)
    assert bounds[1] > 2 * 6.0


# --------------------------------------------------------------------------- a reference without delay


def test_a_feasible_step_passes_the_reference_stage_unchanged():
    limits = a2085.joint_limits()
    reference = JointReference(DT, limits)
    reference.reset(a2085.HOME)
    q, v_prev = a2085.HOME.copy(), np.zeros(6)
    for k in range(50):
        v = 0.2 * np.sin(0.05 * k + np.arange(6))
        q = q + v * DT
        out = reference.follow(q, v)
        np.testing.assert_array_equal(out.q, q)
        np.testing.assert_array_equal(out.dq, v)
        np.testing.assert_allclose(out.ddq, (v - v_prev) / DT, rtol=1e-12, atol=1e-9)
        v_prev = v


def _sample(t: float, position: np.ndarray, buttons: int = BUTTON_CLUTCH) -> MasterSample:
    sample = MasterSample(t=t, buttons=buttons)
    sample.position[:] = position
    return sample


def test_the_commanded_reference_reaches_a_moving_target_within_the_conditioning_budget(robot):
    """A master moving at 0.25 m/s at the tool: the reference's tool position FK(q_ref) lags the target by
    no more than the conditioner's allowance plus one cycle."""
    settings = ControllerSettings(ik=IKSettings(self_collision=False))
    controller = TeleopController(robot, settings)
    state = _state_at(a2085.HOME)
    controller.reset(state)
    data = robot.model.createData()
    tool = robot.frame_id(robot.tool_frame)
    targets, references = [], []
    for k in range(1500):
        t = k * DT
        s = max(0.0, t - 0.3)
        position = np.array([0.02 * math.sin(2 * math.pi * 0.8 * s), -0.02, -0.05 + 0.02 * (1 - math.cos(s))])
        out = controller.step(_sample(t, position), state, t)
        if t > 0.8:
            pin.framesForwardKinematics(robot.model, data, controller.joint_reference.reference.q)
            targets.append(out.target_position.copy())
            references.append(data.oMf[tool].translation.copy())
    targets, references = np.array(targets), np.array(references)
    speed = np.linalg.norm(np.diff(targets, axis=0), axis=1).max() / DT
    assert speed > 0.2
    errors = [
        np.sqrt(np.mean(np.sum((references[s:] - targets[: len(targets) - s]) ** 2, axis=1)))
        for s in range(10)
    ]
    budget = settings.retarget.conditioning_delay_s / DT + 1
    assert int(np.argmin(errors)) <= budget
    assert min(errors) < 0.1e-3


def _state_at(q: np.ndarray) -> ArmState:
    state = ArmState(q=q.copy())
    state.wrench[:] = 0.0
    return state


# --------------------------------------------------------------------------- conditioning the master


def _moving(t: float) -> np.ndarray:
    return np.array([0.06 * math.sin(5.0 * t), 0.03 * math.cos(3.0 * t), 0.01 * t])


def test_resampling_on_the_masters_clock_removes_the_jitter_of_arrival():
    """Samples stamped every 1 ms but delivered 0, 1 or 2 per slave cycle (only the newest kept, as the
    link does): taken as they come, the target's second difference is hundreds of m/s²; conditioned,
    it follows the smooth trajectory D late, with an acceleration of the trajectory's own order (a
    sample dropped between two kept ones leaves a chord over 2–3 ms, ≈ 1 µm off the curve)."""
    rng = np.random.default_rng(3)
    conditioner = TargetConditioner(DT, delay=0.002, time_constant=0.001)
    conditioner.reset(0.0, 0.0, _moving(0.0), np.eye(3))
    sent = 0
    raw, conditioned = [], []
    newest = _moving(0.0)
    for k in range(1, 2000):
        now = k * DT
        due = k if rng.random() < 0.7 else k - int(rng.integers(1, 3))  # late deliveries
        while sent < due:
            sent += 1
            newest = _moving(sent * DT)
        conditioner.push(sent * DT, now, newest, np.eye(3))
        raw.append(newest.copy())
        conditioned.append(conditioner.update(now).position.copy())
    raw, conditioned = np.array(raw[100:]), np.array(conditioned[100:])
    truth = np.array([_moving(k * DT - 0.002) for k in range(101, 2000)])
    accel_raw = np.abs(np.diff(raw, 2, axis=0)).max() / DT**2
    accel = np.abs(np.diff(conditioned, 2, axis=0)).max() / DT**2
    assert accel_raw > 100.0
    assert accel < 5.0  # the trajectory's own acceleration is below 1.6 m/s²
    assert np.abs(conditioned - truth).max() < 0.05e-3


def test_a_target_that_stops_arriving_is_extrapolated_briefly_then_held():
    conditioner = TargetConditioner(DT, delay=0.0, time_constant=1e-9, max_extrapolation=0.005)
    conditioner.reset(0.0, 0.0, np.zeros(3), np.eye(3))
    for k in range(1, 11):
        conditioner.push(k * DT, k * DT, np.array([k * 1e-3, 0.0, 0.0]), np.eye(3))
    held = [conditioner.update((10 + j) * DT).position[0] for j in range(1, 30)]
    assert held[-1] == pytest.approx(0.015, abs=1e-9)  # 10 mm + 5 ms at 1 m/s, then still
    assert np.all(np.diff(held) >= -1e-12)


# --------------------------------------------------------------------------- the approach law


def test_a_large_gap_is_closed_along_the_line_without_overshoot():
    """A point that moves by α (aim − p) per step, as the IK does, aimed by the approach law at a target
    50 mm away: it never passes it, it never goes faster than √(2 a d), and it arrives."""
    law = ApproachLaw(DT, 0.25)
    target = ConditionedTarget()
    target.position[:] = (0.05, 0.0, 0.0)
    p, speeds = np.zeros(3), []
    for _ in range(2000):
        law.aim(p, np.eye(3), target)
        step = 0.25 * (law.position - p)
        speeds.append((np.linalg.norm(step) / DT, 0.05 - p[0]))
        p = p + step
        assert p[0] <= 0.05 + 1e-12 and abs(p[1]) < 1e-15 and abs(p[2]) < 1e-15
    assert p[0] == pytest.approx(0.05, abs=1e-6)
    assert all(v <= math.sqrt(2 * law.acceleration * gap) + 1e-9 for v, gap in speeds if gap > 1e-4)


def test_a_steadily_moving_target_is_followed_without_lag():
    law = ApproachLaw(DT, 0.25)
    target = ConditionedTarget()
    velocity = np.array([0.3, -0.1, 0.05])
    target.velocity[:] = velocity
    p = np.zeros(3)
    for k in range(200):
        target.position[:] = velocity * k * DT
        law.aim(p, np.eye(3), target)
        p = p + 0.25 * (law.position - p)
    np.testing.assert_allclose(p, velocity * 200 * DT, atol=1e-12)


# --------------------------------------------------------------------------- the contact guard


BLOCK = Obstacle("block", "box", np.array([0.5, 0.0, 0.0]), np.array([0.2, 0.2, 0.1]), contact=True)
TOP = 0.05 + a2085.TOOL_TIP_RADIUS  # the tool centre's height when the tip touches the block


def test_the_approach_to_a_declared_surface_slows_as_the_gap_closes():
    """v(d) = v_touch + κ · max(d − d_tol, 0): exponential far out, the touch speed within the model's
    tolerance of the declared surface, in front of it and behind it."""
    guard = ContactGuard([BLOCK], a2085.TOOL_TIP_RADIUS, DT)
    for gap in (0.05, 0.02, 0.008, 0.004, 0.0, -0.005):
        p = np.array([0.5, 0.0, TOP + gap])
        aim = p + np.array([0.0, 0.0, -0.01])  # an operator diving at 2.5 m/s (α = 0.25)
        guard.govern(p, aim, 0.25, p)
        speed = 0.25 * (p[2] - aim[2]) / DT
        expected = guard.touch_speed + guard.approach_rate * max(abs(gap) - guard.model_tolerance, 0.0)
        assert speed == pytest.approx(expected if gap >= 0 else guard.touch_speed, rel=1e-9)
        assert guard.governed and guard.expecting
        point, normal = guard.plane()  # the master is shown the plane through the tool
        np.testing.assert_allclose(point, p)
        np.testing.assert_allclose(normal, [0.0, 0.0, 1.0])
    lagging = np.array([0.5, 0.0, TOP + 0.003])  # the measured tool stopped 3 mm short of the reference
    aim = np.array([0.5, 0.0, TOP - 0.01])
    guard.govern(np.array([0.5, 0.0, TOP]), aim, 0.25, lagging)
    assert lagging[2] - aim[2] == pytest.approx(GOVERN_LEAD)  # the aim leads it by at most the lead


def _touch(guard, goal_z, operator_force, touching=True, cycles=1, tool=None):
    tool = np.array([0.45, 0.02, TOP]) if tool is None else tool
    for _ in range(cycles):
        goal = ConditionedTarget()
        goal.position[:] = (0.45, 0.02, goal_z)
        goal.velocity[:] = (0.1, 0.0, -0.2)
        force = np.array([0.0, 0.0, 10.0]) if touching else np.zeros(3)
        guard.press(goal, tool, np.array([0.0, 0.0, -0.05]), touching, force, operator_force)
    return goal


def test_a_press_holds_the_goal_at_the_touch_and_pushes_with_the_operators_force():
    """The goal inside the touched plane is held at the tool's height, its velocity into the surface
    dropped; the press force climbs to the operator's force over the force scale (bounded, with its
    preload), and pushes along the touched normal only while the tool is on the plane."""
    guard = ContactGuard([], a2085.TOOL_TIP_RADIUS, DT)  # nothing declared
    tool = np.array([0.45, 0.02, TOP])
    for operator, expected in ((6.0, 6.0), (0.5, guard.preload), (80.0, guard.max_force)):
        guard.reset()
        goal = _touch(guard, TOP - 0.02, operator, cycles=400)
        assert guard.pressing and guard.surface.active
        np.testing.assert_allclose(goal.position, (0.45, 0.02, TOP), atol=1e-12)
        np.testing.assert_allclose(goal.velocity, (0.1, 0.0, 0.0), atol=1e-12)  # tangential only
        np.testing.assert_allclose(guard.surface.normal, [0.0, 0.0, 1.0], atol=1e-12)  # against the approach
        np.testing.assert_allclose(guard.press_wrench(tool), (0, 0, -expected, 0, 0, 0), atol=1e-9)
    lifted = tool + np.array([0.0, 0.0, 2 * TOUCHING])
    np.testing.assert_allclose(guard.press_wrench(lifted), 0.0, atol=1e-12)  # not on the surface: no push
    rise = ContactGuard([], a2085.TOOL_TIP_RADIUS, DT)
    forces = [(_touch(rise, TOP - 0.02, 10.0), rise.force)[1] for _ in range(100)]
    assert np.diff(forces).max() == pytest.approx(rise.rise, rel=1e-9)  # the force rises at ρ, no faster


def test_a_released_press_lets_go_and_forgets_the_plane():
    """The operator lifts: the force falls at up to 4ρ, the goal is followed out, and a plane the tool
    no longer touches is forgotten once the goal is out of it — or after the grace time if it is not."""
    guard = ContactGuard([], a2085.TOOL_TIP_RADIUS, DT)
    _touch(guard, TOP - 0.02, 8.0, cycles=400)
    forces = []
    while guard.pressing:
        _touch(guard, TOP - 0.02, 0.0, touching=False)
        forces.append(guard.force)
    assert forces[0] == pytest.approx(8.0 - guard.fall) and forces[-1] == 0.0
    assert np.all(np.diff(forces) >= -guard.fall - 1e-12)
    assert guard.surface.active  # the goal is still in the plane: a tool that bounced off comes back
    goal = _touch(guard, TOP + 0.01, 0.0, touching=False)
    assert not guard.surface.active and goal.position[2] == pytest.approx(TOP + 0.01)  # lifted out
    _touch(guard, TOP - 0.02, 8.0, cycles=10)
    for _ in range(int(SURFACE_GRACE_S / DT) + 2):
        _touch(guard, TOP - 0.02, 8.0, touching=False)
    assert not guard.surface.active  # gone: nothing to press on


def test_relax_ramps_a_press_down_and_keeps_the_plane():
    guard = ContactGuard([], a2085.TOOL_TIP_RADIUS, DT)
    _touch(guard, TOP - 0.02, 8.0, cycles=400)
    forces = []
    while guard.pressing:
        guard.relax()
        forces.append(float(-guard.press_wrench(np.array([0.45, 0.02, TOP]))[2]))
    assert forces[0] == pytest.approx(8.0 - guard.fall) and forces[-1] == 0.0
    assert guard.surface.active


@pytest.mark.parametrize(
    ("shape", "size"),
    [("box", (0.1, 0.2, 0.05)), ("sphere", (0.07,)), ("cylinder", (0.04, 0.3)), ("capsule", (0.03, 0.2))],
)
def test_signed_distance_agrees_with_coal_and_its_gradient_is_the_normal(shape, size):
    rotation = pin.exp3(np.array([0.3, -0.7, 0.5]))
    obstacle = Obstacle("o", shape, np.array([0.3, -0.1, 0.2]), np.array(size), rotation)
    geometry = {
        "box": lambda s: coal.Box(*s),
        "sphere": lambda s: coal.Sphere(s[0]),
        "cylinder": lambda s: coal.Cylinder(*s),
        "capsule": lambda s: coal.Capsule(*s),
    }[shape](size)
    request = coal.DistanceRequest()
    request.enable_signed_distance = True
    rng = np.random.default_rng(5)
    for point in obstacle.pos + rng.normal(0.0, 0.12, (200, 3)):
        distance, normal = obstacle.signed_distance(point)
        result = coal.DistanceResult()
        coal.distance(
            geometry, coal.Transform3s(rotation, obstacle.pos), coal.Sphere(1e-9),
            coal.Transform3s(np.eye(3), point), request, result,
        )  # fmt: skip
        assert distance == pytest.approx(result.min_distance, abs=1e-8)
        step = 1e-7
        gradient = [(obstacle.signed_distance(point + step * e)[0] - distance) / step for e in np.eye(3)]
        np.testing.assert_allclose(gradient, normal, atol=1e-4)


# --------------------------------------------------------------------------- start-up


def test_a_start_inside_an_obstacle_is_refused_before_the_loop_naming_it_and_the_depth():
    world = MujocoWorld([], table=Table())
    world.reset(a2085.HOME)
    tip = world.tool_position.copy()
    block = {"name": "sunk", "type": "box", "pos": list(tip - [0.0, 0.0, 0.05]), "size": [0.1, 0.1, 0.1],
             "contact": True}  # fmt: skip
    scenario = Scenario.from_dict({"duration": 0.1, "obstacles": [block]})
    with pytest.raises(StartInsideObstacleError, match=r"15\.0 mm inside obstacle 'sunk'"):
        run_sim(scenario, fast=True, progress=False)
    block["pos"] = list(tip - [0.0, 0.0, 0.0655])  # its top 0.5 mm into the tool: allowed
    run_sim(Scenario.from_dict({"duration": 0.05, "obstacles": [block]}), fast=True, progress=False)


# --------------------------------------------------------------------------- a hold that holds


@pytest.mark.parametrize("stop", ["watchdog", "release"])
def test_a_held_arm_stays_where_it_stopped(robot, stop):
    """Moving at 0.1 m/s, the master goes silent (the watchdog trips) or lets go of the clutch: the arm
    brakes, and over the next 10 s the tool stays within 1 mm of where it came to rest."""
    settings = ControllerSettings()
    world = MujocoWorld((), control_dt=DT, table=Table())
    world.reset(a2085.HOME)
    controller = TeleopController(robot, settings, ())
    controller.reset(world.read())
    rest, trace = None, []
    for k in range(11500):
        t = k * DT
        state = world.read()
        sample = None
        if k < 1000:
            sample = _sample(t, np.array([0.04 * min(t, 1.0) - 0.04 * max(t - 0.6, 0.0), -0.02, -0.04]))
        elif stop == "release":
            sample = _sample(t, np.array([0.0, -0.02, -0.04]), buttons=0)
        out = controller.step(sample, state, t)
        world.write(out.command)
        world.step()
        if k == 1400:
            assert controller.joint_reference.braking
            assert (controller.mode is Mode.HOLD) == (stop == "watchdog")
            rest = out.tool_position.copy()
        if rest is not None:
            trace.append(np.linalg.norm(out.tool_position - rest))
    assert max(trace) < 1e-3


# --------------------------------------------------------------------------- the packaged scenarios


def test_the_fast_circle_is_followed_without_lag():
    run = run_sim(load_scenario(SCENARIOS / "fast_circle.json"), fast=True, progress=False)
    m = run.metrics
    speed = np.linalg.norm(np.diff(run.signals["target_pos"], axis=0), axis=1).max() / DT
    assert speed > 0.28  # the operator does move at 0.3 m/s at the tool
    assert m["tracking_delay_ms"] <= 5.0
    assert m["position_rms_mm"] <= 1.0 and m["position_max_mm"] <= 3.0
    assert m["orientation_rms_deg"] <= 1.0
    assert m["max_joint_speed_ratio"] <= 1.0
    assert m["max_joint_accel_ratio"] <= 1.0 + 1e-9
    assert m["max_torque_ratio"] <= 1.0


def test_the_press_holds_steady():
    run = run_sim(load_scenario(SCENARIOS / "press_hold.json"), fast=True, progress=False)
    m = run.metrics
    assert m["max_contact_force_n"] > 5.0 and m["contact_time_s"] > 3.0
    assert m["contact_breaks"] == 0
    assert m["contact_force_cv"] <= 0.05
    assert m["impact_ratio"] <= 2.0
    assert m["master_force_cv"] <= 0.10
    assert m["force_reflection_rms_error_n"] <= 0.2
    assert m["min_passivity_energy_j"] >= -1e-9


@pytest.mark.slow
def test_the_press_holds_over_a_delayed_link():
    """50 ms each way with 5 ms of jitter: no break, a steady force, and a passive master port."""
    scenario = load_scenario(SCENARIOS / "press_hold.json")
    network = dataclasses.replace(scenario.network, delay_ms=50.0, jitter_ms=5.0)
    run = run_sim(dataclasses.replace(scenario, network=network), fast=True, progress=False)
    m = run.metrics
    assert m["max_contact_force_n"] > 5.0
    assert m["contact_breaks"] == 0
    assert m["contact_force_cv"] <= 0.10
    assert m["min_passivity_energy_j"] >= -1e-9

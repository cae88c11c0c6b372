"""The torque layer on the MuJoCo twin: gravity hold, tracking, model terms, saturation, bad input."""

from __future__ import annotations

import mujoco
import numpy as np
import pytest

from robots.interfaces import ArmCommand
from robots.model import load_robot
from robots.mujoco_model import arm_model
from sim.world import MujocoWorld
from wbc.control.smoothing import ReferenceSmoother
from wbc.control.torque import DEFAULT_INTEGRAL_SHARE, TorqueController, TorqueSettings

HOME = np.array([0.0, 1.2, 1.8, 2.2, -1.57, 0.0])
ZERO = np.zeros(6)


@pytest.fixture(scope="module")
def robot():
    return load_robot()


@pytest.fixture(scope="module")
def world():
    return MujocoWorld()


def _chain_distance(model: mujoco.MjModel, a: int, b: int) -> int:
    """Number of joints-or-welds between two bodies of the (serial) arm."""
    depth = {}
    k, body = 0, a
    while True:
        depth[body] = k
        if body == 0:
            break
        body, k = model.body_parentid[body], k + 1
    k, body = 0, b
    while body not in depth:
        body, k = model.body_parentid[body], k + 1
    return depth[body] + k


def collision_free(world: MujocoWorld, self_margin: float = 0.005, env_margin: float = 0.02) -> bool:
    """Geometric check at the world's current pose: arm geoms more than two bodies apart along the chain
    are ≥ ``self_margin`` apart (MuJoCo does not collide the arm with itself), and every moving arm
    geom is ≥ ``env_margin`` from the table, floor and obstacles (the base module stands on the table)."""
    m, d = world.model, world.data
    arm = [int(g) for g in world.arm_geoms]
    moving = [g for g in arm if m.body_weldid[m.geom_bodyid[g]] != 0]
    env = [g for g in range(m.ngeom) if g not in arm]
    for i, g1 in enumerate(arm):
        for g2 in arm[i + 1 :]:
            if _chain_distance(m, m.geom_bodyid[g1], m.geom_bodyid[g2]) <= 2:
                continue
            if mujoco.mj_geomDistance(m, d, g1, g2, 0.1, None) < self_margin:
                return False
    return all(mujoco.mj_geomDistance(m, d, g, e, 0.1, None) >= env_margin for g in moving for e in env)


def random_free_poses(world: MujocoWorld, count: int, seed: int) -> list[np.ndarray]:
    rng = np.random.default_rng(seed)
    poses = []
    while len(poses) < count:
        q = rng.uniform(-np.pi, np.pi, 6)
        world.reset(q)
        if collision_free(world):
            poses.append(q)
    return poses


def run(world, controller, q0, steps, reference=None):
    """Closed loop: ``reference(k) -> (q_ref, dq_ref, ddq_ref)`` or hold q0; returns tool path and errors."""
    cmd = ArmCommand()
    state = world.reset(q0)
    tool = np.zeros((steps, 3))
    errors = np.zeros((steps, 6))
    for k in range(steps):
        q_ref, dq_ref, ddq_ref = (q0, ZERO, ZERO) if reference is None else reference(k)
        cmd.tau[:] = controller.compute(state.q, state.dq, q_ref, dq_ref, ddq_ref)
        world.write(cmd)
        world.step()
        state = world.read()
        tool[k] = world.tool_position
        errors[k] = q_ref - state.q
    return tool, errors


def gravity_only(robot):
    config = TorqueSettings(kp=ZERO, ki=ZERO, kd=ZERO, acceleration=False, coriolis=False, friction=False,
                          integral=False)  # fmt: skip
    return TorqueController(robot, config)


def test_gravity_compensation_alone_holds_twenty_random_poses(robot, world):
    controller = gravity_only(robot)
    poses = random_free_poses(world, 20, seed=7)
    drifts = []
    for q0 in poses:
        world.reset(q0)
        # Independent gravity: MuJoCo's bias force at rest equals Pinocchio's g(q).
        np.testing.assert_allclose(controller.gravity(q0), world.data.qfrc_bias, atol=1e-7)
        tool, _ = run(world, controller, q0, 5000)
        drifts.append(np.max(np.linalg.norm(tool - tool[0], axis=1)))
    assert max(drifts) < 1e-3, f"tool drift over 5 s up to {max(drifts) * 1e3:.3f} mm"
    # The check can fail: without gravity compensation the same arm falls centimetres in 0.3 s.
    fall = TorqueController(robot, TorqueSettings(kp=ZERO, ki=ZERO, kd=ZERO, gravity=False, integral=False))
    tool, _ = run(world, fall, HOME, 300)
    assert np.linalg.norm(tool[-1] - tool[0]) > 0.01


def _tracking_rms(robot, world, **switches) -> float:
    """RMS joint error (deg) following a ruckig reference through three large moves."""
    controller = TorqueController(robot, TorqueSettings(**switches))
    smoother = ReferenceSmoother(world.dt, robot.limits)
    smoother.reset(HOME)
    goals = [HOME + [0.8, -0.4, -0.6, 0.8, 0.8, 1.0], HOME + [-0.6, 0.3, 0.5, -0.7, -0.6, -1.0], HOME]
    per_goal = 2500

    def reference(k):
        ref = smoother.update(goals[k // per_goal])
        return ref.q, ref.dq, ref.ddq

    _, errors = run(world, controller, HOME, per_goal * len(goals), reference)
    assert controller.counters.saturated == 0
    return float(np.degrees(np.sqrt(np.mean(errors**2))))


def test_tracking_a_ruckig_reference_and_the_value_of_acceleration_compensation(robot, world):
    full = _tracking_rms(robot, world)
    without_acceleration = _tracking_rms(robot, world, acceleration=False)
    assert full < 0.5, f"full torque layer: {full:.3f}° RMS"
    assert without_acceleration > 3 * full, f"{without_acceleration:.3f}° vs {full:.3f}° RMS"


def test_model_terms_match_mujoco_inverse_dynamics(robot):
    """τ_ff and τ_model (armature, friction included) against MuJoCo's mj_inverse at random states."""
    m = arm_model()  # the arm alone: no table to collide with at random poses
    d = mujoco.MjData(m)
    controller = TorqueController(robot)
    rng = np.random.default_rng(3)
    for _ in range(20):
        q, dq, ddq = rng.uniform(-np.pi, np.pi, 6), rng.uniform(-2, 2, 6), rng.uniform(-10, 10, 6)
        d.qpos[:], d.qvel[:], d.qacc[:] = q, dq, ddq
        mujoco.mj_inverse(m, d)  # qfrc_inverse = M q̈ + bias − passive (joint damping), no contacts here
        np.testing.assert_allclose(controller.inverse_dynamics(q, dq, ddq), d.qfrc_inverse, atol=1e-7)
        expected = np.clip(d.qfrc_inverse, -controller.limit, controller.limit)
        np.testing.assert_allclose(controller.feedforward_effort(q, dq, ddq), expected, atol=1e-7)


def test_switched_terms_are_the_textbook_terms(robot):
    """Each switch removes exactly its term: compared with crba, nonLinearEffects and gravity."""
    import pinocchio as pin

    model = pin.Model(robot.model)
    model.armature[:] = TorqueSettings().armature
    data = model.createData()
    rng = np.random.default_rng(4)
    q, dq, dq_ref, ddq = rng.uniform(-2, 2, 6), *(rng.uniform(-1, 1, 6) for _ in range(3))
    g = pin.computeGeneralizedGravity(model, data, q).copy()
    mass = pin.crba(model, data, q).copy()
    mass = np.triu(mass) + np.triu(mass, 1).T
    coriolis = pin.nonLinearEffects(model, data, q, dq) - g
    friction = TorqueSettings().viscous_friction * dq_ref
    cases = {
        (True, True, True, True): g + mass @ ddq + coriolis + friction,
        (True, False, False, False): g,
        (False, True, False, False): mass @ ddq,
        (False, False, True, False): coriolis,
        (False, False, False, True): friction,
    }
    for (gravity, acceleration, coriolis_on, friction_on), expected in cases.items():
        config = TorqueSettings(
            kp=ZERO,
            ki=ZERO,
            kd=ZERO,
            integral=False,
            gravity=gravity,
            acceleration=acceleration,
            coriolis=coriolis_on,
            friction=friction_on,
        )
        controller = TorqueController(robot, config)
        np.testing.assert_allclose(controller.compute(q, dq, q, dq_ref, ddq), expected, atol=1e-9)
        assert not controller.saturated.any()


def test_saturation_and_anti_windup(robot):
    controller = TorqueController(robot)
    limit = controller.limit
    q = HOME.copy()
    g = controller.gravity(q)
    # A saturating error: output pinned at the limits, integrator does not wind up at all.
    for _ in range(2000):
        tau = controller.compute(q, ZERO, q + 1.0, ZERO, ZERO)
    np.testing.assert_array_equal(tau, limit)
    assert controller.saturated.all() and controller.counters.saturated == 2000
    np.testing.assert_array_equal(controller.integral_torque, ZERO)
    # Reversal: no stored integral to unwind, the output is PD + gravity at once.
    e = -0.01
    tau = controller.compute(q, ZERO, q + e, ZERO, ZERO)
    np.testing.assert_allclose(tau, g + np.array(controller.config.kp) * e, atol=1e-12)
    # A small persistent error (not saturating): the integral grows to its clamp and stops there.
    controller.reset()
    for _ in range(20000):
        tau = controller.compute(q, ZERO, q + 0.01, ZERO, ZERO)
    np.testing.assert_allclose(controller.integral_torque, DEFAULT_INTEGRAL_SHARE * limit, rtol=1e-12)
    np.testing.assert_allclose(
        tau, g + np.array(controller.config.kp) * 0.01 + DEFAULT_INTEGRAL_SHARE * limit
    )
    assert not controller.saturated.any()


def test_non_finite_state_gives_gravity_hold_and_recovers(robot, world):
    q, dq, q_ref = HOME + 0.01, np.full(6, 0.1), HOME
    a, b = TorqueController(robot), TorqueController(robot)
    for _ in range(10):
        a.compute(q, dq, q_ref, ZERO, ZERO)
        b.compute(q, dq, q_ref, ZERO, ZERO)
    world.reset(q)  # MuJoCo's gravity at the last good q, independent of Pinocchio
    for bad in (np.full(6, np.nan), np.array([0, np.inf, 0, 0, 0, 0.0])):
        np.testing.assert_allclose(a.compute(bad, dq, q_ref, ZERO, ZERO), world.data.qfrc_bias, atol=1e-7)
        np.testing.assert_allclose(a.compute(q, bad, q_ref, ZERO, ZERO), world.data.qfrc_bias, atol=1e-7)
    assert a.counters.bad_state == 4
    # Recovery: the integrator was frozen, so `a` continues exactly as `b`, which never saw bad input.
    for _ in range(5):
        expected = b.compute(q, dq, q_ref, ZERO, ZERO)
        np.testing.assert_array_equal(a.compute(q, dq, q_ref, ZERO, ZERO), expected)


def test_non_finite_reference_holds_the_last_good_reference(robot):
    config = TorqueSettings(integral=False)
    controller, fresh = TorqueController(robot, config), TorqueController(robot, config)
    q, dq = HOME + 0.02, np.full(6, 0.05)
    controller.compute(q, dq, HOME, np.ones(6), ZERO)
    tau = controller.compute(q, dq, HOME, ZERO, np.full(6, np.nan))
    np.testing.assert_array_equal(tau, fresh.compute(q, dq, HOME, ZERO, ZERO))
    assert controller.counters.bad_reference == 1 and controller.counters.bad_state == 0


def test_nan_state_bursts_in_the_loop_do_not_drop_the_arm(robot, world):
    controller = TorqueController(robot)
    cmd = ArmCommand()
    state = world.reset(HOME)
    start = world.tool_position.copy()
    nan = np.full(6, np.nan)
    for k in range(2000):
        corrupt = 500 <= k % 1000 < 600  # two bursts of 100 ms with a dead sensor
        q = nan if corrupt else state.q
        cmd.tau[:] = controller.compute(q, state.dq, HOME, ZERO, ZERO)
        world.write(cmd)
        world.step()
        state = world.read()
    assert controller.counters.bad_state == 200
    assert np.linalg.norm(world.tool_position - start) < 1e-3


def test_bad_input_is_refused_with_the_field_named(robot):
    controller = TorqueController(robot)
    with pytest.raises(ValueError, match="dq_ref"):
        controller.compute(HOME, ZERO, HOME, np.zeros(5), ZERO)
    with pytest.raises(ValueError, match="kd"):
        TorqueSettings(kd=-np.ones(6))
    with pytest.raises(ValueError, match="kp"):
        TorqueController(robot, TorqueSettings(kp=np.ones(5)))
    with pytest.raises(ValueError, match="dt"):
        TorqueController(robot, dt=0.0)


def test_feedforward_effort_bad_input(robot):
    controller = TorqueController(robot)
    g = controller.gravity(HOME)
    np.testing.assert_allclose(controller.feedforward_effort(HOME, np.full(6, np.nan), ZERO), g, atol=1e-12)
    assert controller.counters.bad_reference == 1
    np.testing.assert_allclose(controller.feedforward_effort(np.full(6, np.nan), ZERO, ZERO), g, atol=1e-12)
    assert controller.counters.bad_state == 1
    q = HOME + 0.1
    np.testing.assert_allclose(controller.feedforward_effort(q, ZERO, ZERO), controller.gravity(q), atol=1e-9)


@pytest.mark.parametrize(
    "config",
    [
        TorqueSettings(),
        TorqueSettings(derivative_on_reference=False, integral_zone=None),
        TorqueSettings(gravity=False, coriolis=False, integral_limit=np.full(6, 0.5)),
    ],
    ids=["defaults", "derivative-on-measurement-no-zone", "no-gravity-no-coriolis"],
)
def test_the_compiled_law_follows_its_equations_cycle_by_cycle(robot, config):
    """400 random cycles (errors inside and outside the integration zone, saturating and unwinding ones)
    against the module docstring's law written out here with numpy and Pinocchio's rnea."""
    import pinocchio as pin

    controller = TorqueController(robot, config)
    model = pin.Model(robot.model)
    model.armature[:] = config.armature
    if not config.gravity:
        model.gravity.linear[:] = 0.0
    data = model.createData()
    limit = controller.limit
    share = DEFAULT_INTEGRAL_SHARE * limit if config.integral_limit is None else config.integral_limit
    kp, ki, kd = np.array(config.kp), np.array(config.ki), np.array(config.kd)
    bound = share / ki
    zone = np.inf if config.integral_zone is None else config.integral_zone
    integral = np.zeros(6)
    rng = np.random.default_rng(7)
    for k in range(400):
        q, dq = HOME + rng.normal(0, 0.3, 6), rng.normal(0, 1, 6)
        scale = (0.01, 0.05, 1.0)[k % 3]  # inside the zone, outside it, saturating
        q_ref, dq_ref, ddq_ref = q + rng.normal(0, scale, 6), rng.normal(0, 1, 6), rng.normal(0, 5, 6)
        model_terms = pin.rnea(model, data, q, dq if config.coriolis else ZERO, ddq_ref)
        e = q_ref - q
        u = (
            kp * e
            + kd * ((dq_ref if config.derivative_on_reference else ZERO) - dq)
            + model_terms
            + config.viscous_friction * dq_ref
            + ki * integral
        )
        expected = np.clip(u, -limit, limit)
        grows = ((u - expected) * e <= 0) & ((np.abs(e) <= zone) | (e * integral < 0))
        integral = np.clip(integral + np.where(grows, e * controller.dt, 0.0), -bound, bound)
        np.testing.assert_allclose(controller.compute(q, dq, q_ref, dq_ref, ddq_ref), expected, atol=1e-9)
        np.testing.assert_array_equal(controller.saturated, expected != u)
        np.testing.assert_allclose(controller.integral_torque, ki * integral, atol=1e-12)
    assert 0 < controller.counters.saturated < 400

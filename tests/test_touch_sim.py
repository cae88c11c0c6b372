"""The simulated Touch: hand spring-damper dynamics, rendered force, script, kinematics, hard stops."""

from __future__ import annotations

import math

import numpy as np
import pytest

from robots.interfaces import MasterDevice
from robots.touch import MAX_FORCE
from sim.scenario import load_scenario
from sim.touch_sim import (
    DEVICE_RESOLUTION,
    HAND_STIFFNESS,
    OperatorScript,
    SimulatedTouch,
    Waypoint,
    gimbal_angles,
    rpy_matrix,
    simulated_unit,
)

DT = 1e-3
REST = (0.0, -20.0, -40.0)  # mm, well inside the simulated unit's ranges
PEN = (-30.0, 0.0, 0.0)  # stylus tilted down like a held pen


def _run(device: SimulatedTouch, seconds: float) -> None:
    for _ in range(round(seconds / DT)):
        device.step(DT)


def _rotation_angle(a: np.ndarray, b: np.ndarray) -> float:
    return math.acos(max(-1.0, min(1.0, (np.trace(a.T @ b) - 1.0) / 2.0)))


def test_is_a_master_device():
    assert isinstance(SimulatedTouch([Waypoint(0.0, REST, PEN)]), MasterDevice)


def test_start_from_rest_lags_by_the_critically_damped_peak():
    """Hand starting at constant velocity v: e(t) = v·t·exp(−ωt), peak ‖v‖/(e·ω) at t = 1/ω."""
    v = np.array([0.04, -0.03, 0.02])  # m/s
    end = np.array(REST) + 1e3 * v * 0.5
    device = SimulatedTouch([Waypoint(0.0, REST, PEN), Waypoint(0.5, tuple(end), PEN)])
    omega = device.natural_frequency
    errors = []
    for _ in range(400):
        sample = device.step(DT)
        hand = np.array(REST) * 1e-3 + v * sample.t
        np.testing.assert_allclose(
            hand - sample.position, v * sample.t * math.exp(-omega * sample.t), atol=1e-15
        )
        errors.append(float(np.linalg.norm(hand - sample.position)))
    peak = float(np.linalg.norm(v)) / (math.e * omega)
    assert max(errors) == pytest.approx(peak, rel=1e-3)
    assert (np.argmax(errors) + 1) * DT == pytest.approx(1.0 / omega, abs=DT)
    assert errors[-1] < 1e-3 * peak  # a ramp is tracked without steady error (damper on ḣ − ṗ)


@pytest.mark.parametrize("damping_ratio", [0.3, 3.0])
def test_any_damping_matches_the_matrix_exponential(damping_ratio):
    """Under- and over-damped grips: e(t) = Φ₁₂(t)·Δv for a velocity step, with Φ = exp(A·t)
    computed here by eigendecomposition (the critically damped case is the closed form above)."""
    k, m = HAND_STIFFNESS, 0.045
    b = damping_ratio * 2.0 * math.sqrt(k * m)
    v = np.array([0.0, 0.0, -0.05])
    device = SimulatedTouch(
        [Waypoint(0.0, REST, PEN), Waypoint(1.0, (0.0, -20.0, -90.0), PEN)], hand_damping=b
    )
    a = np.array([[0.0, 1.0], [-k / m, -b / m]])
    values, vectors = np.linalg.eig(a)
    for _ in range(150):
        sample = device.step(DT)
        phi = (vectors @ np.diag(np.exp(values * sample.t)) @ np.linalg.inv(vectors)).real
        error = np.array(REST) * 1e-3 + v * sample.t - sample.position
        np.testing.assert_allclose(error, phi[0, 1] * v, atol=1e-12)


def test_zero_force_tracking_is_the_superposition_of_velocity_jump_responses():
    """e(t) = Σ Δvᵢ·(t − tᵢ)·exp(−ω(t − tᵢ)) and so ‖e‖ ≤ Σ ‖Δvᵢ‖·(t − tᵢ)·exp(−ω(t − tᵢ)) ≤ Σ ‖Δvᵢ‖/(e·ω)."""
    points = [
        REST,
        (30.0, -20.0, -40.0),
        (30.0, 10.0, -60.0),
        (-20.0, -40.0, -30.0),
        (-20.0, -40.0, -30.0),
        REST,
    ]
    times = [0.0, 0.3, 0.5005, 1.1, 1.3, 1.5]  # 0.5005: a jump between two servo ticks
    rpys = [PEN, (-20.0, 10.0, 0.0), (-40.0, 0.0, 20.0), PEN, PEN, PEN]
    waypoints = [Waypoint(t, p, r, 1) for t, p, r in zip(times, points, rpys, strict=True)]
    device = SimulatedTouch(waypoints)
    script = OperatorScript(waypoints)
    jumps = script.velocity_jumps
    assert len(jumps) == 6
    omega = device.natural_frequency
    global_bound = sum(float(np.linalg.norm(dv)) for _, dv in jumps) / (math.e * omega)
    hand, hand_velocity, rotation = np.zeros(3), np.zeros(3), np.eye(3)
    worst = 0.0
    for _ in range(1800):
        sample = device.step(DT)
        script.sample(sample.t, hand, hand_velocity, rotation)
        error = hand - sample.position
        expected, bound = np.zeros(3), 0.0
        for t_jump, dv in jumps:
            x = sample.t - t_jump
            if x > 0:
                expected += dv * x * math.exp(-omega * x)
                bound += float(np.linalg.norm(dv)) * x * math.exp(-omega * x)
        np.testing.assert_allclose(error, expected, atol=1e-13)
        assert np.linalg.norm(error) <= bound + 1e-13
        worst = max(worst, float(np.linalg.norm(error)))
        np.testing.assert_allclose(sample.rotation, rotation, atol=1e-12)  # orientation follows the script
    assert worst <= global_bound
    assert device.counters.clamped_steps == 0


@pytest.mark.parametrize("axis", [0, 1, 2])
@pytest.mark.parametrize("sign", [1.0, -1.0])
def test_constant_force_displaces_the_tip_by_f_over_k(axis, sign):
    device = SimulatedTouch([Waypoint(0.0, REST, PEN, 1)])
    force = np.zeros(3)
    force[axis] = sign * 1.2
    device.write_force(force)
    _run(device, 0.4)
    sample = device.read()
    displacement = sample.position - np.array(REST) * 1e-3
    np.testing.assert_allclose(displacement, force / HAND_STIFFNESS, atol=1e-9)
    assert np.linalg.norm(sample.velocity) < 1e-9
    np.testing.assert_allclose(device.rendered_force, force)


def test_force_is_saturated_at_the_peak_force_and_counted():
    device = SimulatedTouch([Waypoint(0.0, REST, PEN, 1)])
    device.write_force([0.0, -4.0, 3.0])  # 5 N
    assert device.counters.saturated_forces == 1
    np.testing.assert_allclose(device.rendered_force, [0.0, -0.8 * MAX_FORCE, 0.6 * MAX_FORCE])
    _run(device, 0.4)
    displacement = device.read().position - np.array(REST) * 1e-3
    assert np.linalg.norm(displacement) == pytest.approx(MAX_FORCE / HAND_STIFFNESS, rel=1e-7)


def test_bad_force_is_rejected_and_the_rendered_force_kept():
    device = SimulatedTouch([Waypoint(0.0, REST, PEN)])
    device.write_force([0.5, 0.0, 0.0])
    for bad in ([1.0, 2.0], [0.0, np.nan, 0.0], [[1.0, 0.0, 0.0]]):
        with pytest.raises(ValueError, match="force must be 3 finite numbers"):
            device.write_force(bad)
    np.testing.assert_allclose(device.rendered_force, [0.5, 0.0, 0.0])


def test_script_interpolates_positions_linearly_and_rotations_by_slerp():
    script = OperatorScript(
        [
            Waypoint(1.0, (0.0, 0.0, 0.0), (0.0, 0.0, 0.0)),
            Waypoint(3.0, (20.0, -10.0, 40.0), (0.0, 0.0, 90.0)),
        ]
    )
    p, v, r = np.zeros(3), np.zeros(3), np.zeros((3, 3))
    script.sample(1.5, p, v, r)
    np.testing.assert_allclose(p, [0.005, -0.0025, 0.010], atol=1e-15)
    np.testing.assert_allclose(v, [0.010, -0.005, 0.020], atol=1e-15)
    np.testing.assert_allclose(r, rpy_matrix(0.0, 0.0, math.radians(22.5)), atol=1e-12)
    script.sample(0.2, p, v, r)  # before the first waypoint: at rest on it
    np.testing.assert_allclose(p, 0.0)
    np.testing.assert_allclose(v, 0.0)
    script.sample(9.0, p, v, r)  # after the last: at rest on it
    np.testing.assert_allclose(p, [0.020, -0.010, 0.040], atol=1e-15)
    np.testing.assert_allclose(v, 0.0)


def test_slerp_rotates_at_constant_rate_about_one_axis():
    a, b = (10.0, -20.0, 5.0), (-30.0, 25.0, 70.0)
    script = OperatorScript([Waypoint(0.0, rpy_deg=a), Waypoint(1.0, rpy_deg=b)])
    r0, r1 = rpy_matrix(*np.radians(a)), rpy_matrix(*np.radians(b))
    total = _rotation_angle(r0, r1)
    p, v, r = np.zeros(3), np.zeros(3), np.zeros((3, 3))
    for s in (0.1, 0.37, 0.5, 0.9):
        script.sample(s, p, v, r)
        assert _rotation_angle(r0, r) == pytest.approx(s * total, abs=1e-9)
        assert _rotation_angle(r, r1) == pytest.approx((1 - s) * total, abs=1e-9)


def test_buttons_hold_the_last_waypoint_at_or_before_t():
    waypoints = [
        Waypoint(0.0, REST, PEN, 0),
        Waypoint(0.010, REST, PEN, 1),
        Waypoint(0.010, REST, PEN, 3),
        Waypoint(0.020, REST, PEN, 0),
    ]
    device = SimulatedTouch(waypoints)
    seen = {}
    for _ in range(30):
        sample = device.step(DT)
        seen[round(sample.t * 1e3)] = sample.buttons
    assert [seen[k] for k in (1, 9)] == [0, 0]
    assert [seen[k] for k in (10, 11, 19)] == [3, 3, 3]
    assert [seen[k] for k in (20, 29)] == [0, 0]
    assert device.read().clutch is False


def test_joint_angles_reproduce_the_pose_through_forward_kinematics():
    scenario = load_scenario()
    device = SimulatedTouch(scenario.master.waypoints)
    model = device.model
    checked = 0
    for k in range(round(scenario.duration / DT)):
        sample = device.step(DT)
        if k % 97 == 0:
            tip, rotation = model.forward(sample.joint_angles, sample.gimbal_angles)
            np.testing.assert_allclose(tip, sample.position, atol=1e-6)
            np.testing.assert_allclose(rotation, sample.rotation, atol=1e-9)
            model.check_joint_ranges(sample.joint_angles, sample.gimbal_angles)
            checked += 1
    assert checked > 150
    assert device.counters.clamped_steps == 0, "the default scenario stays inside the Touch's ranges"


def test_gimbal_angles_invert_the_model_orientation():
    model = simulated_unit()
    rng = np.random.default_rng(7)
    for _ in range(100):
        joints = rng.uniform(model.joint_ranges[:3, 0], model.joint_ranges[:3, 1])
        gimbals = rng.uniform(model.joint_ranges[3:, 0], model.joint_ranges[3:, 1])
        recovered = gimbal_angles(model, joints, model.orientation(joints, gimbals))
        np.testing.assert_allclose(recovered, gimbals, atol=1e-10)


def test_hard_stops_clamp_the_tip_and_count():
    """Scripted 80 mm toward the user: the elbow (θ3 ≤ 48°) stops the stylus early."""
    device = SimulatedTouch([Waypoint(0.0, REST, PEN), Waypoint(1.0, (0.0, -20.0, 40.0), PEN)])
    model = device.model
    _run(device, 1.5)
    sample = device.read()
    assert device.counters.clamped_steps > 100
    assert sample.position[2] < 0.040 - 0.005  # stopped short of the script
    model.check_joint_ranges(sample.joint_angles, sample.gimbal_angles)
    assert sample.joint_angles[2] == pytest.approx(model.joint_ranges[2, 1])
    tip, _ = model.forward(sample.joint_angles, sample.gimbal_angles)
    np.testing.assert_allclose(tip, sample.position, atol=1e-12)
    assert np.linalg.norm(sample.velocity) < 1e-6  # resting against the stop


def test_close_stops_the_device():
    device = SimulatedTouch([Waypoint(0.0, REST, PEN)])
    device.write_force([1.0, 0.0, 0.0])
    device.close()
    assert device.read() is None
    np.testing.assert_allclose(device.rendered_force, 0.0)
    with pytest.raises(RuntimeError, match="closed"):
        device.write_force([0.0, 0.0, 0.0])
    with pytest.raises(RuntimeError, match="closed"):
        device.step()


def test_invalid_script_and_settings():
    with pytest.raises(ValueError, match=r"waypoints\[1\]\.t must be ≥ the previous waypoint's t"):
        SimulatedTouch([Waypoint(1.0), Waypoint(0.5)])
    with pytest.raises(ValueError, match="at least one waypoint"):
        SimulatedTouch([])
    with pytest.raises(ValueError, match="Waypoint.pos_mm"):
        Waypoint(0.0, pos_mm=(0.0, 1.0))
    with pytest.raises(ValueError, match="Waypoint.buttons"):
        Waypoint(0.0, buttons=-1)
    with pytest.raises(ValueError, match="hand_stiffness"):
        SimulatedTouch([Waypoint(0.0)], hand_stiffness=0.0)
    device = SimulatedTouch([Waypoint(0.0, REST, PEN)])
    with pytest.raises(ValueError, match="dt must be"):
        device.step(0.0)
    assert device.read().t == 0.0


def test_positions_are_reported_at_the_devices_resolution_and_the_tip_moves_on_regardless():
    """Rounded per axis to the encoders' 0.055 mm, the reported position is within half a step of the
    exact one, takes only multiples of the step, and the tip's own dynamics are those of an exact unit."""
    script = [Waypoint(0.0, (0.0, 0.0, 0.0)), Waypoint(1.0, (13.7, -4.1, 2.9))]
    exact, coarse = (
        SimulatedTouch(script, resolution=0.0),
        SimulatedTouch(script, resolution=DEVICE_RESOLUTION),
    )
    step = coarse.resolution
    assert step == pytest.approx(0.055e-3)
    for _ in range(600):
        exact.step(1e-3)
        coarse.step(1e-3)
        true, reported = exact.read().position, coarse.read().position
        assert np.all(np.abs(reported - true) <= step / 2 + 1e-15)
        np.testing.assert_allclose(reported / step, np.round(reported / step), atol=1e-9)
        np.testing.assert_array_equal(coarse.read().velocity, exact.read().velocity)

"""ReferenceSmoother on the study's scenario: the 100°/−100° step of Fig. 16, moving targets, bad input.

Tolerances. Ruckig's outputs are exact samples of a continuous jerk-limited trajectory (each cycle's
replan starts from the previous sample's exact state), so sampling adds nothing to the velocity
and acceleration bounds; and a finite difference of the acceleration is the *mean* jerk over the
step, (a_{k+1} − a_k)/dt = (1/dt) ∫ j dt, which cannot exceed j_max either. Position and velocity
samples are consistent to the trapezoid rule, whose error is at most j_max dt³/12 (Peano kernel of
the rule, |q⃛| ≤ j_max). What remains is floating point: ruckig states its limits hold to 1e-12
(README), which becomes 2e-12/dt on a finite-difference jerk.
"""

import importlib.util
import math
from pathlib import Path

import numpy as np
import pytest
import ruckig

from robots.a2085 import joint_limits
from robots.limits import JointLimits
from wbc.control.smoothing import ReferenceSmoother

DT = 1e-3
LIMITS = joint_limits()
PRECISION = 1e-12  # ruckig: "limits within 1e-12"
STEP = np.array([0.0, math.radians(100), math.radians(-100), 0.0, 0.0, 0.0])


def run(smoother: ReferenceSmoother, targets) -> dict[str, np.ndarray]:
    """Feed one target per cycle; collect copies of the references, results and ok flags."""
    q, dq, ddq, ok, results = [], [], [], [], []
    for target in targets:
        ref = smoother.update(target)
        q.append(ref.q.copy())
        dq.append(ref.dq.copy())
        ddq.append(ref.ddq.copy())
        ok.append(ref.ok)
        results.append(ref.result)
    return {
        "q": np.array(q),
        "dq": np.array(dq),
        "ddq": np.array(ddq),
        "ok": np.array(ok),
        "results": results,
    }


def assert_within_limits(trace: dict[str, np.ndarray], limits: JointLimits, start: dict[str, np.ndarray]):
    """Velocity, acceleration, finite-difference jerk and q–q̇ consistency, from the seed state on."""
    q = np.vstack([start["q"], trace["q"]])
    dq = np.vstack([start["dq"], trace["dq"]])
    ddq = np.vstack([start["ddq"], trace["ddq"]])
    assert np.all(np.abs(dq) <= limits.velocity + PRECISION)
    assert np.all(np.abs(ddq) <= limits.acceleration + PRECISION)
    jerk = np.diff(ddq, axis=0) / DT
    assert np.all(np.abs(jerk) <= limits.jerk + 2 * PRECISION / DT)
    trapezoid = np.diff(q, axis=0) - DT * (dq[1:] + dq[:-1]) / 2
    assert np.all(np.abs(trapezoid) <= limits.jerk * DT**3 / 12 + 2 * PRECISION * DT)


def at_rest(q) -> dict[str, np.ndarray]:
    return {"q": np.atleast_2d(q), "dq": np.zeros((1, q.size)), "ddq": np.zeros((1, q.size))}


def test_study_step_is_smoothed_within_limits_and_in_minimum_time():
    smoother = ReferenceSmoother(DT, LIMITS)
    smoother.reset(np.zeros(6))
    trace = run(smoother, [STEP] * 1600)
    assert_within_limits(trace, LIMITS, at_rest(np.zeros(6)))

    # Without smoothing the reference moves 100° in one cycle.
    raw_velocity = np.abs(STEP) / DT
    assert np.all(raw_velocity[1:3] > 100 * LIMITS.velocity[1:3])

    # The minimum time ruckig reports equals the closed form for joint 2, the slower one: a rest-to-rest
    # move with a cruise phase takes T = D/v + v/a + a/j (v ≥ a²/j and D ≥ v²/a + v a/j hold here).
    smoother.reset(np.zeros(6))
    smoother.update(STEP)
    minimum = smoother.planned_duration
    d, v, a, j = STEP[1], LIMITS.velocity[1], LIMITS.acceleration[1], LIMITS.jerk[1]
    assert v >= a * a / j and d >= v * v / a + v * a / j
    assert minimum == pytest.approx(d / v + v / a + a / j, rel=1e-9)

    # No overshoot beyond 0.5°, and settling (to 0.01°) within 5 % of that minimum.
    assert trace["q"][:, 1].max() <= STEP[1] + math.radians(0.5)
    assert trace["q"][:, 2].min() >= STEP[2] - math.radians(0.5)
    error = np.abs(trace["q"] - STEP).max(axis=1)
    outside = np.flatnonzero(error > math.radians(0.01))
    settle = (outside[-1] + 2) * DT  # output k is the reference at (k + 1) dt
    assert abs(settle - minimum) <= 0.05 * minimum
    assert trace["results"][-1] == ruckig.Result.Finished
    assert np.all(trace["ok"])
    print(f"minimum {minimum:.4f} s, settled to 0.01° at {settle:.4f} s")


def test_first_output_is_the_measured_state():
    rng = np.random.default_rng(3)
    q_measured = rng.uniform(-2, 2, 6)
    dq_measured = 0.3 * LIMITS.velocity * rng.uniform(-1, 1, 6)
    smoother = ReferenceSmoother(DT, LIMITS)
    first = smoother.reset(q_measured, dq_measured)
    assert np.array_equal(first.q, q_measured) and np.array_equal(first.dq, dq_measured)
    assert np.array_equal(first.ddq, np.zeros(6))
    # One cycle later the reference has moved on from there by a jerk-limited Taylor step.
    nxt = smoother.update(q_measured + STEP)
    drift = nxt.q - (q_measured + dq_measured * DT)
    assert np.all(np.abs(drift) <= LIMITS.jerk * DT**3 / 6 + PRECISION)


def test_measured_velocity_beyond_the_limits_is_projected_into_them():
    smoother = ReferenceSmoother(DT, LIMITS)
    ref = smoother.reset(np.zeros(6), 2 * LIMITS.velocity, LIMITS.acceleration)
    np.testing.assert_array_equal(ref.dq, LIMITS.velocity)
    np.testing.assert_array_equal(ref.ddq, np.zeros(6))  # at v_max there is no headroom to accelerate
    seed = {"q": ref.q[None].copy(), "dq": ref.dq[None].copy(), "ddq": ref.ddq[None].copy()}
    trace = run(smoother, [np.ones(6)] * 3000)
    assert_within_limits(trace, LIMITS, seed)


def test_sine_target_is_tracked_within_limits():
    amplitude = np.array([0.2, 0.5, -0.5, 0.8, 0.6, 1.0])
    frequency = 0.25  # Hz: a 4 s period, so windows of 4 s compare like with like
    t = DT * np.arange(1, 12001)[:, None]
    targets = amplitude * np.sin(2 * np.pi * frequency * t)
    smoother = ReferenceSmoother(DT, LIMITS)
    smoother.reset(np.zeros(6))
    trace = run(smoother, targets)
    assert_within_limits(trace, LIMITS, at_rest(np.zeros(6)))
    assert np.all(trace["ok"])

    error = np.abs(trace["q"] - targets)
    last, before = error[-4000:].max(axis=0), error[-8000:-4000].max(axis=0)
    assert np.all(last <= 1.05 * before + 1e-6)  # steady: the lag does not grow
    # Joint 2 sets the synchronised duration. Its steady lag is the distance it needs to brake from the
    # target's peak speed with a = 0: v²/(2 a_max) + v a_max/(2 j_max) (jerk-limited, v ≥ a²/j).
    v = abs(amplitude[1]) * 2 * np.pi * frequency
    a, j = LIMITS.acceleration[1], LIMITS.jerk[1]
    braking = v * v / (2 * a) + v * a / (2 * j)
    assert last[1] <= 1.02 * braking
    assert last[1] >= 0.9 * braking  # and no less: the bound is the mechanism, not slack
    print(f"joint-2 lag {last[1]:.4f} rad, braking distance {braking:.4f} rad")


def test_nan_target_is_rejected_and_the_reference_holds():
    smoother = ReferenceSmoother(DT, LIMITS)
    q0 = np.linspace(-0.5, 0.5, 6)
    smoother.reset(q0)
    bad = q0.copy()
    bad[2] = np.nan
    trace = run(smoother, [bad, np.full(6, np.inf)] * 5)
    assert smoother.rejects["non_finite_target"] == 10
    assert not trace["ok"].any()
    assert np.array_equal(trace["q"], np.tile(q0, (10, 1)))
    assert not trace["dq"].any() and not trace["ddq"].any()

    # While moving, a NaN leaves the last accepted target in force: the motion carries on smoothly.
    moving = run(smoother, [q0 + STEP] * 300 + [bad] * 200 + [q0 + STEP] * 1400)
    assert smoother.rejects["non_finite_target"] == 210
    assert_within_limits(moving, LIMITS, at_rest(q0))
    np.testing.assert_allclose(moving["q"][-1], q0 + STEP, atol=1e-8)
    assert not smoother.errors


def test_target_outside_position_limits_is_rejected():
    smoother = ReferenceSmoother(DT, LIMITS)
    smoother.reset(np.zeros(6))
    target = np.zeros(6)
    target[4] = 4.0  # beyond +π
    ref = smoother.update(target)
    assert smoother.rejects["target_outside_position_limits"] == 1 and not ref.ok
    assert np.array_equal(ref.q, np.zeros(6))


def wide_position_limits() -> JointLimits:
    return JointLimits(
        np.full(6, -1e7), np.full(6, 1e7), LIMITS.velocity, LIMITS.acceleration, LIMITS.jerk, LIMITS.effort
    )


def test_ruckig_error_at_rest_keeps_the_last_good_reference():
    # A finite target 1e6 rad away: the move would take longer than ruckig's 7e3 s range (-101).
    smoother = ReferenceSmoother(DT, wide_position_limits())
    q0 = np.full(6, 0.25)
    smoother.reset(q0)
    good = smoother.update(q0).q.copy()
    trace = run(smoother, [np.full(6, 1e6)] * 3)
    assert smoother.errors["ErrorTrajectoryDuration"] == 3
    assert all(r == ruckig.Result.Error for r in trace["results"]) and not trace["ok"].any()
    assert np.array_equal(trace["q"], np.tile(good, (3, 1)))
    assert not trace["dq"].any() and not trace["ddq"].any()


def test_ruckig_calculation_error_is_counted_by_name():
    # Limits far outside ruckig's numeric range (README: keep them below 1e9) break its step-1 solver.
    huge = np.full(6, 1e300)
    smoother = ReferenceSmoother(
        DT, JointLimits(LIMITS.position_lower, LIMITS.position_upper, huge, huge, huge, huge)
    )
    smoother.reset(np.zeros(6))
    ref = smoother.update(np.full(6, 1.0))
    assert smoother.errors["ErrorExecutionTimeCalculation"] == 1
    assert not ref.ok and np.array_equal(ref.q, np.zeros(6))


def test_ruckig_error_in_motion_brakes_within_limits_then_resumes():
    limits = wide_position_limits()
    smoother = ReferenceSmoother(DT, limits)
    smoother.reset(np.zeros(6))
    before = run(smoother, [STEP] * 500)
    assert np.abs(before["dq"][-1, 1]) == pytest.approx(LIMITS.velocity[1])  # cruising at v_max
    failing = run(smoother, [np.full(6, 1e6)] * 600)
    assert smoother.errors["ErrorTrajectoryDuration"] == 600
    resumed = run(smoother, [STEP] * 2500)
    assert not smoother.errors.keys() - {"ErrorTrajectoryDuration"}

    whole = {k: np.concatenate([before[k], failing[k], resumed[k]]) for k in ("q", "dq", "ddq")}
    assert_within_limits(whole, LIMITS, at_rest(np.zeros(6)))
    speed = np.abs(failing["dq"]).max(axis=1)
    assert np.all(np.diff(speed) <= PRECISION)  # braking only
    assert speed[-1] <= 1e-8 and np.all(np.abs(failing["ddq"][-1]) <= 1e-10)  # at rest (ruckig's precision)
    np.testing.assert_allclose(resumed["q"][-1], STEP, atol=1e-8)
    assert resumed["ok"].all()


def test_stop_brings_the_reference_to_rest_within_limits():
    smoother = ReferenceSmoother(DT, LIMITS)
    smoother.reset(np.zeros(6))
    moving = run(smoother, [STEP] * 400)
    q, dq, ddq, results = [], [], [], []
    for _ in range(600):
        ref = smoother.stop()
        q.append(ref.q.copy())
        dq.append(ref.dq.copy())
        ddq.append(ref.ddq.copy())
        results.append(ref.result)
    stopping = {"q": np.array(q), "dq": np.array(dq), "ddq": np.array(ddq)}
    whole = {k: np.concatenate([moving[k], stopping[k]]) for k in ("q", "dq", "ddq")}
    assert_within_limits(whole, LIMITS, at_rest(np.zeros(6)))
    assert results[-1] == ruckig.Result.Finished
    assert np.all(np.abs(stopping["dq"][-1]) <= 1e-8)  # at rest to ruckig's final-state precision
    # Joint 2 was cruising (v = v_max, a = 0): the time-optimal jerk-limited stop from there covers
    # exactly v²/(2a) + v a/(2j); it is the slowest joint, so synchronisation does not stretch it.
    v, a, j = moving["dq"][-1, 1], LIMITS.acceleration[1], LIMITS.jerk[1]
    assert v == pytest.approx(LIMITS.velocity[1]) and abs(moving["ddq"][-1, 1]) <= PRECISION
    travel = stopping["q"][-1, 1] - moving["q"][-1, 1]
    assert travel == pytest.approx(v * v / (2 * a) + v * a / (2 * j), rel=1e-6)
    assert not smoother.errors


def test_limits_shrunk_mid_motion_keep_the_state_inside():
    smoother = ReferenceSmoother(DT, LIMITS)
    smoother.reset(np.zeros(6))
    fast = run(smoother, [STEP] * 500)
    slow = LIMITS.scaled(velocity=0.5)
    smoother.set_limits(slow)
    after = run(smoother, [STEP] * 3000)
    assert np.all(np.abs(after["dq"]) <= slow.velocity + PRECISION)
    assert np.all(np.abs(after["ddq"]) <= slow.acceleration + PRECISION)
    # Position stays continuous across the switch; only the velocity is clipped.
    assert np.all(np.abs(after["q"][0] - fast["q"][-1]) <= LIMITS.velocity * DT)
    np.testing.assert_allclose(after["q"][-1], STEP, atol=1e-8)
    assert not smoother.errors


def test_contract_errors():
    with pytest.raises(ValueError, match="dt"):
        ReferenceSmoother(0.0, LIMITS)
    smoother = ReferenceSmoother(DT, LIMITS)
    with pytest.raises(RuntimeError, match="reset"):
        smoother.update(np.zeros(6))
    with pytest.raises(ValueError, match="q has shape"):
        smoother.reset(np.zeros(5))
    with pytest.raises(ValueError, match="dq must be finite"):
        smoother.reset(np.zeros(6), np.full(6, np.nan))
    smoother.reset(np.zeros(6))
    with pytest.raises(ValueError, match="q_target has shape"):
        smoother.update(np.zeros(2))
    with pytest.raises(ValueError, match="limits has 2 joints"):
        smoother.set_limits(
            JointLimits(np.full(2, -1.0), np.ones(2), np.ones(2), np.ones(2), np.ones(2), np.ones(2))
        )
    assert np.array_equal(smoother.update(np.zeros(6)).q, np.zeros(6))  # state unharmed


def load_fig16():
    """The example script, loaded from its file (examples/ is not an installed package)."""
    path = Path(__file__).resolve().parents[1] / "examples" / "seed_fig16.py"
    spec = importlib.util.spec_from_file_location("seed_fig16", path)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_fig16_replay_smoothed_run_within_limits_raw_run_far_beyond():
    fig16 = load_fig16()
    limits = fig16.slave_limits()
    raw = fig16.simulate(duration=3.0, smoothed=False)
    smooth = fig16.simulate(duration=3.0, smoothed=True)
    # The raw reference leaps 100° in one cycle when the first packet arrives; the smoothed one does not.
    first = int(round(fig16.FIRST_PACKET / fig16.DT))
    assert np.all(np.abs(np.diff(raw.q_d[first - 1 : first + 1], axis=0)) > math.radians(99))
    reference_speed = np.abs(np.diff(smooth.q_d, axis=0)).max(axis=0) / fig16.DT
    assert np.all(reference_speed <= fig16.REFERENCE_HEADROOM * limits.velocity + 1e-9)

    print(f"raw: {raw.peak_speed} rad/s, {raw.peak_acceleration} rad/s²")
    print(f"smoothed: {smooth.peak_speed} rad/s, {smooth.peak_acceleration} rad/s²")
    assert np.all(smooth.peak_speed <= limits.velocity)
    assert np.all(smooth.peak_acceleration <= limits.acceleration)
    assert np.all(raw.peak_speed > 1.5 * limits.velocity)
    assert np.all(raw.peak_acceleration > 50 * limits.acceleration)
    # The smoothed slave still makes the move: it covers the 100° step on both joints within the 3 s.
    assert np.all(np.abs(smooth.q).max(axis=0) > math.radians(100))


def test_fig16_headroom_is_needed_under_law_34():
    """The example's claim: law (34) damps the absolute speed, so the slave overshoots the reference's
    speed; a reference at 100 % of the limits drives joint 2 past its velocity limit."""
    fig16 = load_fig16()
    full = fig16.simulate(duration=3.0, smoothed=True, headroom=1.0)
    limit = fig16.slave_limits().velocity[0]
    ratio = full.peak_speed[0] / (np.abs(np.diff(full.q_d[:, 0])).max() / fig16.DT)
    assert full.peak_speed[0] > limit
    assert 1 / fig16.REFERENCE_HEADROOM > ratio > 1.2


def test_target_velocity_removes_the_lag_of_a_steady_ramp():
    """A target moving at constant speed v: with a rest target the reference trails it by about the
    braking distance v²/2a + v·a/2j; told the target's velocity, it trails by under two cycles' travel."""
    limits = joint_limits()
    v = 0.1 * limits.velocity  # over 2 s from −1 rad: inside the ±π position limits
    lags = {}
    for with_velocity in (False, True):
        smoother = ReferenceSmoother(DT, limits)
        q0 = np.full(6, -1.0)
        smoother.reset(q0)
        for k in range(1, 2001):
            target = q0 + v * k * DT
            ref = smoother.update(target, v if with_velocity else None)
            assert np.all(np.abs(ref.dq) <= limits.velocity + 1e-9)
            assert np.all(np.abs(ref.ddq) <= limits.acceleration + 1e-9)
        lags[with_velocity] = target - ref.q
    a, j = limits.acceleration, limits.jerk
    braking = v**2 / (2 * a) + v * a / (2 * j)
    assert np.all(lags[False] > 0.5 * braking)  # a rest target lags by the order of the braking distance
    assert np.all(np.abs(lags[True]) < 2 * v * DT)  # with the velocity it rides the ramp


def test_target_velocity_is_clipped_to_the_limits_and_a_bad_one_is_refused_or_ignored():
    """A target velocity past v_max plans as v_max; a non-finite one as a rest target; one of the wrong
    length is a ValueError that leaves the smoother as it was."""
    limits = joint_limits()
    smoother = ReferenceSmoother(DT, limits)
    q0 = np.zeros(6)
    smoother.reset(q0)
    smoother.update(q0 + 0.5, 10 * limits.velocity)
    np.testing.assert_array_equal(smoother._input.target_velocity, limits.velocity)
    smoother.update(q0 + 0.5, np.full(6, np.nan))
    np.testing.assert_array_equal(smoother._input.target_velocity, np.zeros(6))
    before = smoother.reference.q.copy()
    with pytest.raises(ValueError, match="dq_target"):
        smoother.update(q0 - 0.5, np.zeros(5))
    np.testing.assert_array_equal(smoother._input.target_position, q0 + 0.5)
    np.testing.assert_array_equal(smoother.reference.q, before)

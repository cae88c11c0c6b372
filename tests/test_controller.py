"""One control cycle under bad input: the controller outputs a safe command, counts it, and recovers."""

from __future__ import annotations

import numpy as np
import pinocchio as pin
import pytest
from oracle_cycle import OracleController
from oracle_ik import AGREEMENT, OracleIK

from robots import a2085
from robots.interfaces import BUTTON_CLUTCH, ArmState, MasterSample
from robots.model import load_robot
from wbc.control.controller import Mode, TeleopController
from wbc.control.settings import ControllerSettings, IKSettings

DT = 1e-3


@pytest.fixture(scope="module")
def robot():
    return load_robot()


def _state(q: np.ndarray) -> ArmState:
    state = ArmState(q=q.copy())
    state.wrench[:] = 0.0
    return state


def _sample(t: float, x: float = 0.0, buttons: int = BUTTON_CLUTCH) -> MasterSample:
    sample = MasterSample(t=t, buttons=buttons)
    sample.position[:] = (x, -0.02, -0.04)
    return sample


def test_start_up_target_is_the_measured_pose_whatever_the_master_says(robot):
    controller = TeleopController(robot, ControllerSettings(ik=IKSettings(self_collision=False)))
    state = _state(a2085.HOME)
    controller.reset(state)
    wild = _sample(0.0, x=0.3, buttons=0)  # far from anything, clutch released
    out = controller.step(wild, state, 0.0)
    data = robot.model.createData()
    pin.framesForwardKinematics(robot.model, data, a2085.HOME)
    tool = data.oMf[robot.frame_id(robot.tool_frame)]
    np.testing.assert_array_equal(out.target_position, tool.translation)
    np.testing.assert_array_equal(out.target_rotation, tool.rotation)
    np.testing.assert_allclose(controller.joint_reference.reference.q, a2085.HOME, atol=1e-12)


def test_nan_state_gives_gravity_hold_is_counted_and_recovers(robot):
    controller = TeleopController(robot, ControllerSettings(ik=IKSettings(self_collision=False)))
    state = _state(a2085.HOME)
    controller.reset(state)
    for k in range(20):
        controller.step(_sample(k * DT), state, k * DT)
    bad = _state(a2085.HOME)
    bad.q[2] = np.nan
    out = controller.step(_sample(20 * DT), bad, 20 * DT)
    data = robot.model.createData()
    gravity = pin.computeGeneralizedGravity(robot.model, data, a2085.HOME)
    np.testing.assert_allclose(out.command.tau, gravity, atol=1e-9)  # hold at the last good q
    assert controller.counters.bad_states == 1
    assert np.all(np.isfinite(out.master_force))
    out = controller.step(_sample(21 * DT), state, 21 * DT)
    assert np.all(np.isfinite(out.command.tau)) and controller.counters.bad_states == 1
    assert out.engaged


def test_implausible_wrist_reading_falls_back_to_the_joint_torque_estimate(robot):
    controller = TeleopController(robot, ControllerSettings(ik=IKSettings(self_collision=False)))
    state = _state(a2085.HOME)
    controller.reset(state)
    state.wrench[:] = np.nan  # what the world reports for a reading beyond physical bounds
    state.tau[:] = pin.computeGeneralizedGravity(robot.model, robot.model.createData(), a2085.HOME)
    out = controller.step(_sample(0.0), state, 0.0)
    assert controller.counters.wrench_estimated == 1
    np.testing.assert_allclose(out.wrench, 0.0, atol=1e-6)  # the arm just holds itself: no contact
    assert np.all(np.isfinite(out.master_force))


def test_bad_master_samples_are_rejected_and_the_target_holds(robot):
    controller = TeleopController(robot, ControllerSettings(ik=IKSettings(self_collision=False)))
    state = _state(a2085.HOME)
    controller.reset(state)
    for k in range(50):
        controller.step(_sample(k * DT, x=1e-4 * k), state, k * DT)
    held = controller.output.target_position.copy()
    nan = _sample(50 * DT, x=np.nan)
    old = _sample(10 * DT, x=0.01)  # older than the last accepted sample
    for sample in (nan, old):
        out = controller.step(sample, state, 50 * DT)
        np.testing.assert_array_equal(out.target_position, held)
    assert controller.retargeter.counters.rejected == 2
    out = controller.step(_sample(51 * DT, x=1e-4 * 51), state, 51 * DT)
    assert np.linalg.norm(out.target_position - held) < 1e-3  # continues smoothly


def test_watchdog_hold_needs_a_fresh_clutch_press(robot):
    controller = TeleopController(robot, ControllerSettings(ik=IKSettings(self_collision=False)))
    state = _state(a2085.HOME)
    controller.reset(state)
    controller.step(_sample(0.0), state, 0.0)
    controller.step(None, state, 0.061)  # silent for more than 50 ms
    assert controller.mode is Mode.HOLD and controller.counters.watchdog_trips == 1
    out = controller.step(_sample(0.062), state, 0.062)  # back, clutch still held
    assert controller.mode is Mode.FOLLOW and not out.engaged
    controller.step(_sample(0.063, buttons=0), state, 0.063)  # released
    out = controller.step(_sample(0.064), state, 0.064)  # pressed again
    assert out.engaged


def test_the_compiled_ik_drives_the_controller_like_the_oracle(robot):
    """The compiled cycle (its compiled IK) and the Python cycle around the IK's numpy oracle
    (tests/oracle_cycle.py with tests/oracle_ik.py), each with self-collision, give the same IK references
    and torques over a second of a moving master."""
    runs = []
    for oracle in (False, True):
        controller = (OracleController if oracle else TeleopController)(robot, ControllerSettings())
        if oracle:
            ik = controller.ik
            controller.ik = OracleIK(controller.ik_configuration, ik.tasks, ik.limits, ik.collision)
        state = _state(a2085.HOME)
        controller.reset(state)
        references, torques = [], []
        for k in range(1000):
            out = controller.step(_sample(k * DT, x=0.02 * np.sin(3 * k * DT)), state, k * DT)
            references.append(controller.ik_configuration.q.copy())
            torques.append(out.command.tau.copy())
        runs.append((np.array(references), np.array(torques)))
    (q_native, tau_native), (q_oracle, tau_oracle) = runs
    assert np.ptp(q_native, axis=0).max() > 0.01  # it moved
    np.testing.assert_allclose(q_native, q_oracle, atol=1e-9)
    # The reference's acceleration is the IK's velocity change over dt, so the two solvers' velocity
    # agreement δ (AGREEMENT) reaches the torque as M δ/dt on each of two steps (M_ii < 1 kg·m² here).
    np.testing.assert_allclose(tau_native, tau_oracle, atol=2 * AGREEMENT / DT)


def test_the_python_ik_backend_is_refused_with_the_reason():
    """ik_backend is no longer a choice: "native" is accepted (old scenarios, flat or nested), "python"
    is refused in one line saying why, anything else names the one value."""
    assert ControllerSettings.from_dict({"ik_backend": "native"}).ik.backend == "native"
    with pytest.raises(ValueError, match="custom tasks now run on the compiled solver") as refused:
        ControllerSettings.from_dict({"ik_backend": "python"})
    assert "\n" not in str(refused.value)
    with pytest.raises(ValueError, match=r"controller\.ik\.backend must be native, got 'fortran'"):
        ControllerSettings.from_dict({"ik": {"backend": "fortran"}})

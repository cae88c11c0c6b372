"""The compiled cycle held to the Python one (tests/oracle_cycle.py), cycle by cycle.

Each run below is a simulated session whose controller is a :class:`Lockstep`: every cycle the compiled
controller (which the session's loop uses: its command drives the arm, its force goes to the master) and the
oracle get the same master sample, arm state and time, and the largest difference of every output is kept.

The master force, the measured tool pose, the targets, the wrench, the press force, the payload estimate,
the touched plane, the flags and the gripper's command agree to 1e-9, and so do the counters at the end.
So does the joint reference's position on the sessions. Its velocity and acceleration, and the torque
through them, agree to the IK's own accuracy, not to 1e-9: the two sides take the same steps with the
same library calls, but a few sums run in another order (numpy's BLAS, with fused multiply-adds, against
Eigen's SSE2 in the 3×3 products of the approach law and the estimator's 6×6 solve: the pose target's
rotation differs by 1e-21 from the first engaged cycle). proxqp solves a QP with rows to eps_abs = 1e-8
(wbc/ik/differential.py), and where such an ulp moves a warm start across an iteration, v moves by up to
that tolerance, and with it the next cycle's torque-feasible acceleration box. q̇_ref = v differs by up
to 1e-7, q̈_ref = Δv/dt by up to 2e-4 and the torque (M q̈_ref, K_D ė) by up to 1e-4 N·m over these runs:
:data:`IK_ACCURACY` bounds them. The position q_ref integrates v: the pose task closes a quarter of its
error every step, but the posture only 1 % (``posture_gain``), so where the pose leaves a direction
nearly free (a wrist near its singularity, a seven-joint arm's null space) and the velocity rides its
acceleration bounds, one side's ulp grows over tens of cycles before the posture pulls it back: under
1e-10 rad on the sessions, up to 4e-9 rad on the noisy synthetic stream below, whose position bound is
therefore :data:`NOISY_POSITION_ACCURACY`.
"""

from __future__ import annotations

import importlib
from dataclasses import fields
from pathlib import Path

import numpy as np
import pytest
from _scenarios import PRESS, without_plots
from oracle_cycle import OracleController

from retarget.haptics import ForceCounters
from robots.interfaces import ArmState, MasterSample
from robots.model import load_a2085
from sim.scenario import Scenario
from wbc.control import _cycle_kernel
from wbc.control.controller import ControllerCounters, Flag, TeleopController
from wbc.control.settings import ControllerSettings
from wbc.runtime import slave_station
from wbc.runtime.session import run_sim

#: How far the compiled cycle may be from the oracle in any output, any cycle.
TOLERANCE = 1e-9
#: The bounds of the outputs that follow the IK's v to its own accuracy (module docstring): rad, rad/s,
#: rad/s², N·m (5e-5 of the smallest peak torque) and rad/s².
IK_ACCURACY = {
    "dq_ref": 1e-6,
    "command_dq": 1e-6,
    "ddq_ref": 1e-3,
    "tau": 1e-3,
    "acceleration_limit": 1e-5,
}
#: The outputs compared every cycle (CycleOutput's fields; the command's apart).
COMPARED = (
    "master_force", "target_position", "target_rotation", "ik_target_position", "press_force",
    "operator_force",
    "master_position", "master_rotation", "tool_position", "tool_rotation", "wrench", "wrench_estimate",
    "payload_estimate", "surface_normal", "surface_offset", "flags", "acceleration_limit", "gripper",
)  # fmt: skip


class _ForceFanOut:
    """``controller.force`` for the two controllers at once (the session's CONTROL packets and start)."""

    def __init__(self, *renderers: object) -> None:
        self._renderers = renderers

    def __getattr__(self, name: str) -> object:
        return getattr(self._renderers[0], name)

    def set_force_scale(self, scale: float) -> None:
        for renderer in self._renderers:
            renderer.set_force_scale(scale)

    def set_force_feedback(self, enabled: bool) -> None:
        for renderer in self._renderers:
            renderer.set_force_feedback(enabled)


class Lockstep:
    """The compiled controller, with the oracle fed the same inputs each cycle (module docstring)."""

    def __init__(self, compiled: TeleopController, oracle: OracleController) -> None:
        self.compiled, self.oracle = compiled, oracle
        #: The largest difference of each output over the cycles so far.
        self.force = _ForceFanOut(compiled.force, oracle.force)
        self.worst: dict[str, float] = {}
        self.cycles = 0
        self.engaged_cycles = self.touching_cycles = self.pressing_cycles = self.braking_cycles = 0
        self.releasing_cycles = 0

    def __getattr__(self, name: str) -> object:
        return getattr(self.compiled, name)

    def reset(self, state: ArmState) -> None:
        self.compiled.reset(state)
        self.oracle.reset(state)

    def step(self, sample: MasterSample | None, state: ArmState, now: float) -> object:
        out = self.compiled.step(sample, state, now)
        expected = self.oracle.step(sample, state, now)
        self._compare(
            "q_ref", self.compiled.joint_reference.reference.q, self.oracle.joint_reference.reference.q
        )
        self._compare(
            "dq_ref", self.compiled.joint_reference.reference.dq, self.oracle.joint_reference.reference.dq
        )
        self._compare(
            "ddq_ref", self.compiled.joint_reference.reference.ddq, self.oracle.joint_reference.reference.ddq
        )
        self._compare("q_ik", self.compiled.ik_configuration.q, self.oracle.ik_configuration.q)
        self._compare("tau", out.command.tau, expected.command.tau)
        self._compare("command_q", out.command.q, expected.command.q)
        self._compare("command_dq", out.command.dq, expected.command.dq)
        for name in COMPARED:
            self._compare(name, getattr(out, name), getattr(expected, name))
        self.cycles += 1
        flags = expected.flags
        self.engaged_cycles += bool(flags[Flag.ENGAGED])
        self.touching_cycles += bool(flags[Flag.TOUCHING])
        self.pressing_cycles += expected.press_force[0] > 0
        self.braking_cycles += not flags[Flag.ENGAGED]
        self.releasing_cycles += self.oracle.gripper is not None and self.oracle.gripper.opening
        return out

    def _compare(self, name: str, got: np.ndarray, expected: np.ndarray) -> None:
        got, expected = np.asarray(got), np.asarray(expected)
        both_nan = np.isnan(got) & np.isnan(expected)
        with np.errstate(invalid="ignore"):
            gap = float(np.max(np.where(both_nan, 0.0, np.abs(got - expected)), initial=0.0))
        worst = self.worst.setdefault(name, 0.0)
        if not gap <= worst:  # NaN counts as the worst
            self.worst[name] = gap


def lockstep_run(patch: pytest.MonkeyPatch, scenario: dict, tmp: Path) -> Lockstep:
    """Run ``scenario`` (--fast) with a :class:`Lockstep` controller; returns it."""
    made: list[Lockstep] = []

    def lockstep_controller(*args: object, **kwargs: object) -> Lockstep:
        made.append(Lockstep(TeleopController(*args, **kwargs), OracleController(*args, **kwargs)))
        return made[-1]

    patch.setattr(slave_station, "TeleopController", lockstep_controller)
    with without_plots():
        run_sim(Scenario.from_dict(scenario), tmp, fast=True)
    return made[0]


#: The joint positions' bound (rad) on the synthetic stream of the position-command test (module docstring).
NOISY_POSITION_ACCURACY = 1e-8
#: The outputs that are joint positions: the reference, the IK's own state and the commanded position.
POSITIONS = ("q_ref", "q_ik", "command_q")


def assert_agrees(run: Lockstep, position_accuracy: float = TOLERANCE) -> None:
    bounds = {**IK_ACCURACY, **dict.fromkeys(POSITIONS, position_accuracy)}
    worst = {name: gap for name, gap in run.worst.items() if not gap <= bounds.get(name, TOLERANCE)}
    assert not worst, f"the compiled cycle left the oracle by {worst} over {run.cycles} cycles"
    assert run.worst["master_force"] <= TOLERANCE
    compiled, oracle = run.compiled, run.oracle
    assert compiled.counters == oracle.counters
    assert compiled.retargeter.counters == oracle.retargeter.counters
    assert compiled.force.counters == oracle.force.counters
    assert compiled.mode is oracle.mode


@pytest.fixture(scope="module")
def press_run(tmp_path_factory: pytest.TempPathFactory) -> Lockstep:
    """The press scenario with an undeclared payload: weighing, approach, impact, press, slide, release."""
    scenario = {**PRESS, "robot": {"payload_kg": 0.3, "payload_known": False}}
    with pytest.MonkeyPatch.context() as patch:
        return lockstep_run(patch, scenario, tmp_path_factory.mktemp("press"))


def test_compiled_cycle_follows_the_oracle_through_a_press(press_run: Lockstep) -> None:
    run = press_run
    # The run went through every stage: engaged, touching and pressing, braking after the release.
    assert run.engaged_cycles > 3000 and run.touching_cycles > 300 and run.pressing_cycles > 300
    assert run.braking_cycles > 300
    assert run.oracle.estimator.payload.mass > 0.2  # the payload was weighed
    assert_agrees(run)


def test_compiled_cycle_follows_the_oracle_over_a_lossy_link_and_a_clamped_workspace(tmp_path: Path) -> None:
    """Late, lost and reordered samples (the conditioner's extrapolation), the workspace box, a watchdog trip
    (the link goes silent for 0.1 s) and the re-engagement latch; the wrist sensor's path."""
    waypoints = [
        {"t": 0.0, "pos_mm": [0, 0, 0], "rpy_deg": [0, 0, 0], "buttons": 1},
        {"t": 1.0, "pos_mm": [40, 30, -60], "rpy_deg": [10, -15, 20], "buttons": 1},
        {"t": 1.6, "pos_mm": [-30, 10, -20], "rpy_deg": [-10, 5, 0], "buttons": 3},
        {"t": 2.2, "pos_mm": [-30, 10, -20], "rpy_deg": [-10, 5, 0], "buttons": 0},
        {"t": 2.6, "pos_mm": [0, 0, 0], "rpy_deg": [0, 0, 0], "buttons": 1},
    ]
    scenario = {
        "duration": 3.2,
        "robot": {"wrist_sensor": True},
        "master": {"waypoints": waypoints},
        "network": {"delay_ms": 3, "jitter_ms": 2, "loss": 0.05},
        "controller": {"retarget": {"workspace_min": [0.2, -0.3, 0.1], "workspace_max": [0.6, 0.3, 0.42]}},
    }
    with pytest.MonkeyPatch.context() as patch:
        run = lockstep_run(patch, scenario, tmp_path)
    assert run.compiled.counters.workspace_clamped > 0
    assert_agrees(run)


def test_compiled_cycle_follows_the_oracle_on_a_seven_joint_arm_letting_go_with_its_gripper(
    tmp_path: Path,
) -> None:
    """The Panda (7 joints, its own torque gains from its data file) with its gripper: the second button
    closes the fingers and opens them again, and while they open the cycle forgets the payload, the
    guard, the detector and the torque layer's integral (the kernel's release); the button is the
    gripper's, so force feedback is never toggled."""
    press = {"pos_mm": [0, -20, -30], "rpy_deg": [0, 0, 0]}
    waypoints = [
        {"t": 0.0, "pos_mm": [0, 0, 0], "rpy_deg": [0, 0, 0], "buttons": 0},
        {"t": 0.2, "pos_mm": [0, 0, 0], "rpy_deg": [0, 0, 0], "buttons": 1},
        {"t": 0.8, **press, "buttons": 1},
        {"t": 0.9, **press, "buttons": 3},
        {"t": 1.0, **press, "buttons": 1},
        {"t": 1.6, "pos_mm": [20, 0, -10], "rpy_deg": [0, 0, 0], "buttons": 1},
        {"t": 1.7, "pos_mm": [20, 0, -10], "rpy_deg": [0, 0, 0], "buttons": 3},
        {"t": 1.8, "pos_mm": [20, 0, -10], "rpy_deg": [0, 0, 0], "buttons": 1},
    ]
    scenario = {"duration": 2.6, "robot": {"model": "panda"}, "master": {"waypoints": waypoints}}
    with pytest.MonkeyPatch.context() as patch:
        run = lockstep_run(patch, scenario, tmp_path)
    compiled = run.compiled
    assert compiled.robot.nq == 7 and compiled.output.command.tau.shape == (7,)
    assert run.releasing_cycles > 10 and run.engaged_cycles > 2000
    assert run.worst["gripper"] == 0.0 and compiled.output.gripper[0] == 0.0  # closed, then open again
    assert compiled.force.counters.toggles == 0 and compiled.force.enabled
    assert_agrees(run)


def test_compiled_cycle_follows_the_oracle_commanding_positions() -> None:
    """The HEBI path (q, q̇ set-points and the feed-forward effort) on a synthetic stream with a silent
    master, a bad sample and a non-finite state, without physics: the arm state is the reference, with
    noise."""
    robot = load_a2085()
    settings = ControllerSettings()
    compiled = TeleopController(robot, settings, position_command=True)
    oracle = OracleController(robot, settings, position_command=True)
    run = Lockstep(compiled, oracle)
    rng = np.random.default_rng(7)
    state = ArmState(q=np.array([0.0, 1.2, 1.8, 2.2, -1.57, 0.0]))
    run.reset(state)
    sample = MasterSample()
    for k in range(1500):
        now = 1e-3 * k
        state.q[:] = compiled.joint_reference.reference.q + 1e-4 * rng.standard_normal(6)
        state.dq[:] = compiled.joint_reference.reference.dq + 1e-3 * rng.standard_normal(6)
        state.tau[:] = compiled.output.command.tau + 0.05 * rng.standard_normal(6)
        if k == 900:
            state.q[2] = np.nan
        silent = 600 <= k < 700
        sample.t = now
        sample.position[:] = 0.03 * np.array([np.sin(2 * now), np.cos(3 * now) - 1, -now / 2])
        sample.buttons = 1 if k >= 50 and not 720 <= k < 760 else 0  # released and pressed after the trip
        if k == 1200:
            sample.position[0] = np.inf
        run.step(None if silent else sample, state, now)
    assert compiled.counters.watchdog_trips == 1 and compiled.counters.bad_states == 1
    assert compiled.retargeter.counters.non_finite == 1
    assert_agrees(run, position_accuracy=NOISY_POSITION_ACCURACY)


def test_the_kernel_is_written_with_the_python_stages_constants() -> None:
    for name, value in _cycle_kernel.CONSTANTS.items():
        module, constant = name.rsplit(".", 1)
        expected = getattr(importlib.import_module(module), constant)
        assert np.array_equal(np.asarray(value, dtype=float), np.asarray(expected, dtype=float)), name


def test_the_counters_views_have_every_field() -> None:
    assert set(_cycle_kernel.COUNTERS) == {f.name for f in fields(ControllerCounters)}
    controller = TeleopController(load_a2085())
    assert isinstance(controller.force.counters, ForceCounters)

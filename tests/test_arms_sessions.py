"""Sessions on the other arms, checked from what they log (the slow set: multi-second runs, unpaced on
simulated time so that a loaded machine does not decide them): the 0.3 m/s circle on the Panda and the
UR5, a press placed relative to the tool on the Panda, and the pick-and-place on the A-2085-06 with its
gripper and on the Panda, with a cube and one three times as heavy. Their numbers, unpaced and paced,
are in docs/arms.md."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest

from robots.model import load_robot
from sim.scenario import Scenario, load_scenario
from wbc.runtime.session import run_sim

SCENARIOS = Path(__file__).resolve().parents[1] / "sim" / "scenarios"
pytestmark = pytest.mark.slow


def circle(robot: str) -> Scenario:
    """fast_circle's 0.3 m/s circle on ``robot`` from its home, without the A-2085-06's obstacles."""
    data = json.loads((SCENARIOS / "fast_circle.json").read_text())
    data["robot"] = {"model": robot}
    data["obstacles"] = []
    return Scenario.from_dict(data)


def pick(robot: str, mass: float) -> Scenario:
    data = json.loads((SCENARIOS / "pick_place.json").read_text())
    data["robot"] = {"model": robot}
    data["objects"][0]["mass_kg"] = mass
    return Scenario.from_dict(data)


@pytest.mark.parametrize("robot", ["panda", "ur5"])
def test_the_circle_is_followed_on_every_arm(robot):
    m = run_sim(circle(robot), fast=True, progress=False).metrics
    assert m["position_rms_mm"] <= 1.5 and m["tracking_delay_ms"] <= 10.0, m
    assert m["joint_limit_violations"] == 0 and m["max_torque_ratio"] <= 1.0, m


def test_a_press_placed_relative_to_the_tool_holds_on_the_panda():
    m = run_sim(load_scenario(SCENARIOS / "press_tool.json", "panda"), fast=True, progress=False).metrics
    assert m["contact_breaks"] == 0 and m["contact_force_cv"] <= 0.05, m


def held_cube(signals: dict[str, np.ndarray]) -> tuple[float, float]:
    """How high the cube was lifted above where it lay (m), and how far it moved against the tool while
    held above its stand (m): the largest change of its position in the tool's frame."""
    cube, tool, rot = signals["objects_pos"], signals["ee_pos"], signals["ee_rot"].reshape(-1, 3, 3)
    lift = float(cube[:, 2].max() - cube[0, 2])
    held = cube[:, 2] > cube[0, 2] + 0.02
    if not held.any():
        return lift, math.inf  # never held up: no slip to speak of
    local = np.einsum("kji,kj->ki", rot[held], cube[held] - tool[held])
    return lift, float(np.linalg.norm(local - local[0], axis=1).max())


@pytest.mark.parametrize("robot", ["a2085_gripper", "panda"])
@pytest.mark.parametrize("mass", [0.1, 0.3])
def test_the_cube_is_picked_carried_and_put_down(robot, mass):
    run = run_sim(pick(robot, mass), fast=True, progress=False)
    s = run.signals
    lift, slip = held_cube(s)
    assert lift >= 0.04 and slip <= 0.005, (lift, slip)
    cube = s["objects_pos"]
    assert np.linalg.norm(cube[-1, :2] - cube[0, :2]) > 0.08, "carried"
    assert abs(cube[-1, 2] - cube[0, 2]) < 0.003, "and put down on the stand"
    opening = load_robot(robot).arm.gripper.open_m
    assert s["gripper_pos"][-1, 0] == pytest.approx(opening, abs=1e-3), "let go of"

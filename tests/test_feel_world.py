"""The feel in the world as it is (issue 18): the twin is the real kit (no wrist sensor, the springs'
effort readings with noise, a 2 ms actuation delay), and the controller is told less than the world
holds — a surface nobody declared, one declared 5 mm off, a tool nobody weighed. Presses are scored
from the measured contact, on surfaces placed, tilted and approached otherwise than the packaged
scenario's."""

from __future__ import annotations

import math

import numpy as np
import pytest

from sim.scenario import Scenario, load_scenario
from wbc.runtime.session import run_sim

SCENARIOS = "sim/scenarios"
#: The tool's start at the kit's home (m, base frame) and the block's footprint under it.
TOOL_START = np.array([0.5027, -0.1085, 0.1288])


def press(
    top: float = 0.035,
    tilt_deg: float = 0.0,
    speed_mm_s: float = 75.0,
    depth_mm: float = 20.0,
    known: bool = False,
    offset_mm: float = 0.0,
    network: dict | None = None,
    hold_s: float = 2.0,
    robot: dict | None = None,
) -> Scenario:
    """The operator comes straight down (Touch −y) onto a block whose top is at ``top`` (m), tilted
    ``tilt_deg`` about x, at ``speed_mm_s`` at the tool, pushes ``depth_mm`` past the surface (at the
    tool), holds ``hold_s`` and lifts off."""
    scale = 2.5
    surface = top + 0.015  # the tool centre's height at the touch
    down_mm = 1e3 * (TOOL_START[2] - surface) + depth_mm  # tool travel
    travel = down_mm / scale  # stylus travel (mm)
    t_touch = 0.5 + down_mm / speed_mm_s
    waypoints = [
        {"t": 0.0, "pos_mm": [0, -20, -40], "rpy_deg": [-30, 0, 0], "buttons": 0},
        {"t": 0.3, "pos_mm": [0, -20, -40], "rpy_deg": [-30, 0, 0], "buttons": 1},
        {"t": 0.5, "pos_mm": [0, -20, -40], "rpy_deg": [-30, 0, 0], "buttons": 1},
        {"t": t_touch, "pos_mm": [0, -20 - travel, -40], "rpy_deg": [-30, 0, 0], "buttons": 1},
        {"t": t_touch + hold_s, "pos_mm": [0, -20 - travel, -40], "rpy_deg": [-30, 0, 0], "buttons": 1},
        {"t": t_touch + hold_s + 0.8, "pos_mm": [0, -20, -40], "rpy_deg": [-30, 0, 0], "buttons": 1},
    ]
    c, s = math.cos(math.radians(tilt_deg)), math.sin(math.radians(tilt_deg))
    rotation = [[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]]
    centre = [TOOL_START[0], TOOL_START[1], top - 0.05 / c]  # a 0.1 m block whose top passes under the tool
    block = {"name": "block", "type": "box", "pos": centre, "size": [0.12, 0.12, 0.1], "rotation": rotation,
             "contact": True, "known": known, "model_offset": [0.0, 0.0, 1e-3 * offset_mm]}  # fmt: skip
    data = {
        "duration": t_touch + hold_s + 1.2,
        "master": {"waypoints": waypoints},
        "obstacles": [block],
        "network": network or {},
        "robot": robot or {},
    }
    return Scenario.from_dict(data)


def _scored(scenario: Scenario) -> dict:
    return run_sim(scenario, None, fast=True, progress=False).metrics


def test_an_undeclared_press_holds_steady_and_feels_rigid():
    """The block is in the world only: the arm finds it by touching it, presses with the operator's
    force and holds — no make or break, a steady force on the arm and on the Touch, and the Touch's
    surface as stiff as the device renders stably."""
    m = _scored(press())
    assert m["contact_breaks"] == 0
    assert m["contact_force_cv"] <= 0.05
    assert m["master_force_cv"] <= 0.10
    assert m["felt_stiffness_n_per_mm"] >= 0.35
    assert m["max_contact_force_n"] > 5.0
    assert m["min_passivity_energy_j"] >= -1e-9


@pytest.mark.parametrize(
    ("top", "tilt_deg", "speed_mm_s", "depth_mm"),
    [
        pytest.param(0.015, 0.0, 50.0, 15.0, id="low-slow", marks=pytest.mark.slow),
        pytest.param(0.06, 12.0, 75.0, 25.0, id="high-tilted", marks=pytest.mark.slow),
        pytest.param(0.02, -8.0, 100.0, 20.0, id="tilted-fast"),
    ],
)
def test_undeclared_presses_elsewhere_hold_too(top, tilt_deg, speed_mm_s, depth_mm):
    m = _scored(press(top=top, tilt_deg=tilt_deg, speed_mm_s=speed_mm_s, depth_mm=depth_mm))
    assert m["contact_breaks"] == 0
    assert m["contact_force_cv"] <= 0.05
    assert m["master_force_cv"] <= 0.10


def test_a_slow_approach_to_an_undeclared_surface_lands_without_an_impact():
    """What the arm's momentum gives at the touch is physics: at 20 mm/s it is under twice the held force
    (at 75 mm/s it is not, docs/feel.md); the controller adds nothing to it."""
    m = _scored(press(speed_mm_s=20.0))
    assert m["impact_ratio"] <= 2.0 and m["contact_breaks"] == 0


@pytest.mark.parametrize(
    "offset_mm",
    [pytest.param(-5.0, id="surface-early"), pytest.param(5.0, id="surface-late", marks=pytest.mark.slow)],
)
def test_a_surface_declared_5_mm_off_is_met_softly_and_pressed_steadily(offset_mm):
    """Declared 5 mm too low (the real surface comes early) or too high (it comes late): the declared
    surface slows the approach within its tolerance either side, the touch is measured where it is."""
    m = _scored(press(known=True, offset_mm=offset_mm))
    assert m["contact_breaks"] == 0
    assert m["contact_force_cv"] <= 0.05
    assert m["impact_ratio"] <= 2.0
    assert m["master_force_cv"] <= 0.10


def test_an_undeclared_press_over_a_slow_lossy_link_stays_stable_and_passive():
    """100 ms each way, 10 ms jitter, 1 % loss: after the round trip the press holds, the master's port
    never gives the operator energy it did not take, and the tool stuck by friction does not chatter
    sideways through the loop the reflected friction closes over the link (retarget/haptics.py)."""
    m = _scored(press(network={"delay_ms": 100.0, "jitter_ms": 10.0, "loss": 0.01}))
    assert m["contact_breaks"] == 0
    assert m["contact_force_cv"] <= 0.05
    assert m["master_force_cv"] <= 0.15
    assert m["min_passivity_energy_j"] >= 0.0
    assert m["max_contact_force_n"] > 2.0


@pytest.mark.parametrize(
    ("robot", "rms", "peak"),
    [
        pytest.param({"payload_kg": 0.3, "payload_known": False}, 3.0, 8.0, id="undeclared-0.3kg"),
        pytest.param({"payload_kg": 0.6}, 3.0, 8.0, id="declared-0.6kg", marks=pytest.mark.slow),
    ],
)
def test_the_fast_circle_with_a_tool_in_hand(robot, rms, peak):
    data = load_scenario(f"{SCENARIOS}/fast_circle.json").to_dict()
    data["robot"].update(robot)
    data["robot"]["payload_com_m"] = [0.0, 0.01, 0.03]
    m = _scored(Scenario.from_dict(data))
    assert m["position_rms_mm"] <= rms and m["position_max_mm"] <= peak
    assert m["tracking_delay_ms"] <= 10.0
    if not robot.get("payload_known", True):
        assert m["payload_estimate_kg"] == pytest.approx(robot["payload_kg"], rel=0.15)
        assert m["payload_settle_s"] <= 2.0

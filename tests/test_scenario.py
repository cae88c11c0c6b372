"""Scenario files: the packaged default (and its geometry), defaults, field-named errors, round trip."""

from __future__ import annotations

import copy
import json

import numpy as np
import pinocchio as pin
import pytest

from retarget import OPERATOR_BEHIND_ROBOT
from robots import a2085
from robots.model import load_a2085
from robots.obstacles import Obstacle
from sim.scenario import Scenario, ScenarioError, load_scenario
from sim.touch_sim import OperatorScript, Waypoint
from wbc.runtime.slave_station import controller_settings

CLUTCH = 1


def _tool_tip(q: np.ndarray) -> np.ndarray:
    robot = load_a2085()
    data = robot.model.createData()
    pin.framesForwardKinematics(robot.model, data, q)
    return data.oMf[robot.frame_id(robot.tool_frame)].translation.copy()


def _slave_path(scenario: Scenario, dt: float = 0.005) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(t, stylus tip (m), ideal slave tool-tip target (m)) for the script, by the clutch contract
    p_t = p_s0 + s·R·(p_m − p_m0) re-anchored at each engagement on a slave that tracked its target."""
    script = OperatorScript(scenario.master.waypoints)
    settings = controller_settings(scenario).retarget
    scale, rotation = settings.position_scale, settings.rotation_matrix
    target = _tool_tip(np.array(scenario.robot.q0))
    hand, velocity, r = np.zeros(3), np.zeros(3), np.eye(3)
    anchor_master, anchor_slave, engaged = None, target.copy(), False
    times, stylus, slave = [], [], []
    for t in np.arange(0.0, scenario.duration + dt / 2, dt):
        clutch = bool(script.sample(t, hand, velocity, r) & CLUTCH)
        if clutch and not engaged:
            anchor_master, anchor_slave = hand.copy(), target.copy()
        engaged = clutch
        if engaged:
            target = anchor_slave + scale * rotation @ (hand - anchor_master)
        times.append(t)
        stylus.append(hand.copy())
        slave.append(target.copy())
    return np.array(times), np.array(stylus), np.array(slave)


def test_default_scenario_loads():
    scenario = load_scenario()
    assert 10.0 <= scenario.duration <= 20.0
    np.testing.assert_allclose(scenario.robot.q0, a2085.HOME)
    assert scenario.retarget.position_scale == 2.5 and scenario.retarget.force_scale == 0.1
    np.testing.assert_array_equal(scenario.retarget.rotation, OPERATOR_BEHIND_ROBOT)
    assert all(isinstance(o, Obstacle) for o in scenario.obstacles)
    assert [o.contact for o in scenario.obstacles].count(True) == 1
    clutch = [w.buttons & CLUTCH for w in scenario.master.waypoints]
    edges = [b - a for a, b in zip(clutch, clutch[1:], strict=False) if b != a]
    assert clutch[0] == 0 and edges == [1, -1, 1], "start released, engage, release, re-engage"


def test_default_scenario_geometry_press_return_and_clearance():
    scenario = load_scenario()
    start = _tool_tip(np.array(scenario.robot.q0))
    np.testing.assert_allclose(start, [0.50, -0.11, 0.13], atol=0.01)  # flange (0.50, −0.11, 0.15) + 20 mm
    t, stylus, slave = _slave_path(scenario)
    block = next(o for o in scenario.obstacles if o.contact)
    top = block.pos[2] + block.size[2] / 2
    lowest = slave[:, 2] - a2085.TOOL_TIP_RADIUS
    over = np.all(np.abs(slave[:, :2] - block.pos[:2]) < block.size[:2] / 2 - a2085.TOOL_TIP_RADIUS, axis=1)
    touching = over & (lowest <= top)
    first = int(np.argmax(touching))
    assert touching.any()
    press_from = [w for w in scenario.master.waypoints if w.t <= t[first]][-1]  # where the descent began
    drop_mm = press_from.pos_mm[1] - 1e3 * stylus[first, 1]
    assert 30.0 <= drop_mm <= 40.0, f"contact after a {drop_mm:.1f} mm downward stylus motion"
    assert top - lowest.min() > 0.010, "the tool is commanded into the block: the operator feels it"
    assert not touching[t < 9.0].any(), "reach and trace stay clear of the block"
    np.testing.assert_allclose(slave[-1], start, atol=1e-6)  # returned after the clutch re-engagement
    for obstacle in scenario.obstacles:
        if not obstacle.contact:
            clearance = np.linalg.norm(slave[:, :2] - obstacle.pos[:2], axis=1) - obstacle.size[0]
            assert clearance.min() > 0.2


def test_missing_blocks_take_the_documented_defaults():
    scenario = Scenario.from_dict({})
    assert scenario.duration == 8.0
    np.testing.assert_allclose(scenario.robot.q0, a2085.HOME)
    assert scenario.master.waypoints == (Waypoint(t=0.0, pos_mm=(0, 0, 0), rpy_deg=(0, 0, 0), buttons=1),)
    assert scenario.retarget.given() == {}  # left to the controller's defaults:
    settings = controller_settings(scenario)
    assert (settings.retarget.position_scale, settings.force.scale) == (2.5, 0.1)
    np.testing.assert_array_equal(settings.retarget.rotation_matrix, [[0, 0, -1], [-1, 0, 0], [0, 1, 0]])
    assert scenario.obstacles == ()
    assert (scenario.network.delay_ms, scenario.network.jitter_ms, scenario.network.loss) == (0.0, 0.0, 0.0)
    assert scenario.controller == {}


def test_missing_keys_inside_a_block_take_defaults():
    scenario = Scenario.from_dict(
        {
            "retarget": {"force_scale": 0.2},
            "master": {"waypoints": [{"t": 0.5}]},
            "obstacles": [{"name": "ball", "type": "sphere", "pos": [0.4, 0.0, 0.2], "size": [0.05]}],
            "network": {"delay_ms": 20},
        }
    )
    assert scenario.retarget.given() == {"force_scale": 0.2}
    settings = controller_settings(scenario)
    assert settings.retarget.position_scale == 2.5 and settings.force.scale == 0.2
    assert scenario.master.waypoints[0] == Waypoint(t=0.5, pos_mm=(0, 0, 0), rpy_deg=(0, 0, 0), buttons=0)
    ball = scenario.obstacles[0]
    assert ball.shape == "sphere" and ball.contact is False
    np.testing.assert_array_equal(ball.rotation, np.eye(3))
    assert scenario.network.delay_ms == 20.0 and scenario.network.loss == 0.0


def _waypoints(*items):
    return {"master": {"waypoints": list(items)}}


BOX = {"name": "b", "type": "box", "pos": [0.5, 0, 0.1], "size": [0.1, 0.1, 0.1]}


@pytest.mark.parametrize(
    ("data", "match"),
    [
        ([1, 2], r"scenario must be an object"),
        ({"durration": 3.0}, r"unknown key durration"),
        ({"duration": 0.0}, r"duration must be > 0"),
        ({"duration": "8"}, r"duration must be a finite number"),
        ({"robot": {"q0": [0.0] * 5}}, r"robot\.q0 must be a list of 6 numbers"),
        ({"robot": {"q0": [0, 0, 0, 0, 0, 4.0]}}, r"robot\.q0\[5\] = 4\.0 rad is outside the joint range"),
        ({"robot": {"q0": [0, 0, True, 0, 0, 0]}}, r"robot\.q0\[2\] must be a finite number"),
        ({"master": {"waypoints": []}}, r"master\.waypoints must be a non-empty list"),
        (
            _waypoints({"t": 0.0}, {"t": 1.0}, {"t": 0.5}),
            r"master\.waypoints\[2\]\.t must be ≥ the previous waypoint's t",
        ),
        (_waypoints({"pos_mm": [0, 0, 0]}), r"master\.waypoints\[0\]\.t is required"),
        (_waypoints({"t": -1.0}), r"master\.waypoints\[0\]\.t must be ≥ 0"),
        (_waypoints({"t": 0, "pos_mm": [0, 0]}), r"master\.waypoints\[0\]\.pos_mm must be a list of 3"),
        (
            _waypoints({"t": 0, "rpy_deg": [0, "x", 0]}),
            r"master\.waypoints\[0\]\.rpy_deg\[1\] must be a finite",
        ),
        (_waypoints({"t": 0, "buttons": -1}), r"master\.waypoints\[0\]\.buttons must be an integer bit mask"),
        (
            _waypoints({"t": 0, "buttons": 1.0}),
            r"master\.waypoints\[0\]\.buttons must be an integer bit mask",
        ),
        (_waypoints({"t": 0, "button": 1}), r"unknown key master\.waypoints\[0\]\.button"),
        ({"retarget": {"postion_scale": 2.0}}, r"unknown key retarget\.postion_scale"),
        ({"retarget": {"position_scale": 0.0}}, r"retarget\.position_scale must be > 0"),
        ({"retarget": {"force_scale": -0.1}}, r"retarget\.force_scale must be > 0"),
        ({"retarget": {"rotation": [[1, 0, 0], [0, 1, 0]]}}, r"retarget\.rotation must be a 3×3"),
        (
            {"retarget": {"rotation": [[1, 0, 0], [0, 1, 0], [0, 0, -1]]}},
            r"retarget\.rotation must be a proper",
        ),
        (
            {"retarget": {"rotation": [[2, 0, 0], [0, 1, 0], [0, 0, 1]]}},
            r"retarget\.rotation must be a proper",
        ),
        ({"obstacles": {"a": 1}}, r"obstacles must be a list"),
        ({"obstacles": [{**BOX, "type": "cone"}]}, r"obstacles\[0\]\.type must be one of"),
        ({"obstacles": [{**BOX, "type": "sphere"}]}, r"obstacles\[0\]\.size must be a list of 1"),
        ({"obstacles": [{**BOX, "size": [0.1, -0.1, 0.1]}]}, r"obstacles\[0\]\.size must be positive"),
        ({"obstacles": [{**BOX, "contact": "yes"}]}, r"obstacles\[0\]\.contact must be true or false"),
        ({"obstacles": [{k: v for k, v in BOX.items() if k != "pos"}]}, r"obstacles\[0\]\.pos is required"),
        ({"obstacles": [BOX, BOX]}, r"obstacles\[1\]\.name 'b' is used by an earlier obstacle"),
        (
            {"obstacles": [{**BOX, "rotation": [[0, 1, 0], [1, 0, 0], [0, 0, 1]]}]},
            r"obstacles\[0\]\.rotation",
        ),
        ({"obstacles": [{**BOX, "known": 1}]}, r"obstacles\[0\]\.known must be true or false"),
        (
            {"obstacles": [{**BOX, "model_offset": [0, 0]}]},
            r"obstacles\[0\]\.model_offset must be a list of 3",
        ),
        ({"robot": {"wrist_sensor": "no"}}, r"robot\.wrist_sensor must be true or false"),
        ({"robot": {"effort_noise_nm": -0.1}}, r"robot\.effort_noise_nm must be ≥ 0"),
        ({"robot": {"effort_noise_nm": [0.1, 0.1]}}, r"robot\.effort_noise_nm must be a list of 6 numbers"),
        ({"robot": {"effort_noise_nm": 9.0}}, r"robot\.effort_noise_nm must be within \[0, 5\.0\] N·m"),
        ({"robot": {"actuation_delay_ms": 200}}, r"robot\.actuation_delay_ms must be ≤ 100 ms"),
        ({"robot": {"payload_kg": 7}}, r"robot\.payload_kg must be ≤ 5 kg"),
        ({"robot": {"payload_com_m": [0, 0, 0.6]}}, r"robot\.payload_com_m must lie within 0\.5 m"),
        ({"robot": {"payload_known": None}}, r"robot\.payload_known must be true or false"),
        ({"robot": {"payload": 0.3}}, r"unknown key robot\.payload "),
        ({"network": {"loss": 1.0}}, r"network\.loss must be a probability in \[0, 1\)"),
        ({"network": {"delay_ms": -5}}, r"network\.delay_ms must be ≥ 0"),
        ({"controller": [1]}, r"controller must be an object"),
    ],
)
def test_invalid_fields_are_named(data, match):
    with pytest.raises(ScenarioError, match=match):
        Scenario.from_dict(data)


def test_round_trip():
    scenario = load_scenario()
    data = scenario.to_dict()
    assert json.loads(json.dumps(data)) == data  # JSON-ready
    again = Scenario.from_dict(data)
    assert again == scenario and again.to_dict() == data
    assert Scenario.from_dict(Scenario.from_dict({}).to_dict()) == Scenario.from_dict({})
    assert Scenario.from_dict({"duration": 5.0}) != Scenario.from_dict({})


def test_the_robot_block_says_what_the_twin_is_and_what_the_controller_is_told():
    """Left out, the twin is the real kit: no wrist sensor, the modules' own noise, 2 ms of actuation
    delay, no payload. Set, the keys reach the kit; a payload the controller is not told of is the twin's
    alone; an obstacle it is not told of is the world's alone, and one told with an offset is moved for
    the controller only. Everything round-trips."""
    from robots.obstacles import as_modelled
    from sim.kit import KitSpec

    bare = Scenario.from_dict({})
    assert bare.robot.kit() == KitSpec() and bare.robot.payload is None
    data = {
        "robot": {"wrist_sensor": True, "effort_noise_nm": [0.1, 0.1, 0.1, 0.02, 0.02, 0.02],
                  "actuation_delay_ms": 4.0, "payload_kg": 0.3, "payload_com_m": [0, 0.01, 0.05],
                  "payload_known": False},
        "obstacles": [{**BOX, "name": "hidden", "known": False},
                      {**BOX, "name": "off", "pos": [0.2, 0.0, 0.1], "model_offset": [0, 0, -0.005]}],
    }  # fmt: skip
    scenario = Scenario.from_dict(data)
    kit = scenario.robot.kit()
    assert kit.wrist_sensor and kit.effort_noise == (0.1, 0.1, 0.1, 0.02, 0.02, 0.02)
    assert kit.actuation_delay_s == pytest.approx(0.004) and kit.payload.mass == 0.3
    assert scenario.robot.declared_payload is None
    modelled = as_modelled(scenario.obstacles)
    assert [o.name for o in modelled] == ["off"]
    np.testing.assert_allclose(modelled[0].pos, [0.2, 0.0, 0.095])
    np.testing.assert_allclose(scenario.obstacles[1].pos, [0.2, 0.0, 0.1])  # the world keeps it where it is
    again = Scenario.from_dict(scenario.to_dict())
    assert again == scenario and again.robot == scenario.robot


def test_controller_overrides_stay_a_private_dict():
    raw = {"controller": {"ik": {"damping": 1e-6}, "torque_kp": [1, 2]}}
    scenario = Scenario.from_dict(copy.deepcopy(raw))
    assert scenario.controller == raw["controller"]
    source = copy.deepcopy(raw)
    parsed = Scenario.from_dict(source)
    source["controller"]["ik"]["damping"] = 5.0
    assert parsed.controller["ik"]["damping"] == 1e-6


def test_load_scenario_file_errors_name_the_file(tmp_path):
    with pytest.raises(FileNotFoundError, match="missing.json does not exist"):
        load_scenario(tmp_path / "missing.json")
    broken = tmp_path / "broken.json"
    broken.write_text('{"duration": 3.0,,}')
    with pytest.raises(ScenarioError, match=r"broken\.json: not valid JSON: .*line 1"):
        load_scenario(broken)
    bad = tmp_path / "bad.json"
    bad.write_text(json.dumps({"network": {"loss": 2}}))
    with pytest.raises(ScenarioError, match=r"bad\.json: network\.loss"):
        load_scenario(bad)
    good = tmp_path / "good.json"
    good.write_text(json.dumps({"duration": 3.0}))
    assert load_scenario(good).duration == 3.0

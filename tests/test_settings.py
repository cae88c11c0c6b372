"""The controller's settings tree: one default per quantity, every field reachable from data (nested or
by the flat keys of older scenarios), bounds and typos refused in one line naming the field."""

from __future__ import annotations

import dataclasses
import inspect
import json

import numpy as np
import pytest

from robots.errors import ConfigurationError
from robots.model import load_robot
from sim.scenario import Scenario, load_scenario
from wbc.control.controller import TeleopController
from wbc.control.settings import FLAT_KEYS, GONE, MAX_WATCHDOG_S, ControllerSettings
from wbc.runtime.master_station import MasterStation
from wbc.runtime.slave_station import controller_settings


def _changed(value):
    """A valid value of the same kind that differs from ``value``."""
    if isinstance(value, bool):
        return not value
    if isinstance(value, float):
        return value / 2
    if isinstance(value, str):
        return {"full": "position", "toggle": "hold"}.get(value, value)
    if isinstance(value, tuple):  # the rotation: a quarter turn about z
        return [[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]]
    raise AssertionError(f"no changed value for {value!r}")


LIVE_FLAT_KEYS = sorted(k for k, parts in FLAT_KEYS.items() if "controller." + ".".join(parts) not in GONE)


@pytest.mark.parametrize("flat", LIVE_FLAT_KEYS)
def test_every_flat_key_of_old_scenarios_sets_its_field_in_the_tree(flat):
    block, name = FLAT_KEYS[flat]
    default = getattr(getattr(ControllerSettings(), block), name)
    value = _changed(default)
    via_flat = ControllerSettings.from_dict({flat: value})
    via_tree = ControllerSettings.from_dict({block: {name: value}})
    assert via_flat == via_tree
    if flat != "ik_backend":  # "native" is the one value
        assert via_flat != ControllerSettings()


@pytest.mark.parametrize("path", sorted(GONE))
def test_a_setting_that_is_gone_is_refused_naming_what_replaced_it(path):
    """The press's stiffness and depth are gone with the press that followed the target's depth; a
    scenario still setting them is told, in one line, what took their place (nested or flat key)."""
    block, name = path.split(".")[1:]
    flat = next(k for k, parts in FLAT_KEYS.items() if parts == (block, name))
    for data in ({block: {name: 1.0}}, {flat: 1.0}):
        with pytest.raises(ConfigurationError, match=rf"^{path.replace('.', '[.]')} is gone: ") as refused:
            ControllerSettings.from_dict(data)
        assert "controller." in str(refused.value).split("gone:")[1] and "\n" not in str(refused.value)


def test_the_tree_round_trips_through_json_and_reaches_every_field():
    settings = ControllerSettings()
    data = json.loads(json.dumps(settings.to_dict()))
    assert ControllerSettings.from_dict(data) == settings
    # Every leaf is settable from data: change each one alone and see it land.
    for block, fields in data.items():
        if not isinstance(fields, dict):
            continue  # dt
        for name, value in fields.items():
            if value is None or (block, name) == ("ik", "backend"):
                continue  # the optional workspace box (below) and the one-valued backend
            if isinstance(value, list):
                changed = _changed(()) if isinstance(value[0], list) else [v / 2 + 0.1 for v in value]
            else:
                changed = _changed(value)
            assert ControllerSettings.from_dict({block: {name: changed}}) != settings, f"{block}.{name}"
    box = ControllerSettings.from_dict(
        {"retarget": {"workspace_min": [0, -1, 0], "workspace_max": [1, 1, 1]}}
    )
    assert box.retarget.workspace_max == (1.0, 1.0, 1.0)
    gains = ControllerSettings.from_dict({"torque": {"kp": [1, 2, 3, 4, 5, 6], "integral_limit": [1.0] * 6}})
    assert gains.torque.kp == (1.0, 2.0, 3.0, 4.0, 5.0, 6.0) and gains.torque.integral_limit == (1.0,) * 6


def test_the_controller_hands_each_stage_the_trees_values():
    """One default per quantity: the stages take their numbers from the tree, never their own. Built
    from a tree whose contact, force and watchdog values all differ from the defaults (and from each
    other), the compiled cycle's contact guard, detector, estimator, force renderer and watchdog hold
    exactly those values, each in its own place (an argument passed to the wrong parameter would
    show)."""
    tree = ControllerSettings.from_dict(
        {
            "contact": {
                "touch_speed": 0.02,
                "approach_rate": 7.0,
                "model_tolerance_m": 0.004,
                "max_force_n": 15.0,
                "preload_n": 1.25,
                "force_rate": 40.0,
                "touch_on_n": 3.0,
                "touch_off_n": 0.75,
                "observer_gain": 80.0,
                "max_payload_kg": 0.5,
            },
            "force": {"scale": 0.2, "rate_limit": 30.0, "bandwidth_hz": 10.0, "tangential_scale": 0.25},
            "watchdog": {"timeout_s": 0.02},
        }
    )
    defaults = ControllerSettings()
    assert (tree.contact, tree.force, tree.watchdog) != (defaults.contact, defaults.force, defaults.watchdog)
    controller = TeleopController(load_robot(), tree)
    held = controller.kernel.settings()  # read back from where each stage keeps it
    contact = ("touch_speed", "approach_rate", "model_tolerance_m", "max_force_n", "preload_n")
    assert tuple(held[name] for name in contact) == (0.02, 7.0, 0.004, 15.0, 1.25)
    assert held["force_rate"] == pytest.approx(40.0)
    assert (held["touch_on_n"], held["touch_off_n"]) == (3.0, 0.75)
    assert held["observer_gain"] == [80.0] * 6 and held["max_payload_kg"] == 0.5
    force = ("scale", "rate_limit", "bandwidth_hz", "tangential_scale")
    assert tuple(held[name] for name in force) == (0.2, 30.0, 10.0, 0.25)
    assert held["timeout_s"] == 0.02


def test_the_master_stations_defaults_are_the_trees():
    """The master's rendering (damping, the local surface) defaults to the tree's own values."""
    station = inspect.signature(MasterStation).parameters
    master = ControllerSettings().master
    assert (
        station["damping"].default,
        station["surface_stiffness"].default,
        station["surface_damping"].default,
    ) == (master.damping, master.surface_stiffness, master.surface_damping)


def test_the_packaged_scenario_states_the_trees_defaults():
    """The packaged scenario's explicit retarget block (position and force scale, rotation) says what
    the tree's defaults say, and the force scale is the documented 0.1 (README, retarget/haptics.py)."""
    settings = ControllerSettings()
    explicit = controller_settings(load_scenario())
    bare = controller_settings(Scenario.from_dict({}))
    assert (
        (explicit.retarget, explicit.force)
        == (bare.retarget, bare.force)
        == (settings.retarget, settings.force)
    )
    assert settings.force.scale == 0.1


@pytest.mark.parametrize(
    ("data", "match"),
    [
        ({"watchdog_s": 0.051}, r"^controller\.watchdog\.timeout_s must be ≤ 0\.05 s \(50 ms\), got 0\.051$"),
        ({"watchdog": {"timeout_s": 0.0}}, r"^controller\.watchdog\.timeout_s must be > 0"),
        ({"watchdog_s": "1"}, r"^controller\.watchdog\.timeout_s must be a finite number, got '1'$"),
        ({"dt": 1e-9}, r"^controller\.dt must be within \[0\.0001, 0\.05\] s"),
        ({"force": {"scal": 0.2}}, r"^controller\.force\.scal is not a setting; known: bandwidth_hz, "),
        ({"forse": {"scale": 0.2}}, r"^controller\.forse is not a setting"),
        ({"force": 0.2}, r"^controller\.force must be an object"),
        ({"force_scale": 0.2, "force": {"scale": 0.3}}, r"given twice, as controller\.force_scale and as "),
        ({"force": {"scale": -0.1}}, r"^controller\.force\.scale must be > 0"),
        ({"ik": {"pose_gain": 1.5}}, r"^controller\.ik\.pose_gain must be in \(0, 1\]"),
        ({"ik": {"self_collision": 1}}, r"^controller\.ik\.self_collision must be true or false"),
        ({"torque": {"kd": [-1] * 6}}, r"^controller\.torque\.kd must be finite and ≥ 0"),
        (
            {"retarget": {"rotation": [[2, 0, 0], [0, 1, 0], [0, 0, 1]]}},
            r"rotation must be a proper rotation",
        ),
        ({"retarget": {"workspace_min": [0, 0, 0]}}, r"give both workspace_min and workspace_max"),
        (
            {"retarget": {"workspace_min": [0, 0, 0], "workspace_max": [1, -1, 1]}},
            r"workspace_min must be below workspace_max on every axis",
        ),
        ([1], r"^controller must be an object of settings"),
    ],
)
def test_bad_settings_are_one_line_naming_the_field(data, match):
    with pytest.raises(ConfigurationError, match=match) as refused:
        ControllerSettings.from_dict(data)
    assert "\n" not in str(refused.value)


def test_the_bounds_themselves_are_accepted():
    settings = ControllerSettings.from_dict({"watchdog_s": MAX_WATCHDOG_S, "dt": 0.05})
    assert settings.watchdog.timeout_s == MAX_WATCHDOG_S and settings.dt == 0.05
    assert ControllerSettings.from_dict({"dt": 1e-4}).dt == 1e-4


def test_a_quantity_in_the_retarget_block_and_the_tree_is_refused():
    scenario = Scenario.from_dict({"retarget": {"force_scale": 0.1}, "controller": {"force": {"scale": 0.2}}})
    with pytest.raises(ConfigurationError, match=r"given twice, as retarget\.force_scale and as controller"):
        controller_settings(scenario)


def test_settings_are_frozen_values():
    settings = ControllerSettings()
    with pytest.raises(dataclasses.FrozenInstanceError):
        settings.force.scale = 1.0  # type: ignore[misc]
    assert np.array_equal(settings.retarget.rotation_matrix, np.array(settings.retarget.rotation))


def test_the_command_line_names_the_file_and_the_setting_in_one_line(teleop, tmp_path):
    """A scenario whose controller block is wrong stops before anything runs: one line naming the file
    and the field, exit 2."""
    path = tmp_path / "typo.json"
    path.write_text(json.dumps({"duration": 0.1, "controller": {"watchdog": {"timeout": 0.01}}}))
    done = teleop("sim", "--scenario", path, "--fast", "--out", tmp_path)
    assert done.returncode == 2
    lines = done.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith(
        f"teleop: error: {path}: controller.watchdog.timeout is not"
    )
    assert not (tmp_path / "metrics.json").exists()

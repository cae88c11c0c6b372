"""Whole-arm teleoperation of the HEBI A-2085-06 from a Geomagic Touch: the public API.

``import wbc`` gives what a script needs — the controller and its settings, the IK and its tasks,
scenarios and the simulated session, the backends and devices — loaded when first used (so that
``teleop --help`` does not import MuJoCo)::

    import wbc
    run = wbc.run_sim(wbc.load_scenario("sim/scenarios/press_hold.json"), fast=True)
    print(run.metrics["contact_force_cv"])

The package, one room per concern (each room's docstring says what it owns and may import):

- ``wbc.ik``: the differential-IK QP, its compiled kernel, the hook for tasks written in Python.
- ``wbc.control``: the one-cycle controller, its settings, the approach law and contact guard, the
  joint reference, the torque layer, contact estimation, the watchdog.
- ``wbc.link``: the master ↔ slave packets, their codec kernel, sessions, the UDP and Zenoh transports.
- ``wbc.record``: recording a run, its MCAP log, metrics, clearances, plots, datasets, the live view.
- ``wbc.runtime``: the stations and the one assembly of the slave, the master process, the simulated
  session, the remote halves, replay, parking a real arm.
- ``wbc.timing``: the one loop driver, pacing, stopping on a signal.
- ``wbc.bench``: benchmarks, machine floors, the model report; nothing imports it.

``wbc.cli`` is the ``teleop`` command. Below ``wbc`` lie ``tasks``, ``retarget`` and ``sim``, and below
them ``robots``; nothing imports upward.
"""

from __future__ import annotations

from importlib import import_module
from typing import Any

#: Each public name and the module that defines it.
_EXPORTS = {
    # the controller
    "TeleopController": "wbc.control.controller",
    "Flag": "wbc.control.controller",
    "ControllerSettings": "wbc.control.settings",
    "RetargetSettings": "wbc.control.settings",
    "IKSettings": "wbc.control.settings",
    "SmoothingSettings": "wbc.control.settings",
    "ContactSettings": "wbc.control.settings",
    "ForceSettings": "wbc.control.settings",
    "MasterSettings": "wbc.control.settings",
    "WatchdogSettings": "wbc.control.settings",
    "TorqueSettings": "wbc.control.torque",
    "TorqueController": "wbc.control.torque",
    "ReferenceSmoother": "wbc.control.smoothing",
    # the IK and its tasks and limits
    "NativeIK": "wbc.ik.native",
    "IKStatus": "wbc.ik.differential",
    "Task": "tasks",
    "FrameTask": "tasks",
    "PositionTask": "tasks",
    "OrientationTask": "tasks",
    "PostureTask": "tasks",
    "DampingTask": "tasks",
    "VelocityLimit": "tasks",
    "ConfigurationLimit": "tasks",
    "AccelerationLimit": "tasks",
    "CollisionAvoidance": "tasks",
    # the robot
    "load_robot": "robots.model",
    "Configuration": "robots.configuration",
    "JointLimits": "robots.limits",
    "Obstacle": "robots.obstacles",
    "HOME": "robots.a2085",
    "joint_limits": "robots.a2085",
    "PlanarArm": "robots.planar",
    "study_arm": "robots.planar",
    # scenarios and sessions
    "Scenario": "sim.scenario",
    "load_scenario": "sim.scenario",
    "run_sim": "wbc.runtime.session",
    "SlaveStation": "wbc.runtime.slave_station",
    "SlaveLoop": "wbc.runtime.slave_station",
    "build_slave": "wbc.runtime.slave_station",
    "controller_settings": "wbc.runtime.slave_station",
    "table_obstacle": "wbc.runtime.slave_station",
    "MasterStation": "wbc.runtime.master_station",
    "run_master": "wbc.runtime.remote",
    "run_slave": "wbc.runtime.remote",
    "ArmConfig": "wbc.runtime.arm_config",
    "load_arm_config": "wbc.runtime.arm_config",
    "park": "wbc.runtime.park",
    "RateKeeper": "wbc.timing.pacing",
    "stop_on_signals": "wbc.timing.stop",
    "UdpLink": "wbc.link.udp",
    # backends and devices
    "MujocoWorld": "sim.world",
    "Table": "sim.world",
    "SimulatedTouch": "sim.touch_sim",
    "HebiBackend": "robots.devices.hebi",
    "GAINS_FILE": "robots.devices.hebi",
    "TouchDevice": "robots.devices.openhaptics",
    "PassivityController": "retarget.passivity",
    # errors
    "TeleopError": "robots.errors",
    "ConfigurationError": "robots.errors",
    "DeviceUnavailableError": "robots.errors",
    "LinkError": "robots.errors",
}

__all__ = sorted(_EXPORTS)


def __getattr__(name: str) -> Any:
    """The public name ``name``, imported from its module on first use."""
    module = _EXPORTS.get(name)
    if module is None:
        raise AttributeError(f"module 'wbc' has no attribute {name!r}")
    value = getattr(import_module(module), name)
    globals()[name] = value
    return value


def __dir__() -> list[str]:
    return __all__

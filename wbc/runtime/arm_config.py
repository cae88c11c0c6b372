"""The real arm's config file: what ``teleop slave --backend hebi`` needs and a simulation scenario does
not hold — the modules' family and names, their gains, the cell's obstacles and workspace, and the
controller settings for this arm. One JSON file, after ``hebi.arm``'s single config file::

    {"hebi": {"family": "Arm",                                   # the modules' family
              "names": ["J1_base", "J2_shoulder", "J3_elbow", "J4_wrist1", "J5_wrist2", "J6_wrist3"],
              "gains": "packaged",             # the kit's gains file; a path (relative to this file);
                                               # or null: leave the modules' gains as they are
              "lookup_wait_s": 2.0, "timeout_ms": 500,           # discovery, then the group request
              "feedback_hz": 1000.0, "command_lifetime_ms": 100, "feedback_timeout_s": 0.25,
              "gripper": null,                 # or the gripper module's name: the A-2085-06G
              "gripper_close_effort": -5.0, "gripper_open_effort": 1.0},          # N·m (hebi.arm)
     "workspace": {"min": [0.10, -0.60, 0.02], "max": [0.80, 0.60, 0.70]},   # m, robot base frame
     "obstacles": [{"name": "table", "type": "box", "pos": [0.3, 0.0, -0.01],
                    "size": [1.2, 1.0, 0.02]}],               # the scenario format, real cell
     "payload": {"mass_kg": 0.3, "com_m": [0.0, 0.0, 0.03]},   # the tool, if it weighs (tool frame, m)
     "controller": {}}                                          # the settings tree (wbc.control.settings)

Every block and key is optional: the file is laid over the packaged one (:data:`PACKAGED`: the kit on
its table, the workspace above, the torque layer's plant terms off — the modules' own effort loops
hide rotor inertia and gearbox friction), object by object, and what neither sets takes the driver's
or the settings' default. The workspace clamps the tool target (``controller.retarget.workspace_min``
/ ``max``): the operator can reach past it, the arm stays inside. Before a real arm is driven
(``teleop slave``, ``teleop replay --to hebi``) :func:`check_measured_start` holds its measured pose
to the cell's obstacles. A declared ``payload`` enters the controller's dynamics (gravity compensation,
the contact estimate); one left out is estimated online while the arm is free. Errors are
ConfigurationErrors naming the file and the field, e.g.
``cell.json: hebi.timeout_ms must be an integer, got 0.5``.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field, fields
from importlib import resources
from pathlib import Path
from typing import Any

import numpy as np

from robots.a2085 import FAMILY, JOINT_NAMES
from robots.devices.hebi import (
    DEFAULT_COMMAND_LIFETIME_MS,
    DEFAULT_FEEDBACK_HZ,
    DEFAULT_FEEDBACK_TIMEOUT_S,
    DEFAULT_LOOKUP_WAIT_S,
    DEFAULT_TIMEOUT_MS,
    GAINS_FILE,
    GRIPPER_CLOSE_EFFORT,
    GRIPPER_OPEN_EFFORT,
    check_options,
)
from robots.errors import ConfigurationError
from robots.model import DEFAULT_ROBOT
from robots.obstacles import Obstacle
from robots.payload import Payload
from sim.scenario import MAX_PAYLOAD_KG, MAX_PAYLOAD_OFFSET_M, parse_obstacles
from sim.world import MujocoWorld
from wbc.control.settings import ControllerSettings, apply_overrides

#: The arm with the gripper (the A-2085-06G), whose model a config with a ``hebi.gripper`` drives.
GRIPPER_MODEL = "a2085_gripper"
#: The packaged config (the A-2085-06 kit on its table).
PACKAGED = "a2085_arm.json"
BLOCKS = ("hebi", "workspace", "obstacles", "payload", "controller")


@dataclass(frozen=True)
class HebiSettings:
    """How to find and drive the modules (:meth:`robots.devices.hebi.HebiBackend.connect`).
    ``gains``: "packaged" (the kit's file), a path, or None (the modules keep theirs). ``gripper``: the
    gripper module's name in the family (None: no gripper; with one, the arm is the A-2085-06G,
    ``a2085_gripper``), closed and opened with its two efforts (N·m)."""

    family: str = FAMILY
    names: tuple[str, ...] = JOINT_NAMES
    gains: str | None = "packaged"
    lookup_wait_s: float = DEFAULT_LOOKUP_WAIT_S
    timeout_ms: int = DEFAULT_TIMEOUT_MS
    feedback_hz: float = DEFAULT_FEEDBACK_HZ
    command_lifetime_ms: int = DEFAULT_COMMAND_LIFETIME_MS
    feedback_timeout_s: float = DEFAULT_FEEDBACK_TIMEOUT_S
    gripper: str | None = None
    gripper_close_effort: float = GRIPPER_CLOSE_EFFORT
    gripper_open_effort: float = GRIPPER_OPEN_EFFORT

    def __post_init__(self) -> None:
        if len(self.names) != len(JOINT_NAMES) or not all(self.names):
            raise ConfigurationError(
                f"hebi.names must be {len(JOINT_NAMES)} non-empty module names, got {list(self.names)}"
            )
        options = {f.name: getattr(self, f.name) for f in fields(self) if f.name != "gains"}
        check_options("hebi.", **options)


@dataclass(frozen=True)
class ArmConfig:
    """One parsed config file: the modules, the cell (obstacles, in the robot base frame) and the
    controller settings with the workspace applied, the declared payload (None: none). ``source``
    names the file in messages."""

    hebi: HebiSettings = field(default_factory=HebiSettings)
    obstacles: tuple[Obstacle, ...] = ()
    payload: Payload | None = None
    settings: ControllerSettings = field(default_factory=ControllerSettings)
    gains_file: Path | None = GAINS_FILE
    source: str = PACKAGED

    def connect_options(self) -> dict[str, Any]:
        """The keyword arguments of ``HebiBackend.connect`` this config asks for."""
        h = self.hebi
        return {
            "family": h.family,
            "names": list(h.names),
            "lookup_wait_s": h.lookup_wait_s,
            "timeout_ms": h.timeout_ms,
            "feedback_hz": h.feedback_hz,
            "command_lifetime_ms": h.command_lifetime_ms,
            "gains_file": self.gains_file,
            "feedback_timeout_s": h.feedback_timeout_s,
            "gripper": h.gripper,
            "gripper_close_effort": h.gripper_close_effort,
            "gripper_open_effort": h.gripper_open_effort,
        }

    @property
    def robot_model(self) -> str:
        """The arm's model name (:func:`robots.model.load_robot`): with a gripper, the A-2085-06G's."""
        return GRIPPER_MODEL if self.hebi.gripper is not None else DEFAULT_ROBOT


def load_arm_config(path: str | Path | None = None) -> ArmConfig:
    """Parse a config file over the packaged one (None: the packaged one alone); ConfigurationError
    naming the file and the field."""
    packaged = json.loads(resources.files("robots").joinpath("data", PACKAGED).read_text(encoding="utf-8"))
    if path is None:
        return _parse(packaged, packaged_data=None, source=f"packaged {PACKAGED}", folder=None)
    path = Path(path)
    if not path.is_file():
        raise ConfigurationError(f"arm config file {path} does not exist")
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
    except json.JSONDecodeError as exc:
        raise ConfigurationError(f"{path}: not valid JSON: {exc}") from None
    return _parse(data, packaged_data=packaged, source=str(path), folder=path.parent)


def _parse(data: Any, packaged_data: dict | None, source: str, folder: Path | None) -> ArmConfig:
    try:
        if not isinstance(data, dict):
            raise ConfigurationError(f"the config must be an object, got {type(data).__name__}")
        unknown = sorted(set(data) - set(BLOCKS))
        if unknown:
            raise ConfigurationError(f"unknown key {', '.join(unknown)} (allowed: {', '.join(BLOCKS)})")
        merged = _merge(packaged_data or {}, data)
        hebi = merged.get("hebi", {})
        if not isinstance(hebi, dict):
            raise ConfigurationError(f"hebi must be an object, got {type(hebi).__name__}")
        settings = apply_overrides(HebiSettings(), hebi, "hebi")
        controller = merged.get("controller", {})
        if not isinstance(controller, dict):
            raise ConfigurationError(
                f"controller must be an object of settings, got {type(controller).__name__}"
            )
        return ArmConfig(
            hebi=settings,
            obstacles=parse_obstacles(merged.get("obstacles", [])),
            payload=_payload(merged.get("payload")),
            settings=_controller(controller, merged.get("workspace")),
            gains_file=_gains(settings.gains, folder),
            source=source,
        )
    except ConfigurationError as exc:
        raise ConfigurationError(f"{source}: {exc}") from None


def _merge(base: dict[str, Any], over: dict[str, Any]) -> dict[str, Any]:
    """``over`` on ``base``, objects merged key by key (lists and values replaced)."""
    merged = dict(base)
    for key, value in over.items():
        both = isinstance(value, dict) and isinstance(base.get(key), dict)
        merged[key] = _merge(base[key], value) if both else value
    return merged


def _controller(controller: dict[str, Any], workspace: Any) -> ControllerSettings:
    """The controller settings with the workspace box as ``retarget.workspace_min``/``max``."""
    if workspace is None:
        return ControllerSettings.from_dict(controller)
    if not isinstance(workspace, dict) or set(workspace) != {"min", "max"}:
        raise ConfigurationError(f"workspace must be an object with min and max (m), got {workspace!r}")
    retarget = controller.get("retarget", {})
    if isinstance(retarget, dict) and {"workspace_min", "workspace_max"} & set(retarget):
        raise ConfigurationError("the workspace is given twice, as workspace and as controller.retarget")
    box = {"workspace_min": workspace["min"], "workspace_max": workspace["max"]}
    merged = {**controller, "retarget": {**retarget, **box} if isinstance(retarget, dict) else retarget}
    return ControllerSettings.from_dict(merged)


def _payload(block: Any) -> Payload | None:
    """The ``payload`` block (``mass_kg``, ``com_m`` in the tool frame) as a Payload; None if absent."""
    if block is None:
        return None
    if not isinstance(block, dict) or not set(block) <= {"mass_kg", "com_m"} or "mass_kg" not in block:
        raise ConfigurationError(f"payload must be an object with mass_kg and optional com_m, got {block!r}")
    mass, com = block["mass_kg"], block.get("com_m", [0.0, 0.0, 0.0])
    if isinstance(mass, bool) or not isinstance(mass, int | float) or not 0 <= mass <= MAX_PAYLOAD_KG:
        raise ConfigurationError(
            f"payload.mass_kg must be a number in [0, {MAX_PAYLOAD_KG:g}] kg, got {mass!r}"
        )
    if (
        not isinstance(com, list)
        or len(com) != 3
        or not all(isinstance(v, int | float) and not isinstance(v, bool) for v in com)
        or float(np.linalg.norm(com)) > MAX_PAYLOAD_OFFSET_M
    ):
        raise ConfigurationError(
            f"payload.com_m must be 3 numbers within {MAX_PAYLOAD_OFFSET_M:g} m of the tool point, "
            f"got {com!r}"
        )
    return Payload(float(mass), tuple(float(v) for v in com)) if mass > 0 else None


def _gains(gains: str | None, folder: Path | None) -> Path | None:
    if gains is None:
        return None
    if gains == "packaged":
        return GAINS_FILE
    path = Path(gains) if folder is None else folder / gains
    if not path.is_file():
        raise ConfigurationError(f"hebi.gains file {path} does not exist")
    return path


def check_measured_start(q: np.ndarray, cell: tuple[Obstacle, ...]) -> None:
    """Refuse to drive a real arm that, as measured at ``q``, already lies more than 1 mm inside one of
    its cell's obstacles (the arm config's, the table included there): the IK's collision rows keep it
    from going deeper but would push it out at whatever speed their gain gives. The same check as a
    simulation's start (:meth:`sim.world.MujocoWorld.check_start`), on a model of the cell; a
    StartInsideObstacleError names the obstacle and the depth."""
    probe = MujocoWorld(cell)
    probe.place(q)
    probe.check_start(
        subject="the measured pose",
        remedy="move it clear by hand (or correct the arm config's obstacles) before starting",
        table=False,
    )

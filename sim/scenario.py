"""Scenario files: one JSON document describing a teleoperation run, parsed into plain data classes.

Every block is optional; a missing block or key takes the documented default::

    {"duration": 8.0,                                        # s
     "robot": {"q0": [0.0, 1.2, 1.8, 2.2, -1.57, 0.0],       # rad, default the kit's home
               "wrist_sensor": false, "effort_noise_nm": 0.05,   # the twin's hardware (below)
               "actuation_delay_ms": 2.0,
               "payload_kg": 0.3, "payload_com_m": [0, 0, 0.03], "payload_known": true},
     "master": {"waypoints": [                               # the scripted operator
         {"t": 0.0, "pos_mm": [0, 0, 0], "rpy_deg": [0, 0, 0], "buttons": 1}]},
     "retarget": {"position_scale": 2.5,                     # slave m per master m
                  "force_scale": 0.1,                        # master N per slave N (before saturation)
                  "rotation": [[0, 0, -1], [-1, 0, 0], [0, 1, 0]]},   # robot base ← Touch base
     "obstacles": [{"name": "wall", "type": "box", "pos": [0.5, 0.0, 0.3],
                    "size": [0.01, 0.4, 0.3], "contact": true,
                    "known": true, "model_offset": [0, 0, 0]}],
     "network": {"delay_ms": 0, "jitter_ms": 0, "loss": 0.0},
     "controller": {"force": {"bandwidth_hz": 15.0}}}        # the controller's settings tree

Waypoints are the stylus tip in the Touch base frame (x right, y up, z toward the user): ``t`` (s,
non-decreasing), ``pos_mm`` (mm), ``rpy_deg`` (roll, pitch, yaw about the base axes, deg; R =
Rz·Ry·Rx) and ``buttons`` (bit mask, bit 0 = clutch); see :mod:`sim.touch_sim`. The default
rotation maps Touch −z (away from the user) to robot +x, Touch −x to robot +y and Touch y (up) to
robot z. The ``retarget`` keys are shorthands for the controller settings ``retarget.position_scale``,
``force.scale`` and ``retarget.rotation``; a key left out takes the controller's default
(:class:`wbc.control.settings.ControllerSettings`), and a quantity given both here and in
``controller`` is an error. The ``controller`` block is that settings tree (nested blocks, or the
flat keys of older scenarios); :func:`wbc.runtime.slave_station.controller_settings` checks it, the CLI
right after loading. Obstacles are :class:`robots.obstacles.Obstacle` primitives in the robot base frame (m):
``type`` box (``size`` = full extents x, y, z), sphere (radius), cylinder or capsule (radius,
length along the obstacle's z); optional ``rotation`` (3×3); ``contact`` true means the tool may
touch it, false (the default) that every link keeps out; ``known`` false puts it in the world without
telling the controller, and ``model_offset`` (m) displaces the controller's copy of it (a model error).

``robot.model`` names the arm (:func:`robots.model.robot_names`; default the A-2085-06; another arm
starts at its own home). ``objects`` are things to pick up, free bodies in the twin only
(:class:`sim.objects.SceneObject`): ``{"name", "type": "box"|"sphere"|"cylinder", "size", "pos",
"mass_kg", "friction", "rotation"}``. An obstacle or object with ``"relative_to": "tool_start"`` has
its ``pos`` as an offset (m, base axes) from the tool's start point at ``robot.q0``, so that one
scenario serves every arm.

The ``robot`` block says what the twin is (:class:`sim.kit.KitSpec`); by default the real kit:
``wrist_sensor`` false (the A-2085-06 has none: the controller estimates the wrench from the joint
efforts), ``effort_noise_nm`` the efforts' noise (N·m, one number or one per joint; left out, each
module's own), ``actuation_delay_ms`` how late a command acts (left out, the arm's own: 2 ms on the
A-2085-06), and a payload on the tool:
``payload_kg`` (0) centred at ``payload_com_m`` (tool frame, m), which the controller is told of unless
``payload_known`` is false.

Invalid content raises :class:`ScenarioError` naming the field, e.g.
``master.waypoints[2].t must be ≥ the previous waypoint's t``. Unknown keys are errors too, so a
typo cannot silently fall back to a default.

Sizes are bounded, so that a typo cannot ask for a run no machine completes or an arm that is not
watched: ``duration`` ≤ :data:`MAX_DURATION_S` (24 h), at most :data:`MAX_WAYPOINTS` waypoints,
``network.delay_ms`` and ``network.jitter_ms`` ≤ :data:`MAX_NETWORK_MS` (1 s); the controller's
settings carry their own bounds (its watchdog ≤ 50 ms, its period within [0.1, 50] ms).
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path
from typing import Any

import numpy as np

from robots.errors import ConfigurationError
from robots.model import DEFAULT_ROBOT, arm_facts, load_robot
from robots.numerics.rotations import ROTATION_TOLERANCE, rotation_defect
from robots.obstacles import Obstacle
from robots.payload import Payload
from sim.kit import KitSpec
from sim.objects import OBJECT_SHAPES, SceneObject
from sim.touch_sim import Waypoint

#: The packaged default scenario.
DEFAULT_SCENARIO = "default.json"
DEFAULT_DURATION = 8.0
_SHAPE_SIZES = {"box": 3, "sphere": 1, "cylinder": 2, "capsule": 2}
_MAX_BUTTONS = 0xFFFF
MAX_DURATION_S = 24 * 3600.0
MAX_WAYPOINTS = 100_000
MAX_NETWORK_MS = 1000.0
#: Bounds on the twin's hardware: the heaviest payload (kg), its farthest centre of mass from the tool
#: point (m), the noisiest effort reading (N·m, one standard deviation), the longest actuation delay (ms).
MAX_PAYLOAD_KG = 5.0
MAX_PAYLOAD_OFFSET_M = 0.5
MAX_EFFORT_NOISE_NM = 5.0
MAX_ACTUATION_DELAY_MS = 100.0


class ScenarioError(ConfigurationError):
    """A scenario file or dict that does not follow the schema; the message names the field."""


class ScenarioFileNotFoundError(ScenarioError, FileNotFoundError):
    """The scenario file named does not exist."""


Vector3 = tuple[float, float, float]
Matrix3 = tuple[Vector3, Vector3, Vector3]


@dataclass(frozen=True)
class RobotSpec:
    """``model``: the arm (:func:`robots.model.load_robot`'s name); ``q0``: the slave's initial joint
    configuration (rad; None: the arm's home); the twin's hardware (module docstring): ``wrist_sensor``,
    ``effort_noise_nm`` (None: each joint's own), ``actuation_delay_ms`` (None: the arm's own), the
    payload ``payload_kg`` at ``payload_com_m`` (tool frame) and whether the controller is told of it."""

    q0: tuple[float, ...] | None = None
    wrist_sensor: bool = False
    effort_noise_nm: float | tuple[float, ...] | None = None
    actuation_delay_ms: float | None = None
    payload_kg: float = 0.0
    payload_com_m: tuple[float, float, float] = (0.0, 0.0, 0.0)
    payload_known: bool = True
    model: str = DEFAULT_ROBOT

    def __post_init__(self) -> None:
        arm = arm_facts(self.model)
        if self.q0 is None:
            object.__setattr__(self, "q0", arm.home)

    @property
    def payload(self) -> Payload | None:
        """The payload on the twin's tool (None: none)."""
        return Payload(self.payload_kg, self.payload_com_m) if self.payload_kg > 0 else None

    @property
    def declared_payload(self) -> Payload | None:
        """The payload the controller is told of (None: none, or not told)."""
        return self.payload if self.payload_known else None

    def kit(self, seed: int = 0) -> KitSpec:
        """The twin's hardware."""
        return KitSpec(
            wrist_sensor=self.wrist_sensor,
            effort_noise=self.effort_noise_nm,
            actuation_delay_s=None if self.actuation_delay_ms is None else 1e-3 * self.actuation_delay_ms,
            payload=self.payload,
            seed=seed,
        )

    def to_dict(self) -> dict[str, Any]:
        noise = self.effort_noise_nm
        return {
            "model": self.model,
            "q0": list(self.q0),
            "wrist_sensor": self.wrist_sensor,
            **(
                {}
                if noise is None
                else {"effort_noise_nm": list(noise) if isinstance(noise, tuple) else noise}
            ),
            **({} if self.actuation_delay_ms is None else {"actuation_delay_ms": self.actuation_delay_ms}),
            "payload_kg": self.payload_kg,
            "payload_com_m": list(self.payload_com_m),
            "payload_known": self.payload_known,
        }


@dataclass(frozen=True)
class MasterSpec:
    """The scripted operator's waypoints (default: hold the Touch origin with the clutch held)."""

    waypoints: tuple[Waypoint, ...] = (Waypoint(t=0.0, buttons=1),)


@dataclass(frozen=True)
class RetargetSpec:
    """Master → slave mapping: displacement scale, force scale and the robot ← Touch rotation, each
    None when the scenario leaves it to the controller's default."""

    position_scale: float | None = None
    force_scale: float | None = None
    rotation: Matrix3 | None = None

    def given(self) -> dict[str, Any]:
        """The keys the scenario sets, JSON-ready."""
        values = {"position_scale": self.position_scale, "force_scale": self.force_scale}
        if self.rotation is not None:
            values["rotation"] = [list(row) for row in self.rotation]
        return {key: value for key, value in values.items() if value is not None}


@dataclass(frozen=True)
class NetworkSpec:
    """Impairments of the master ↔ controller link: one-way delay and jitter (ms), loss probability."""

    delay_ms: float = 0.0
    jitter_ms: float = 0.0
    loss: float = 0.0


@dataclass(frozen=True, eq=False)
class Scenario:
    """One parsed scenario. Equality compares :meth:`to_dict` (obstacles hold numpy arrays)."""

    duration: float = DEFAULT_DURATION
    robot: RobotSpec = field(default_factory=RobotSpec)
    master: MasterSpec = field(default_factory=MasterSpec)
    retarget: RetargetSpec = field(default_factory=RetargetSpec)
    obstacles: tuple[Obstacle, ...] = ()
    network: NetworkSpec = field(default_factory=NetworkSpec)
    objects: tuple[SceneObject, ...] = ()
    controller: dict[str, Any] = field(default_factory=dict)

    def __eq__(self, other: object) -> bool:
        return isinstance(other, Scenario) and self.to_dict() == other.to_dict()

    @classmethod
    def from_dict(cls, data: Any) -> Scenario:
        """Validate ``data`` (the parsed JSON) and build the scenario; ScenarioError naming the field."""
        top = _mapping(
            data,
            "scenario",
            ("duration", "robot", "master", "retarget", "obstacles", "objects", "network", "controller"),
        )
        controller = top.get("controller", {})
        if not isinstance(controller, dict):
            raise ScenarioError(f"controller must be an object of settings, got {type(controller).__name__}")
        duration = _number(top.get("duration", DEFAULT_DURATION), "duration", minimum=0.0, strict=True)
        if duration > MAX_DURATION_S:
            raise ScenarioError(f"duration must be ≤ {MAX_DURATION_S:.0f} s (24 h), got {duration:g}")
        robot = _robot(top.get("robot", {}))
        placed = [
            e for key in ("obstacles", "objects") for e in top.get(key, []) or [] if isinstance(e, dict)
        ]
        start = tool_start(robot) if any("relative_to" in e for e in placed) else None
        return cls(
            duration=duration,
            robot=robot,
            master=_master(top.get("master", {})),
            retarget=_retarget(top.get("retarget", {})),
            obstacles=parse_obstacles(top.get("obstacles", []), start),
            objects=parse_objects(top.get("objects", []), start),
            network=_network(top.get("network", {})),
            controller=json.loads(json.dumps(controller)),  # a deep, JSON-clean copy
        )

    def to_dict(self) -> dict[str, Any]:
        """The scenario as a JSON-ready dict: every default written out, except the retarget keys
        left to the controller."""
        return {
            "duration": self.duration,
            "robot": self.robot.to_dict(),
            "master": {
                "waypoints": [
                    {"t": w.t, "pos_mm": list(w.pos_mm), "rpy_deg": list(w.rpy_deg), "buttons": w.buttons}
                    for w in self.master.waypoints
                ]
            },
            "retarget": self.retarget.given(),
            "obstacles": [
                {
                    "name": o.name,
                    "type": o.shape,
                    "pos": o.pos.tolist(),
                    "size": o.size.tolist(),
                    "rotation": o.rotation.tolist(),
                    "contact": o.contact,
                    "known": o.known,
                    "model_offset": o.model_offset.tolist(),
                }
                for o in self.obstacles
            ],
            "objects": [
                {
                    "name": o.name,
                    "type": o.shape,
                    "size": o.size.tolist(),
                    "pos": o.pos.tolist(),
                    "mass_kg": o.mass_kg,
                    "friction": o.friction,
                    "rotation": o.rotation.tolist(),
                }
                for o in self.objects
            ],
            "network": {
                "delay_ms": self.network.delay_ms,
                "jitter_ms": self.network.jitter_ms,
                "loss": self.network.loss,
            },
            "controller": json.loads(json.dumps(self.controller)),
        }


def load_scenario(path: str | Path | None = None, robot: str | None = None) -> Scenario:
    """Parse a scenario JSON file (None → the packaged default), on the arm ``robot`` when given: it
    replaces the file's ``robot.model``, and another arm than the file's starts at its own home (the
    file's ``robot.q0`` is its arm's). ScenarioFileNotFoundError (a FileNotFoundError too) if the file is
    missing; ScenarioError if it is not JSON or breaks the schema (the message names the file)."""
    if path is None:
        text = resources.files("sim").joinpath("scenarios", DEFAULT_SCENARIO).read_text(encoding="utf-8")
        source = f"packaged scenario {DEFAULT_SCENARIO}"
    else:
        path = Path(path)
        if not path.is_file():
            raise ScenarioFileNotFoundError(f"scenario file {path} does not exist")
        text = path.read_text(encoding="utf-8")
        source = str(path)
    try:
        data = json.loads(text)
    except json.JSONDecodeError as exc:
        raise ScenarioError(f"{source}: not valid JSON: {exc}") from None
    if robot is not None and isinstance(data, dict) and isinstance(data.get("robot", {}), dict):
        block = dict(data.get("robot", {}))
        if block.get("model", DEFAULT_ROBOT) != robot:
            block.pop("q0", None)
        data["robot"] = {**block, "model": robot}
    try:
        return Scenario.from_dict(data)
    except ScenarioError as exc:
        raise ScenarioError(f"{source}: {exc}") from None


# --- block parsers ------------------------------------------------------------------------------


def _robot(data: Any) -> RobotSpec:
    keys = ("model", "q0", "wrist_sensor", "effort_noise_nm", "actuation_delay_ms", "payload_kg",
            "payload_com_m", "payload_known")  # fmt: skip
    block = _mapping(data, "robot", keys)
    values: dict[str, Any] = {}
    model = block.get("model", DEFAULT_ROBOT)
    if not isinstance(model, str):
        raise ScenarioError(f"robot.model must be an arm's name, got {model!r}")
    try:
        dof = arm_facts(model).dof
    except ConfigurationError as error:
        raise ScenarioError(f"robot.model: {error}") from None
    values["model"] = model
    if "q0" in block:
        q0 = _vector(block["q0"], "robot.q0", dof)
        limits = load_robot(model).limits
        for i, value in enumerate(q0):
            if not limits.position_lower[i] <= value <= limits.position_upper[i]:
                raise ScenarioError(
                    f"robot.q0[{i}] = {value} rad is outside the joint range "
                    f"[{limits.position_lower[i]:.4f}, {limits.position_upper[i]:.4f}]"
                )
        values["q0"] = q0
    for key in ("wrist_sensor", "payload_known"):
        if key in block:
            values[key] = _flag(block[key], f"robot.{key}")
    if "effort_noise_nm" in block:
        raw = block["effort_noise_nm"]
        noise = (
            _vector(raw, "robot.effort_noise_nm", dof)
            if isinstance(raw, list | tuple)
            else (_number(raw, "robot.effort_noise_nm", minimum=0.0),)
        )
        for value in noise:
            if not 0.0 <= value <= MAX_EFFORT_NOISE_NM:
                raise ScenarioError(
                    f"robot.effort_noise_nm must be within [0, {MAX_EFFORT_NOISE_NM}] N·m, got {raw}"
                )
        values["effort_noise_nm"] = noise if isinstance(raw, list | tuple) else noise[0]
    if "actuation_delay_ms" in block:
        delay = _number(block["actuation_delay_ms"], "robot.actuation_delay_ms", minimum=0.0)
        if delay > MAX_ACTUATION_DELAY_MS:
            raise ScenarioError(
                f"robot.actuation_delay_ms must be ≤ {MAX_ACTUATION_DELAY_MS:.0f} ms, got {delay}"
            )
        values["actuation_delay_ms"] = delay
    if "payload_kg" in block:
        mass = _number(block["payload_kg"], "robot.payload_kg", minimum=0.0)
        if mass > MAX_PAYLOAD_KG:
            raise ScenarioError(f"robot.payload_kg must be ≤ {MAX_PAYLOAD_KG:.0f} kg, got {mass}")
        values["payload_kg"] = mass
    if "payload_com_m" in block:
        com = _vector(block["payload_com_m"], "robot.payload_com_m", 3)
        if math.hypot(*com) > MAX_PAYLOAD_OFFSET_M:
            raise ScenarioError(
                f"robot.payload_com_m must lie within {MAX_PAYLOAD_OFFSET_M} m of the tool point, "
                f"got {list(com)}"
            )
        values["payload_com_m"] = com
    return RobotSpec(**values)


def _master(data: Any) -> MasterSpec:
    block = _mapping(data, "master", ("waypoints",))
    if "waypoints" not in block:
        return MasterSpec()
    raw = block["waypoints"]
    if not isinstance(raw, list) or not raw:
        raise ScenarioError("master.waypoints must be a non-empty list")
    if len(raw) > MAX_WAYPOINTS:
        raise ScenarioError(f"master.waypoints must hold at most {MAX_WAYPOINTS} waypoints, got {len(raw)}")
    waypoints: list[Waypoint] = []
    for i, item in enumerate(raw):
        name = f"master.waypoints[{i}]"
        entry = _mapping(item, name, ("t", "pos_mm", "rpy_deg", "buttons"))
        if "t" not in entry:
            raise ScenarioError(f"{name}.t is required")
        t = _number(entry["t"], f"{name}.t", minimum=0.0)
        if waypoints and t < waypoints[-1].t:
            raise ScenarioError(f"{name}.t must be ≥ the previous waypoint's t ({t} < {waypoints[-1].t})")
        buttons = entry.get("buttons", 0)
        if isinstance(buttons, bool) or not isinstance(buttons, int) or not 0 <= buttons <= _MAX_BUTTONS:
            raise ScenarioError(
                f"{name}.buttons must be an integer bit mask in [0, {_MAX_BUTTONS}], got {buttons!r}"
            )
        waypoints.append(
            Waypoint(
                t=t,
                pos_mm=_vector(entry.get("pos_mm", [0.0, 0.0, 0.0]), f"{name}.pos_mm", 3),
                rpy_deg=_vector(entry.get("rpy_deg", [0.0, 0.0, 0.0]), f"{name}.rpy_deg", 3),
                buttons=buttons,
            )
        )
    return MasterSpec(waypoints=tuple(waypoints))


def _retarget(data: Any) -> RetargetSpec:
    block = _mapping(data, "retarget", ("position_scale", "force_scale", "rotation"))
    scale, force = block.get("position_scale"), block.get("force_scale")
    return RetargetSpec(
        position_scale=None if scale is None else _number(scale, "retarget.position_scale", 0.0, strict=True),
        force_scale=None if force is None else _number(force, "retarget.force_scale", 0.0, strict=True),
        rotation=_rotation(block["rotation"], "retarget.rotation") if "rotation" in block else None,
    )


def _place(entry: dict[str, Any], name: str, tool_start: np.ndarray | None) -> np.ndarray:
    """An entry's ``pos`` in the base frame: as given, or (``"relative_to": "tool_start"``) an offset from
    the tool point at the start configuration (base axes), so that one scenario serves every arm."""
    pos = np.array(_vector(entry["pos"], f"{name}.pos", 3))
    relative = entry.get("relative_to")
    if relative is None:
        return pos
    if relative != "tool_start":
        raise ScenarioError(f'{name}.relative_to must be "tool_start", got {relative!r}')
    if tool_start is None:
        raise ScenarioError(
            f"{name}.relative_to: the tool's start is not known here (give pos in the base frame)"
        )
    return tool_start + pos


def tool_start(robot: RobotSpec) -> np.ndarray:
    """The tool point at the robot's start configuration ``q0`` (m, base frame)."""
    import pinocchio as pin

    model = load_robot(robot.model)
    data = model.model.createData()
    pin.framesForwardKinematics(model.model, data, np.array(robot.q0))
    return data.oMf[model.frame_id(model.tool_frame)].translation.copy()


def parse_objects(data: Any, start: np.ndarray | None = None) -> tuple[SceneObject, ...]:
    """An ``objects`` list (the module docstring) as :class:`sim.objects.SceneObject`; ScenarioError naming
    the entry and field. ``start`` is the tool's start point that ``relative_to`` refers to."""
    if not isinstance(data, list):
        raise ScenarioError(f"objects must be a list, got {type(data).__name__}")
    objects: list[SceneObject] = []
    for i, item in enumerate(data):
        name = f"objects[{i}]"
        entry = _mapping(item, name, ("name", "type", "size", "pos", "mass_kg", "friction", "rotation",
                                      "relative_to"))  # fmt: skip
        for key in ("name", "type", "size", "pos", "mass_kg"):
            if key not in entry:
                raise ScenarioError(f"{name}.{key} is required")
        label = entry["name"]
        if not isinstance(label, str) or not label or label in {o.name for o in objects}:
            raise ScenarioError(f"{name}.name must be a non-empty string no other object has, got {label!r}")
        shape, size = _shape_and_size(entry, name, OBJECT_SHAPES)
        mass = _number(entry["mass_kg"], f"{name}.mass_kg", minimum=0.0, strict=True)
        if mass > MAX_PAYLOAD_KG:
            raise ScenarioError(f"{name}.mass_kg must be ≤ {MAX_PAYLOAD_KG:.0f} kg, got {mass}")
        friction = _number(entry.get("friction", 1.0), f"{name}.friction", minimum=0.0, strict=True)
        rotation = _rotation(entry["rotation"], f"{name}.rotation") if "rotation" in entry else np.eye(3)
        objects.append(
            SceneObject(
                label, shape, np.array(size), _place(entry, name, start), mass, friction, np.array(rotation)
            )
        )
    return tuple(objects)


def parse_obstacles(data: Any, start: np.ndarray | None = None) -> tuple[Obstacle, ...]:
    """An ``obstacles`` list (the format in the module docstring) as Obstacles; ScenarioError naming
    the entry and field. Shared with the real arm's config file (wbc.runtime.arm_config). ``start`` is
    the tool's start point that ``relative_to`` refers to (None: not known, refused)."""
    if not isinstance(data, list):
        raise ScenarioError(f"obstacles must be a list, got {type(data).__name__}")
    obstacles: list[Obstacle] = []
    names: set[str] = set()
    for i, item in enumerate(data):
        name = f"obstacles[{i}]"
        entry = _mapping(
            item,
            name,
            ("name", "type", "pos", "size", "rotation", "contact", "known", "model_offset", "relative_to"),
        )
        for key in ("name", "type", "pos", "size"):
            if key not in entry:
                raise ScenarioError(f"{name}.{key} is required")
        label = entry["name"]
        if not isinstance(label, str) or not label:
            raise ScenarioError(f"{name}.name must be a non-empty string, got {label!r}")
        if label in names:
            raise ScenarioError(f"{name}.name {label!r} is used by an earlier obstacle")
        names.add(label)
        shape, size = _shape_and_size(entry, name, _SHAPE_SIZES)
        contact = _flag(entry.get("contact", False), f"{name}.contact")
        known = _flag(entry.get("known", True), f"{name}.known")
        offset = _vector(entry.get("model_offset", [0.0, 0.0, 0.0]), f"{name}.model_offset", 3)
        rotation = _rotation(entry["rotation"], f"{name}.rotation") if "rotation" in entry else np.eye(3)
        obstacles.append(
            Obstacle(
                name=label,
                shape=shape,
                pos=_place(entry, name, start),
                size=np.array(size),
                rotation=np.array(rotation),
                contact=contact,
                known=known,
                model_offset=np.array(offset),
            )
        )
    return tuple(obstacles)


def _network(data: Any) -> NetworkSpec:
    block = _mapping(data, "network", ("delay_ms", "jitter_ms", "loss"))
    loss = _number(block.get("loss", 0.0), "network.loss", minimum=0.0)
    if loss >= 1.0:
        raise ScenarioError(f"network.loss must be a probability in [0, 1), got {loss}")
    delays = {}
    for key in ("delay_ms", "jitter_ms"):
        delays[key] = _number(block.get(key, 0.0), f"network.{key}", minimum=0.0)
        if delays[key] > MAX_NETWORK_MS:
            raise ScenarioError(f"network.{key} must be ≤ {MAX_NETWORK_MS:.0f} ms, got {delays[key]}")
    return NetworkSpec(delay_ms=delays["delay_ms"], jitter_ms=delays["jitter_ms"], loss=loss)


# --- field checks -------------------------------------------------------------------------------


def _mapping(data: Any, name: str, keys: tuple[str, ...]) -> dict[str, Any]:
    if not isinstance(data, dict):
        raise ScenarioError(f"{name} must be an object, got {type(data).__name__}")
    unknown = sorted(set(data) - set(keys))
    if unknown:
        prefix = "" if name == "scenario" else f"{name}."
        raise ScenarioError(
            f"unknown key{'s' if len(unknown) > 1 else ''} {', '.join(prefix + k for k in unknown)}"
            f" (allowed: {', '.join(keys)})"
        )
    return data


def _flag(value: Any, name: str) -> bool:
    if not isinstance(value, bool):
        raise ScenarioError(f"{name} must be true or false, got {value!r}")
    return value


def _number(value: Any, name: str, minimum: float | None = None, strict: bool = False) -> float:
    if isinstance(value, bool) or not isinstance(value, int | float) or not math.isfinite(value):
        raise ScenarioError(f"{name} must be a finite number, got {value!r}")
    if minimum is not None and (value <= minimum if strict else value < minimum):
        raise ScenarioError(f"{name} must be {'>' if strict else '≥'} {minimum}, got {value}")
    return float(value)


def _shape_and_size(entry: dict[str, Any], name: str, sizes: dict[str, int]) -> tuple[str, tuple[float, ...]]:
    """``entry``'s ``type``, one of ``sizes`` (shape → its number of size values), and its positive
    ``size`` (m); ScenarioError naming ``name``'s field."""
    shape = entry["type"]
    if shape not in sizes:
        raise ScenarioError(f"{name}.type must be one of {sorted(sizes)}, got {shape!r}")
    size = _vector(entry["size"], f"{name}.size", sizes[shape])
    if any(v <= 0 for v in size):
        raise ScenarioError(f"{name}.size must be positive (m), got {list(size)}")
    return shape, size


def _vector(value: Any, name: str, n: int) -> tuple[float, ...]:
    if not isinstance(value, list | tuple) or len(value) != n:
        raise ScenarioError(f"{name} must be a list of {n} numbers, got {value!r}")
    return tuple(_number(v, f"{name}[{i}]") for i, v in enumerate(value))


def _rotation(value: Any, name: str) -> Matrix3:
    if not isinstance(value, list | tuple) or len(value) != 3:
        raise ScenarioError(f"{name} must be a 3×3 list of rows, got {value!r}")
    rows = tuple(_vector(row, f"{name}[{i}]", 3) for i, row in enumerate(value))
    defect = rotation_defect(np.array(rows))
    if defect > ROTATION_TOLERANCE:
        raise ScenarioError(f"{name} must be a proper rotation (orthonormal, det +1); defect {defect:.3g}")
    return rows  # type: ignore[return-value]

"""The controller's settings: one tree, one default per quantity, every field settable from Python and
from a scenario's ``controller`` block.

    ControllerSettings
    ├── dt                      control period (s), within [MIN_DT_S, MAX_DT_S]
    ├── retarget   RetargetSettings    master → target: scale, frame, orientation, conditioning, workspace
    ├── ik         IKSettings          the QP's costs, damping, gain and collision distances
    ├── smoothing  SmoothingSettings   factors on the arm's velocity, acceleration and jerk limits
    ├── contact    ContactSettings     how the tool meets and presses a contact obstacle
    ├── torque     TorqueSettings      the torque layer's gains and switches (wbc.control.torque)
    ├── force      ForceSettings       force reflection to the master: scale, rate, passivity, filter
    ├── master     MasterSettings      what the master renders on its own (damping)
    ├── watchdog   WatchdogSettings    how long a stale master sample may be followed
    └── gripper    GripperSettings     which button commands the gripper, and how

From data (a scenario's ``controller`` block, a hardware config's), :meth:`ControllerSettings.
from_dict` takes nested blocks (``{"force": {"scale": 0.2}}``) and, for scenarios written before the
tree, the flat keys of :data:`FLAT_KEYS` (``{"force_scale": 0.2}``). Every error is a
:class:`~robots.errors.ConfigurationError` naming the field by its path, e.g.
``controller.watchdog.timeout_s must be ≤ 0.05 s``, and unknown keys are errors (a typo must not fall
back to a default silently).
"""

from __future__ import annotations

import dataclasses
import math
import types
import typing
from dataclasses import dataclass, field
from typing import Any, ClassVar

import numpy as np

from retarget import DEFAULT_POSITION_SCALE, OPERATOR_BEHIND_ROBOT
from retarget.gripper import GRIPPER_MODES
from retarget.haptics import BANDWIDTH, DEFAULT_FORCE_SCALE, MAX_FORCE_SCALE, RATE_LIMIT, TANGENTIAL_SCALE
from robots.errors import ConfigurationError
from robots.numerics.rotations import ROTATION_TOLERANCE, rotation_defect
from wbc.control.contact_guard import (
    APPROACH_RATE,
    FORCE_RATE,
    MAX_FORCE,
    MODEL_TOLERANCE,
    PRELOAD,
    TOUCH_SPEED,
)
from wbc.control.observer import OBSERVER_GAIN
from wbc.control.torque import TorqueSettings
from wbc.control.touch import TOUCH_OFF, TOUCH_ON

#: Bounds on the control period (s): below, no machine keeps the pace; above, the arm is not watched.
MIN_DT_S, MAX_DT_S = 1e-4, 0.05
#: The longest the arm may follow a stale master sample before it holds (s).
MAX_WATCHDOG_S = 0.05
#: Damping the master renders on its own (N·s/m), below the Touch's stable 4 N·s/m: it dissipates what
#: a force arriving late would otherwise give back to the hand, so the passivity controller seldom has
#: to cut the force (which the operator feels as a buzz).
MASTER_DAMPING = 1.0
#: Stiffness (N/m) and damping (N·s/m) of the surface the master renders where the slave touches one:
#: the Touch's largest stable stiffness (CHAI3D: 0.4 N/mm), felt as rigid as the device allows.
SURFACE_STIFFNESS = 400.0
SURFACE_DAMPING = 1.0
#: The heaviest undeclared payload the controller estimates (kg): more than the wrist (X5-1, 2.5 N·m)
#: can hold at a tool's lever.
MAX_PAYLOAD_KG = 1.5

Vector3 = tuple[float, float, float]
Matrix3 = tuple[Vector3, Vector3, Vector3]
ORIENTATION_MODES = ("full", "position", "tool_axis")


def _fail(message: str) -> typing.NoReturn:
    raise ConfigurationError(message)


def _check_signs(
    node: object, path: str, positive: tuple[str, ...] = (), non_negative: tuple[str, ...] = ()
) -> None:
    for name in positive:
        if not getattr(node, name) > 0:
            _fail(f"{path}.{name} must be > 0, got {getattr(node, name)}")
    for name in non_negative:
        if not getattr(node, name) >= 0:
            _fail(f"{path}.{name} must be ≥ 0, got {getattr(node, name)}")


@dataclass(frozen=True)
class RetargetSettings:
    """Master → slave target (:mod:`retarget`). ``position_scale``: slave m per master m;
    ``rotation``: robot base ← Touch base; ``orientation_mode``: "full", "position" (the tool keeps its
    orientation) or "tool_axis"; ``conditioning_delay_s`` / ``conditioning_time_constant_s``: the
    jitter buffer's delay budget and its low-pass (:mod:`retarget.conditioning`). ``workspace_min`` /
    ``workspace_max``: an optional box in the robot base frame (m) the tool target is clamped to."""

    PATH: ClassVar[str] = "controller.retarget"
    position_scale: float = DEFAULT_POSITION_SCALE
    rotation: Matrix3 = tuple(tuple(float(x) for x in row) for row in OPERATOR_BEHIND_ROBOT)  # type: ignore[assignment]
    orientation_mode: str = "full"
    conditioning_delay_s: float = 0.002
    conditioning_time_constant_s: float = 0.001
    workspace_min: Vector3 | None = None
    workspace_max: Vector3 | None = None

    def __post_init__(self) -> None:
        path = self.PATH
        _check_signs(
            self, path, ("position_scale",), ("conditioning_delay_s", "conditioning_time_constant_s")
        )
        if self.orientation_mode not in ORIENTATION_MODES:
            _fail(
                f"{path}.orientation_mode must be one of {', '.join(ORIENTATION_MODES)}, "
                f"got {self.orientation_mode!r}"
            )
        r = np.array(self.rotation, dtype=float)
        if r.shape != (3, 3):
            _fail(f"{path}.rotation must be 3×3, got shape {r.shape}")
        defect = rotation_defect(r)
        if defect > ROTATION_TOLERANCE:
            _fail(f"{path}.rotation must be a proper rotation (orthonormal, det +1); defect {defect:.3g}")
        for name in ("workspace_min", "workspace_max"):
            value = getattr(self, name)
            if value is not None and len(value) != 3:
                _fail(f"{path}.{name} must hold 3 numbers (m), got {list(value)}")
        if (self.workspace_min is None) != (self.workspace_max is None):
            _fail(f"{path}: give both workspace_min and workspace_max, or neither")
        if self.workspace_min is not None and not all(
            lo < hi
            for lo, hi in zip(self.workspace_min, self.workspace_max, strict=True)  # type: ignore[arg-type]
        ):
            _fail(f"{path}.workspace_min must be below workspace_max on every axis")

    @property
    def rotation_matrix(self) -> np.ndarray:
        return np.array(self.rotation, dtype=float)


@dataclass(frozen=True)
class IKSettings:
    """The differential IK (:mod:`wbc.ik`): costs of the tool's position and orientation and of the
    posture regularisation, Levenberg–Marquardt damping, ``pose_gain`` (share of the pose error closed
    per cycle, in (0, 1]), ``posture_gain`` (the same for the posture's, in (0, 1]: slow, so that an arm
    with joints to spare brings its null space home without riding its acceleration limits back and
    forth, docs/arms.md), self-collision on/off and the collision safety/influence distances (m).
    ``backend`` is "native", the compiled solver (which also runs tasks written in Python)."""

    PATH: ClassVar[str] = "controller.ik"
    backend: str = "native"
    position_cost: float = 1.0
    orientation_cost: float = 0.5
    posture_cost: float = 1e-3
    lm_damping: float = 1.0
    pose_gain: float = 0.25
    posture_gain: float = 0.01
    self_collision: bool = True
    collision_safety_m: float = 0.01
    collision_influence_m: float = 0.05

    def __post_init__(self) -> None:
        path = self.PATH
        _check_signs(
            self,
            path,
            ("pose_gain", "posture_gain"),
            ("position_cost", "orientation_cost", "posture_cost", "lm_damping"),
        )
        for name in ("pose_gain", "posture_gain"):
            if getattr(self, name) > 1.0:
                _fail(f"{path}.{name} must be in (0, 1], got {getattr(self, name)}")
        if self.backend == "python":
            _fail(
                f'{path}.backend "python" is gone: custom tasks now run on the compiled solver; '
                'drop the key or set it to "native"'
            )
        if self.backend != "native":
            _fail(f"{path}.backend must be native, got {self.backend!r}")
        if not 0 <= self.collision_safety_m < self.collision_influence_m:
            _fail(f"{path}: need 0 ≤ collision_safety_m < collision_influence_m")


@dataclass(frozen=True)
class SmoothingSettings:
    """Factors on the joint reference's limits (:mod:`wbc.control.reference`): the modules' velocity
    limits, the torque-feasible accelerations, and the jerk of a brake."""

    PATH: ClassVar[str] = "controller.smoothing"
    velocity_scale: float = 1.0
    acceleration_scale: float = 1.0
    jerk_scale: float = 1.0

    def __post_init__(self) -> None:
        _check_signs(self, self.PATH, ("velocity_scale", "acceleration_scale", "jerk_scale"))


@dataclass(frozen=True)
class ContactSettings:
    """How the tool meets what it touches (:mod:`wbc.control.contact_guard`, :mod:`wbc.control.touch`,
    :mod:`wbc.control.observer`): near a declared contact obstacle the touch speed (m/s), the approach's
    slow-down rate (1/s) and the declared surface's tolerance (m); the press's largest force and its
    preload (N) and the fastest rise of its force (N/s); the contact force at which the tool touches
    and under which it may stop touching (N); the momentum observer's bandwidth (rad/s); the heaviest
    undeclared payload estimated (kg, 0: none)."""

    PATH: ClassVar[str] = "controller.contact"
    touch_speed: float = TOUCH_SPEED
    approach_rate: float = APPROACH_RATE
    model_tolerance_m: float = MODEL_TOLERANCE
    max_force_n: float = MAX_FORCE
    preload_n: float = PRELOAD
    force_rate: float = FORCE_RATE
    touch_on_n: float = TOUCH_ON
    touch_off_n: float = TOUCH_OFF
    observer_gain: float = OBSERVER_GAIN
    max_payload_kg: float = MAX_PAYLOAD_KG

    def __post_init__(self) -> None:
        _check_signs(
            self,
            self.PATH,
            ("touch_speed", "force_rate", "max_force_n", "touch_off_n", "observer_gain"),
            ("approach_rate", "model_tolerance_m", "preload_n", "max_payload_kg"),
        )
        if self.touch_on_n < self.touch_off_n:
            _fail(
                f"{self.PATH}.touch_on_n must be ≥ touch_off_n ({self.touch_off_n} N), got {self.touch_on_n}"
            )
        if self.preload_n > self.max_force_n:
            _fail(f"{self.PATH}.preload_n must be ≤ max_force_n ({self.max_force_n} N), got {self.preload_n}")


@dataclass(frozen=True)
class ForceSettings:
    """Force reflection (:mod:`retarget.haptics`): ``scale`` master N per slave N (see
    :data:`retarget.haptics.DEFAULT_FORCE_SCALE` for the default's reason; at most
    :data:`retarget.haptics.MAX_FORCE_SCALE`), ``feedback`` on/off,
    ``rate_limit`` (N/s), ``passivity`` on/off, ``use_wrist_sensor`` (else the wrench is estimated from
    joint torques), ``bandwidth_hz`` of the force low-pass and ``tangential_scale`` (the share of the
    sideways force rendered)."""

    PATH: ClassVar[str] = "controller.force"
    scale: float = DEFAULT_FORCE_SCALE
    feedback: bool = True
    rate_limit: float = RATE_LIMIT
    passivity: bool = True
    use_wrist_sensor: bool = True
    bandwidth_hz: float = BANDWIDTH
    tangential_scale: float = TANGENTIAL_SCALE

    def __post_init__(self) -> None:
        _check_signs(self, self.PATH, ("scale", "rate_limit", "bandwidth_hz"), ("tangential_scale",))
        if not self.scale <= MAX_FORCE_SCALE:
            _fail(
                f"{self.PATH}.scale must be ≤ {MAX_FORCE_SCALE:g} (master N per slave N: more would "
                f"render more force than the arm meets), got {self.scale}"
            )


@dataclass(frozen=True)
class MasterSettings:
    """What the master renders on its own: ``damping`` (N·s/m, :data:`MASTER_DAMPING`), and the surface
    it renders where the slave touches one (:mod:`retarget.local_surface`): ``surface_stiffness`` (N/m)
    and ``surface_damping`` (N·s/m)."""

    PATH: ClassVar[str] = "controller.master"
    damping: float = MASTER_DAMPING
    surface_stiffness: float = SURFACE_STIFFNESS
    surface_damping: float = SURFACE_DAMPING

    def __post_init__(self) -> None:
        _check_signs(self, self.PATH, ("surface_stiffness",), ("damping", "surface_damping"))


@dataclass(frozen=True)
class WatchdogSettings:
    """``timeout_s``: time without a valid master sample after which the slave holds, ≤
    :data:`MAX_WATCHDOG_S`."""

    PATH: ClassVar[str] = "controller.watchdog"
    timeout_s: float = MAX_WATCHDOG_S

    def __post_init__(self) -> None:
        _check_signs(self, self.PATH, ("timeout_s",))
        if self.timeout_s > MAX_WATCHDOG_S:
            _fail(f"{self.PATH}.timeout_s must be ≤ {MAX_WATCHDOG_S} s (50 ms), got {self.timeout_s}")


@dataclass(frozen=True)
class GripperSettings:
    """The gripper, on an arm that has one (:mod:`retarget.gripper`): ``button`` — the stylus's second
    button commands it (true; force feedback is then switched by the master's ``f`` key) or keeps
    toggling force feedback (false); ``mode`` — "toggle" (a press flips open/closed) or "hold" (closed
    while held)."""

    PATH: ClassVar[str] = "controller.gripper"
    button: bool = True
    mode: str = "toggle"

    def __post_init__(self) -> None:
        if self.mode not in GRIPPER_MODES:
            _fail(f"{self.PATH}.mode must be one of {', '.join(GRIPPER_MODES)}, got {self.mode!r}")


@dataclass(frozen=True)
class ControllerSettings:
    """Every tunable of one control cycle (SI units); the tree is drawn in the module docstring."""

    dt: float = 0.001
    retarget: RetargetSettings = field(default_factory=RetargetSettings)
    ik: IKSettings = field(default_factory=IKSettings)
    smoothing: SmoothingSettings = field(default_factory=SmoothingSettings)
    contact: ContactSettings = field(default_factory=ContactSettings)
    torque: TorqueSettings = field(default_factory=TorqueSettings)
    force: ForceSettings = field(default_factory=ForceSettings)
    master: MasterSettings = field(default_factory=MasterSettings)
    watchdog: WatchdogSettings = field(default_factory=WatchdogSettings)
    gripper: GripperSettings = field(default_factory=GripperSettings)

    def __post_init__(self) -> None:
        if not MIN_DT_S <= self.dt <= MAX_DT_S:
            _fail(f"controller.dt must be within [{MIN_DT_S}, {MAX_DT_S}] s, got {self.dt}")

    @classmethod
    def from_dict(cls, data: Any) -> ControllerSettings:
        """The defaults with ``data`` (a ``controller`` block) applied; see the module docstring."""
        return cls().with_overrides(data)

    def with_overrides(self, overrides: Any, retarget: dict[str, Any] | None = None) -> ControllerSettings:
        """A copy with ``overrides`` (nested blocks and/or :data:`FLAT_KEYS`) applied, and ``retarget``,
        a scenario's ``retarget`` block (flat keys too); ConfigurationError naming the first unknown,
        mistyped or out-of-range field, or a quantity given twice."""
        if not isinstance(overrides, dict):
            _fail(f"controller must be an object of settings, got {type(overrides).__name__}")
        nested: dict[str, Any] = {}
        given: dict[str, str] = {}  # canonical path → the key it was given as
        for key, value in (retarget or {}).items():
            _put(nested, given, FLAT_KEYS[key], value, f"retarget.{key}")
        for key, value in overrides.items():
            parts = FLAT_KEYS.get(key, (key,))
            if isinstance(value, dict) and len(parts) == 1:
                for inner, inner_value in value.items():
                    _put(nested, given, (key, inner), inner_value, f"controller.{key}.{inner}")
            else:
                _put(nested, given, parts, value, f"controller.{key}")
        return apply_overrides(self, nested, "controller")

    def to_dict(self) -> dict[str, Any]:
        """The whole tree as nested JSON-ready data (``from_dict(s.to_dict()) == s``)."""
        return _plain(self)


#: The flat keys of scenarios written before the tree, and where each now lives.
FLAT_KEYS: dict[str, tuple[str, ...]] = {
    "position_scale": ("retarget", "position_scale"),
    "rotation": ("retarget", "rotation"),
    "orientation_mode": ("retarget", "orientation_mode"),
    "conditioning_delay_s": ("retarget", "conditioning_delay_s"),
    "conditioning_time_constant_s": ("retarget", "conditioning_time_constant_s"),
    "ik_backend": ("ik", "backend"),
    "position_cost": ("ik", "position_cost"),
    "orientation_cost": ("ik", "orientation_cost"),
    "posture_cost": ("ik", "posture_cost"),
    "lm_damping": ("ik", "lm_damping"),
    "pose_gain": ("ik", "pose_gain"),
    "self_collision": ("ik", "self_collision"),
    "collision_safety_m": ("ik", "collision_safety_m"),
    "collision_influence_m": ("ik", "collision_influence_m"),
    "velocity_scale": ("smoothing", "velocity_scale"),
    "acceleration_scale": ("smoothing", "acceleration_scale"),
    "jerk_scale": ("smoothing", "jerk_scale"),
    "contact_touch_speed": ("contact", "touch_speed"),
    "contact_approach_rate": ("contact", "approach_rate"),
    "contact_stiffness": ("contact", "stiffness"),  # gone (GONE)
    "contact_max_penetration_m": ("contact", "max_penetration_m"),  # gone (GONE)
    "contact_force_rate": ("contact", "force_rate"),
    "derivative_on_reference": ("torque", "derivative_on_reference"),
    "force_scale": ("force", "scale"),
    "force_feedback": ("force", "feedback"),
    "force_rate_limit": ("force", "rate_limit"),
    "passivity": ("force", "passivity"),
    "use_wrist_sensor": ("force", "use_wrist_sensor"),
    "force_bandwidth_hz": ("force", "bandwidth_hz"),
    "force_tangential_scale": ("force", "tangential_scale"),
    "master_damping": ("master", "damping"),
    "watchdog_s": ("watchdog", "timeout_s"),
}


#: Settings that no longer exist, and what took their place.
GONE: dict[str, str] = {
    "controller.contact.stiffness": (
        "the press now follows the operator's force on the master's surface; its stiffness is "
        "controller.master.surface_stiffness (N/m)"
    ),
    "controller.contact.max_penetration_m": (
        "the press force is bounded by controller.contact.max_force_n (N), whatever the push"
    ),
}


def _put(nested: dict[str, Any], given: dict[str, str], parts: tuple[str, ...], value: Any, key: str) -> None:
    path = ".".join(parts)
    if path in given:
        _fail(f"controller.{path} is given twice, as {given[path]} and as {key}")
    given[path] = key
    node = nested
    for part in parts[:-1]:
        node = node.setdefault(part, {})
    node[parts[-1]] = value


def apply_overrides(node: Any, overrides: dict[str, Any], path: str) -> Any:
    """``node`` (a frozen settings dataclass) with ``overrides`` applied, each value checked against
    its field's type; nested settings recurse. ConfigurationError names ``path.field``."""
    hints = typing.get_type_hints(type(node))
    known = {f.name for f in dataclasses.fields(node)}
    values: dict[str, Any] = {}
    for name, value in overrides.items():
        if f"{path}.{name}" in GONE:
            _fail(f"{path}.{name} is gone: {GONE[f'{path}.{name}']}")
        if name not in known:
            _fail(f"{path}.{name} is not a setting; known: {', '.join(sorted(known))}")
        current = getattr(node, name)
        if dataclasses.is_dataclass(current):
            if not isinstance(value, dict):
                _fail(f"{path}.{name} must be an object, got {value!r}")
            values[name] = apply_overrides(current, value, f"{path}.{name}")
        else:
            values[name] = _coerce(hints[name], value, f"{path}.{name}")
    return dataclasses.replace(node, **values)


def _coerce(hint: Any, value: Any, name: str) -> Any:
    """``value`` as the type ``hint`` names (bool, int, float, str, a tuple of those or of rows, or
    one of those | None); ConfigurationError naming the field otherwise."""
    options = typing.get_args(hint) if isinstance(hint, types.UnionType) else (hint,)
    if value is None:
        if type(None) in options:
            return None
        _fail(f"{name} may not be null")
    kind = next(o for o in options if o is not type(None))
    origin = typing.get_origin(kind) or kind
    if kind is bool:
        if not isinstance(value, bool):
            _fail(f"{name} must be true or false, got {value!r}")
        return value
    if kind is int:
        if isinstance(value, bool) or not isinstance(value, int):
            _fail(f"{name} must be an integer, got {value!r}")
        return value
    if kind is float:
        if isinstance(value, bool) or not isinstance(value, int | float) or not math.isfinite(value):
            _fail(f"{name} must be a finite number, got {value!r}")
        return float(value)
    if kind is str:
        if not isinstance(value, str):
            _fail(f"{name} must be a string, got {value!r}")
        return value
    if origin is tuple:
        if not isinstance(value, list | tuple | np.ndarray):
            _fail(f"{name} must be a list, got {value!r}")
        inner = typing.get_args(kind)[0]
        return tuple(_coerce(inner, v, f"{name}[{i}]") for i, v in enumerate(value))
    raise TypeError(f"no coercion for {kind!r}")  # a settings field of a type this builder lacks


def _plain(node: Any) -> Any:
    if dataclasses.is_dataclass(node):
        return {f.name: _plain(getattr(node, f.name)) for f in dataclasses.fields(node)}
    if isinstance(node, tuple):
        return [_plain(v) for v in node]
    return node

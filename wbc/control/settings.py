"""Controller settings: one flat, documented set of defaults, overridable from a scenario's ``controller``."""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from retarget import DEFAULT_POSITION_SCALE, OPERATOR_BEHIND_ROBOT


@dataclass(frozen=True)
class ControllerSettings:
    """Every tunable of one control cycle (SI units).

    Retargeting: ``position_scale`` (slave m per master m), ``rotation`` (Touch → robot base),
    ``orientation_mode`` ("full", "position" or "tool_axis"). IK: costs of the tool pose and of the
    posture regularisation, Levenberg–Marquardt damping, collision safety/influence distances, and
    ``ik_backend``: "native" only (:class:`wbc.ik.native.NativeIK`, the compiled solver, which also runs
    tasks written in Python); the key stays accepted for old scenarios, and "python" is refused.
    Limits: factors on the module velocity limits, on the torque-feasible accelerations and on the
    jerk of a brake. Force: ``force_scale`` (master
    N per slave N; default the inverse of the position scale), passivity on/off, whether the wrench
    comes from the wrist sensor or is estimated from joint torques. ``watchdog_s``: time without a
    valid master sample after which the slave holds.
    """

    dt: float = 0.001
    position_scale: float = DEFAULT_POSITION_SCALE
    rotation: tuple[tuple[float, ...], ...] = tuple(tuple(row) for row in OPERATOR_BEHIND_ROBOT)
    orientation_mode: str = "full"
    position_cost: float = 1.0
    orientation_cost: float = 0.5
    posture_cost: float = 1e-3
    lm_damping: float = 1.0
    pose_gain: float = 0.25
    conditioning_delay_s: float = 0.002
    conditioning_time_constant_s: float = 0.001
    contact_touch_speed: float = 0.01
    contact_approach_rate: float = 5.0
    contact_stiffness: float = 800.0
    contact_max_penetration_m: float = 0.01
    contact_force_rate: float = 60.0
    force_bandwidth_hz: float = 15.0
    force_tangential_scale: float = 0.5
    master_damping: float = 1.0
    ik_backend: str = "native"
    self_collision: bool = True
    collision_safety_m: float = 0.01
    collision_influence_m: float = 0.05
    velocity_scale: float = 1.0
    acceleration_scale: float = 1.0
    jerk_scale: float = 1.0
    derivative_on_reference: bool = True
    force_scale: float = 1.0 / DEFAULT_POSITION_SCALE
    force_feedback: bool = True
    force_rate_limit: float = 50.0
    passivity: bool = True
    use_wrist_sensor: bool = True
    watchdog_s: float = 0.05

    def __post_init__(self) -> None:
        for f in dataclasses.fields(self):
            value = getattr(self, f.name)
            if isinstance(value, float) and not math.isfinite(value):
                raise ValueError(f"controller.{f.name} must be finite, got {value}")
        positive = (
            "dt",
            "position_scale",
            "velocity_scale",
            "acceleration_scale",
            "jerk_scale",
            "watchdog_s",
            "pose_gain",
        )
        for name in positive:
            if getattr(self, name) <= 0:
                raise ValueError(f"controller.{name} must be positive, got {getattr(self, name)}")
        if self.pose_gain > 1.0:
            raise ValueError(f"controller.pose_gain must be in (0, 1], got {self.pose_gain}")
        for name in (
            "position_cost",
            "orientation_cost",
            "posture_cost",
            "lm_damping",
            "force_scale",
            "conditioning_delay_s",
            "conditioning_time_constant_s",
            "contact_touch_speed",
            "contact_approach_rate",
            "contact_stiffness",
            "contact_max_penetration_m",
            "contact_force_rate",
            "force_bandwidth_hz",
            "force_tangential_scale",
            "master_damping",
        ):
            if getattr(self, name) < 0:
                raise ValueError(f"controller.{name} must be non-negative, got {getattr(self, name)}")
        if self.orientation_mode not in ("full", "position", "tool_axis"):
            raise ValueError(
                f"controller.orientation_mode must be full, position or tool_axis, got "
                f"{self.orientation_mode!r}"
            )
        if self.ik_backend == "python":
            raise ValueError(
                'controller.ik_backend "python" is gone: custom tasks now run on the compiled solver; '
                'drop the key or set it to "native"'
            )
        if self.ik_backend != "native":
            raise ValueError(f"controller.ik_backend must be native, got {self.ik_backend!r}")
        if not 0 <= self.collision_safety_m < self.collision_influence_m:
            raise ValueError("controller: need 0 ≤ collision_safety_m < collision_influence_m")
        rotation = np.asarray(self.rotation, dtype=float)
        if rotation.shape != (3, 3):
            raise ValueError(f"controller.rotation must be 3×3, got shape {rotation.shape}")

    @property
    def rotation_matrix(self) -> np.ndarray:
        return np.array(self.rotation, dtype=float)

    def with_overrides(self, overrides: dict[str, Any]) -> ControllerSettings:
        """A copy with ``overrides`` applied; ValueError naming an unknown or mistyped key."""
        known = {f.name: f for f in dataclasses.fields(self)}
        values: dict[str, Any] = {}
        for key, value in overrides.items():
            if key not in known:
                raise ValueError(
                    f"controller.{key} is not a controller setting; known: {', '.join(sorted(known))}"
                )
            current = getattr(self, key)
            if isinstance(current, bool):
                if not isinstance(value, bool):
                    raise ValueError(f"controller.{key} must be true or false, got {value!r}")
            elif isinstance(current, float):
                if isinstance(value, bool) or not isinstance(value, int | float):
                    raise ValueError(f"controller.{key} must be a number, got {value!r}")
                value = float(value)
            elif isinstance(current, str):
                if not isinstance(value, str):
                    raise ValueError(f"controller.{key} must be a string, got {value!r}")
            elif key == "rotation":
                value = tuple(tuple(float(x) for x in row) for row in value)
            values[key] = value
        return dataclasses.replace(self, **values)

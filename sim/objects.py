"""Things to pick up: free rigid bodies on the table, in the world only (the controller is not told).

An object is a primitive (``box``: full extents; ``sphere``: radius; ``cylinder``: radius, length along
its z) of ``mass_kg``, uniformly dense, at ``pos`` (m, base frame) with ``rotation``, and a sliding
``friction`` coefficient (MuJoCo's, against anything it touches: the larger of the two geoms' wins).
In the twin it is a body with a free joint (:func:`sim.world.scene_spec`), so gravity, the table and
the fingers move it; its pose is logged as ``objects_pos`` / ``objects_rot``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

OBJECT_SHAPES = {"box": 3, "sphere": 1, "cylinder": 2}


@dataclass(frozen=True)
class SceneObject:
    """One object (module docstring)."""

    name: str
    shape: str
    size: np.ndarray
    pos: np.ndarray
    mass_kg: float
    friction: float = 1.0
    rotation: np.ndarray = field(default_factory=lambda: np.eye(3))

    def __post_init__(self) -> None:
        if not self.name:
            raise ValueError("object name must not be empty")
        if self.shape not in OBJECT_SHAPES:
            raise ValueError(f"object {self.name!r}: type must be one of {sorted(OBJECT_SHAPES)}")
        size = np.asarray(self.size, dtype=float).reshape(-1)
        pos = np.asarray(self.pos, dtype=float)
        if size.size != OBJECT_SHAPES[self.shape] or not np.all(np.isfinite(size)) or np.any(size <= 0):
            raise ValueError(
                f"object {self.name!r}: a {self.shape} needs {OBJECT_SHAPES[self.shape]} sizes > 0"
            )
        if pos.shape != (3,) or not np.all(np.isfinite(pos)):
            raise ValueError(f"object {self.name!r}: pos must be 3 finite numbers")
        if not (math.isfinite(self.mass_kg) and self.mass_kg > 0):
            raise ValueError(f"object {self.name!r}: mass_kg must be > 0, got {self.mass_kg}")
        if not (math.isfinite(self.friction) and self.friction > 0):
            raise ValueError(f"object {self.name!r}: friction must be > 0, got {self.friction}")
        for name, value in (("size", size), ("pos", pos), ("rotation", np.asarray(self.rotation, float))):
            value.setflags(write=False)
            object.__setattr__(self, name, value)

    @property
    def inertia(self) -> tuple[float, float, float]:
        """Its principal moments of inertia about its centre (kg·m², its own axes), uniformly dense: a box
        m(b² + c²)/12 …, a sphere 2/5 m r², a cylinder m(3r² + l²)/12 across and m r²/2 along its axis."""
        m, s = self.mass_kg, self.size
        if self.shape == "box":
            x, y, z = s**2
            return (m * (y + z) / 12, m * (x + z) / 12, m * (x + y) / 12)
        if self.shape == "sphere":
            return (0.4 * m * s[0] ** 2,) * 3
        across = m * (3 * s[0] ** 2 + s[1] ** 2) / 12
        return (across, across, m * s[0] ** 2 / 2)

    @property
    def mujoco_size(self) -> list[float]:
        """MuJoCo's size of its geom: half extents, (radius,) or (radius, half length)."""
        s = self.size
        if self.shape == "box":
            return list(s / 2)
        return [s[0], 0.0, 0.0] if self.shape == "sphere" else [s[0], s[1] / 2, 0.0]

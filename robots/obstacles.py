"""Obstacles: primitives in the robot base frame, shared by the IK (coal) and the simulator (MuJoCo)."""

from __future__ import annotations

import dataclasses
from collections.abc import Iterable
from dataclasses import dataclass, field
from typing import Literal

import numpy as np

Shape = Literal["box", "sphere", "cylinder", "capsule"]
_SIZE_LENGTH = {"box": 3, "sphere": 1, "cylinder": 2, "capsule": 2}


@dataclass(frozen=True)
class Obstacle:
    """A primitive in the robot base frame (m).

    ``size``: box — full extents (x, y, z); sphere — (radius,); cylinder and capsule — (radius,
    length), the axis along the obstacle's z. ``rotation`` orients the primitive (3×3).
    A keep-out obstacle (``contact=False``) is avoided by every link; a contact obstacle may be
    touched by the tool tip, while the other links still avoid it.

    ``known`` and ``model_offset`` say what the controller is told of it: nothing (``known=False``: it is
    in the world only), or the obstacle displaced by ``model_offset`` (m, a model error). The world
    always holds it where it is (:func:`as_modelled` gives the controller's copy).

    ``mount``: the surface the arm's base stands on (the table). The links the first joint alone turns,
    about its axis normal to the mount, keep their height over it, so they are not kept off it (a base
    housing sits on its table; a conservative collision model's may even reach into it).
    """

    name: str
    shape: Shape
    pos: np.ndarray
    size: np.ndarray
    rotation: np.ndarray = field(default_factory=lambda: np.eye(3))
    contact: bool = False
    known: bool = True
    model_offset: np.ndarray = field(default_factory=lambda: np.zeros(3))
    mount: bool = False

    def __post_init__(self) -> None:
        if not self.name:
            raise ValueError("obstacle name must not be empty")
        if self.shape not in _SIZE_LENGTH:
            raise ValueError(
                f"obstacle {self.name!r}: shape must be one of {sorted(_SIZE_LENGTH)}, got {self.shape!r}"
            )
        pos = np.asarray(self.pos, dtype=float)
        size = np.asarray(self.size, dtype=float).reshape(-1)
        rot = np.asarray(self.rotation, dtype=float)
        if pos.shape != (3,) or not np.all(np.isfinite(pos)):
            raise ValueError(f"obstacle {self.name!r}: pos must be 3 finite numbers, got {self.pos!r}")
        if size.size != _SIZE_LENGTH[self.shape] or not np.all(np.isfinite(size)) or np.any(size <= 0):
            raise ValueError(
                f"obstacle {self.name!r}: a {self.shape} needs {_SIZE_LENGTH[self.shape]} positive sizes,"
                f" got {self.size!r}"
            )
        if (
            rot.shape != (3, 3)
            or not np.allclose(rot @ rot.T, np.eye(3), atol=1e-6)
            or np.linalg.det(rot) < 0
        ):
            raise ValueError(f"obstacle {self.name!r}: rotation must be a proper 3×3 rotation matrix")
        offset = np.asarray(self.model_offset, dtype=float)
        if offset.shape != (3,) or not np.all(np.isfinite(offset)):
            raise ValueError(
                f"obstacle {self.name!r}: model_offset must be 3 finite numbers (m), "
                f"got {self.model_offset!r}"
            )
        for name, value in (("pos", pos), ("size", size), ("rotation", rot), ("model_offset", offset)):
            value.setflags(write=False)
            object.__setattr__(self, name, value)

    def signed_distance(self, point: np.ndarray) -> tuple[float, np.ndarray]:
        """The signed distance (m) from ``point`` (base frame) to the surface — negative inside — and
        the unit outward normal there (base frame): the gradient of the distance, pointing from the
        closest surface point to ``point`` outside and out of the obstacle inside."""
        local = self.rotation.T @ (np.asarray(point, dtype=float) - self.pos)
        if self.shape == "box":
            distance, normal = _box_distance(local, self.size / 2)
        elif self.shape == "sphere":
            distance, normal = _round_distance(local, self.size[0])
        elif self.shape == "capsule":
            half = self.size[1] / 2
            axis = np.array([0.0, 0.0, min(max(local[2], -half), half)])
            distance, normal = _round_distance(local - axis, self.size[0])
        else:
            distance, normal = _cylinder_distance(local, self.size[0], self.size[1] / 2)
        return distance, self.rotation @ normal


def as_modelled(obstacles: Iterable[Obstacle]) -> tuple[Obstacle, ...]:
    """The controller's copy of ``obstacles``: the known ones, each where it is believed to be (moved by
    its ``model_offset``), with nothing left to hide."""
    return tuple(
        dataclasses.replace(o, pos=o.pos + o.model_offset, model_offset=np.zeros(3))
        for o in obstacles
        if o.known
    )


def _round_distance(local: np.ndarray, radius: float) -> tuple[float, np.ndarray]:
    """Distance to a sphere of ``radius`` about the origin (a capsule once its axis point is removed)."""
    norm = float(np.linalg.norm(local))
    normal = local / norm if norm > 0 else np.array([0.0, 0.0, 1.0])
    return norm - radius, normal


def _box_distance(local: np.ndarray, half: np.ndarray) -> tuple[float, np.ndarray]:
    """Distance to an axis-aligned box of half extents ``half`` about the origin (in 2 or 3 dimensions)."""
    excess = np.abs(local) - half
    sign = np.where(local < 0, -1.0, 1.0)
    outside = np.maximum(excess, 0.0)
    norm = float(np.linalg.norm(outside))
    if norm > 0:
        return norm, sign * outside / norm
    axis = int(np.argmax(excess))  # inside: the nearest face
    normal = np.zeros(local.size)
    normal[axis] = sign[axis]
    return float(excess[axis]), normal


def _cylinder_distance(local: np.ndarray, radius: float, half: float) -> tuple[float, np.ndarray]:
    """Distance to a cylinder of ``radius`` and half length ``half`` along z about the origin: a box
    in (radial, axial) coordinates."""
    radial = float(np.hypot(local[0], local[1]))
    direction = local[:2] / radial if radial > 0 else np.array([1.0, 0.0])
    distance, (n_radial, n_axial) = _box_distance(np.array([radial, local[2]]), np.array([radius, half]))
    if radial == 0.0 and n_radial < 0:
        n_radial = 0.0
    return distance, np.array([n_radial * direction[0], n_radial * direction[1], n_axial])

"""A mesh's enclosing box: what a description's collision meshes become for the controller and the twin.

The IK's distance kernel and its velocity dampers work on primitives (one GJK call per pair; the
look-ahead check covers a box face turning about its witness point), so a link drawn as a mesh is
given the oriented box that holds all its vertices: its axes are the vertices' principal directions
(the right singular vectors of v − c, c the centroid, made right-handed), its extent along each axis
the vertices' full range there. A robot link is long along one axis and round across it, so the
principal axes are its own and the box hugs it; for the UR5's links it keeps every housing within
a few centimetres of its mesh.
"""

from __future__ import annotations

import struct
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pinocchio as pin


@dataclass(frozen=True)
class Box:
    """A box in its mesh's frame: ``rotation`` (columns: its axes), ``center`` and full ``size`` (m)."""

    rotation: np.ndarray
    center: np.ndarray
    size: np.ndarray


def stl_vertices(path: Path) -> np.ndarray:
    """The vertices (n × 3, as written) of a binary STL file."""
    data = Path(path).read_bytes()
    if data[:5] == b"solid" and b"facet" in data[:1024]:
        raise ValueError(f"{path}: an ASCII STL; only binary STL meshes are read")
    (count,) = struct.unpack("<I", data[80:84])
    facets = np.frombuffer(
        data[84 : 84 + 50 * count], dtype=np.dtype([("n", "<f4", 3), ("v", "<f4", (3, 3)), ("a", "<u2")])
    )
    return facets["v"].reshape(-1, 3).astype(float)


def enclosing_box(vertices: np.ndarray) -> Box:
    """The module docstring's box around ``vertices`` (n × 3)."""
    centroid = vertices.mean(axis=0)
    axes = np.linalg.svd(vertices - centroid, full_matrices=False)[2].T
    if np.linalg.det(axes) < 0:
        axes[:, 2] *= -1.0
    local = (vertices - centroid) @ axes
    low, high = local.min(axis=0), local.max(axis=0)
    return Box(axes, centroid + axes @ ((low + high) / 2), high - low)


def box_urdf(box: Box, rotation: np.ndarray, translation: np.ndarray) -> str:
    """The URDF ``<collision>`` of ``box`` (in its mesh's frame, which ``rotation`` and ``translation``
    place in the link's)."""
    center = rotation @ box.center + translation
    rpy = pin.rpy.matrixToRpy(rotation @ box.rotation)

    def text(values: np.ndarray) -> str:
        return " ".join(repr(float(v)) for v in values)

    return (
        f'<collision><origin xyz="{text(center)}" rpy="{text(rpy)}"/>'
        f'<geometry><box size="{text(box.size)}"/></geometry></collision>'
    )

"""Unit quaternions (w, x, y, z) as plain floats: conversions to and from rotation matrices, slerp."""

from __future__ import annotations

import math

import numpy as np

#: A unit quaternion (w, x, y, z) as floats.
Quaternion = tuple[float, float, float, float]


def from_matrix(r: np.ndarray) -> np.ndarray:
    """Unit quaternion (w, x, y, z) of rotation matrix ``r`` (Shepperd's method)."""
    trace = r[0, 0] + r[1, 1] + r[2, 2]
    candidates = (trace, r[0, 0], r[1, 1], r[2, 2])
    k = int(np.argmax(candidates))
    if k == 0:
        s = 2.0 * math.sqrt(1.0 + trace)
        q = (0.25 * s, (r[2, 1] - r[1, 2]) / s, (r[0, 2] - r[2, 0]) / s, (r[1, 0] - r[0, 1]) / s)
    elif k == 1:
        s = 2.0 * math.sqrt(1.0 + r[0, 0] - r[1, 1] - r[2, 2])
        q = ((r[2, 1] - r[1, 2]) / s, 0.25 * s, (r[0, 1] + r[1, 0]) / s, (r[0, 2] + r[2, 0]) / s)
    elif k == 2:
        s = 2.0 * math.sqrt(1.0 + r[1, 1] - r[0, 0] - r[2, 2])
        q = ((r[0, 2] - r[2, 0]) / s, (r[0, 1] + r[1, 0]) / s, 0.25 * s, (r[1, 2] + r[2, 1]) / s)
    else:
        s = 2.0 * math.sqrt(1.0 + r[2, 2] - r[0, 0] - r[1, 1])
        q = ((r[1, 0] - r[0, 1]) / s, (r[0, 2] + r[2, 0]) / s, (r[1, 2] + r[2, 1]) / s, 0.25 * s)
    return np.array(q) / math.sqrt(sum(c * c for c in q))


def to_matrix(q: Quaternion, out: np.ndarray) -> np.ndarray:
    """Rotation matrix of unit quaternion (w, x, y, z), into ``out``."""
    w, x, y, z = q
    out[0, 0], out[0, 1], out[0, 2] = 1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)
    out[1, 0], out[1, 1], out[1, 2] = 2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)
    out[2, 0], out[2, 1], out[2, 2] = 2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)
    return out


def slerp(q0: Quaternion, q1: Quaternion, theta: float, sin_theta: float, s: float) -> Quaternion:
    """Spherical interpolation q(s) = [sin((1−s)θ)·q0 + sin(sθ)·q1] / sin θ, cos θ = q0·q1 ≥ 0."""
    if theta < 1e-9:
        return q0
    a = math.sin((1.0 - s) * theta) / sin_theta
    b = math.sin(s * theta) / sin_theta
    return (q0[0] * a + q1[0] * b, q0[1] * a + q1[1] * b, q0[2] * a + q1[2] * b, q0[3] * a + q1[3] * b)

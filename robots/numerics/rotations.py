"""How far a 3×3 matrix is from a proper rotation — the one check every stage uses on rotations."""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

#: The defect below which a configured rotation (a scenario's, a setting's) counts as proper.
ROTATION_TOLERANCE = 1e-6


def rotation_defect(rotation: np.ndarray | Sequence[float]) -> float:
    """max(max |RᵀR − I|, |det R − 1|): zero for a proper rotation, small for a near one, inf if any
    entry is not finite. ``rotation`` is a 3×3 array or its nine entries row-major.

    Written out on the nine entries (columns c0, c1, c2; det = c0 · (c1 × c2)) because it runs on
    every master sample, packet and task target, and numpy's small-matrix calls cost microseconds.
    """
    values = rotation.ravel().tolist() if isinstance(rotation, np.ndarray) else list(rotation)
    a, b, c, d, e, f, g, h, i = values
    if not math.isfinite(a + b + c + d + e + f + g + h + i):
        return math.inf
    det = a * (e * i - f * h) - b * (d * i - f * g) + c * (d * h - e * g)
    return max(
        abs(a * a + d * d + g * g - 1.0),
        abs(b * b + e * e + h * h - 1.0),
        abs(c * c + f * f + i * i - 1.0),
        abs(a * b + d * e + g * h),
        abs(a * c + d * f + g * i),
        abs(b * c + e * f + h * i),
        abs(det - 1.0),
    )

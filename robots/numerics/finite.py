"""The finiteness test the per-cycle code runs on its small arrays (states, forces, wrenches)."""

from __future__ import annotations

import math

import numpy as np


def all_finite(x: np.ndarray) -> bool:
    """True iff no entry of the 1-D array ``x`` is NaN or ±inf.

    Exact, and on a few entries several times cheaper than ``np.all(np.isfinite(x))``: one
    conversion to floats, then a C-level loop, instead of a temporary array and a reduction.
    """
    return all(map(math.isfinite, x.tolist()))

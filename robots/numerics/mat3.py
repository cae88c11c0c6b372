"""3×3 matrices and 3-vectors as plain Python floats, for the per-cycle Python code.

A matrix is its nine entries row-major, ``(a00, a01, a02, a10, …, a22)``; a vector its three entries.
On these sizes one numpy call costs about as much as the whole product written out, so the loop's
small rotation and vector algebra is done here and written into numpy buffers once at the end.

``robots/numerics/mat3.hpp`` is the same algebra for the compiled kernels; where both have an
operation (``transpose``, ``matvec``, and ``robots.numerics.rotations.rotation_defect``) it is written
with the same float operations in the same order, and tests/test_mat3.py holds the two to the same
floats, bit for bit.
"""

from __future__ import annotations

from collections.abc import Sequence

Mat3 = tuple[float, float, float, float, float, float, float, float, float]
Vec3 = tuple[float, float, float]


def transpose(a: Sequence[float]) -> Mat3:
    """Aᵀ."""
    a0, a1, a2, a3, a4, a5, a6, a7, a8 = a
    return (a0, a3, a6, a1, a4, a7, a2, a5, a8)


def matvec(a: Sequence[float], v: Sequence[float]) -> Vec3:
    """A · v."""
    a0, a1, a2, a3, a4, a5, a6, a7, a8 = a
    x, y, z = v
    return (a0 * x + a1 * y + a2 * z, a3 * x + a4 * y + a5 * z, a6 * x + a7 * y + a8 * z)

"""3×3 matrices and 3-vectors as plain Python floats, for the per-cycle code.

A matrix is its nine entries row-major, ``(a00, a01, a02, a10, …, a22)``; a vector its three entries.
On these sizes one numpy call costs about as much as the whole product written out, so the loop's
small rotation and vector algebra is done here and written into numpy buffers once at the end.
"""

from __future__ import annotations

from collections.abc import Sequence

Mat3 = tuple[float, float, float, float, float, float, float, float, float]
Vec3 = tuple[float, float, float]

IDENTITY: Mat3 = (1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0)


def matmul(a: Sequence[float], b: Sequence[float]) -> Mat3:
    """A · B."""
    a0, a1, a2, a3, a4, a5, a6, a7, a8 = a
    b0, b1, b2, b3, b4, b5, b6, b7, b8 = b
    return (
        a0 * b0 + a1 * b3 + a2 * b6,
        a0 * b1 + a1 * b4 + a2 * b7,
        a0 * b2 + a1 * b5 + a2 * b8,
        a3 * b0 + a4 * b3 + a5 * b6,
        a3 * b1 + a4 * b4 + a5 * b7,
        a3 * b2 + a4 * b5 + a5 * b8,
        a6 * b0 + a7 * b3 + a8 * b6,
        a6 * b1 + a7 * b4 + a8 * b7,
        a6 * b2 + a7 * b5 + a8 * b8,
    )


def transpose(a: Sequence[float]) -> Mat3:
    """Aᵀ."""
    a0, a1, a2, a3, a4, a5, a6, a7, a8 = a
    return (a0, a3, a6, a1, a4, a7, a2, a5, a8)


def matvec(a: Sequence[float], v: Sequence[float]) -> Vec3:
    """A · v."""
    a0, a1, a2, a3, a4, a5, a6, a7, a8 = a
    x, y, z = v
    return (a0 * x + a1 * y + a2 * z, a3 * x + a4 * y + a5 * z, a6 * x + a7 * y + a8 * z)


def orthonormalize(r: Sequence[float]) -> Mat3:
    """Nearest rotation to a near-rotation X by two Björck steps X ← X (3I − XᵀX) / 2.

    Each step squares the defect, so a 1e-4 defect ends below 1e-15.
    """
    a, b, c, d, e, f, g, h, i = r
    for _ in range(2):
        # W = (3I − XᵀX) / 2, symmetric; then X ← X W.
        w00 = 1.5 - 0.5 * (a * a + d * d + g * g)
        w11 = 1.5 - 0.5 * (b * b + e * e + h * h)
        w22 = 1.5 - 0.5 * (c * c + f * f + i * i)
        w01 = -0.5 * (a * b + d * e + g * h)
        w02 = -0.5 * (a * c + d * f + g * i)
        w12 = -0.5 * (b * c + e * f + h * i)
        a, b, c, d, e, f, g, h, i = (
            a * w00 + b * w01 + c * w02,
            a * w01 + b * w11 + c * w12,
            a * w02 + b * w12 + c * w22,
            d * w00 + e * w01 + f * w02,
            d * w01 + e * w11 + f * w12,
            d * w02 + e * w12 + f * w22,
            g * w00 + h * w01 + i * w02,
            g * w01 + h * w11 + i * w12,
            g * w02 + h * w12 + i * w22,
        )
    return (a, b, c, d, e, f, g, h, i)

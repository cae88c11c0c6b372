"""One set of 3×3 operations: robots/numerics/mat3.hpp (through robots/numerics/_mat3_kernel.cpp,
bound as it is) gives the same floats as robots/numerics/mat3.py and
robots.numerics.rotations.rotation_defect, bit for bit, wherever both sides have an operation, on
random inputs of every scale; its own operations agree with numpy."""

from __future__ import annotations

import math

import numpy as np
import pinocchio as pin

from robots.numerics import _mat3_kernel, mat3
from robots.numerics.rotations import ROTATION_TOLERANCE, rotation_defect

RNG = np.random.default_rng(2085)


def random_entries(count: int) -> list[tuple[float, ...]]:
    """``count`` random 9-tuples: rotations, near-rotations and plain matrices, scaled from 1e-3 to 1e3,
    with some exact zeros and signs, so rounding happens everywhere."""
    cases = []
    for _ in range(count):
        kind = RNG.integers(4)
        if kind == 0:
            matrix = pin.exp3(RNG.normal(size=3) * 2.0)
        elif kind == 1:
            matrix = pin.exp3(RNG.normal(size=3)) + RNG.normal(size=(3, 3)) * 10.0 ** RNG.uniform(-12, -2)
        elif kind == 2:
            matrix = RNG.normal(size=(3, 3)) * 10.0 ** RNG.uniform(-3, 3)
        else:
            matrix = np.where(RNG.random((3, 3)) < 0.3, 0.0, RNG.normal(size=(3, 3)))
        cases.append(tuple(matrix.ravel().tolist()))
    return cases


MATRICES = random_entries(2000)
VECTORS = [tuple((RNG.normal(size=3) * 10.0 ** RNG.uniform(-3, 3)).tolist()) for _ in MATRICES]


def test_the_shared_operations_give_the_same_floats_bit_for_bit() -> None:
    """transpose, matvec and rotation_defect: Python floats and C++ doubles, compared with ==."""
    for a, v in zip(MATRICES, VECTORS, strict=True):
        assert _mat3_kernel.transpose(a) == list(mat3.transpose(a))
        assert _mat3_kernel.matvec(a, v) == list(mat3.matvec(a, v))
        assert _mat3_kernel.rotation_defect(a) == rotation_defect(a)


def test_rotation_defect_is_infinite_for_non_finite_entries_on_both_sides() -> None:
    for bad in (math.nan, math.inf, -math.inf):
        for index in range(9):
            entries = list(np.eye(3).ravel())
            entries[index] = bad
            assert _mat3_kernel.rotation_defect(entries) == rotation_defect(entries) == math.inf


def test_the_compiled_operations_agree_with_numpy() -> None:
    """matmul to rounding (both within a few ulp of the exact sums of three products), and
    orthonormalize: for a near-rotation it lands on the nearest rotation (the polar factor, from numpy's
    SVD) to 1e-12 and is a rotation to 1e-13."""
    for a, b in zip(MATRICES, MATRICES[1:], strict=False):
        expected = np.array(a).reshape(3, 3) @ np.array(b).reshape(3, 3)
        scale = np.abs(np.array(a)).max() * np.abs(np.array(b)).max()
        np.testing.assert_allclose(
            np.array(_mat3_kernel.matmul(a, b)).reshape(3, 3), expected, rtol=0, atol=1e-14 * scale
        )
    for _ in range(200):
        rotation = pin.exp3(RNG.normal(size=3) * 2.0)
        near = rotation + RNG.normal(size=(3, 3)) * 1e-4
        u, _, vt = np.linalg.svd(near)
        cleaned = np.array(_mat3_kernel.orthonormalize(tuple(near.ravel()))).reshape(3, 3)
        np.testing.assert_allclose(cleaned, u @ vt, atol=1e-12)
        assert rotation_defect(cleaned) < 1e-13


def test_store_pose_accepts_exactly_what_the_python_checks_accept() -> None:
    """FrameTask.set_target's compiled check and copy: on the random matrices (rotations, near-rotations
    across the tolerance, plain matrices) and positions, and on malformed input (shapes, NaN, inf,
    strings), it stores iff ``check_vector`` and ``check_rotation`` pass, and then stores what they return
    (position, Rᵀ); refused, it writes nothing."""
    from robots.configuration import check_vector
    from tasks.task import check_rotation

    def python_accepts(position, rotation) -> bool:
        try:
            with np.errstate(over="ignore"):  # 1e200² overflows: that is the check
                check_vector(position, 3)
            check_rotation(rotation)
        except (ValueError, TypeError):
            return False
        return True

    malformed = [
        ([0.0, 0.0], np.eye(3)),
        ([0.0, 0.0, 0.0, 0.0], np.eye(3)),
        ([math.nan, 0.0, 0.0], np.eye(3)),
        ([1e200, 0.0, 0.0], np.eye(3)),
        ([0.0, 0.0, 0.0], np.eye(2)),
        ([0.0, 0.0, 0.0], np.eye(3).ravel()),
        ("abc", np.eye(3)),
        ([0.0, 0.0, 0.0], [["a"] * 3] * 3),
        ([0, 1, 2], np.eye(3, dtype=int)),
    ]
    cases = [(np.array(v), np.array(m).reshape(3, 3)) for m, v in zip(MATRICES, VECTORS, strict=True)]
    accepted = 0
    for position, rotation in cases + malformed:
        out_p, out_r = np.full(3, 7.0), np.full((3, 3), 7.0)
        stored = _mat3_kernel.store_pose(position, rotation, out_p, out_r, ROTATION_TOLERANCE)
        assert stored == python_accepts(position, rotation), (position, rotation)
        if stored:
            accepted += 1
            np.testing.assert_array_equal(out_p, np.asarray(position, dtype=float))
            np.testing.assert_array_equal(out_r, np.asarray(rotation, dtype=float).T)
        else:
            assert np.all(out_p == 7.0) and np.all(out_r == 7.0)
    assert 400 < accepted < len(cases)  # both sides of the tolerance are exercised

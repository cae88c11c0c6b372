"""The small numerics every stage shares: 3×3 matrix algebra in one set (``mat3.py`` for Python,
``mat3.hpp`` for the kernels, held to the same floats by ``_mat3_kernel``), unit quaternions, how far
a matrix is from a rotation, and the finite-number check. Imports nothing of the package."""

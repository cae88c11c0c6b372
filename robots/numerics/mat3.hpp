// 3×3 matrices and 3-vectors for the compiled kernels. A matrix is its nine entries row-major, a vector its
// three entries. The operations robots/numerics/mat3.py (transpose, matvec) and robots.numerics.rotations (rotation_defect)
// also have are written with the same float operations in the same order, and tests/test_mat3.py holds the
// two sides to the same floats, bit for bit, through robots/numerics/_mat3_kernel.cpp.
#pragma once

#include <array>
#include <cmath>

namespace mat3 {

using Mat3 = std::array<double, 9>;
using Vec3 = std::array<double, 3>;

/// A · B.
inline Mat3 matmul(const double* a, const double* b) {
  return {a[0] * b[0] + a[1] * b[3] + a[2] * b[6], a[0] * b[1] + a[1] * b[4] + a[2] * b[7],
          a[0] * b[2] + a[1] * b[5] + a[2] * b[8], a[3] * b[0] + a[4] * b[3] + a[5] * b[6],
          a[3] * b[1] + a[4] * b[4] + a[5] * b[7], a[3] * b[2] + a[4] * b[5] + a[5] * b[8],
          a[6] * b[0] + a[7] * b[3] + a[8] * b[6], a[6] * b[1] + a[7] * b[4] + a[8] * b[7],
          a[6] * b[2] + a[7] * b[5] + a[8] * b[8]};
}

/// Aᵀ.
inline Mat3 transpose(const double* a) { return {a[0], a[3], a[6], a[1], a[4], a[7], a[2], a[5], a[8]}; }

/// A · v.
inline Vec3 matvec(const double* a, const double* v) {
  return {a[0] * v[0] + a[1] * v[1] + a[2] * v[2], a[3] * v[0] + a[4] * v[1] + a[5] * v[2],
          a[6] * v[0] + a[7] * v[1] + a[8] * v[2]};
}

/// Nearest rotation to a near-rotation X by two Björck steps X ← X (3I − XᵀX) / 2.
inline Mat3 orthonormalize(const double* r) {
  double a = r[0], b = r[1], c = r[2], d = r[3], e = r[4], f = r[5], g = r[6], h = r[7], i = r[8];
  for (int step = 0; step < 2; ++step) {
    const double w00 = 1.5 - 0.5 * (a * a + d * d + g * g);
    const double w11 = 1.5 - 0.5 * (b * b + e * e + h * h);
    const double w22 = 1.5 - 0.5 * (c * c + f * f + i * i);
    const double w01 = -0.5 * (a * b + d * e + g * h);
    const double w02 = -0.5 * (a * c + d * f + g * i);
    const double w12 = -0.5 * (b * c + e * f + h * i);
    const Mat3 x = {a * w00 + b * w01 + c * w02, a * w01 + b * w11 + c * w12, a * w02 + b * w12 + c * w22,
                    d * w00 + e * w01 + f * w02, d * w01 + e * w11 + f * w12, d * w02 + e * w12 + f * w22,
                    g * w00 + h * w01 + i * w02, g * w01 + h * w11 + i * w12, g * w02 + h * w12 + i * w22};
    a = x[0], b = x[1], c = x[2], d = x[3], e = x[4], f = x[5], g = x[6], h = x[7], i = x[8];
  }
  return {a, b, c, d, e, f, g, h, i};
}

/// max(max |RᵀR − I|, |det R − 1|): zero for a proper rotation, inf if an entry is not finite.
inline double rotation_defect(const double* r) {
  const double a = r[0], b = r[1], c = r[2], d = r[3], e = r[4], f = r[5], g = r[6], h = r[7], i = r[8];
  if (!std::isfinite(a + b + c + d + e + f + g + h + i)) return INFINITY;
  const double det = a * (e * i - f * h) - b * (d * i - f * g) + c * (d * h - e * g);
  const double terms[] = {std::abs(a * a + d * d + g * g - 1.0), std::abs(b * b + e * e + h * h - 1.0),
                          std::abs(c * c + f * f + i * i - 1.0), std::abs(a * b + d * e + g * h),
                          std::abs(a * c + d * f + g * i),       std::abs(b * c + e * f + h * i),
                          std::abs(det - 1.0)};
  double worst = 0.0;
  for (double t : terms) worst = t > worst ? t : worst;
  return worst;
}

}  // namespace mat3

// The retargeter's per-sample arithmetic (retarget/sample_gate.py and retarget/pose_retargeter.py document it),
// shared by its binding (retarget/_retarget_kernel.cpp) and the compiled control cycle
// (wbc/control/_cycle_kernel.cpp): the sample gate's checks, and the pose map from the stylus pose to the tool
// target — the anchor captured at engagement and the map while following.

#pragma once

#include <algorithm>
#include <cmath>

#include "robots/numerics/mat3.hpp"

namespace retarget {

/// Why a sample is refused (retarget.sample_gate.Rejection by member name), or ADMITTED.
enum Rejection : int { kAdmitted, kNonFinite, kOutOfRange, kBadRotation, kStale, kDuplicate };

/// retarget.alignment.OrientationMode by member name.
enum Mode : int { kFull, kPosition, kToolAxis };

constexpr double kParallelEps = 1e-12;  // below this |a × b|², a swing is the identity or a half turn

/// The first reason to refuse a sample, in the gate's order: non-finite, out of range, bad rotation,
/// older than the last accepted, as old as it. ``p`` (3), ``r`` (9, row-major), ``j`` (3): the stylus
/// position, rotation and base joint angles.
inline int rejection(double t, double last_t, const double* p, const double* r, const double* j,
                     double max_position_norm, double max_joint_angle, double rotation_tolerance,
                     bool check_rotation) {
  double sum_p = 0.0, sum_r = 0.0, sum_j = 0.0;
  for (int k = 0; k < 3; ++k) sum_p += p[k];
  for (int k = 0; k < 9; ++k) sum_r += r[k];
  for (int k = 0; k < 3; ++k) sum_j += j[k];
  // NaN and ±inf survive a sum (inf − inf is NaN); finite entries only overflow it past 1e308.
  if (!(std::isfinite(t) && std::isfinite(sum_p + sum_r + sum_j))) return kNonFinite;
  const double norm_sq = p[0] * p[0] + p[1] * p[1] + p[2] * p[2];
  const double joint = std::max(std::max(std::abs(j[0]), std::abs(j[1])), std::abs(j[2]));
  if (norm_sq > max_position_norm * max_position_norm || joint > max_joint_angle) return kOutOfRange;
  if (check_rotation && mat3::rotation_defect(r) > rotation_tolerance) return kBadRotation;
  if (t < last_t) return kStale;
  if (t == last_t) return kDuplicate;
  return kAdmitted;
}

/// The smallest rotation taking unit vector a to unit vector b (Rodrigues): with k = a × b, c = a·b,
/// R = I + [k]× + [k]×² / (1 + c); for b = −a the half turn R = 2 u uᵀ − I about a unit u ⟂ a.
inline mat3::Mat3 swing(const mat3::Vec3& a, const mat3::Vec3& b) {
  const mat3::Vec3 k = {a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]};
  const double c = a[0] * b[0] + a[1] * b[1] + a[2] * b[2];
  if (c < 0.0 && k[0] * k[0] + k[1] * k[1] + k[2] * k[2] < kParallelEps) {
    const mat3::Vec3 e = std::abs(a[0]) < 0.9 ? mat3::Vec3{1.0, 0.0, 0.0} : mat3::Vec3{0.0, 1.0, 0.0};
    mat3::Vec3 u = {a[1] * e[2] - a[2] * e[1], a[2] * e[0] - a[0] * e[2], a[0] * e[1] - a[1] * e[0]};
    const double norm = std::sqrt(u[0] * u[0] + u[1] * u[1] + u[2] * u[2]);
    for (double& x : u) x /= norm;
    mat3::Mat3 r;
    for (int i = 0; i < 3; ++i)
      for (int j = 0; j < 3; ++j) r[3 * i + j] = 2.0 * u[i] * u[j] - (i == j ? 1.0 : 0.0);
    return r;
  }
  const mat3::Mat3 kx = {0.0, -k[2], k[1], k[2], 0.0, -k[0], -k[1], k[0], 0.0};
  const mat3::Mat3 kx2 = mat3::matmul(kx.data(), kx.data());
  mat3::Mat3 r;
  for (int i = 0; i < 9; ++i) r[i] = kx[i] + kx2[i] / (1.0 + c);
  r[0] += 1.0, r[4] += 1.0, r[8] += 1.0;
  return r;
}

/// The anchor of an engagement into ``anchor`` (18): p_m0, p_s0, F = C R_s0 (row-major) and f = C z_s0 with
/// C = orth(R_m0)ᵀ R_rmᵀ, from the stylus pose (p_m0, R_m0), the alignment R_rm and the measured slave pose
/// (p_s0, R_s0). Factored so, the FULL map R_t = R_rm (R_m R_m0ᵀ) R_rmᵀ R_s0 costs two products per cycle.
inline void engage(const double* p, const double* r, const double* align, const double* slave_p0,
                   const double* slave_r0, double* anchor) {
  const mat3::Mat3 master_r0 = mat3::orthonormalize(r);
  const mat3::Mat3 c = mat3::matmul(mat3::transpose(master_r0.data()).data(), mat3::transpose(align).data());
  const mat3::Mat3 factor = mat3::matmul(c.data(), slave_r0);
  const double z0[] = {slave_r0[2], slave_r0[5], slave_r0[8]};
  const mat3::Vec3 axis_factor = mat3::matvec(c.data(), z0);
  std::copy_n(p, 3, anchor);
  std::copy_n(slave_p0, 3, anchor + 3);
  std::copy(factor.begin(), factor.end(), anchor + 6);
  std::copy(axis_factor.begin(), axis_factor.end(), anchor + 15);
}

/// The engaged target, into ``target_position`` (3) and ``target_rotation`` (9, row-major):
///
///     p_t = p_s0 + s · R_rm · (p_m − p_m0)
///     R_t = R_rm · orth(R_m) · F            FULL (F = R_m0ᵀ R_rmᵀ R_s0, captured at engagement)
///     R_t = R_s0                            POSITION
///     R_t = swing(z_s0, R_rm · orth(R_m) · f) · R_s0    TOOL_AXIS (f = R_m0ᵀ R_rmᵀ z_s0)
///
/// ``anchor`` holds p_m0, p_s0, F (row-major) and f: 18 values (see engage).
inline void follow(Mode mode, const double* p, const double* r, const double* anchor, const double* align,
                   double scale, const double* slave_r0, double* target_p, double* target_r) {
  const double* master_p0 = anchor;
  const double* slave_p0 = anchor + 3;
  const double* factor = anchor + 6;
  const double* axis_factor = anchor + 15;
  const double delta[] = {p[0] - master_p0[0], p[1] - master_p0[1], p[2] - master_p0[2]};
  const mat3::Vec3 mapped = mat3::matvec(align, delta);
  for (int k = 0; k < 3; ++k) target_p[k] = slave_p0[k] + scale * mapped[k];
  if (mode == kPosition) {
    std::copy_n(slave_r0, 9, target_r);
    return;
  }
  const mat3::Mat3 master_r = mat3::orthonormalize(r);
  const mat3::Mat3 aligned = mat3::matmul(align, master_r.data());  // R_rm · R_m
  if (mode == kToolAxis) {
    const mat3::Vec3 axis = mat3::matvec(aligned.data(), axis_factor);
    const mat3::Vec3 z0 = {slave_r0[2], slave_r0[5], slave_r0[8]};
    const mat3::Mat3 turn = swing(z0, axis);
    const mat3::Mat3 result = mat3::matmul(turn.data(), slave_r0);
    std::copy(result.begin(), result.end(), target_r);
    return;
  }
  const mat3::Mat3 result = mat3::matmul(aligned.data(), factor);
  std::copy(result.begin(), result.end(), target_r);
}

}  // namespace retarget

// The retargeter's per-sample arithmetic in C++ (retarget/sample_gate.py and retarget/pose_retargeter.py
// document it and call it): the sample gate's checks, and the pose map from the stylus pose to the tool
// target — the anchor captured at engagement and the map while following. One call each per cycle instead
// of some hundred Python float operations. The codes shared with Python (rejection reasons, orientation
// modes) are exported by name (py::enum_), so reordering an enum cannot remap them.

#include <pybind11/numpy.h>
#include <pybind11/pybind11.h>

#include <algorithm>
#include <cmath>
#include <string>

#include "robots/numerics/mat3.hpp"

namespace py = pybind11;

using Input = py::array_t<double, py::array::c_style | py::array::forcecast>;

namespace {

/// Why a sample is refused (retarget.sample_gate.Rejection by member name), or ADMITTED.
enum Rejection : int { kAdmitted, kNonFinite, kOutOfRange, kBadRotation, kStale, kDuplicate };

/// retarget.alignment.OrientationMode by member name.
enum Mode : int { kFull, kPosition, kToolAxis };

constexpr double kParallelEps = 1e-12;  // below this |a × b|², a swing is the identity or a half turn

const double* values(const Input& array, py::ssize_t size, const char* name) {
  if (array.size() != size)
    throw py::value_error(std::string(name) + " must have " + std::to_string(size) + " values");
  return array.data();
}

double* output(const py::array& array, py::ssize_t size, const char* name) {
  if (!py::isinstance<py::array_t<double>>(array) || !(array.flags() & py::array::c_style) ||
      array.size() != size)
    throw py::value_error(std::string(name) + " must be a C-contiguous float64 array of " + std::to_string(size) +
                          " values");
  return static_cast<double*>(py::reinterpret_borrow<py::array>(array).mutable_data());
}

/// The first reason to refuse a sample, in the gate's order: non-finite, out of range, bad rotation,
/// older than the last accepted, as old as it.
int rejection(double t, double last_t, const Input& position_in, const Input& rotation_in, const Input& joints_in,
              double max_position_norm, double max_joint_angle, double rotation_tolerance, bool check_rotation) {
  const double* p = values(position_in, 3, "position");
  const double* r = values(rotation_in, 9, "rotation");
  const double* j = values(joints_in, 3, "joint_angles");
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
mat3::Mat3 swing(const mat3::Vec3& a, const mat3::Vec3& b) {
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
void engage(const Input& position_in, const Input& rotation_in, const Input& alignment_in,
            const Input& slave_position_in, const Input& slave_rotation_in, const py::array& anchor_out) {
  const double* p = values(position_in, 3, "position");
  const double* r = values(rotation_in, 9, "rotation");
  const double* align = values(alignment_in, 9, "alignment rotation");
  const double* slave_p0 = values(slave_position_in, 3, "slave position");
  const double* slave_r0 = values(slave_rotation_in, 9, "slave rotation");
  double* anchor = output(anchor_out, 18, "anchor");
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
void follow(Mode mode, const Input& position_in, const Input& rotation_in, const Input& anchor_in,
            const Input& alignment_in, double scale, const Input& slave_rotation_in, const py::array& position_out,
            const py::array& rotation_out) {
  const double* p = values(position_in, 3, "position");
  const double* r = values(rotation_in, 9, "rotation");
  const double* anchor = values(anchor_in, 18, "anchor");
  const double* align = values(alignment_in, 9, "alignment rotation");
  const double* slave_r0 = values(slave_rotation_in, 9, "slave rotation");
  double* target_p = output(position_out, 3, "target position");
  double* target_r = output(rotation_out, 9, "target rotation");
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

/// swing(a, b) into ``out`` (3×3): for tests and callers of the rotation alone.
void swing_into(const Input& a_in, const Input& b_in, const py::array& out) {
  const double* a = values(a_in, 3, "a");
  const double* b = values(b_in, 3, "b");
  const mat3::Mat3 r = swing({a[0], a[1], a[2]}, {b[0], b[1], b[2]});
  std::copy(r.begin(), r.end(), output(out, 9, "out"));
}

}  // namespace

PYBIND11_MODULE(_retarget_kernel, m) {
  m.doc() = "The retargeter's per-sample arithmetic (retarget/pose_retargeter.py documents it).";
  // The codes shared with Python, by name: retarget.sample_gate and retarget.pose_retargeter look each
  // one up by its name.
  py::enum_<Rejection>(m, "Rejection", "What rejection returns: ADMITTED, or Rejection by member name.")
      .value("ADMITTED", kAdmitted)
      .value("NON_FINITE", kNonFinite)
      .value("OUT_OF_RANGE", kOutOfRange)
      .value("BAD_ROTATION", kBadRotation)
      .value("STALE", kStale)
      .value("DUPLICATE", kDuplicate);
  py::enum_<Mode>(m, "OrientationMode", "retarget.alignment.OrientationMode by member name.")
      .value("FULL", kFull)
      .value("POSITION", kPosition)
      .value("TOOL_AXIS", kToolAxis);
  m.def("rejection", &rejection, py::arg("t"), py::arg("last_t"), py::arg("position"), py::arg("rotation"),
        py::arg("joint_angles"), py::arg("max_position_norm"), py::arg("max_joint_angle"),
        py::arg("rotation_tolerance"), py::arg("check_rotation"));
  m.def("engage", &engage, py::arg("position"), py::arg("rotation"), py::arg("alignment"),
        py::arg("slave_position"), py::arg("slave_rotation"), py::arg("anchor"));
  m.def("follow", &follow, py::arg("mode"), py::arg("position"), py::arg("rotation"), py::arg("anchor"),
        py::arg("alignment"), py::arg("scale"), py::arg("slave_rotation"), py::arg("target_position"),
        py::arg("target_rotation"));
  m.def("swing", &swing_into, py::arg("a"), py::arg("b"), py::arg("out"),
        "The smallest rotation taking unit vector a to unit vector b, into out (3×3).");
}

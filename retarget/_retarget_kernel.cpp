// The retargeter's per-sample arithmetic, compiled: the binding of retarget/retarget.hpp (retarget/sample_gate.py
// and retarget/pose_retargeter.py document it and call it). One call each per cycle instead of some hundred
// Python float operations. The codes shared with Python (rejection reasons, orientation modes) are exported
// by name (py::enum_), so reordering an enum cannot remap them.

#include <pybind11/numpy.h>
#include <pybind11/pybind11.h>

#include <string>

#include "retarget/retarget.hpp"

namespace py = pybind11;
using namespace retarget;

using Input = py::array_t<double, py::array::c_style | py::array::forcecast>;

namespace {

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

int rejection_of(double t, double last_t, const Input& position_in, const Input& rotation_in,
                 const Input& joints_in, double max_position_norm, double max_joint_angle,
                 double rotation_tolerance, bool check_rotation) {
  return rejection(t, last_t, values(position_in, 3, "position"), values(rotation_in, 9, "rotation"),
                   values(joints_in, 3, "joint_angles"), max_position_norm, max_joint_angle, rotation_tolerance,
                   check_rotation);
}

void engage_into(const Input& position_in, const Input& rotation_in, const Input& alignment_in,
                 const Input& slave_position_in, const Input& slave_rotation_in, const py::array& anchor_out) {
  engage(values(position_in, 3, "position"), values(rotation_in, 9, "rotation"),
         values(alignment_in, 9, "alignment rotation"), values(slave_position_in, 3, "slave position"),
         values(slave_rotation_in, 9, "slave rotation"), output(anchor_out, 18, "anchor"));
}

void follow_into(Mode mode, const Input& position_in, const Input& rotation_in, const Input& anchor_in,
                 const Input& alignment_in, double scale, const Input& slave_rotation_in,
                 const py::array& position_out, const py::array& rotation_out) {
  follow(mode, values(position_in, 3, "position"), values(rotation_in, 9, "rotation"),
         values(anchor_in, 18, "anchor"), values(alignment_in, 9, "alignment rotation"), scale,
         values(slave_rotation_in, 9, "slave rotation"), output(position_out, 3, "target position"),
         output(rotation_out, 9, "target rotation"));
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
  m.def("rejection", &rejection_of, py::arg("t"), py::arg("last_t"), py::arg("position"), py::arg("rotation"),
        py::arg("joint_angles"), py::arg("max_position_norm"), py::arg("max_joint_angle"),
        py::arg("rotation_tolerance"), py::arg("check_rotation"));
  m.def("engage", &engage_into, py::arg("position"), py::arg("rotation"), py::arg("alignment"),
        py::arg("slave_position"), py::arg("slave_rotation"), py::arg("anchor"));
  m.def("follow", &follow_into, py::arg("mode"), py::arg("position"), py::arg("rotation"), py::arg("anchor"),
        py::arg("alignment"), py::arg("scale"), py::arg("slave_rotation"), py::arg("target_position"),
        py::arg("target_rotation"));
  m.def("swing", &swing_into, py::arg("a"), py::arg("b"), py::arg("out"),
        "The smallest rotation taking unit vector a to unit vector b, into out (3×3).");
}

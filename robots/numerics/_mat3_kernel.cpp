// robots/numerics/mat3.hpp bound for Python as it is, so that tests/test_mat3.py can hold it to robots/numerics/mat3.py and
// robots.numerics.rotations (bit for bit where both sides have an operation) and to numpy. Each function takes and
// returns the entries as Python floats: a matrix its nine entries row-major, a vector its three.
//
// And one function for the run time: store_pose, a task target's check and copy in one call (tasks.FrameTask.set_target
// takes a target every control cycle, and the same check on Python floats costs several times the whole IK step's
// Python overhead).

#include <pybind11/numpy.h>
#include <pybind11/pybind11.h>
#include <pybind11/stl.h>

#include <cmath>


#include "robots/numerics/mat3.hpp"

namespace py = pybind11;

namespace {

using Mat3 = mat3::Mat3;
using Vec3 = mat3::Vec3;

using Input = py::array_t<double, py::array::c_style | py::array::forcecast>;
using Output = py::array_t<double, py::array::c_style>;

/// If ``position`` is 3 numbers with a finite square sum (robots.configuration.check_vector's test) and
/// ``rotation`` 3×3 with rotation_defect ≤ ``tolerance`` (tasks.task.check_rotation's), write position into
/// ``position_out`` (3,) and Rᵀ into ``rotation_t_out`` (3, 3) and return true; else write nothing and return
/// false (the caller's own checks then say what is wrong).
bool store_pose(const py::object& position, const py::object& rotation, Output& position_out,
                Output& rotation_t_out, double tolerance) {
  const Input p = Input::ensure(position), r = Input::ensure(rotation);
  if (!p || !r) {
    PyErr_Clear();
    return false;
  }
  if (p.ndim() != 1 || p.shape(0) != 3 || r.ndim() != 2 || r.shape(0) != 3 || r.shape(1) != 3) return false;
  if (position_out.size() != 3 || rotation_t_out.size() != 9) throw std::invalid_argument("store_pose: bad outputs");
  const double* x = p.data();
  const double* m = r.data();
  if (!std::isfinite(x[0] * x[0] + x[1] * x[1] + x[2] * x[2]) || !(mat3::rotation_defect(m) <= tolerance))
    return false;
  double* xo = position_out.mutable_data();
  for (int i = 0; i < 3; ++i) xo[i] = x[i];
  const mat3::Mat3 t = mat3::transpose(m);
  double* ro = rotation_t_out.mutable_data();
  for (int i = 0; i < 9; ++i) ro[i] = t[i];
  return true;
}

}  // namespace

PYBIND11_MODULE(_mat3_kernel, m) {
  m.doc() = "robots/numerics/mat3.hpp, bound as it is (for tests/test_mat3.py), and a pose target's check and copy.";
  m.def("matmul", [](const Mat3& a, const Mat3& b) { return mat3::matmul(a.data(), b.data()); });
  m.def("transpose", [](const Mat3& a) { return mat3::transpose(a.data()); });
  m.def("matvec", [](const Mat3& a, const Vec3& v) { return mat3::matvec(a.data(), v.data()); });
  m.def("orthonormalize", [](const Mat3& r) { return mat3::orthonormalize(r.data()); });
  m.def("rotation_defect", [](const Mat3& r) { return mat3::rotation_defect(r.data()); });
  m.def("store_pose", &store_pose, py::arg("position"), py::arg("rotation"), py::arg("position_out"),
        py::arg("rotation_t_out"), py::arg("tolerance"),
        "Check a pose target and copy it (position, Rᵀ) into the outputs; False (nothing written) unless valid.");
}

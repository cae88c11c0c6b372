// robots/numerics/mat3.hpp bound for Python as it is, so that tests/test_mat3.py can hold it to robots/numerics/mat3.py and
// robots.numerics.rotations (bit for bit where both sides have an operation) and to numpy. Each function takes and
// returns the entries as Python floats: a matrix its nine entries row-major, a vector its three.

#include <pybind11/pybind11.h>
#include <pybind11/stl.h>


#include "robots/numerics/mat3.hpp"

namespace py = pybind11;

namespace {

using Mat3 = mat3::Mat3;
using Vec3 = mat3::Vec3;

}  // namespace

PYBIND11_MODULE(_mat3_kernel, m) {
  m.doc() = "robots/numerics/mat3.hpp, bound as it is (for tests/test_mat3.py).";
  m.def("matmul", [](const Mat3& a, const Mat3& b) { return mat3::matmul(a.data(), b.data()); });
  m.def("transpose", [](const Mat3& a) { return mat3::transpose(a.data()); });
  m.def("matvec", [](const Mat3& a, const Vec3& v) { return mat3::matvec(a.data(), v.data()); });
  m.def("orthonormalize", [](const Mat3& r) { return mat3::orthonormalize(r.data()); });
  m.def("rotation_defect", [](const Mat3& r) { return mat3::rotation_defect(r.data()); });
}

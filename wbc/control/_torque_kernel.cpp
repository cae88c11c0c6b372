// The torque layer's per-cycle law, compiled: the binding of wbc/control/torque_kernel.hpp
// (wbc/control/torque.py wraps it and documents the law and its choices).

#include "wbc/control/torque_kernel.hpp"

using namespace wbc_torque;


PYBIND11_MODULE(_torque_kernel, m) {
  m.doc() = "The torque layer's per-cycle law (wbc/control/torque.py documents it).";
  m.attr("BAD_STATE") = static_cast<int>(kBadState);
  m.attr("BAD_REFERENCE") = static_cast<int>(kBadReference);
  m.attr("SATURATED") = static_cast<int>(kSaturated);
  py::class_<TorqueKernel>(m, "TorqueKernel")
      .def(py::init<const std::string&, double, const Array&, const Array&, const Array&, const Array&,
                    const Array&, const Array&, bool, bool, bool, bool, bool, bool, double>(),
           py::arg("model_text"), py::arg("dt"), py::arg("kp"), py::arg("ki"), py::arg("kd"), py::arg("limit"),
           py::arg("integral_bound"), py::arg("viscous_friction"), py::arg("gravity"), py::arg("acceleration"),
           py::arg("coriolis"), py::arg("friction"), py::arg("integral"), py::arg("derivative_on_reference"),
           py::arg("integral_zone"))
      .def("bind_outputs", &TorqueKernel::bind_outputs)
      .def("reset", &TorqueKernel::reset)
      .def("integral_state", &TorqueKernel::integral_state)
      .def("set_integrating", &TorqueKernel::set_integrating)
      .def("set_extra_inertia", static_cast<void (TorqueKernel::*)(int, double, const Array&, const Array&)>(&TorqueKernel::set_extra_inertia), py::arg("joint"), py::arg("mass"),
           py::arg("lever"), py::arg("rotational"))
      .def("compute", static_cast<int (TorqueKernel::*)(const Array&, const Array&, const Array&, const Array&, const Array&)>(&TorqueKernel::compute))
      .def("feedforward", static_cast<int (TorqueKernel::*)(const Array&, const Array&, const Array&)>(&TorqueKernel::feedforward))
      .def("inverse_dynamics", &TorqueKernel::inverse_dynamics)
      .def("acceleration_bounds", static_cast<double (TorqueKernel::*)(const Array&, const Array&, double, double, const py::array&)>(&TorqueKernel::acceleration_bounds))
      .def("gravity", &TorqueKernel::gravity)
      .def(
          "capsule", [](TorqueKernel& kernel) { return py::capsule(&kernel, kCapsuleName); },
          "This kernel as a pointer for the compiled cycle (wbc/control/_cycle_kernel.cpp), which keeps its "
          "owner alive.");
}

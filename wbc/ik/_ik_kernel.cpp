// The differential IK, compiled: the binding of wbc/ik/ik_kernel.hpp (wbc/ik/native.py wraps it;
// wbc/ik/differential.py documents the QP).

#include "wbc/ik/ik_kernel.hpp"

using namespace wbc_ik;


PYBIND11_MODULE(_ik_kernel, m) {
  m.doc() = "The differential IK, compiled (use it through wbc.ik.native.NativeIK).";
  // The codes shared with Python, by name: wbc.ik.native looks each one up by its name.
  py::enum_<Status>(m, "Status", "The outcome of a step (IKStatus by member name).")
      .value("SOLVED", kSolved)
      .value("INFEASIBLE", kInfeasible)
      .value("SOLVER_FAILED", kSolverFailed)
      .value("NON_FINITE", kNonFinite);
  py::enum_<TaskKind>(m, "TaskKind", "The built-in tasks by class name, and Custom: rows filled in Python.")
      .value("FrameTask", kFrame)
      .value("PositionTask", kPosition)
      .value("OrientationTask", kOrientation)
      .value("PostureTask", kPosture)
      .value("DampingTask", kDamping)
      .value("Custom", kCustomTask);
  py::enum_<LimitKind>(m, "LimitKind", "The built-in box limits by class name, and Custom: a box filled in Python.")
      .value("VelocityLimit", kVelocity)
      .value("ConfigurationLimit", kConfiguration)
      .value("AccelerationLimit", kAcceleration)
      .value("Custom", kCustomLimit);
  py::enum_<ShapeKind>(m, "ShapeKind", "The collision primitives by coal class name.")
      .value("Box", kBox)
      .value("Sphere", kSphere)
      .value("Cylinder", kCylinder)
      .value("Capsule", kCapsule);
  py::class_<IKKernel>(m, "IKKernel")
      .def(py::init<const std::string&, double, double, int, int, double, double>(), py::arg("model_text"),
           py::arg("regularization"), py::arg("eps_abs"), py::arg("warm_iterations"),
           py::arg("cold_iterations"), py::arg("primal_infeasibility"), py::arg("active_tolerance"))
      .def_property_readonly("nv", &IKKernel::nv)
      .def("add_frame_task", &IKKernel::add_frame_task)
      .def("add_joint_task", &IKKernel::add_joint_task)
      .def("add_custom_task", &IKKernel::add_custom_task)
      .def("set_task_weights", &IKKernel::set_task_weights)
      .def("add_limit", &IKKernel::add_limit)
      .def("add_custom_limit", &IKKernel::add_custom_limit)
      .def("add_inequality_rows", &IKKernel::add_inequality_rows)
      .def("add_geometry", &IKKernel::add_geometry)
      .def("set_collision", &IKKernel::set_collision)
      .def("finalize", &IKKernel::finalize)
      .def("reset", &IKKernel::reset)
      .def("bind_outputs", &IKKernel::bind_outputs)
      .def("solve", &IKKernel::solve, py::arg("q"), py::arg("dt"), py::arg("integrate") = false)
      .def(
          "capsule", [](IKKernel& kernel) { return py::capsule(&kernel, kCapsuleName); },
          "This kernel as a pointer for the compiled cycle (wbc/control/_cycle_kernel.cpp), which keeps its "
          "owner alive.")
      .def("compute_qp", &IKKernel::compute_qp)
      .def("row_pairs", &IKKernel::row_pairs)
      .def_property_readonly("fallback_reason", &IKKernel::fallback_reason);
}

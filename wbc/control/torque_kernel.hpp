// The torque layer's per-cycle law in C++, a class shared by its binding (wbc/control/_torque_kernel.cpp, which
// wbc/control/torque.py wraps and documents) and the compiled control cycle (wbc/control/_cycle_kernel.cpp,
// which calls the very instance a TorqueController built, through the pointer TorqueKernel.capsule hands it).
//
//     τ = sat( K_P e + K_D ė + τ_ff + K_I ∫e dt ),   τ_ff = rnea(q, q̇, q̈_ref) + B q̇_ref,   e = q_ref − q
//
// with ė = q̇_ref − q̇ (or −q̇), the model terms switched off by passing v = 0 (Coriolis), a = 0
// (acceleration) or a zero-gravity copy of the model, the anti-windup of the module docstring (conditional
// integration, an integration zone, a clamp on ∫e) and the bad-input rules (non-finite state: gravity at
// the last good q; non-finite reference: PD + gravity about the last good reference, integrator frozen).
// One call per cycle instead of one Python statement per joint and term: 1–2 µs instead of 17.

#pragma once

#include <pybind11/numpy.h>
#include <pybind11/pybind11.h>

#include <algorithm>
#include <cmath>
#include <string>

#include <pinocchio/algorithm/crba.hpp>
#include <pinocchio/algorithm/rnea.hpp>
#include <pinocchio/multibody/data.hpp>
#include <pinocchio/multibody/model.hpp>
#include <pinocchio/serialization/model.hpp>

namespace wbc_torque {

namespace py = pybind11;
namespace pin = pinocchio;

using Vector = Eigen::VectorXd;
using Array = py::array_t<double, py::array::c_style>;
using BoolArray = py::array_t<bool, py::array::c_style>;
using ConstMap = Eigen::Map<const Vector>;


/// The name of the capsule that hands a TorqueKernel to the compiled cycle.
constexpr const char* kCapsuleName = "wbc.control.TorqueKernel";

/// Bits of what compute / feedforward return: what the cycle met (wbc.control.torque.TorqueCounters).
enum CycleFlags : int { kBadState = 1, kBadReference = 2, kSaturated = 4 };

/// x is finite if x·x is: a NaN or ±inf makes it non-finite (so does an absurd |x| > 1e154, refused too).
bool finite(const ConstMap& x) { return std::isfinite(x.squaredNorm()); }

class TorqueKernel {
 public:
  TorqueKernel(const std::string& model_text, double dt, const Array& kp, const Array& ki, const Array& kd,
               const Array& limit, const Array& integral_bound, const Array& viscous_friction, bool gravity,
               bool acceleration, bool coriolis, bool friction, bool integral, bool derivative_on_reference,
               double integral_zone)
      : dt_(dt),
        gravity_(gravity),
        acceleration_(acceleration),
        coriolis_(coriolis),
        integral_(integral),
        derivative_on_reference_(derivative_on_reference),
        zone_(integral_zone) {
    model_.loadFromString(model_text);
    n_ = model_.nv;
    if (model_.nq != n_) throw std::invalid_argument("the torque kernel supports joints with nq = nv only");
    no_gravity_ = model_;
    no_gravity_.gravity.setZero();
    base_inertias_ = model_.inertias;
    data_ = pin::Data(model_);
    data_no_gravity_ = pin::Data(no_gravity_);
    kp_ = vector(kp, "kp");
    ki_ = integral ? vector(ki, "ki") : Vector::Zero(n_);
    kd_ = vector(kd, "kd");
    limit_ = vector(limit, "limit");
    bound_ = vector(integral_bound, "integral_bound");
    viscous_friction_ = vector(viscous_friction, "viscous_friction");
    friction_ = friction ? viscous_friction_ : Vector::Zero(n_);
    zeros_ = Vector::Zero(n_);
    model_tau_ = last_q_ = last_q_ref_ = bias_ = budget_ = shape_ = Vector::Zero(n_);
    reset();
  }

  void bind_outputs(const py::array& tau, const py::array& saturated) {
    if (!py::isinstance<Array>(tau) || !(tau.flags() & py::array::c_style) || tau.size() != n_ ||
        !py::isinstance<BoolArray>(saturated) || !(saturated.flags() & py::array::c_style) ||
        saturated.size() != n_)
      throw std::invalid_argument("tau and saturated must be C-contiguous float64 and bool arrays of nv values");
    tau_out_ = py::reinterpret_borrow<Array>(tau);
    saturated_out_ = py::reinterpret_borrow<BoolArray>(saturated);
  }

  void reset() {
    integral_state_ = Vector::Zero(n_);
    has_good_state_ = has_good_reference_ = false;
    if (saturated_out_.size() == n_) std::fill_n(saturated_out_.mutable_data(), n_, false);
  }

  /// Whether the integrator may change (it holds its value while not): off while a contact holds the
  /// tool back, so that it never winds up against the contact.
  void set_integrating(bool integrating) { integrating_ = integrating; }

  /// Add to joint ``joint``'s body (beyond what the model was built with) a rigid body of ``mass`` (kg)
  /// centred at ``lever`` (m, joint frame) with rotational inertia ``rotational`` about that centre
  /// (row-major 3×3, kg·m²): a payload estimated online. A massless body removes it again.
  void set_extra_inertia(int joint, double mass, const Array& lever, const Array& rotational) {
    if (joint < 1 || joint >= model_.njoints) throw py::value_error("joint must index a moving joint");
    if (!(std::isfinite(mass) && mass >= 0.0)) throw py::value_error("mass must be finite and >= 0");
    if (lever.size() != 3 || rotational.size() != 9) throw py::value_error("lever needs 3 values, rotational 9");
    const Eigen::Vector3d c(lever.data()[0], lever.data()[1], lever.data()[2]);
    const Eigen::Matrix3d inertia = Eigen::Map<const Eigen::Matrix<double, 3, 3, Eigen::RowMajor>>(rotational.data());
    set_extra_inertia(joint, pin::Inertia(mass, c, inertia));
  }

  /// set_extra_inertia of a checked joint and a spatial inertia (a caller in C++).
  void set_extra_inertia(int joint, const pin::Inertia& extra) {
    model_.inertias[joint] = base_inertias_[joint] + extra;
    no_gravity_.inertias[joint] = model_.inertias[joint];
  }

  int nv() const { return n_; }

  /// The last cycle's torque (the bound output, nv values).
  const double* torque() const { return tau_out_.data(); }

  /// ∫e dt per joint (rad·s).
  Array integral_state() const {
    Array out(n_);
    std::copy_n(integral_state_.data(), n_, out.mutable_data());
    return out;
  }

  /// One cycle of the law into the bound outputs; returns its CycleFlags.
  int compute(const Array& q_in, const Array& dq_in, const Array& q_ref_in, const Array& dq_ref_in,
              const Array& ddq_ref_in) {
    return compute(view(q_in, "q").data(), view(dq_in, "dq").data(), view(q_ref_in, "q_ref").data(),
                   view(dq_ref_in, "dq_ref").data(), view(ddq_ref_in, "ddq_ref").data());
  }

  /// compute on nv values each (a caller in C++).
  int compute(const double* q_in, const double* dq_in, const double* q_ref_in, const double* dq_ref_in,
              const double* ddq_ref_in) {
    const ConstMap q(q_in, n_), dq(dq_in, n_), q_ref_given(q_ref_in, n_), dq_ref_given(dq_ref_in, n_),
        ddq_ref_given(ddq_ref_in, n_);
    if (!(finite(q) && finite(dq))) return kBadState | safe_hold();
    last_q_ = q;
    has_good_state_ = true;
    int flags = 0;
    bool integrate = integral_ && integrating_;
    const double *q_ref = q_ref_given.data(), *dq_ref = dq_ref_given.data(), *ddq_ref = ddq_ref_given.data();
    if (!(finite(q_ref_given) && finite(dq_ref_given) && finite(ddq_ref_given))) {
      flags |= kBadReference;
      if (!has_good_reference_) last_q_ref_ = q;
      q_ref = last_q_ref_.data();
      dq_ref = ddq_ref = zeros_.data();
      integrate = false;
    } else {
      last_q_ref_ = q_ref_given;
      has_good_reference_ = true;
    }
    const Vector& model = model_terms(q, coriolis_ ? dq.data() : zeros_.data(), ddq_ref);
    double* tau = tau_out();
    bool* saturated = saturated_out_.mutable_data();
    for (int i = 0; i < n_; ++i) {
      const double e = q_ref[i] - q[i];
      const double feedforward = model[i] + friction_[i] * dq_ref[i];
      const double damping = kd_[i] * ((derivative_on_reference_ ? dq_ref[i] : 0.0) - dq[i]);
      double x = integral_state_[i];
      const double u = kp_[i] * e + damping + feedforward + ki_[i] * x;
      const double t = clip(u, limit_[i]);
      tau[i] = t;
      // Anti-windup: integrate unless e pushes a saturated output further out, and only inside the zone
      // or when unwinding; then clamp |∫e|.
      if (integrate) {
        if ((u - t) * e <= 0.0 && (std::abs(e) <= zone_ || e * x < 0.0)) x += e * dt_;
        integral_state_[i] = clip(x, bound_[i]);
      }
      saturated[i] = t != u;
      if (t != u) flags |= kSaturated;
    }
    return flags;
  }

  /// τ_ff = rnea(q, q̇_ref, q̈_ref) + B q̇_ref, saturated, into the bound outputs (Coriolis on the
  /// reference velocity, as HEBI's own dynamics compensation); returns its CycleFlags.
  int feedforward(const Array& q_in, const Array& dq_ref_in, const Array& ddq_ref_in) {
    return feedforward(view(q_in, "q").data(), view(dq_ref_in, "dq_ref").data(),
                       view(ddq_ref_in, "ddq_ref").data());
  }

  /// feedforward on nv values each (a caller in C++).
  int feedforward(const double* q_in, const double* dq_ref_in, const double* ddq_ref_in) {
    const ConstMap q(q_in, n_), dq_ref_given(dq_ref_in, n_), ddq_ref_given(ddq_ref_in, n_);
    if (!finite(q)) return kBadState | safe_hold();
    last_q_ = q;
    has_good_state_ = true;
    int flags = 0;
    const double *dq_ref = dq_ref_given.data(), *ddq_ref = ddq_ref_given.data();
    if (!(finite(dq_ref_given) && finite(ddq_ref_given))) {
      flags |= kBadReference;
      dq_ref = ddq_ref = zeros_.data();
    }
    const Vector& model = model_terms(q, coriolis_ ? dq_ref : zeros_.data(), ddq_ref);
    double* tau = tau_out();
    bool* saturated = saturated_out_.mutable_data();
    for (int i = 0; i < n_; ++i) {
      const double u = model[i] + friction_[i] * dq_ref[i];
      tau[i] = clip(u, limit_[i]);
      saturated[i] = tau[i] != u;
      if (tau[i] != u) flags |= kSaturated;
    }
    return flags;
  }

  /// τ_model = rnea(q, q̇, q̈) + B q̇ with every model term, into ``out`` (the contact estimator's model).
  void inverse_dynamics(const Array& q_in, const Array& dq_in, const Array& ddq_in, const py::array& out) {
    const ConstMap q = view(q_in, "q"), dq = view(dq_in, "dq"), ddq = view(ddq_in, "ddq");
    Eigen::Map<Vector>(writable(out), n_) = pin::rnea(model_, data_, q, dq, ddq) + viscous_friction_.cwiseProduct(dq);
  }

  /// Per-joint acceleration bounds a (rad/s²) that the modules' torque can give at (q, q̇) with a share of
  /// their peak torque, into ``out`` (wbc/control/torque.py, TorqueController.acceleration_bounds):
  ///
  ///     h = rnea(q, q̇, 0) + B q̇,   b_j = share τ_j − |h_j|,   w_j = max(b_j, 0) / M_jj,
  ///     s = min(1, min_j b_j / Σ_i |M_ji| w_i),   a_j = max(s w_j, floor τ_j / M_jj)
  ///
  /// so that every q̈ with |q̈_i| ≤ s w_i needs |M q̈ + h|_j ≤ share τ_j. Returns s.
  double acceleration_bounds(const Array& q_in, const Array& dq_in, double share, double floor,
                             const py::array& out) {
    return acceleration_bounds(view(q_in, "q").data(), view(dq_in, "dq").data(), share, floor, writable(out));
  }

  /// acceleration_bounds on nv values each, into ``a`` (a caller in C++).
  double acceleration_bounds(const double* q_in, const double* dq_in, double share, double floor, double* a) {
    const ConstMap q(q_in, n_), dq(dq_in, n_);
    pin::crba(model_, data_, q);
    data_.M.triangularView<Eigen::StrictlyLower>() = data_.M.transpose().triangularView<Eigen::StrictlyLower>();
    bias_ = pin::rnea(model_, data_, q, dq, zeros_) + viscous_friction_.cwiseProduct(dq);
    for (int j = 0; j < n_; ++j) {
      budget_[j] = share * limit_[j] - std::abs(bias_[j]);
      shape_[j] = std::max(budget_[j], 0.0) / data_.M(j, j);
    }
    double scale = 1.0;
    for (int j = 0; j < n_; ++j) {
      const double demand = data_.M.row(j).cwiseAbs().dot(shape_);
      if (budget_[j] <= 0.0) scale = 0.0;
      else if (demand > 0.0) scale = std::min(scale, budget_[j] / demand);
    }
    for (int j = 0; j < n_; ++j) a[j] = std::max(scale * shape_[j], floor * limit_[j] / data_.M(j, j));
    return scale;
  }

  /// g(q) into ``out``.
  void gravity(const Array& q_in, const py::array& out) {
    Eigen::Map<Vector>(writable(out), n_) = pin::computeGeneralizedGravity(model_, data_, view(q_in, "q"));
  }

 private:
  static double clip(double x, double bound) { return x > bound ? bound : (x < -bound ? -bound : x); }

  ConstMap view(const Array& array, const char* name) const {
    if (array.ndim() != 1 || array.size() != n_)
      throw py::value_error(std::string(name) + " must be an array of shape (" + std::to_string(n_) + ",)");
    return ConstMap(array.data(), n_);
  }

  /// The data of ``out``, a caller's C-contiguous float64 array of nv values written in place.
  double* writable(const py::array& out) const {
    if (!py::isinstance<Array>(out) || !(out.flags() & py::array::c_style) || out.size() != n_)
      throw py::value_error("out must be a C-contiguous float64 array of " + std::to_string(n_) + " values");
    return static_cast<double*>(py::reinterpret_borrow<Array>(out).mutable_data());
  }

  Vector vector(const Array& array, const char* name) const { return view(array, name); }

  double* tau_out() {
    if (tau_out_.size() != n_) throw std::logic_error("bind_outputs must be called before the first cycle");
    return tau_out_.mutable_data();
  }

  /// rnea(q, v, a) on the model as switched; zero when gravity, Coriolis and acceleration are all off.
  const Vector& model_terms(const ConstMap& q, const double* v, const double* a) {
    if (!(gravity_ || coriolis_ || acceleration_)) return zeros_;
    const ConstMap velocity(v, n_), accel(acceleration_ ? a : zeros_.data(), n_);
    if (gravity_) return model_tau_ = pin::rnea(model_, data_, q, velocity, accel);
    return model_tau_ = pin::rnea(no_gravity_, data_no_gravity_, q, velocity, accel);
  }

  /// Gravity compensation at the last good q (zero torque before any good state); never saturated.
  int safe_hold() {
    double* tau = tau_out();
    if (has_good_state_) {
      const Vector& g = pin::computeGeneralizedGravity(model_, data_, last_q_);
      for (int i = 0; i < n_; ++i) tau[i] = clip(g[i], limit_[i]);
    } else {
      std::fill_n(tau, n_, 0.0);
    }
    std::fill_n(saturated_out_.mutable_data(), n_, false);
    return 0;
  }

  pin::Model model_, no_gravity_;
  pin::Data data_, data_no_gravity_;
  pin::Model::InertiaVector base_inertias_;
  int n_ = 0;
  double dt_;
  bool gravity_, acceleration_, coriolis_, integral_, derivative_on_reference_;
  double zone_;
  Vector kp_, ki_, kd_, limit_, bound_, friction_, viscous_friction_, zeros_;
  Vector integral_state_, model_tau_, last_q_, last_q_ref_, bias_, budget_, shape_;
  bool has_good_state_ = false, has_good_reference_ = false, integrating_ = true;
  Array tau_out_;
  BoolArray saturated_out_;
};

}  // namespace wbc_torque

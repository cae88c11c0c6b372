// The joint reference in the compiled cycle (wbc/control/reference.py, JointReference, over
// wbc/control/smoothing.py, ReferenceSmoother's brake): the IK's own state while following, a ruckig brake to
// rest (velocity interface, ruckig's own C++, third_party/ruckig) otherwise. Those modules state the rules and
// are the test oracle; this takes the same steps through the same library.

#pragma once

#include <algorithm>
#include <cmath>
#include <vector>

#include <ruckig/ruckig.hpp>

#include "wbc/control/cycle/estimation.hpp"

namespace wbc_cycle {

/// One reference sample: position, velocity, acceleration, ruckig's result and whether it is good.
struct Reference {
  Eigen::Map<Vector> q{nullptr, 0}, dq{nullptr, 0}, ddq{nullptr, 0};
  int result = ruckig::Result::Finished;
  bool ok = true;
};

struct JointReference {
  using Otg = ruckig::Ruckig<ruckig::DynamicDOFs>;
  using Input = ruckig::InputParameter<ruckig::DynamicDOFs>;
  using Output = ruckig::OutputParameter<ruckig::DynamicDOFs>;

  int dof = 0;
  double dt = 0.0, jerk_time = 0.02;
  Vector lower, upper, velocity, acceleration;  // the (scaled) limits
  Reference reference;
  bool braking = true;
  long non_finite_steps = 0, steps_outside_limits = 0, brake_errors = 0;
  // The smoother's two inputs (position interface, whose state the brake carries; velocity interface, the
  // brake itself), as wbc/control/smoothing.py keeps them.
  std::unique_ptr<Otg> stop_otg;
  std::unique_ptr<Input> main, stop;
  std::unique_ptr<Output> stop_out;
  Vector a, jerk;  // the limits the smoother last had

  /// The limits (scaled: positions, velocities, accelerations and jerks); the reference's buffers q, q̇, q̈
  /// (Eigen's way of pointing a Map elsewhere is a placement new).
  void init(double period, double brake_jerk_time, const Vector& q_lower, const Vector& q_upper, const Vector& v_max,
            const Vector& a_max, const Vector& j_max, double* q, double* dq, double* ddq) {
    dof = static_cast<int>(q_lower.size());
    dt = period;
    jerk_time = brake_jerk_time;
    lower = q_lower, upper = q_upper, velocity = v_max, acceleration = a_max;
    new (&reference.q) Eigen::Map<Vector>(q, dof);
    new (&reference.dq) Eigen::Map<Vector>(dq, dof);
    new (&reference.ddq) Eigen::Map<Vector>(ddq, dof);
    stop_otg = std::make_unique<Otg>(dof, dt);
    main = std::make_unique<Input>(dof);
    stop = std::make_unique<Input>(dof);
    stop_out = std::make_unique<Output>(dof);
    stop->control_interface = ruckig::ControlInterface::Velocity;
    stop->target_velocity.assign(dof, 0.0);
    stop->target_acceleration.assign(dof, 0.0);
    a = acceleration, jerk = j_max;  // the smoother starts with the arm's own limits
    set_limits(a, jerk);
  }

  static void assign(std::vector<double>& to, const Eigen::Ref<const Vector>& from) {
    to.assign(from.data(), from.data() + from.size());
  }

  /// ReferenceSmoother.set_limits: the limits of both inputs (the state projected into them once seeded).
  void set_limits(const Vector& a_max, const Vector& j_max) {
    for (Input* params : {main.get(), stop.get()}) {
      assign(params->max_velocity, velocity);
      assign(params->max_acceleration, a_max);
      assign(params->max_jerk, j_max);
    }
  }

  /// ReferenceSmoother._project: |q̇| ≤ v_max, and |q̈| within what keeps the velocity limit reachable.
  void project(Vector& dq, Vector& ddq, const Vector& a_max, const Vector& j_max) const {
    for (int i = 0; i < dof; ++i) {
      dq[i] = std::min(std::max(dq[i], -velocity[i]), velocity[i]);
      const double headroom = std::sqrt(2 * j_max[i]) * std::sqrt(velocity[i] - std::abs(dq[i]));
      const double bound = dq[i] * ddq[i] > 0 ? std::min(a_max[i], headroom) : a_max[i];
      ddq[i] = std::min(std::max(ddq[i], -bound), bound);
    }
  }

  /// Hold still at q (JointReference.reset; the brake keeps the limits it last had).
  void reset(const Eigen::Ref<const Vector>& q) {
    seed(q, Vector::Zero(dof), Vector::Zero(dof));
    reference.q = q;
    reference.dq.setZero();
    reference.ddq.setZero();
    reference.result = ruckig::Result::Finished, reference.ok = true;
    braking = true;
  }

  /// ReferenceSmoother.reset: the main input's state and target set to (q, q̇, q̈), projected.
  void seed(const Vector& q, Vector dq, Vector ddq) {
    project(dq, ddq, a, jerk);
    assign(main->current_position, q);
    assign(main->current_velocity, dq);
    assign(main->current_acceleration, ddq);
    assign(main->target_position, q);
  }

  /// JointReference.follow: the IK's step (q reached with v), refused (a brake instead) if not finite or
  /// outside the position limits.
  const Reference& follow(const Eigen::Ref<const Vector>& q, const Eigen::Ref<const Vector>& v) {
    double sum_q = 0.0, sum_v = 0.0;
    for (int i = 0; i < dof; ++i) sum_q += q[i], sum_v += v[i];
    if (!(std::isfinite(sum_q) && std::isfinite(sum_v))) {
      ++non_finite_steps;
      return brake(acceleration);
    }
    for (int i = 0; i < dof; ++i)
      if (q[i] < lower[i] || q[i] > upper[i]) {
        ++steps_outside_limits;
        return brake(acceleration);
      }
    reference.ddq = (v - reference.dq) / dt;
    reference.q = q;
    reference.dq = v;
    reference.result = ruckig::Result::Working, reference.ok = true;
    braking = false;
    return reference;
  }

  /// JointReference.brake: one cycle of braking to rest (then holding); the first call after following
  /// starts the brake from the current reference with the acceleration ``a_max`` and a jerk reaching it
  /// in jerk_time.
  const Reference& brake(const Eigen::Ref<const Vector>& a_max) {
    if (!braking) {
      a = a_max, jerk = a_max / jerk_time;
      set_limits(a, jerk);
      if (!(all_finite(reference.q.data(), dof) && all_finite(reference.dq.data(), dof) &&
            all_finite(reference.ddq.data(), dof)))
        throw std::invalid_argument("the joint reference to brake from is not finite");
      seed(reference.q, reference.dq, reference.ddq);
      braking = true;
    }
    const int result = step_stop();
    reference.result = result;
    reference.ok = result == ruckig::Result::Working || result == ruckig::Result::Finished;
    return reference;
  }

  /// ReferenceSmoother._brake: one step of the velocity-interface stop from the main input's state, carried
  /// back into it; if even that fails, hold the position at rest.
  int step_stop() {
    stop->current_position = main->current_position;
    stop->current_velocity = main->current_velocity;
    stop->current_acceleration = main->current_acceleration;
    const ruckig::Result result = stop_otg->update(*stop, *stop_out);
    if (result == ruckig::Result::Working || result == ruckig::Result::Finished) {
      stop_out->pass_to_input(*stop);
      main->current_position = stop->current_position;
      main->current_velocity = stop->current_velocity;
      main->current_acceleration = stop->current_acceleration;
      reference.q = Eigen::Map<const Vector>(stop_out->new_position.data(), dof);
      reference.dq = Eigen::Map<const Vector>(stop_out->new_velocity.data(), dof);
      reference.ddq = Eigen::Map<const Vector>(stop_out->new_acceleration.data(), dof);
      return result;
    }
    ++brake_errors;
    main->current_velocity.assign(dof, 0.0);
    main->current_acceleration.assign(dof, 0.0);
    reference.q = Eigen::Map<const Vector>(main->current_position.data(), dof);
    reference.dq.setZero();
    reference.ddq.setZero();
    return ruckig::Result::Error;
  }
};

}  // namespace wbc_cycle

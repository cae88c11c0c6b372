// Contact estimation in the compiled cycle: the momentum observer (wbc/control/observer.py), the undeclared
// payload's Kalman fit (wbc/control/payload.py) and the tool wrench they give (wbc/control/reflection.py,
// ContactEstimator). Those modules state the equations and are the test oracle; this is the same arithmetic,
// step for step, on buffers sized once.

#pragma once

#include <cmath>
#include <limits>

#include <pinocchio/algorithm/crba.hpp>
#include <pinocchio/algorithm/frames.hpp>
#include <pinocchio/algorithm/rnea.hpp>
#include <pinocchio/multibody/data.hpp>
#include <pinocchio/multibody/model.hpp>

namespace wbc_cycle {

namespace pin = pinocchio;
using Vector = Eigen::VectorXd;
using Matrix = Eigen::MatrixXd;
using Vector3 = Eigen::Vector3d;
using Vector4 = Eigen::Vector4d;
using Vector6 = Eigen::Matrix<double, 6, 1>;
using Matrix3 = Eigen::Matrix3d;
using Matrix4 = Eigen::Matrix4d;
using Matrix6 = Eigen::Matrix<double, 6, 6>;
using Regressor = Eigen::Matrix<double, 6, 4>;

constexpr double kInf = std::numeric_limits<double>::infinity();

/// True iff none of the n values is NaN or ±inf (robots.numerics.finite.all_finite).
inline bool all_finite(const double* x, int n) {
  for (int i = 0; i < n; ++i)
    if (!std::isfinite(x[i])) return false;
  return true;
}

/// r ≈ τ_ext by the generalised momentum (wbc/control/observer.py, MomentumObserver).
struct MomentumObserver {
  pin::Model model;
  pin::Data data;
  double dt = 0.0;
  Vector gain, residual, integral, momentum, drift;
  bool started = false;

  void init(const pin::Model& robot, double period, const Vector& gains) {
    model = robot;
    data = pin::Data(model);
    dt = period;
    gain = gains;
    residual = integral = momentum = drift = Vector::Zero(model.nv);
  }

  void reset(const Eigen::Ref<const Vector>& q, const Eigen::Ref<const Vector>& dq) {
    integral = momentum_at(q, dq);
    residual.setZero();
    started = true;
  }

  const Vector& update(const Eigen::Ref<const Vector>& q, const Eigen::Ref<const Vector>& dq,
                       const Eigen::Ref<const Vector>& tau) {
    const int n = model.nv;
    if (!(all_finite(q.data(), n) && all_finite(dq.data(), n) && all_finite(tau.data(), n))) return residual;
    if (!started) {
      reset(q, dq);
      return residual;
    }
    pin::computeCoriolisMatrix(model, data, q, dq);
    pin::computeGeneralizedGravity(model, data, q);
    drift.noalias() = data.C.transpose() * dq;  // τ + Cᵀ q̇ − g + r
    drift += tau;
    drift -= data.g;
    drift += residual;
    integral += dt * drift;
    residual = momentum_at(q, dq) - integral;
    residual.array() *= gain.array();
    return residual;
  }

  /// p = M(q) q̇, M whole.
  const Vector& momentum_at(const Eigen::Ref<const Vector>& q, const Eigen::Ref<const Vector>& dq) {
    pin::crba(model, data, q);
    data.M.triangularView<Eigen::StrictlyLower>() = data.M.transpose().triangularView<Eigen::StrictlyLower>();
    momentum.noalias() = data.M * dq;
    return momentum;
  }
};

/// θ = (m, m c) of an undeclared payload (wbc/control/payload.py, PayloadEstimator; its constants).
struct PayloadEstimator {
  static constexpr double kMomentLever = 0.1, kQuietAfterContact = 0.5, kMaxSpeed = 0.02, kMaxAcceleration = 1.0;
  static constexpr double kWeighing = 0.3, kMaxOffset = 0.3, kDeadMass = 0.05;
  static constexpr double kDriftMass = 0.01, kDriftMoment = 0.001, kPriorMass = 2.0, kPriorMoment = 0.03;
  static constexpr double kResidualNoise = 0.5;
  static constexpr double kGravityZ = -9.81;  // gravity along the base's z (m/s²)
  static constexpr int kFitEvery = 10;

  double dt = 0.0, max_mass = 0.0;
  Vector4 theta = Vector4::Zero();
  Matrix4 prior, drift, covariance;
  Matrix6 noise;
  Regressor regressor = Regressor::Zero();
  Vector6 wrench = Vector6::Zero();
  long cycle = 0, updates = 0;
  double quiet_since = 0.0;

  void init(double period, double max_payload) {
    dt = period;
    max_mass = max_payload;
    prior = Vector4(std::pow(kPriorMass, 2), std::pow(kPriorMoment, 2), std::pow(kPriorMoment, 2),
                    std::pow(kPriorMoment, 2))
                .asDiagonal();
    const double every = kFitEvery * dt;
    drift = Vector4(every * std::pow(kDriftMass, 2), every * std::pow(kDriftMoment, 2),
                    every * std::pow(kDriftMoment, 2), every * std::pow(kDriftMoment, 2))
                .asDiagonal();
    Vector6 deviation;
    for (int i = 0; i < 6; ++i) {
      const double weight = i < 3 ? 1.0 : 1.0 / kMomentLever;
      const double sd = kResidualNoise / weight;
      deviation[i] = sd * sd;
    }
    noise = deviation.asDiagonal();
    covariance = prior;
  }

  void reset() {
    theta.setZero();
    covariance = prior;
    quiet_since = 0.0;
    updates = 0;
    wrench.setZero();
  }

  bool weighing() const { return static_cast<double>(updates * kFitEvery) * dt < kWeighing; }
  double mass() const { return theta[0]; }
  Vector3 com() const { return theta[0] > 1e-3 ? Vector3(theta.tail<3>() / theta[0]) : Vector3::Zero(); }

  /// The payload the torque layer carries, as (share · m, c): false below the dead mass.
  bool held(double& mass_held, Vector3& centre) const {
    const double share = std::min(std::max(theta[0] / kDeadMass - 1.0, 0.0), 1.0);
    if (!(share > 0.0)) return false;
    mass_held = share * theta[0];
    centre = com();
    return true;
  }

  /// Y(R, g − a) (robots/payload.py, gravity_regressor) into the regressor.
  void fill_regressor(const Matrix3& r, const Vector3& acceleration) {
    const double gx = 0.0 - acceleration[0], gy = 0.0 - acceleration[1], gz = kGravityZ - acceleration[2];
    regressor.setZero();
    regressor(0, 0) = gx, regressor(1, 0) = gy, regressor(2, 0) = gz;
    regressor(3, 1) = gz * r(1, 0) - gy * r(2, 0), regressor(3, 2) = gz * r(1, 1) - gy * r(2, 1);
    regressor(3, 3) = gz * r(1, 2) - gy * r(2, 2);
    regressor(4, 1) = gx * r(2, 0) - gz * r(0, 0), regressor(4, 2) = gx * r(2, 1) - gz * r(0, 1);
    regressor(4, 3) = gx * r(2, 2) - gz * r(0, 2);
    regressor(5, 1) = gy * r(0, 0) - gx * r(1, 0), regressor(5, 2) = gy * r(0, 1) - gx * r(1, 1);
    regressor(5, 3) = gy * r(0, 2) - gx * r(1, 2);
  }

  const Vector6& update(const Vector6& residual, const Matrix3& rotation, const Vector3& velocity,
                        const Vector3& acceleration, bool touching) {
    fill_regressor(rotation, acceleration);
    quiet_since = touching ? 0.0 : quiet_since + dt;
    ++cycle;
    if (cycle % kFitEvery == 0) {
      const bool quiet = weighing() || (quiet_since >= kQuietAfterContact &&
                                        velocity.dot(velocity) < kMaxSpeed * kMaxSpeed &&
                                        acceleration.dot(acceleration) < kMaxAcceleration * kMaxAcceleration);
      if (quiet && all_finite(residual.data(), 6)) fit(residual);
    }
    wrench.noalias() = regressor * theta;
    return wrench;
  }

  void fit(const Vector6& residual) {
    covariance += drift;
    Vector4 shrink;
    for (int i = 0; i < 4; ++i) shrink[i] = std::sqrt(std::min(1.0, prior(i, i) / covariance(i, i)));
    covariance.array() *= (shrink * shrink.transpose()).array();
    const Vector6 innovation = residual - regressor * theta;
    const Regressor shared = regressor * covariance;  // Y P
    const Matrix6 system = shared * regressor.transpose() + noise;
    const Eigen::Matrix<double, 4, 6> gain = system.partialPivLu().solve(shared).transpose();
    theta += gain * innovation;
    covariance -= (gain * regressor) * covariance;
    const double m = std::min(std::max(theta[0], 0.0), max_mass);
    theta[0] = m;
    const double moment = theta.tail<3>().norm();
    if (moment > kMaxOffset * m) theta.tail<3>() *= kMaxOffset * m / moment;
    ++updates;
  }
};

/// The environment's wrench on the tool from the efforts (wbc/control/reflection.py, ContactEstimator).
struct ContactEstimator {
  static constexpr double kAccelerationTime = 0.01;

  MomentumObserver observer;
  PayloadEstimator payload;
  pin::Model model;
  pin::Data data;
  int frame = 0;
  double dt = 0.0, damping = 1e-3, force_limit = kInf, torque_limit = kInf, acceleration_share = 0.0;
  Matrix jacobian;
  Matrix6 normal;
  Vector6 jr, residual_wrench, wrench;
  Vector3 position, velocity, acceleration, last_velocity;
  Matrix3 rotation;
  bool valid = false;
  long bad_input = 0, implausible = 0;

  void init(const pin::Model& robot, int frame_id, double period, const Vector& gains, double max_payload,
            double lambda) {
    observer.init(robot, period, gains);
    payload.init(period, max_payload);
    model = robot;
    data = pin::Data(model);
    frame = frame_id;
    dt = period;
    damping = lambda;
    jacobian = Matrix::Zero(6, model.nv);
    jr.setZero(), residual_wrench.setZero(), wrench.setZero();
    position.setZero(), velocity.setZero(), acceleration.setZero(), last_velocity.setZero();
    rotation.setIdentity();
    acceleration_share = -std::expm1(-dt / kAccelerationTime);
  }

  void reset(const Eigen::Ref<const Vector>& q, const Eigen::Ref<const Vector>& dq) {
    observer.reset(q, dq);
    kinematics(q, dq);
    last_velocity = velocity;
    acceleration.setZero();
    wrench.setZero();
  }

  const Vector6& update(const Eigen::Ref<const Vector>& q, const Eigen::Ref<const Vector>& dq,
                        const Eigen::Ref<const Vector>& tau, bool touching) {
    const int n = model.nv;
    if (!(all_finite(q.data(), n) && all_finite(dq.data(), n) && all_finite(tau.data(), n)))
      return reject(bad_input);
    const Vector& residual = observer.update(q, dq, tau);
    kinematics(q, dq);
    normal.noalias() = jacobian * jacobian.transpose();
    normal.diagonal().array() += damping * damping;
    jr.noalias() = jacobian * residual;
    residual_wrench = normal.partialPivLu().solve(jr);
    acceleration += acceleration_share * ((velocity - last_velocity) / dt - acceleration);
    last_velocity = velocity;
    const Vector6& held = payload.update(residual_wrench, rotation, velocity, acceleration, touching);
    wrench = residual_wrench - held;
    if (wrench.head<3>().squaredNorm() > force_limit * force_limit ||
        wrench.tail<3>().squaredNorm() > torque_limit * torque_limit)
      return reject(implausible);
    valid = true;
    return wrench;
  }

  void kinematics(const Eigen::Ref<const Vector>& q, const Eigen::Ref<const Vector>& dq) {
    jacobian.setZero();
    pin::computeFrameJacobian(model, data, q, frame, pin::LOCAL_WORLD_ALIGNED, jacobian);
    const pin::SE3& placement = data.oMf[frame];
    position = placement.translation();
    rotation = placement.rotation();
    velocity.noalias() = jacobian.topRows<3>() * dq;
  }

  const Vector6& reject(long& counter) {
    ++counter;
    wrench.setZero();
    valid = false;
    return wrench;
  }
};

}  // namespace wbc_cycle

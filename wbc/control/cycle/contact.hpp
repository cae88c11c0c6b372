// Contact handling in the compiled cycle: the contact detector and the touched surface (wbc/control/touch.py),
// the declared obstacles' signed distance (robots/obstacles.py, Obstacle.signed_distance) and the contact
// guard's press and governed approach (wbc/control/contact_guard.py). Those modules state the rules and are
// the test oracle; this is the same arithmetic, step for step.

#pragma once

#include <algorithm>
#include <cmath>
#include <vector>

#include "wbc/control/cycle/estimation.hpp"

namespace wbc_cycle {

/// Touching or not, with hysteresis (wbc/control/touch.py, ContactDetector).
struct ContactDetector {
  double dt = 0.0, on = 0.0, off = 0.0, hold = 0.0, below = 0.0;  // dt, on, off, hold: the settings
  bool touching = false;
  long touches = 0;

  void reset() {
    touching = false;
    below = 0.0;
  }

  bool update(const double* force, bool expecting) {
    const double magnitude = std::sqrt(force[0] * force[0] + force[1] * force[1] + force[2] * force[2]);
    if (magnitude >= (expecting ? 0.5 * on : on)) {
      if (!touching) ++touches;
      touching = true;
      below = 0.0;
    } else if (touching && magnitude < off) {
      below += dt;
      if (below >= hold) touching = false;
    } else if (touching) {
      below = 0.0;
    }
    return touching;
  }
};

/// The plane the tool touches (wbc/control/touch.py, TouchedSurface; its constants).
struct TouchedSurface {
  static constexpr double kSlidingSpeed = 0.003, kImpactSpeed = 0.01, kApproachLag = 0.005, kNormalForce = 3.0;

  double dt = 0.0, share = 0.0;
  Vector3 point = Vector3::Zero(), normal = Vector3(0.0, 0.0, 1.0), direction = Vector3::Zero();
  bool active = false;
  std::vector<Vector3> velocities;  // the last ones, a ring
  long cycle = 0;

  void init(double period, double normal_time) {
    dt = period;
    share = -std::expm1(-dt / normal_time);
    // Python's round: halves to even, as nearbyint in the default rounding mode.
    const long count = std::max(1L, static_cast<long>(std::nearbyint(kApproachLag / dt)));
    velocities.assign(count, Vector3::Zero());
  }

  void reset() { active = false; }

  void observe(const Vector3& tool_velocity) {
    velocities[cycle % velocities.size()] = tool_velocity;
    ++cycle;
  }

  double height(const Vector3& x) const { return normal.dot(x - point); }

  void touch(const Vector3& force, const Vector3& tool_position, const Vector3& tool_velocity, const Vector3* declared,
             const Vector3& slide) {
    if (!active) {
      const Vector3& approach = velocities[cycle % velocities.size()];  // the oldest kept
      const double speed = approach.norm();
      if (declared != nullptr)
        normal = *declared;
      else if (speed > kImpactSpeed)
        normal = -approach / speed;
      else
        normal = force / std::max(force.norm(), 1e-12);
      active = true;
      point = tool_position;
      return;
    }
    point = tool_position;
    const double speed = tool_velocity.norm();
    if (speed <= kSlidingSpeed || slide.dot(tool_velocity) <= 0.5 * speed * slide.norm() ||
        std::abs(normal.dot(tool_velocity)) > 0.5 * speed)
      return;  // not slid by the operator: nothing tells n apart
    const Vector3 along = tool_velocity / speed;
    direction = force;
    direction -= along * along.dot(direction);
    const double magnitude = direction.norm();
    if (magnitude < kNormalForce) return;
    direction /= magnitude;
    normal += share * (direction - normal);
    normal /= normal.norm();
  }
};

/// A declared contact obstacle's shape and pose (robots/obstacles.py, Obstacle).
struct Obstacle {
  enum Shape : int { kBox, kSphere, kCapsule, kCylinder };
  Shape shape = kBox;
  Vector3 position = Vector3::Zero(), size = Vector3::Zero();
  Matrix3 rotation = Matrix3::Identity();

  /// The signed distance from x to the surface and the unit outward normal there (base frame).
  double signed_distance(const Vector3& x, Vector3& normal_out) const {
    const Vector3 local = rotation.transpose() * (x - position);
    double distance = 0.0;
    Vector3 normal;
    switch (shape) {
      case kBox: distance = box<3>(local, Vector3(size / 2), normal); break;
      case kSphere: distance = round(local, size[0], normal); break;
      case kCapsule: {
        const double half = size[1] / 2;
        const Vector3 axis(0.0, 0.0, std::min(std::max(local[2], -half), half));
        distance = round(local - axis, size[0], normal);
        break;
      }
      case kCylinder: distance = cylinder(local, size[0], size[1] / 2, normal); break;
    }
    normal_out = rotation * normal;
    return distance;
  }

  static double round(const Vector3& local, double radius, Vector3& normal) {
    const double norm = local.norm();
    normal = norm > 0 ? Vector3(local / norm) : Vector3(0.0, 0.0, 1.0);
    return norm - radius;
  }

  /// Distance to an axis-aligned box of half extents ``half`` (2 or 3 dimensions).
  template <int N>
  static double box(const Eigen::Matrix<double, N, 1>& local, const Eigen::Matrix<double, N, 1>& half,
                    Eigen::Matrix<double, N, 1>& normal) {
    Eigen::Matrix<double, N, 1> excess, sign, outside;
    for (int i = 0; i < N; ++i) {
      excess[i] = std::abs(local[i]) - half[i];
      sign[i] = local[i] < 0 ? -1.0 : 1.0;
      outside[i] = std::max(excess[i], 0.0);
    }
    const double norm = outside.norm();
    if (norm > 0) {
      normal = sign.cwiseProduct(outside) / norm;
      return norm;
    }
    int axis = 0;  // inside: the nearest face (the first of equals, as argmax)
    for (int i = 1; i < N; ++i)
      if (excess[i] > excess[axis]) axis = i;
    normal.setZero();
    normal[axis] = sign[axis];
    return excess[axis];
  }

  static double cylinder(const Vector3& local, double radius, double half, Vector3& normal) {
    const double radial = std::hypot(local[0], local[1]);
    const Eigen::Vector2d direction =
        radial > 0 ? Eigen::Vector2d(local[0] / radial, local[1] / radial) : Eigen::Vector2d(1.0, 0.0);
    Eigen::Vector2d planar;
    const double distance = box<2>(Eigen::Vector2d(radial, local[2]), Eigen::Vector2d(radius, half), planar);
    double n_radial = planar[0];
    if (radial == 0.0 && n_radial < 0) n_radial = 0.0;
    normal = Vector3(n_radial * direction[0], n_radial * direction[1], planar[1]);
    return distance;
  }
};

/// The conditioned target of one cycle (retarget/conditioning.py, ConditionedTarget).
struct Goal {
  Vector3 position = Vector3::Zero(), velocity = Vector3::Zero(), angular_velocity = Vector3::Zero();
  Matrix3 rotation = Matrix3::Identity();
};

/// The press on the touched plane and the governed approach (wbc/control/contact_guard.py; its constants).
struct ContactGuard {
  static constexpr double kTouching = 0.2e-3, kGive = 0.005, kSurfaceGrace = 0.3, kGovernedHold = 0.05;
  static constexpr double kGovernLead = 0.002;

  std::vector<Obstacle> obstacles;  // the declared contact obstacles
  // The settings (the kernel's constructor sets every one).
  double tool_radius = 0.0, dt = 0.0, touch_speed = 0.0, approach_rate = 0.0, model_tolerance = 0.0;
  double max_force = 0.0, preload = 0.0, rise = 0.0, fall = 0.0;
  TouchedSurface surface;
  double force = 0.0, untouched = 0.0, governed_for = 0.0;
  bool pressing = false, governed = false;
  Vector3 governed_normal = Vector3::Zero(), governed_point = Vector3::Zero();
  Vector6 wrench = Vector6::Zero();

  void reset() {
    surface.reset();
    force = 0.0;
    pressing = governed = false;
    untouched = governed_for = 0.0;
  }

  bool expecting() const { return governed_for > 0.0; }

  /// The plane the master renders: (point, normal) of the touched surface, else of a slowed approach; false if
  /// none.
  bool plane(const Vector3*& point, const Vector3*& normal) const {
    if (surface.active) {
      point = &surface.point, normal = &surface.normal;
      return true;
    }
    if (governed_for > 0.0) {
      point = &governed_point, normal = &governed_normal;
      return true;
    }
    return false;
  }

  void press(Goal& goal, const Vector3& tool_position, const Vector3& tool_velocity, bool touching,
             const Vector3& contact_force, double operator_force) {
    surface.observe(tool_velocity);
    if (touching) {
      surface.touch(contact_force, tool_position, tool_velocity, governed_for > 0.0 ? &governed_normal : nullptr,
                    goal.velocity);
      untouched = 0.0;
    }
    double target = 0.0;
    if (surface.active) {
      const double tool_height = surface.height(tool_position);
      const double hold = touching ? tool_height : std::max(0.0, tool_height - touch_speed * dt);
      const double inside = surface.height(goal.position) - hold;
      if (inside < 0.0) {
        const Vector3& n = surface.normal;
        goal.position -= n * inside;
        goal.velocity -= n * std::min(n.dot(goal.velocity), 0.0);
        if (touching) target = std::min(std::max(operator_force, preload), max_force);
      }
      if (!touching) {
        untouched += dt;
        if (inside >= 0.0 || untouched > kSurfaceGrace) surface.reset();
      }
    }
    ramp(target);
  }

  void relax() {
    ramp(0.0);
    governed = false;
    governed_for = 0.0;
  }

  void ramp(double target) {
    force = force + std::min(std::max(target - force, -fall), rise);
    pressing = force > 0.0;
  }

  void govern(const Vector3& position, Vector3& aim, double gain, const Vector3& tool_position) {
    governed = false;
    governed_for = std::max(governed_for - dt, 0.0);
    if (surface.active) return;
    Vector3 normal;
    for (const Obstacle& obstacle : obstacles) {
      double distance = obstacle.signed_distance(position, normal);
      distance -= tool_radius;
      const double speed = touch_speed + approach_rate * std::max(distance - model_tolerance, 0.0);
      const double into = -gain * normal.dot(aim - position);
      bool slowed = into > speed * dt;
      if (slowed) aim += normal * ((into - speed * dt) / gain);
      const double lead = normal.dot(tool_position - aim) - kGovernLead;
      if (lead > 0.0 && distance < model_tolerance) {
        aim += normal * lead;
        slowed = true;
      }
      if (slowed) {
        governed = true;
        governed_normal = normal;
        governed_point = tool_position;
        governed_for = kGovernedHold;
      }
    }
  }

  const Vector6& press_wrench(const Vector3& tool_position) {
    wrench.setZero();
    if (force > 0.0) {
      const double height = surface.height(tool_position);
      const double outside = std::min(std::max(1.0 - height / kTouching, 0.0), 1.0);
      const double through = std::min(std::max(2.0 + height / kGive, 0.0), 1.0);
      wrench.head<3>() = (-force * outside * through) * surface.normal;
    }
    return wrench;
  }
};

}  // namespace wbc_cycle

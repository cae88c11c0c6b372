// The target in the compiled cycle: the conditioner that resamples, low-passes and leads the master's targets
// (retarget/conditioning.py, TargetConditioner) and the approach law that aims the IK (wbc/control/approach.py,
// ApproachLaw). Those modules state the equations and are the test oracle; this is the same arithmetic, step
// for step, on a ring sized once.

#pragma once

#include <algorithm>
#include <array>
#include <cmath>

#include <pinocchio/spatial/explog.hpp>

#include "wbc/control/cycle/contact.hpp"

namespace wbc_cycle {

/// (x, y, z, qw, qx, qy, qz): a target as the conditioner keeps it.
using Packed = std::array<double, 7>;

/// Unit quaternion (w, x, y, z) of a rotation matrix, Shepperd's method (robots/numerics/quaternion.py).
inline std::array<double, 4> quaternion_from_matrix(const Matrix3& r) {
  const double trace = r(0, 0) + r(1, 1) + r(2, 2);
  const double candidates[] = {trace, r(0, 0), r(1, 1), r(2, 2)};
  int k = 0;  // the first largest, as argmax
  for (int i = 1; i < 4; ++i)
    if (candidates[i] > candidates[k]) k = i;
  std::array<double, 4> q;
  if (k == 0) {
    const double s = 2.0 * std::sqrt(1.0 + trace);
    q = {0.25 * s, (r(2, 1) - r(1, 2)) / s, (r(0, 2) - r(2, 0)) / s, (r(1, 0) - r(0, 1)) / s};
  } else if (k == 1) {
    const double s = 2.0 * std::sqrt(1.0 + r(0, 0) - r(1, 1) - r(2, 2));
    q = {(r(2, 1) - r(1, 2)) / s, 0.25 * s, (r(0, 1) + r(1, 0)) / s, (r(0, 2) + r(2, 0)) / s};
  } else if (k == 2) {
    const double s = 2.0 * std::sqrt(1.0 + r(1, 1) - r(0, 0) - r(2, 2));
    q = {(r(0, 2) - r(2, 0)) / s, (r(0, 1) + r(1, 0)) / s, 0.25 * s, (r(1, 2) + r(2, 1)) / s};
  } else {
    const double s = 2.0 * std::sqrt(1.0 + r(2, 2) - r(0, 0) - r(1, 1));
    q = {(r(1, 0) - r(0, 1)) / s, (r(0, 2) + r(2, 0)) / s, (r(1, 2) + r(2, 1)) / s, 0.25 * s};
  }
  double sum = 0.0;
  for (double c : q) sum += c * c;
  const double norm = std::sqrt(sum);
  for (double& c : q) c /= norm;
  return q;
}

/// The rotation matrix of a unit quaternion (w, x, y, z).
inline void quaternion_to_matrix(double w, double x, double y, double z, Matrix3& out) {
  out(0, 0) = 1 - 2 * (y * y + z * z), out(0, 1) = 2 * (x * y - w * z), out(0, 2) = 2 * (x * z + w * y);
  out(1, 0) = 2 * (x * y + w * z), out(1, 1) = 1 - 2 * (x * x + z * z), out(1, 2) = 2 * (y * z - w * x);
  out(2, 0) = 2 * (x * z - w * y), out(2, 1) = 2 * (y * z + w * x), out(2, 2) = 1 - 2 * (x * x + y * y);
}

/// Master targets → one smooth target per cycle (retarget/conditioning.py, TargetConditioner; its constants).
struct TargetConditioner {
  static constexpr double kOffsetCreep = 1e-3;
  static constexpr int kHistory = 64;

  double dt = 0.0, delay = 0.0, time_constant = 0.0, max_extrapolation = 0.0, k = 1.0;
  std::array<double, kHistory + 1> times{};
  std::array<Packed, kHistory + 1> values{};
  int count = 0;
  double offset = kInf, last_now = 0.0, last_update = 0.0;
  Packed stage1{}, stage2{}, previous{};
  Goal output;

  void init(double period, double conditioning_delay, double conditioning_time_constant, double extrapolation) {
    dt = period;
    max_extrapolation = extrapolation;
    delay = conditioning_delay;
    time_constant = conditioning_time_constant;
    k = time_constant > 0 ? 1.0 - std::exp(-dt / time_constant) : 1.0;
  }

  double filter_delay() const { return 2.0 * (1.0 - k) / k * dt; }

  static Packed pack(const Vector3& position, const Matrix3& rotation, const Packed* near) {
    std::array<double, 4> q = quaternion_from_matrix(rotation);
    if (near != nullptr && q[0] * (*near)[3] + q[1] * (*near)[4] + q[2] * (*near)[5] + q[3] * (*near)[6] < 0.0)
      for (double& c : q) c = -c;
    return {position[0], position[1], position[2], q[0], q[1], q[2], q[3]};
  }

  void reset(double t_master, double now, const Vector3& position, const Matrix3& rotation) {
    const Packed value = pack(position, rotation, nullptr);
    times[0] = t_master;
    values[0] = value;
    count = 1;
    offset = now - t_master;
    last_now = last_update = now;
    stage1 = stage2 = previous = value;
  }

  void push(double t_master, double now, const Vector3& position, const Matrix3& rotation) {
    if (count && t_master <= times[count - 1]) return;
    const Packed value = pack(position, rotation, count ? &values[count - 1] : nullptr);
    times[count] = t_master;
    values[count] = value;
    ++count;
    if (count > kHistory) {
      std::copy(times.begin() + 1, times.begin() + count, times.begin());
      std::copy(values.begin() + 1, values.begin() + count, values.begin());
      --count;
    }
    offset = std::min(offset + kOffsetCreep * std::max(0.0, now - last_now), now - t_master);
    last_now = now;
  }

  const Goal& update(double now) {
    const Packed raw = resample(now - offset - delay);
    double elapsed = now - last_update;
    last_update = now;
    double gain;
    if (elapsed == dt || !(elapsed > 0.0)) {
      elapsed = dt, gain = k;
    } else {
      gain = time_constant > 0 ? 1.0 - std::exp(-elapsed / time_constant) : 1.0;
    }
    previous = stage2;
    for (int i = 0; i < 7; ++i) {
      stage1[i] += gain * (raw[i] - stage1[i]);
      stage2[i] += gain * (stage1[i] - stage2[i]);
    }
    Packed rate, led;
    const double ahead = filter_delay();
    for (int i = 0; i < 7; ++i) {
      rate[i] = (stage2[i] - previous[i]) / elapsed;
      led[i] = stage2[i] + ahead * rate[i];
    }
    Goal& out = output;
    out.position = Vector3(led[0], led[1], led[2]);
    out.velocity = Vector3(rate[0], rate[1], rate[2]);
    double w = led[3], x = led[4], y = led[5], z = led[6];
    const double norm = std::sqrt(w * w + x * x + y * y + z * z);
    w = w / norm, x = x / norm, y = y / norm, z = z / norm;
    quaternion_to_matrix(w, x, y, z, out.rotation);
    // ω = 2 q̇ ⊗ q* (base frame) for a unit quaternion q.
    const double dw = rate[3] / norm, dx = rate[4] / norm, dy = rate[5] / norm, dz = rate[6] / norm;
    out.angular_velocity = Vector3(2.0 * (-dw * x + dx * w - dy * z + dz * y), 2.0 * (-dw * y + dx * z + dy * w - dz * x),
                                   2.0 * (-dw * z - dx * y + dy * x + dz * w));
    return out;
  }

  static Packed blend(const Packed& a, const Packed& b, double s) {
    Packed out;
    for (int i = 0; i < 7; ++i) out[i] = a[i] + s * (b[i] - a[i]);
    return out;
  }

  Packed resample(double tau) const {
    if (tau <= times[0] || count == 1) return tau <= times[0] ? values[0] : values[count - 1];
    if (tau >= times[count - 1]) {
      // Late: extrapolate at the newest segment's rate for a while, then hold there.
      const double t0 = times[count - 2], t1 = times[count - 1];
      const double s = std::min(tau - t1, max_extrapolation) / (t1 - t0);
      return blend(values[count - 1], values[count - 2], -s);
    }
    const int i = static_cast<int>(std::upper_bound(times.begin(), times.begin() + count, tau) - times.begin());
    const double t0 = times[i - 1], t1 = times[i];
    return blend(values[i - 1], values[i], (tau - t0) / (t1 - t0));
  }
};

/// The pose the IK is aimed at (wbc/control/approach.py, ApproachLaw; its constants).
struct ApproachLaw {
  static constexpr double kAcceleration = 2.0, kAngularAcceleration = 20.0;

  double dt = 0.0, gain = 1.0, lead = 0.0;
  Vector3 position = Vector3::Zero();
  Matrix3 rotation = Matrix3::Identity();

  void init(double period, double pose_gain) {
    dt = period;
    gain = pose_gain;
    lead = dt / gain;
  }

  double share(double gap, double deceleration) const {
    if (gap <= 0.0) return 1.0;
    return std::min(1.0, std::sqrt(2.0 * deceleration * gap) * dt / (gain * gap));
  }

  void aim(const Vector3& tool_position, const Matrix3& tool_rotation, const Goal& target) {
    const Vector3 gap = target.position - tool_position;
    double s = share(gap.norm(), kAcceleration);
    position = target.velocity * lead;
    position += tool_position;
    position += s * gap;
    const Matrix3 relative = target.rotation * tool_rotation.transpose();
    Vector3 turn = pin::log3(relative);
    s = share(turn.norm(), kAngularAcceleration);
    turn *= s;
    turn += lead * target.angular_velocity;
    rotation = pin::exp3(turn) * tool_rotation;
  }
};

}  // namespace wbc_cycle

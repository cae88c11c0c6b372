// Force reflection in the compiled cycle: the contact wrench → the force on the Touch (retarget/haptics.py,
// ForceRenderer.update, which states the law and is the test oracle): rotate, scale, gate, low-pass, saturate,
// rate-limit, on a surface its sideways part only. The same arithmetic, step for step.

#pragma once

#include <cmath>
#include <stdexcept>
#include <string>

#include "robots/numerics/mat3.hpp"

namespace wbc_cycle {

struct ForceRenderer {
  static constexpr int kButtonAux = 2;

  mat3::Mat3 rotation_t{};  // R_rmᵀ
  // The settings (the kernel's constructor sets every one from the controller's settings tree).
  double force_scale = 0.0, scale_goal = 0.0, scale_rate = 0.0, peak_force = 0.0, rate_limit = 0.0;
  double ramp_time = 0.0, bandwidth = 0.0, tangential_scale = 0.0, gain = 0.0;
  bool enabled = true, aux_held = false;
  double low_pass[6] = {};
  double force[3] = {};
  long non_finite = 0, saturated = 0, rate_limited = 0, toggles = 0;

  void reset() {
    force[0] = force[1] = force[2] = 0.0;
    gain = 0.0;
    for (double& x : low_pass) x = 0.0;
    aux_held = false;
  }

  void set_force_scale(double scale) {
    if (!(std::isfinite(scale) && scale > 0.0))
      throw std::invalid_argument("ForceRenderer.force_scale must be finite and > 0, got " + std::to_string(scale));
    scale_goal = scale;
    scale_rate = std::abs(scale_goal - force_scale) / ramp_time;
  }

  void set_force_feedback(bool on) {
    if (on != enabled) {
      enabled = on;
      ++toggles;
    }
  }

  /// This cycle's force for the contact force ``contact`` (base frame) over dt; ``buttons`` < 0: unknown;
  /// ``normal``: the surface the tool is on (nullptr: none); nothing while not ``touching``.
  const double* update(const double* contact_in, double dt, int buttons, const double* normal, bool touching) {
    if (buttons >= 0) {
      const bool held = buttons & kButtonAux;
      if (held && !aux_held) {
        enabled = !enabled;
        ++toggles;
      }
      aux_held = held;
    }
    const double goal = enabled ? 1.0 : 0.0;
    const double ramp = dt / ramp_time;
    gain = goal > gain ? std::min(goal, gain + ramp) : std::max(goal, gain - ramp);
    if (force_scale != scale_goal) {
      const double step = scale_rate * dt, to_go = scale_goal - force_scale;
      if (std::abs(to_go) <= step)
        force_scale = scale_goal;
      else
        force_scale += std::copysign(step, to_go);
    }
    double contact[3] = {contact_in[0], contact_in[1], contact_in[2]};
    if (!(std::isfinite(contact[0]) && std::isfinite(contact[1]) && std::isfinite(contact[2]))) {
      ++non_finite;
      force[0] = force[1] = force[2] = 0.0;
      return force;
    }
    if (!touching) {
      contact[0] = contact[1] = contact[2] = 0.0;
    } else if (normal != nullptr) {
      const double along = contact[0] * normal[0] + contact[1] * normal[1] + contact[2] * normal[2];
      for (int i = 0; i < 3; ++i) contact[i] = tangential_scale * (contact[i] - along * normal[i]);
    }
    const mat3::Vec3 d = mat3::matvec(rotation_t.data(), contact);
    const double g = gain * force_scale;
    const double a = -std::expm1(-2.0 * M_PI * bandwidth * dt);
    const double u[3] = {d[0] * g, d[1] * g, d[2] * g};
    for (int i = 0; i < 3; ++i) {
      low_pass[i] += a * (u[i] - low_pass[i]);
      low_pass[3 + i] += a * (low_pass[i] - low_pass[3 + i]);
    }
    double dx = low_pass[3], dy = low_pass[4], dz = low_pass[5];
    const double norm = std::sqrt(dx * dx + dy * dy + dz * dz);
    if (norm > peak_force) {
      const double shrink = peak_force / norm;
      dx = dx * shrink, dy = dy * shrink, dz = dz * shrink;
      ++saturated;
    }
    const double fx = force[0], fy = force[1], fz = force[2];
    double sx = dx - fx, sy = dy - fy, sz = dz - fz;
    const double max_step = rate_limit * dt;
    const double step_norm = std::sqrt(sx * sx + sy * sy + sz * sz);
    if (step_norm > max_step) {
      const double shrink = max_step / step_norm;
      sx = sx * shrink, sy = sy * shrink, sz = sz * shrink;
      ++rate_limited;
    }
    force[0] = fx + sx, force[1] = fy + sy, force[2] = fz + sz;
    return force;
  }
};

}  // namespace wbc_cycle

// The slave's whole control cycle in one compiled call (wbc/control/controller.py, TeleopController, builds it
// and documents the cycle; tests/oracle_cycle.py is the same cycle written with the Python stages, the
// specification and the test oracle):
//
//     master sample → watchdog, clutch latch → the contact wrench (momentum observer, payload fit) → touching
//     → retarget (gate, clutch, pose map) → condition → workspace box → press and governed approach → aim
//     → torque-feasible accelerations → the IK QP → the joint reference (or a ruckig brake) → the torque
//     layer (+ the press through Jᵀ) → force reflection and the touched plane for the master
//
// One call per cycle over buffers bound once: the outputs are the controller's numpy arrays, written in place;
// no Python object is made. The IK and the torque layer are the very kernels the controller's NativeIK and
// TorqueController built (wbc/ik/ik_kernel.hpp, wbc/control/torque_kernel.hpp), reached through the pointers
// their capsules hand over; the stages are in wbc/control/cycle/. Nothing here names an arm: the model, the
// tool frame, the limits and the obstacles come from the controller.

#include <pybind11/numpy.h>
#include <pybind11/pybind11.h>
#include <pybind11/stl.h>

#include <chrono>
#include <cmath>
#include <string>
#include <vector>

#include <pinocchio/algorithm/kinematics.hpp>
#include <pinocchio/serialization/model.hpp>

#include "retarget/retarget.hpp"
#include "robots/numerics/mat3.hpp"
#include "wbc/control/cycle/contact.hpp"
#include "wbc/control/cycle/estimation.hpp"
#include "wbc/control/cycle/force.hpp"
#include "wbc/control/cycle/reference.hpp"
#include "wbc/control/cycle/target.hpp"
#include "wbc/control/torque_kernel.hpp"
#include "wbc/ik/ik_kernel.hpp"

namespace py = pybind11;
using namespace wbc_cycle;

namespace {

using Array = py::array_t<double, py::array::c_style | py::array::forcecast>;
using RowMatrix3 = Eigen::Matrix<double, 3, 3, Eigen::RowMajor>;
using Clock = std::chrono::steady_clock;

/// What the cycle is doing (wbc.control.controller.Mode by member name).
enum Mode : int { kFollow, kHold };
/// The cycle's flags, in CycleOutput.flags's order.
enum Flag : int { kEngaged, kHoldFlag, kIkOk, kReferenceOk, kGoverned, kTouching, kFlags };
/// The controller's counters (ControllerCounters by field name).
enum Counter : int {
  kCycles, kIkFallbacks, kReferenceErrors, kBadStates, kWatchdogTrips, kWrenchEstimated, kWorkspaceClamped, kCounters
};
constexpr const char* kCounterNames[] = {"cycles",         "ik_fallbacks",     "reference_errors", "bad_states",
                                         "watchdog_trips", "wrench_estimated", "workspace_clamped"};
/// The sample gate's counters (retarget.sample_gate.SampleCounters by field name; rejections by reason code).
constexpr const char* kRejectionNames[] = {"", "non_finite", "out_of_range", "bad_rotation", "stale", "duplicate"};
constexpr int kStages = 5;  // retarget, IK, joint reference, torque layer, force reflection
constexpr int kButtonClutch = 1;

/// A numpy array of ``size`` float64s, C-contiguous, held for writing every cycle.
double* bind_buffer(const py::dict& buffers, const char* name, py::ssize_t size, std::vector<py::object>& keep) {
  const py::object value = buffers[name];
  if (!py::isinstance<py::array_t<double>>(value))
    throw std::invalid_argument(std::string(name) + " must be a float64 array");
  py::array array = py::reinterpret_borrow<py::array>(value);
  if (!(array.flags() & py::array::c_style) || array.size() != size || !array.writeable())
    throw std::invalid_argument(std::string(name) + " must be a writable C-contiguous float64 array of " +
                                std::to_string(size) + " values");
  keep.push_back(value);
  return static_cast<double*>(array.mutable_data());
}

Vector vector(const py::dict& settings, const char* name, int size) {
  const Array array = settings[name].cast<Array>();
  if (array.size() != size)
    throw std::invalid_argument(std::string(name) + " must have " + std::to_string(size) + " values");
  return Eigen::Map<const Vector>(array.data(), size);
}

template <typename Kernel>
Kernel* unwrap(const py::object& kernel, const char* name) {
  const py::capsule capsule = kernel.attr("capsule")();
  if (std::string(capsule.name()) != name) throw std::invalid_argument(std::string("not a ") + name);
  return static_cast<Kernel*>(capsule.get_pointer());
}

class CycleKernel {
 public:
  static constexpr int kPayloadEvery = 10;       // the payload joins the torque layer's model so often
  static constexpr double kPayloadRadius = 0.02;  // the sphere a payload is modelled as (m)

  CycleKernel(const py::object& ik, const py::object& torque, const std::string& model_text, const py::dict& s,
              const py::dict& buffers, const std::vector<py::tuple>& obstacles)
      : ik_owner_(ik), torque_owner_(torque) {
    ik_ = unwrap<wbc_ik::IKKernel>(ik, wbc_ik::kCapsuleName);
    torque_ = unwrap<wbc_torque::TorqueKernel>(torque, wbc_torque::kCapsuleName);
    model_.loadFromString(model_text);
    anchor_ = pin::Data(model_);
    n_ = model_.nv;
    if (model_.nq != n_ || ik_->nv() != n_ || torque_->nv() != n_)
      throw std::invalid_argument("the cycle needs one model with nq = nv for the IK, the torque layer and itself");
    tool_ = s["tool_frame"].cast<int>();
    dt_ = s["dt"].cast<double>();
    position_command_ = s["position_command"].cast<bool>();
    aux_to_force_ = s["aux_to_force"].cast<bool>();

    // Retarget: the alignment, the gate's bounds.
    const Vector alignment = vector(s, "rotation", 9);
    std::copy_n(alignment.data(), 9, alignment_.begin());
    rotation_t_ = mat3::transpose(alignment_.data());
    position_scale_ = s["position_scale"].cast<double>();
    orientation_mode_ = static_cast<retarget::Mode>(s["orientation_mode"].cast<int>());
    max_position_norm_ = s["max_position_norm"].cast<double>();
    max_joint_angle_ = s["max_joint_angle"].cast<double>();
    rotation_tolerance_ = s["rotation_tolerance"].cast<double>();
    check_rotation_ = s["check_rotation"].cast<bool>();
    conditioner_.init(dt_, s["conditioning_delay"].cast<double>(), s["conditioning_time_constant"].cast<double>(),
                      s["max_extrapolation"].cast<double>());
    approach_.init(dt_, s["pose_gain"].cast<double>());
    has_workspace_ = s["has_workspace"].cast<bool>();
    workspace_low_ = vector(s, "workspace_low", 3);
    workspace_high_ = vector(s, "workspace_high", 3);

    // Contact: the guard and its obstacles, the detector, the estimator.
    guard_.tool_radius = s["tool_radius"].cast<double>();
    guard_.dt = dt_;
    guard_.touch_speed = s["touch_speed"].cast<double>();
    guard_.approach_rate = s["approach_rate"].cast<double>();
    guard_.model_tolerance = s["model_tolerance"].cast<double>();
    guard_.max_force = s["max_force"].cast<double>();
    guard_.preload = s["preload"].cast<double>();
    const double force_rate = s["force_rate"].cast<double>();
    guard_.rise = force_rate * dt_;
    guard_.fall = 4.0 * force_rate * dt_;
    guard_.surface.init(dt_, s["normal_time"].cast<double>());
    for (const py::tuple& item : obstacles) {
      Obstacle obstacle;
      obstacle.shape = static_cast<Obstacle::Shape>(item[0].cast<int>());
      const Array pos = item[1].cast<Array>(), size = item[2].cast<Array>(), rotation = item[3].cast<Array>();
      if (pos.size() != 3 || size.size() < 1 || size.size() > 3 || rotation.size() != 9)
        throw std::invalid_argument("an obstacle needs pos (3), size (1-3) and rotation (3×3)");
      obstacle.position = Eigen::Map<const Vector3>(pos.data());
      for (py::ssize_t i = 0; i < size.size(); ++i) obstacle.size[i] = size.data()[i];
      obstacle.rotation = Eigen::Map<const RowMatrix3>(rotation.data());
      guard_.obstacles.push_back(obstacle);
    }
    detector_.dt = dt_;
    detector_.on = s["touch_on"].cast<double>();
    detector_.off = s["touch_off"].cast<double>();
    detector_.hold = s["touch_hold"].cast<double>();
    estimator_.init(model_, tool_, dt_, vector(s, "observer_gain", n_), s["max_payload"].cast<double>(),
                    s["wrench_damping"].cast<double>());
    use_wrist_sensor_ = s["use_wrist_sensor"].cast<bool>();
    declared_payload_ = vector(s, "declared_payload", 4);

    // The reference, the torque layer's bounds, the force renderer, the watchdog.
    torque_share_ = s["torque_share"].cast<double>();
    acceleration_floor_ = s["acceleration_floor"].cast<double>();
    acceleration_scale_ = s["acceleration_scale"].cast<double>();
    effort_ = vector(s, "effort", n_);
    force_.rotation_t = rotation_t_;
    force_.force_scale = force_.scale_goal = s["force_scale"].cast<double>();
    force_.rate_limit = s["rate_limit"].cast<double>();
    force_.enabled = s["feedback"].cast<bool>();
    force_.bandwidth = s["bandwidth"].cast<double>();
    force_.tangential_scale = s["tangential_scale"].cast<double>();
    force_.peak_force = s["peak_force"].cast<double>();
    force_.ramp_time = s["ramp_time"].cast<double>();
    watchdog_timeout_ = s["watchdog_timeout"].cast<double>();

    // The buffers: the controller's output, its reference configuration, the joint reference, the IK's
    // acceleration limit and pose target.
    tool_position_ = bind_buffer(buffers, "tool_position", 3, keep_);
    tool_rotation_ = bind_buffer(buffers, "tool_rotation", 9, keep_);
    target_position_ = bind_buffer(buffers, "target_position", 3, keep_);
    target_rotation_ = bind_buffer(buffers, "target_rotation", 9, keep_);
    ik_target_position_ = bind_buffer(buffers, "ik_target_position", 3, keep_);
    press_force_ = bind_buffer(buffers, "press_force", 1, keep_);
    operator_force_ = bind_buffer(buffers, "operator_force", 1, keep_);
    master_position_ = bind_buffer(buffers, "master_position", 3, keep_);
    master_rotation_ = bind_buffer(buffers, "master_rotation", 9, keep_);
    wrench_ = bind_buffer(buffers, "wrench", 6, keep_);
    wrench_estimate_ = bind_buffer(buffers, "wrench_estimate", 6, keep_);
    payload_estimate_ = bind_buffer(buffers, "payload_estimate", 4, keep_);
    surface_normal_ = bind_buffer(buffers, "surface_normal", 3, keep_);
    surface_offset_ = bind_buffer(buffers, "surface_offset", 1, keep_);
    flags_ = bind_buffer(buffers, "flags", kFlags, keep_);
    acceleration_out_ = bind_buffer(buffers, "acceleration_limit", n_, keep_);
    compute_us_ = bind_buffer(buffers, "compute_us", 1, keep_);
    stage_us_ = bind_buffer(buffers, "stage_us", kStages, keep_);
    master_force_ = bind_buffer(buffers, "master_force", 3, keep_);
    command_tau_ = bind_buffer(buffers, "command_tau", n_, keep_);
    command_q_ = bind_buffer(buffers, "command_q", n_, keep_);
    command_dq_ = bind_buffer(buffers, "command_dq", n_, keep_);
    reference_q_ = bind_buffer(buffers, "reference_q", n_, keep_);
    acceleration_ = bind_buffer(buffers, "ik_acceleration", n_, keep_);
    pose_target_position_ = bind_buffer(buffers, "pose_target_position", 3, keep_);
    pose_target_rotation_t_ = bind_buffer(buffers, "pose_target_rotation_t", 9, keep_);
    reference_.init(dt_, s["brake_jerk_time"].cast<double>(), vector(s, "position_lower", n_),
                    vector(s, "position_upper", n_), vector(s, "velocity", n_), vector(s, "acceleration", n_),
                    vector(s, "jerk", n_), bind_buffer(buffers, "joint_q", n_, keep_), bind_buffer(buffers, "joint_dq", n_, keep_),
                    bind_buffer(buffers, "joint_ddq", n_, keep_));
    zeros_ = Vector::Zero(n_);
    press_torque_ = Vector::Zero(n_);
    q_ = dq_ = tau_ = Vector::Zero(n_);
  }

  /// The stages' part of TeleopController.reset, at the measured state: the reference held at q, the tool
  /// pose measured there, the estimator started, nothing engaged, touched or pressed.
  void reset(const Array& q_in, const Array& dq_in) {
    const Eigen::Map<const Vector> q(values(q_in, n_, "q"), n_), dq(values(dq_in, n_, "dq"), n_);
    if (all_finite(q.data(), n_)) {
      const pin::SE3& measured = tool_pose(q);
      Eigen::Map<Vector3>{tool_position_} = measured.translation();
      Eigen::Map<RowMatrix3>{tool_rotation_} = measured.rotation();
    }
    reference_.reset(q);
    estimator_.reset(q, dq);
    detector_.reset();
    guard_.reset();
    reset_retargeter();
    force_.reset();
    deadline_ = -kInf, alive_ = false;  // the watchdog: never fed
    mode_ = kFollow;
    await_release_ = heard_master_ = following_ = false;
  }

  /// One cycle with a master sample (MasterSample's fields) and the measured arm state (ArmState's).
  /// ``releasing``: the gripper opens this cycle (GripperCommand.opening), so whatever it held is let go of —
  /// the payload estimate, the contact guard, the detector and the torque layer's integral start afresh
  /// (release()), after this cycle's command and before its force reflection.
  void step(double t, int buttons, const Array& position, const Array& rotation, const Array& joint_angles,
            const Array& surface_force, const Array& q, const Array& dq, const Array& tau, const Array& wrench,
            double now, bool releasing) {
    Sample sample{t, buttons, values(position, 3, "sample.position"), values(rotation, 9, "sample.rotation"),
                  values(joint_angles, 3, "sample.joint_angles"), values(surface_force, 1, "sample.surface_force")[0]};
    cycle(&sample, q, dq, tau, wrench, now, releasing);
  }

  /// One cycle without a new master sample (``releasing`` as for step).
  void idle(const Array& q, const Array& dq, const Array& tau, const Array& wrench, double now, bool releasing) {
    cycle(nullptr, q, dq, tau, wrench, now, releasing);
  }

  /// Let go of what the gripper held: forget the payload's estimate (weighed afresh from here), the touched
  /// surface and the press, the detector's touch, and the torque layer's integral and last-good memory.
  void release() {
    estimator_.payload.reset();
    guard_.reset();
    detector_.reset();
    torque_->reset();
  }

  int mode() const { return mode_; }
  double force_scale() const { return force_.force_scale; }
  double force_scale_goal() const { return force_.scale_goal; }
  double force_gain() const { return force_.gain; }
  bool force_enabled() const { return force_.enabled; }
  void set_force_scale(double scale) { force_.set_force_scale(scale); }
  void set_force_feedback(bool on) { force_.set_force_feedback(on); }
  bool braking() const { return reference_.braking; }
  bool weighing() const { return estimator_.payload.weighing(); }

  /// The values the stages hold, by the settings tree's names (read back from where each is used).
  py::dict settings() const {
    py::dict out;
    out["dt"] = dt_;
    out["touch_speed"] = guard_.touch_speed, out["approach_rate"] = guard_.approach_rate;
    out["model_tolerance_m"] = guard_.model_tolerance, out["max_force_n"] = guard_.max_force;
    out["preload_n"] = guard_.preload, out["force_rate"] = guard_.rise / dt_;
    out["touch_on_n"] = detector_.on, out["touch_off_n"] = detector_.off;
    out["observer_gain"] = std::vector<double>(estimator_.observer.gain.data(),
                                               estimator_.observer.gain.data() + n_);
    out["max_payload_kg"] = estimator_.payload.max_mass;
    out["scale"] = force_.force_scale, out["rate_limit"] = force_.rate_limit;
    out["bandwidth_hz"] = force_.bandwidth, out["tangential_scale"] = force_.tangential_scale;
    out["timeout_s"] = watchdog_timeout_;
    out["position_scale"] = position_scale_, out["pose_gain"] = approach_.gain;
    out["conditioning_delay_s"] = conditioner_.delay;
    out["conditioning_time_constant_s"] = conditioner_.time_constant;
    return out;
  }
  bool pressing() const { return guard_.pressing; }

  /// Every count the stages keep, by name: the controller's, the sample gate's, the force renderer's, the
  /// estimator's, the detector's and the joint reference's.
  py::dict counters() const {
    py::dict out;
    for (int i = 0; i < kCounters; ++i) out[kCounterNames[i]] = counters_[i];
    out["accepted"] = accepted_, out["missing"] = missing_, out["engagements"] = engagements_;
    for (int code = 1; code < 6; ++code) out[kRejectionNames[code]] = rejections_[code];
    out["last_rejection"] = last_rejection_ ? py::object(py::str(kRejectionNames[last_rejection_])) : py::none();
    out["force_non_finite"] = force_.non_finite, out["force_saturated"] = force_.saturated;
    out["force_rate_limited"] = force_.rate_limited, out["force_toggles"] = force_.toggles;
    out["estimator_bad_input"] = estimator_.bad_input, out["estimator_implausible"] = estimator_.implausible;
    out["touches"] = detector_.touches;
    out["non_finite_step"] = reference_.non_finite_steps;
    out["step_outside_position_limits"] = reference_.steps_outside_limits;
    out["brake_errors"] = reference_.brake_errors;
    out["torque_bad_state"] = torque_counts_[0], out["torque_bad_reference"] = torque_counts_[1];
    out["torque_saturated"] = torque_counts_[2];
    return out;
  }

 private:
  struct Sample {
    double t;
    int buttons;
    const double *position, *rotation, *joint_angles;
    double surface_force;
  };

  const double* values(const Array& array, py::ssize_t size, const char* name) const {
    if (array.size() != size)
      throw std::invalid_argument(std::string(name) + " must have " + std::to_string(size) + " values");
    return array.data();
  }

  const pin::SE3& tool_pose(const Eigen::Ref<const Vector>& q) {
    pin::forwardKinematics(model_, anchor_, q);
    return pin::updateFramePlacement(model_, anchor_, tool_);
  }

  void reset_retargeter() {
    last_t_ = -kInf;
    engaged_ = just_engaged_ = seen_engagement_ = false;
  }

  /// Watchdog and re-engagement latch (TeleopController._supervise): the sample the retargeter may see.
  void supervise(Sample* sample, double now) {
    if (sample != nullptr) {
      if (!std::isfinite(now)) throw std::invalid_argument("now: must be finite");
      deadline_ = now + watchdog_timeout_;
      alive_ = true;
      heard_master_ = true;
    }
    bool expired = false;
    if (heard_master_) {
      expired = !(now <= deadline_);
      if (expired && alive_) alive_ = false;
    }
    if (expired && mode_ == kFollow) {
      mode_ = kHold;
      ++counters_[kWatchdogTrips];
      reset_retargeter();
      await_release_ = true;
    } else if (!expired && mode_ == kHold) {
      mode_ = kFollow;
    }
    if (sample != nullptr && await_release_) {
      if (sample->buttons & kButtonClutch)
        sample->buttons &= ~kButtonClutch;  // until the operator lets go, the sample counts as not engaged
      else
        await_release_ = false;
    }
  }

  /// The contact wrench (TeleopController._contact_wrench): the wrist sensor's less the payloads' weight where
  /// it is used, else the estimate from the efforts; the estimator runs either way.
  const Vector6& contact_wrench(const double* wrench) {
    const Vector6& estimate = estimator_.update(q_, dq_, tau_, detector_.touching);
    if (!(use_wrist_sensor_ && all_finite(wrench, 6))) {
      ++counters_[kWrenchEstimated];
      return estimate;
    }
    sensed_.noalias() = estimator_.payload.regressor * declared_payload_;
    sensed_ += estimator_.payload.wrench;
    sensed_ = Eigen::Map<const Vector6>(wrench) - sensed_;
    return sensed_;
  }

  /// The retargeter (PoseRetargeter.update over Clutch.step and SampleGate.admit), into the target buffers.
  void retarget(const Sample* sample, const pin::SE3& pose) {
    const Vector3 p = pose.translation();
    const RowMatrix3 r = pose.rotation();
    if (!(all_finite(p.data(), 3) && all_finite(r.data(), 9)))
      throw std::invalid_argument("slave_pose.position and slave_pose.rotation must be finite");
    just_engaged_ = false;
    enum { kNone, kEngage, kFollowing } event = kNone;
    if (sample == nullptr) {
      ++missing_;
    } else {
      const int code = retarget::rejection(sample->t, last_t_, sample->position, sample->rotation,
                                           sample->joint_angles, max_position_norm_, max_joint_angle_,
                                           rotation_tolerance_, check_rotation_);
      if (code != retarget::kAdmitted) {
        ++rejections_[code];
        last_rejection_ = code;
      } else {
        last_t_ = sample->t;
        ++accepted_;
        if (!(sample->buttons & kButtonClutch)) {
          engaged_ = false;
        } else if (engaged_) {
          event = kFollowing;
        } else {
          engaged_ = just_engaged_ = seen_engagement_ = true;
          ++engagements_;
          event = kEngage;
        }
      }
    }
    if (event == kEngage) {
      std::copy_n(r.data(), 9, slave_r0_.begin());
      retarget::engage(sample->position, sample->rotation, alignment_.data(), p.data(), slave_r0_.data(),
                       anchor_values_.data());
      Eigen::Map<Vector3>{target_position_} = p;
      Eigen::Map<RowMatrix3>{target_rotation_} = r;
    } else if (event == kFollowing) {
      retarget::follow(orientation_mode_, sample->position, sample->rotation, anchor_values_.data(),
                       alignment_.data(), position_scale_, slave_r0_.data(), target_position_, target_rotation_);
    }
    if (!seen_engagement_) {
      Eigen::Map<Vector3>{target_position_} = p;
      Eigen::Map<RowMatrix3>{target_rotation_} = r;
    }
  }

  /// Moves the goal into the workspace box, stopping its velocity along each clamped axis.
  void clamp_to_workspace(Goal& goal) {
    bool clamped = false;
    for (int axis = 0; axis < 3; ++axis) {
      const double value = goal.position[axis], low = workspace_low_[axis], high = workspace_high_[axis];
      if (value < low || value > high) {
        goal.position[axis] = value < low ? low : high;
        goal.velocity[axis] = 0.0;
        clamped = true;
      }
    }
    counters_[kWorkspaceClamped] += clamped;
  }

  /// The pose task's target (FrameTask.set_target): finite, a proper rotation; stored as p* and R*ᵀ.
  void set_pose_target(const Vector3& position, const Matrix3& rotation) {
    const RowMatrix3 r = rotation;
    if (!all_finite(position.data(), 3))
      throw std::invalid_argument("FrameTask target position must be finite");
    if (!(mat3::rotation_defect(r.data()) <= 1e-6))
      throw std::invalid_argument("FrameTask target rotation must be a finite rotation matrix (orthonormal, det +1)");
    Eigen::Map<Vector3>{pose_target_position_} = position;
    Eigen::Map<RowMatrix3>{pose_target_rotation_t_} = r.transpose();
  }

  static double us(Clock::time_point a, Clock::time_point b) {
    return std::chrono::duration<double, std::micro>(b - a).count();
  }

  void cycle(Sample* sample, const Array& q_in, const Array& dq_in, const Array& tau_in, const Array& wrench_in,
             double now, bool releasing) {
    const Clock::time_point start = Clock::now();
    q_ = Eigen::Map<const Vector>(values(q_in, n_, "state.q"), n_);
    dq_ = Eigen::Map<const Vector>(values(dq_in, n_, "state.dq"), n_);
    tau_ = Eigen::Map<const Vector>(values(tau_in, n_, "state.tau"), n_);
    const double* wrench = values(wrench_in, 6, "state.wrench");
    supervise(sample, now);
    if (sample != nullptr) {
      operator_force_[0] = sample->surface_force;
      std::copy_n(sample->position, 3, master_position_);
      std::copy_n(sample->rotation, 9, master_rotation_);
    }

    // Contact as measured: the wrench on the tool, touching or not (nothing while the payload is weighed).
    const Vector6& contact = contact_wrench(wrench);
    const bool expecting = guard_.expecting();
    const bool touching = detector_.update(contact.data(), expecting) && !estimator_.payload.weighing();
    if (estimator_.valid) {
      Eigen::Map<Vector3>{tool_position_} = estimator_.position;
      Eigen::Map<RowMatrix3>{tool_rotation_} = estimator_.rotation;
    }
    const Eigen::Map<Vector3> tool_position(tool_position_);

    // Retarget, anchored on the reference tool pose.
    Eigen::Map<Vector> reference_q(reference_q_, n_);
    const pin::SE3& tool = tool_pose(reference_q);
    const Vector3 tool_translation = tool.translation();
    const Matrix3 tool_rotation = tool.rotation();
    const long accepted = accepted_;
    retarget(sample, tool);
    const bool engaged = engaged_ && mode_ == kFollow;
    if (engaged) {
      const Eigen::Map<const Vector3> target_p(target_position_);
      const Matrix3 target_r = Eigen::Map<const RowMatrix3>(target_rotation_);
      if (just_engaged_ || !following_)
        conditioner_.reset(sample != nullptr ? sample->t : now, now, target_p, target_r);
      else if (accepted_ > accepted)
        conditioner_.push(sample->t, now, target_p, target_r);
      Goal& goal = const_cast<Goal&>(conditioner_.update(now));
      if (has_workspace_) clamp_to_workspace(goal);
      guard_.press(goal, tool_position, estimator_.velocity, touching, contact.head<3>(),
                   operator_force_[0] / force_.force_scale);
      approach_.aim(tool_translation, tool_rotation, goal);
      guard_.govern(tool_translation, approach_.position, approach_.gain, tool_position);
    } else {
      guard_.relax();  // nobody is pressing: the press force ramps down
    }
    press_force_[0] = guard_.force;
    const Clock::time_point t_retarget = Clock::now();

    // IK while following; otherwise brake to rest and hold, with q_ik on the held reference.
    Eigen::Map<Vector> acceleration(acceleration_, n_);
    bool ik_ok = true;
    Clock::time_point t_ik;
    if (engaged) {
      if (!following_) {  // (re-)engaged: the IK starts from the held reference
        reference_q = reference_.reference.q;
        ik_->reset_velocity(reference_.reference.dq.data());
        following_ = true;
      }
      set_pose_target(approach_.position, approach_.rotation);
      Eigen::Map<Vector3>{ik_target_position_} = approach_.position;
      torque_->acceleration_bounds(reference_q.data(), reference_.reference.dq.data(), torque_share_,
                                   acceleration_floor_, acceleration_);
      if (acceleration_scale_ != 1.0) acceleration *= acceleration_scale_;
      const wbc_ik::IKKernel::StepResult result = ik_->solve_step(reference_q.data(), dt_);
      ik_ok = result.status == wbc_ik::kSolved;
      t_ik = Clock::now();
      if (ik_ok) {
        const Eigen::Map<const Vector> v(ik_->velocity(), n_);
        step_ = v * dt_;
        if (!std::isfinite(step_.dot(step_))) throw std::invalid_argument("joint velocity must be finite");
        reference_q += step_;
        reference_.follow(reference_q, v);
      } else {
        ++counters_[kIkFallbacks];
      }
      if (!(ik_ok && reference_.reference.ok)) following_ = false;  // the next cycle restarts from the brake
    } else {
      following_ = false;
      t_ik = Clock::now();
    }
    if (!following_) {
      reference_.brake(acceleration);
      if (!all_finite(reference_.reference.q.data(), n_)) throw std::invalid_argument("q must be finite");
      reference_q = reference_.reference.q;
    }
    std::copy_n(acceleration_, n_, acceleration_out_);
    const Clock::time_point t_reference = Clock::now();
    const Reference& ref = reference_.reference;
    if (!ref.ok) ++counters_[kReferenceErrors];

    // Torque layer, and the press's wrench through Jᵀ. While pressing the integrator stands still and the
    // reference's acceleration feed-forward is dropped (controller.py says why).
    const bool pressing = guard_.pressing;
    torque_->set_integrating(!pressing);
    const double* ddq = pressing ? zeros_.data() : ref.ddq.data();
    if (!(all_finite(q_.data(), n_) && all_finite(dq_.data(), n_))) ++counters_[kBadStates];
    int flags;
    if (position_command_) {
      flags = torque_->feedforward(q_.data(), ref.dq.data(), ddq);
      std::copy_n(ref.q.data(), n_, command_q_);
      std::copy_n(ref.dq.data(), n_, command_dq_);
    } else {
      flags = torque_->compute(q_.data(), dq_.data(), ref.q.data(), ref.dq.data(), ddq);
    }
    torque_counts_[0] += bool(flags & wbc_torque::kBadState);
    torque_counts_[1] += bool(flags & wbc_torque::kBadReference);
    torque_counts_[2] += bool(flags & wbc_torque::kSaturated);
    Eigen::Map<Vector> command_tau(command_tau_, n_);
    command_tau = Eigen::Map<const Vector>(torque_->torque(), n_);
    if (pressing && estimator_.valid) {  // τ += Jᵀ [−F n; 0]
      press_torque_.noalias() = estimator_.jacobian.transpose() * guard_.press_wrench(tool_position);
      command_tau += press_torque_;
      command_tau = command_tau.cwiseMin(effort_).cwiseMax(-effort_);
    }
    if (counters_[kCycles] % kPayloadEvery == 0) carry_payload();
    const Clock::time_point t_torque = Clock::now();

    // Force reflection of the measured contact; the touched plane for the master's own rendering.
    Eigen::Map<Vector6>{wrench_} = contact;
    if (releasing) release();
    const double* normal = guard_.surface.active ? guard_.surface.normal.data() : nullptr;
    const int force_buttons = sample != nullptr && aux_to_force_ ? sample->buttons : -1;  // the gripper's else
    const double* force = force_.update(contact.data(), dt_, force_buttons, normal, touching);
    std::copy_n(force, 3, master_force_);
    const Vector3 *plane_point = nullptr, *plane_normal = nullptr;
    if (engaged && guard_.plane(plane_point, plane_normal)) {
      const mat3::Vec3 n = mat3::matvec(rotation_t_.data(), plane_normal->data());
      std::copy(n.begin(), n.end(), surface_normal_);
      // The stylus position whose target is the plane's point: p_m = p_m0 + R_rmᵀ (p − p_s0) / s.
      const double* anchor = anchor_values_.data();
      const double relative[] = {(*plane_point)[0] - anchor[3], (*plane_point)[1] - anchor[4],
                                 (*plane_point)[2] - anchor[5]};
      const mat3::Vec3 mapped = mat3::matvec(rotation_t_.data(), relative);
      double offset = 0.0;
      for (int i = 0; i < 3; ++i) offset += n[i] * (mapped[i] / position_scale_ + anchor[i]);
      surface_offset_[0] = offset;
    } else {
      surface_normal_[0] = surface_normal_[1] = surface_normal_[2] = 0.0;
      surface_offset_[0] = 0.0;
    }
    Eigen::Map<Vector6>{wrench_estimate_} = estimator_.wrench;
    payload_estimate_[0] = estimator_.payload.mass();
    Eigen::Map<Vector3>{payload_estimate_ + 1} = estimator_.payload.com();
    const Clock::time_point t_reflect = Clock::now();

    flags_[kEngaged] = engaged, flags_[kHoldFlag] = mode_ == kHold, flags_[kIkOk] = ik_ok;
    flags_[kReferenceOk] = ref.ok, flags_[kGoverned] = engaged && guard_.governed, flags_[kTouching] = touching;
    ++counters_[kCycles];
    const Clock::time_point end = Clock::now();
    stage_us_[0] = us(start, t_retarget), stage_us_[1] = us(t_retarget, t_ik), stage_us_[2] = us(t_ik, t_reference);
    stage_us_[3] = us(t_reference, t_torque), stage_us_[4] = us(t_torque, t_reflect);
    compute_us_[0] = us(start, end);
  }

  /// The estimated payload into the torque layer's model (TorqueController.carry of PayloadEstimator.held).
  void carry_payload() {
    const pin::Frame& frame = model_.frames[tool_];
    double mass = 0.0;
    Vector3 centre;
    pin::Inertia inertia = pin::Inertia::Zero();
    if (estimator_.payload.held(mass, centre)) {
      const double rotational = 0.4 * mass * std::pow(kPayloadRadius, 2);
      inertia = frame.placement.act(pin::Inertia(mass, centre, rotational * Matrix3::Identity()));
    }
    torque_->set_extra_inertia(static_cast<int>(frame.parentJoint), inertia);
  }


  py::object ik_owner_, torque_owner_;
  wbc_ik::IKKernel* ik_ = nullptr;
  wbc_torque::TorqueKernel* torque_ = nullptr;
  std::vector<py::object> keep_;
  pin::Model model_;
  pin::Data anchor_;
  int n_ = 0, tool_ = 0;
  double dt_ = 0.0;
  bool position_command_ = false, aux_to_force_ = true;

  mat3::Mat3 alignment_{}, rotation_t_{}, slave_r0_{};
  std::array<double, 18> anchor_values_{};
  double position_scale_ = 1.0, max_position_norm_ = 0.5, max_joint_angle_ = M_PI, rotation_tolerance_ = 1e-4;
  retarget::Mode orientation_mode_ = retarget::kFull;
  bool check_rotation_ = true;
  double last_t_ = -kInf;
  bool engaged_ = false, just_engaged_ = false, seen_engagement_ = false;
  long accepted_ = 0, missing_ = 0, engagements_ = 0, rejections_[6] = {};
  int last_rejection_ = 0;

  TargetConditioner conditioner_;
  ApproachLaw approach_;
  bool has_workspace_ = false;
  Vector workspace_low_, workspace_high_;
  ContactGuard guard_;
  ContactDetector detector_;
  ContactEstimator estimator_;
  bool use_wrist_sensor_ = true;
  Vector declared_payload_;
  Vector6 sensed_ = Vector6::Zero();
  JointReference reference_;
  ForceRenderer force_;
  double torque_share_ = 0.8, acceleration_floor_ = 0.1, acceleration_scale_ = 1.0;
  Vector effort_, zeros_, press_torque_, step_, q_, dq_, tau_;
  double watchdog_timeout_ = 0.05, deadline_ = -kInf;
  bool alive_ = false;
  int mode_ = kFollow;
  bool await_release_ = false, heard_master_ = false, following_ = false;
  long counters_[kCounters] = {};
  long torque_counts_[3] = {};

  double *tool_position_, *tool_rotation_, *target_position_, *target_rotation_, *ik_target_position_;
  double *press_force_, *operator_force_, *master_position_, *master_rotation_, *wrench_, *wrench_estimate_;
  double *payload_estimate_, *surface_normal_, *surface_offset_, *flags_, *acceleration_out_, *compute_us_;
  double *stage_us_, *master_force_, *command_tau_, *command_q_, *command_dq_, *reference_q_, *acceleration_;
  double *pose_target_position_, *pose_target_rotation_t_;
};

}  // namespace

PYBIND11_MODULE(_cycle_kernel, m) {
  m.doc() = "The slave's whole control cycle in one call (wbc/control/controller.py builds and documents it).";
  py::enum_<Mode>(m, "Mode", "wbc.control.controller.Mode by member name.")
      .value("FOLLOW", kFollow)
      .value("HOLD", kHold);
  py::enum_<Obstacle::Shape>(m, "ObstacleShape", "robots.obstacles.Obstacle.shape by name.")
      .value("box", Obstacle::kBox)
      .value("sphere", Obstacle::kSphere)
      .value("capsule", Obstacle::kCapsule)
      .value("cylinder", Obstacle::kCylinder);
  // The constants the stages are written with, by the name of the Python module's constant each is:
  // wbc.control.cycle gives the kernel every tunable, and tests/test_cycle_kernel.py checks these against
  // the Python stages, the specification.
  py::dict constants;
  constants["wbc.control.touch.SLIDING_SPEED"] = TouchedSurface::kSlidingSpeed;
  constants["wbc.control.touch.IMPACT_SPEED"] = TouchedSurface::kImpactSpeed;
  constants["wbc.control.touch.APPROACH_LAG_S"] = TouchedSurface::kApproachLag;
  constants["wbc.control.touch.NORMAL_FORCE"] = TouchedSurface::kNormalForce;
  constants["wbc.control.payload.MOMENT_LEVER"] = PayloadEstimator::kMomentLever;
  constants["wbc.control.payload.QUIET_AFTER_CONTACT_S"] = PayloadEstimator::kQuietAfterContact;
  constants["wbc.control.payload.MAX_SPEED"] = PayloadEstimator::kMaxSpeed;
  constants["wbc.control.payload.MAX_ACCELERATION"] = PayloadEstimator::kMaxAcceleration;
  constants["wbc.control.payload.WEIGHING_S"] = PayloadEstimator::kWeighing;
  constants["wbc.control.payload.MAX_OFFSET"] = PayloadEstimator::kMaxOffset;
  constants["wbc.control.payload.DEAD_MASS"] = PayloadEstimator::kDeadMass;
  constants["wbc.control.payload.DRIFT_MASS"] = PayloadEstimator::kDriftMass;
  constants["wbc.control.payload.DRIFT_MOMENT"] = PayloadEstimator::kDriftMoment;
  constants["wbc.control.payload.PRIOR_MASS"] = PayloadEstimator::kPriorMass;
  constants["wbc.control.payload.PRIOR_MOMENT"] = PayloadEstimator::kPriorMoment;
  constants["wbc.control.payload.RESIDUAL_NOISE"] = PayloadEstimator::kResidualNoise;
  constants["wbc.control.payload.FIT_EVERY"] = PayloadEstimator::kFitEvery;
  constants["wbc.control.reflection.ACCELERATION_TIME_S"] = ContactEstimator::kAccelerationTime;
  constants["wbc.control.contact_guard.TOUCHING"] = ContactGuard::kTouching;
  constants["wbc.control.contact_guard.GIVE"] = ContactGuard::kGive;
  constants["wbc.control.contact_guard.SURFACE_GRACE_S"] = ContactGuard::kSurfaceGrace;
  constants["wbc.control.contact_guard.GOVERNED_HOLD_S"] = ContactGuard::kGovernedHold;
  constants["wbc.control.contact_guard.GOVERN_LEAD"] = ContactGuard::kGovernLead;
  constants["retarget.conditioning.OFFSET_CREEP"] = TargetConditioner::kOffsetCreep;
  constants["retarget.conditioning.HISTORY"] = TargetConditioner::kHistory;
  constants["wbc.control.approach.APPROACH_ACCELERATION"] = ApproachLaw::kAcceleration;
  constants["wbc.control.approach.APPROACH_ANGULAR_ACCELERATION"] = ApproachLaw::kAngularAcceleration;
  constants["wbc.control.controller.PAYLOAD_EVERY"] = CycleKernel::kPayloadEvery;
  constants["robots.payload.PAYLOAD_RADIUS"] = CycleKernel::kPayloadRadius;
  constants["robots.payload.GRAVITY"] = py::make_tuple(0.0, 0.0, PayloadEstimator::kGravityZ);
  constants["robots.interfaces.BUTTON_CLUTCH"] = kButtonClutch;
  constants["robots.interfaces.BUTTON_AUX"] = ForceRenderer::kButtonAux;
  m.attr("CONSTANTS") = constants;
  m.attr("COUNTERS") = py::make_tuple(kCounterNames[0], kCounterNames[1], kCounterNames[2], kCounterNames[3],
                                      kCounterNames[4], kCounterNames[5], kCounterNames[6]);
  py::class_<CycleKernel>(m, "CycleKernel")
      .def(py::init<const py::object&, const py::object&, const std::string&, const py::dict&, const py::dict&,
                    const std::vector<py::tuple>&>(),
           py::arg("ik"), py::arg("torque"), py::arg("model_text"), py::arg("settings"), py::arg("buffers"),
           py::arg("obstacles"))
      .def("reset", &CycleKernel::reset, py::arg("q"), py::arg("dq"))
      .def("step", &CycleKernel::step, py::arg("t"), py::arg("buttons"), py::arg("position"), py::arg("rotation"),
           py::arg("joint_angles"), py::arg("surface_force"), py::arg("q"), py::arg("dq"), py::arg("tau"),
           py::arg("wrench"), py::arg("now"), py::arg("releasing") = false)
      .def("idle", &CycleKernel::idle, py::arg("q"), py::arg("dq"), py::arg("tau"), py::arg("wrench"),
           py::arg("now"), py::arg("releasing") = false)
      .def("release", &CycleKernel::release)
      .def_property_readonly("mode", &CycleKernel::mode)
      .def_property_readonly("force_scale", &CycleKernel::force_scale)
      .def_property_readonly("force_scale_goal", &CycleKernel::force_scale_goal)
      .def_property_readonly("force_gain", &CycleKernel::force_gain)
      .def_property_readonly("force_enabled", &CycleKernel::force_enabled)
      .def_property_readonly("braking", &CycleKernel::braking)
      .def_property_readonly("weighing", &CycleKernel::weighing)
      .def("settings", &CycleKernel::settings)
      .def_property_readonly("pressing", &CycleKernel::pressing)
      .def("set_force_scale", &CycleKernel::set_force_scale)
      .def("set_force_feedback", &CycleKernel::set_force_feedback)
      .def("counters", &CycleKernel::counters);
}

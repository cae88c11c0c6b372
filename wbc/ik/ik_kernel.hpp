// The differential IK's kernel, a class shared by its binding (wbc/ik/_ik_kernel.cpp, which NativeIK
// drives) and the compiled control cycle (wbc/control/_cycle_kernel.cpp, which steps the very instance a
// NativeIK built, through the pointer IKKernel.capsule hands it).
//
// One call of IKKernel::solve builds and solves, in C++, the QP of one control step:
//
//     minimise   ½ vᵀ H v + gᵀ v          H = AᵀA + (Σμ + ε) I,  g = Aᵀb / dt  (stacked task rows A, b)
//     subject to lower ≤ v ≤ upper        (velocity, position and acceleration limits, intersected in order)
//                G v ≤ h                  (collision velocity dampers, rows of unit norm, and the rows of
//                                          inequality limits written in Python)
//
// with the kinematics (Pinocchio), the distances and witness points (coal through Pinocchio's geometry
// model), the QP (with rows, a warm-started proxsuite::proxqp::dense::QP, built once; box-only, the exact
// active set of wbc/ik/box_qp.hpp) and the look-ahead check of
// the solved step against the exact geometry at q ⊕ v dt (tasks/collision.py) all in one call, so a
// control cycle pays Python's call overhead once instead of some hundred times.
//
// The built-in tasks and limits are computed here. A task or limit written in Python takes part through
// buffers the Python side fills before each call (its weighted rows A, b and damping μ; its velocity box;
// its inequality rows G, h), which the kernel stacks with its own. tests/oracle_ik.py builds the same QP
// in numpy and tests/test_native_ik.py holds the two to the same answer.
//
// The Python side owns the problem's data: task targets are read each call straight from the tasks'
// numpy buffers (bound once, never copied), costs and gains are re-sent when they change. The codes
// shared with Python (statuses, task, limit and shape kinds) are exported by name (py::enum_), so
// reordering an enum cannot remap them.

#pragma once

#include <pybind11/numpy.h>
#include <pybind11/pybind11.h>
#include <pybind11/stl.h>

#include <algorithm>
#include <cmath>
#include <cstdio>
#include <limits>
#include <memory>
#include <numeric>
#include <string>
#include <vector>

#include <coal/shape/geometric_shapes.h>
#include <pinocchio/algorithm/frames.hpp>
#include <pinocchio/algorithm/geometry.hpp>
#include <pinocchio/algorithm/jacobian.hpp>
#include <pinocchio/collision/distance.hpp>
#include <pinocchio/multibody/data.hpp>
#include <pinocchio/multibody/geometry.hpp>
#include <pinocchio/multibody/model.hpp>
#include <pinocchio/serialization/model.hpp>
#include <pinocchio/spatial/explog.hpp>
#include <proxsuite/proxqp/dense/dense.hpp>

#include "wbc/ik/box_qp.hpp"

namespace wbc_ik {

namespace py = pybind11;
namespace pin = pinocchio;
namespace qp = proxsuite::proxqp;

using Matrix = Eigen::MatrixXd;
using RowMatrix = Eigen::Matrix<double, Eigen::Dynamic, Eigen::Dynamic, Eigen::RowMajor>;
using Vector = Eigen::VectorXd;
using Matrix3 = Eigen::Matrix3d;
using Vector3 = Eigen::Vector3d;
using RowMatrix3 = Eigen::Matrix<double, 3, 3, Eigen::RowMajor>;
using Array = py::array_t<double, py::array::c_style>;


constexpr double kInf = std::numeric_limits<double>::infinity();
/// The name of the capsule that hands an IKKernel to the compiled cycle.
constexpr const char* kCapsuleName = "wbc.ik.IKKernel";
constexpr auto kNone = std::nullopt;  // an absent QP block (no equality rows, no inequality rows)

// Exported to Python by name (see PYBIND11_MODULE): the values are private to this file.
enum Status : int { kSolved, kInfeasible, kSolverFailed, kNonFinite };
enum TaskKind : int { kFrame, kPosition, kOrientation, kPosture, kDamping, kCustomTask };
enum LimitKind : int { kVelocity, kConfiguration, kAcceleration, kCustomLimit };
enum ShapeKind : int { kBox, kSphere, kCylinder, kCapsule };

inline bool is_frame_task(TaskKind kind) { return kind == kFrame || kind == kPosition || kind == kOrientation; }

/// A numpy buffer of exactly ``size`` float64s, C-contiguous, held (not copied) for reading every call.
Array bind_buffer(const py::array& array, py::ssize_t size, const char* name) {
  if (!py::isinstance<Array>(array) || !(array.flags() & py::array::c_style) || array.size() != size)
    throw std::invalid_argument(std::string(name) + " must be a C-contiguous float64 array of " +
                                std::to_string(size) + " values");
  return py::reinterpret_borrow<Array>(array);
}

/// The values of a 1-D numpy array as an Eigen vector of length ``size`` (copied).
Vector to_vector(const Array& array, py::ssize_t size, const char* name) {
  if (array.size() != size)
    throw std::invalid_argument(std::string(name) + " must have " + std::to_string(size) + " values");
  return Eigen::Map<const Vector>(array.data(), size);
}

/// min that propagates NaN like numpy's minimum.
inline double nan_min(double a, double b) { return (std::isnan(a) || a < b) ? a : b; }

const char* proxqp_status_name(qp::QPSolverOutput status) {
  switch (status) {
    case qp::QPSolverOutput::PROXQP_SOLVED: return "PROXQP_SOLVED";
    case qp::QPSolverOutput::PROXQP_MAX_ITER_REACHED: return "PROXQP_MAX_ITER_REACHED";
    case qp::QPSolverOutput::PROXQP_PRIMAL_INFEASIBLE: return "PROXQP_PRIMAL_INFEASIBLE";
    case qp::QPSolverOutput::PROXQP_SOLVED_CLOSEST_PRIMAL_FEASIBLE:
      return "PROXQP_SOLVED_CLOSEST_PRIMAL_FEASIBLE";
    case qp::QPSolverOutput::PROXQP_DUAL_INFEASIBLE: return "PROXQP_DUAL_INFEASIBLE";
    default: return "PROXQP_NOT_RUN";
  }
}

/// One task's stacked weighted rows: A = W J (dim × nv), b = α W e, μ = λ‖b‖² (wbc/ik/differential.py, tasks/).
struct TaskRows {
  TaskKind kind = kFrame;
  int frame_id = 0;
  int dim = 0;
  Vector cost;          // w (dim)
  Vector weighted_gain; // α w (dim)
  double lm_damping = 0.0;
  Array target_position;  // (3,) m — FrameTask/PositionTask
  Array target_rotation_t;  // (3, 3) row-major — FrameTask/OrientationTask: R*ᵀ
  Array target_posture;   // (nq,) — PostureTask
  // A task written in Python: its rows A (dim × nv), b (dim) and μ (1), filled by Python before each call.
  Array custom_rows, custom_offsets, custom_damping;
};

/// One velocity box (tasks/limits.py).
struct BoxLimit {
  LimitKind kind = kVelocity;
  bool soft = false;
  RowMatrix bounds;  // (2, nv): velocity bounds, or position bounds [q_min + m; q_max − m]
  Array acceleration;  // (nv,): the limit's own buffer, read at every solve (its owner may refill it)
  double gain = 1.0;
  Array custom_bounds;  // a limit written in Python: its box (2 × nv), filled by Python before each call
};

/// The inequality rows G v ≤ h (m × nv, m) of a limit written in Python, filled by Python before each call
/// (unused rows 0 · v ≤ +inf); they sit after the collision rows in the QP.
struct InequalityRows {
  Array G, h;
  int rows = 0;
};

/// The collision pairs and their per-cycle state (tasks/collision.py).
struct Collision {
  pin::GeometryModel geometry_model;
  std::unique_ptr<pin::GeometryData> geometry_data;
  int n_pairs = 0;
  int max_rows = 0;
  double safety = 0.0, influence = 0.0, rate = 0.0, min_row_norm = 0.0;
  int lookahead_rounds = 0, lookahead_rows = 0;
  double lookahead_tolerance = 0.0;
  RowMatrix masks[2];  // (pairs, nv): 1 where the joint moves the pair's first / second geom
  RowMatrix approach;  // (pairs, nv): Σ R_j over the joints moving either geom
  Vector lower_bounds;  // a lower bound on each pair's distance
  Vector last_q;
  bool primed = false;
  // Per-cycle rows: wrench lines [n; p × n] at the witness points, masks, distances, pair indices.
  RowMatrix lines[2];
  RowMatrix row_masks[2];
  Vector distances;
  std::vector<int> row_pairs;
  // The look-ahead check at q ⊕ v dt: distances and wrench lines of the rows' pairs, the late rows, the
  // rows filled for them and the pairs of the extra rows.
  Vector ahead_distances;
  RowMatrix ahead_lines[2];
  std::vector<int> late, filled, lookahead_pairs;
};

/// out = [n; p_a × n], [n; p_b × n] of a distance result (tasks/collision.py _wrench_lines).
void wrench_lines(const coal::DistanceResult& result, RowMatrix (&lines)[2], int row) {
  const Vector3 n = result.normal;
  const Vector3 a = result.nearest_points[0], b = result.nearest_points[1];
  lines[0].row(row) << n.transpose(), a.cross(n).transpose();
  lines[1].row(row) << n.transpose(), b.cross(n).transpose();
}

class IKKernel {
 public:
  IKKernel(const std::string& model_text, double regularization, double eps_abs, int warm_iterations,
           int cold_iterations, double primal_infeasibility, double active_tolerance)
      : regularization_(regularization),
        eps_abs_(eps_abs),
        warm_iterations_(warm_iterations),
        cold_iterations_(cold_iterations),
        primal_infeasibility_(primal_infeasibility),
        active_tolerance_(active_tolerance) {
    model_.loadFromString(model_text);
    for (std::size_t j = 1; j < model_.joints.size(); ++j)
      if (model_.joints[j].nq() != model_.joints[j].nv())
        throw std::invalid_argument("the native IK supports joints with nq = nv only (revolute, prismatic)");
    data_ = pin::Data(model_);
    ahead_ = pin::Data(model_);
    nv_ = model_.nv;
    previous_velocity_ = Vector::Zero(nv_);
    v_ = Vector::Zero(nv_);
    box_ = RowMatrix(2, nv_);
    bounds_ = RowMatrix(2, nv_);
    box_lower_ = box_upper_ = row_ = Eigen::RowVectorXd(nv_);
    qp_lower_ = qp_upper_ = Vector(nv_);
    frame_jacobian_ = Matrix::Zero(6, nv_);
    q_next_ = Vector(model_.nq);
  }

  int nv() const { return nv_; }

  // ------------------------------------------------------------------ problem set-up
    /// A frame task reading its target from the task's buffers p* (3) and R*ᵀ (3 × 3, row-major).
  void add_frame_task(TaskKind kind, int frame_id, const py::array& target_position,
                      const py::array& target_rotation_t) {
    if (!is_frame_task(kind)) throw std::invalid_argument("add_frame_task takes a frame task kind");
    if (frame_id < 0 || frame_id >= static_cast<int>(model_.nframes))
      throw std::invalid_argument("frame id " + std::to_string(frame_id) + " is not in the model");
    TaskRows task;
    task.kind = kind;
    task.frame_id = frame_id;
    task.dim = kind == kFrame ? 6 : 3;
    if (kind != kOrientation) task.target_position = bind_buffer(target_position, 3, "target position");
    if (kind != kPosition) task.target_rotation_t = bind_buffer(target_rotation_t, 9, "target rotation");
    add_task(std::move(task));
  }

  void add_joint_task(TaskKind kind, const py::array& target_posture) {
    if (kind != kPosture && kind != kDamping) throw std::invalid_argument("add_joint_task takes a joint task kind");
    TaskRows task;
    task.kind = kind;
    task.dim = nv_;
    if (kind == kPosture) task.target_posture = bind_buffer(target_posture, model_.nq, "posture target");
    add_task(std::move(task));
  }

  /// A task written in Python: each call reads its rows A = W J from ``rows`` (dim × nv), b = α W e from
  /// ``offsets`` (dim) and μ from ``damping`` (1), buffers Python fills before the call.
  void add_custom_task(const py::array& rows, const py::array& offsets, const py::array& damping) {
    if (rows.ndim() != 2 || rows.shape(1) != nv_)
      throw std::invalid_argument("custom task rows must have shape (dim, nv)");
    TaskRows task;
    task.kind = kCustomTask;
    task.dim = static_cast<int>(rows.shape(0));
    task.custom_rows = bind_buffer(rows, task.dim * nv_, "custom task rows");
    task.custom_offsets = bind_buffer(offsets, task.dim, "custom task offsets");
    task.custom_damping = bind_buffer(damping, 1, "custom task damping");
    add_task(std::move(task));
  }

  /// Costs and gains of built-in task ``index`` (re-sent by Python whenever that task's parameters change).
  void set_task_weights(int index, const Array& cost, double gain, double lm_damping) {
    TaskRows& task = tasks_.at(index);
    if (task.kind == kCustomTask) throw std::invalid_argument("a custom task applies its own weights");
    task.cost = to_vector(cost, task.dim, "task cost");
    task.weighted_gain = gain * task.cost;
    task.lm_damping = lm_damping;
  }

  void add_limit(LimitKind kind, bool soft, const Array& bounds, const Array& acceleration, double gain) {
    if (kind == kCustomLimit) throw std::invalid_argument("a custom limit is added with add_custom_limit");
    BoxLimit limit;
    limit.kind = kind;
    limit.soft = soft;
    limit.gain = gain;
    if (kind == kAcceleration) {
      limit.acceleration = bind_buffer(acceleration, nv_, "acceleration limit");
    } else {
      if (bounds.ndim() != 2 || bounds.shape(0) != 2 || bounds.shape(1) != nv_)
        throw std::invalid_argument("limit bounds must have shape (2, nv)");
      limit.bounds = Eigen::Map<const RowMatrix>(bounds.data(), 2, nv_);
    }
    push_limit(std::move(limit));
  }

  /// A box limit written in Python: each call reads its box (2 × nv: lower; upper) from ``bounds``, a buffer
  /// Python fills before the call; ``soft`` as for the built-in limits.
  void add_custom_limit(bool soft, const py::array& bounds) {
    BoxLimit limit;
    limit.kind = kCustomLimit;
    limit.soft = soft;
    limit.custom_bounds = bind_buffer(bounds, 2 * nv_, "custom limit bounds");
    push_limit(std::move(limit));
  }

  /// The inequality rows G v ≤ h of a limit written in Python: each call reads them from ``G`` (m × nv) and
  /// ``h`` (m), buffers Python fills before the call.
  void add_inequality_rows(const py::array& G, const py::array& h) {
    if (G.ndim() != 2 || G.shape(1) != nv_ || G.shape(0) < 1)
      throw std::invalid_argument("inequality rows must have shape (m ≥ 1, nv)");
    InequalityRows rows;
    rows.rows = static_cast<int>(G.shape(0));
    rows.G = bind_buffer(G, rows.rows * nv_, "inequality rows G");
    rows.h = bind_buffer(h, rows.rows, "inequality bounds h");
    inequality_rows_ += rows.rows;
    inequalities_.push_back(std::move(rows));
  }

  void add_geometry(const std::string& name, ShapeKind shape, const Array& size, int parent_joint,
                    int parent_frame, const Array& placement) {
    static const py::ssize_t sizes[] = {3, 1, 2, 2};  // box, sphere, cylinder, capsule
    if (size.size() != sizes[shape] || placement.size() != 16)
      throw std::invalid_argument(name + ": a shape needs its sizes (box 3, sphere 1, cylinder/capsule 2) "
                                         "and a 4×4 placement");
    if (parent_joint < 0 || parent_joint >= static_cast<int>(model_.njoints))
      throw std::invalid_argument(name + ": parent joint " + std::to_string(parent_joint) +
                                  " is not in the model");
    const double* s = size.data();
    std::shared_ptr<coal::CollisionGeometry> geometry;
    switch (shape) {
      case kBox: geometry = std::make_shared<coal::Box>(s[0], s[1], s[2]); break;
      case kSphere: geometry = std::make_shared<coal::Sphere>(s[0]); break;
      case kCylinder: geometry = std::make_shared<coal::Cylinder>(s[0], s[1]); break;
      case kCapsule: geometry = std::make_shared<coal::Capsule>(s[0], s[1]); break;
      default: break;  // checked above
    }
    Eigen::Map<const Eigen::Matrix<double, 4, 4, Eigen::RowMajor>> M(placement.data());
    pin::SE3 pose(Matrix3(M.topLeftCorner<3, 3>()), Vector3(M.topRightCorner<3, 1>()));
    collision_.geometry_model.addGeometryObject(
        pin::GeometryObject(name, static_cast<pin::JointIndex>(parent_joint),
                            static_cast<pin::FrameIndex>(parent_frame), pose, geometry));
  }

  void set_collision(const std::vector<std::pair<int, int>>& pairs, const Array& first_masks,
                     const Array& second_masks, const Array& approach, double safety, double influence,
                     double approach_speed, int max_rows, double gjk_tolerance, double min_row_norm,
                     int lookahead_rounds, int lookahead_rows, double lookahead_tolerance) {
    Collision& c = collision_;
    const int P = static_cast<int>(pairs.size());
    for (const Array* table : {&first_masks, &second_masks, &approach})
      if (table->size() != static_cast<py::ssize_t>(P) * nv_)
        throw std::invalid_argument("collision masks and approach bounds must be (pairs × nv)");
    const int n_geoms = static_cast<int>(c.geometry_model.ngeoms);
    for (const auto& [a, b] : pairs) {
      if (a < 0 || b < 0 || a >= n_geoms || b >= n_geoms || a == b)
        throw std::invalid_argument("collision pair (" + std::to_string(a) + ", " + std::to_string(b) +
                                    ") names unknown geoms");
      c.geometry_model.addCollisionPair(pin::CollisionPair(a, b));
    }
    c.geometry_data = std::make_unique<pin::GeometryData>(c.geometry_model);
    for (auto& request : c.geometry_data->distanceRequests) request.gjk_tolerance = gjk_tolerance;
    c.n_pairs = P;
    c.max_rows = max_rows;
    c.safety = safety;
    c.influence = influence;
    c.rate = approach_speed / (influence - safety);
    c.min_row_norm = min_row_norm;
    c.masks[0] = Eigen::Map<const RowMatrix>(first_masks.data(), P, nv_);
    c.masks[1] = Eigen::Map<const RowMatrix>(second_masks.data(), P, nv_);
    c.approach = Eigen::Map<const RowMatrix>(approach.data(), P, nv_);
    c.lower_bounds = Vector::Constant(P, -kInf);
    c.last_q = Vector::Zero(model_.nq);
    for (int side = 0; side < 2; ++side) {
      c.lines[side] = RowMatrix(P, 6);
      c.row_masks[side] = RowMatrix(P, nv_);
    }
    c.distances = Vector(P);
    c.row_pairs.assign(P, 0);
    c.lookahead_rounds = lookahead_rounds;
    c.lookahead_rows = lookahead_rows;
    c.lookahead_tolerance = lookahead_tolerance;
    c.ahead_distances = Vector(max_rows);
    for (int side = 0; side < 2; ++side) c.ahead_lines[side] = RowMatrix(max_rows, 6);
    c.late.reserve(max_rows);
    c.filled.reserve(max_rows);
    c.lookahead_pairs.assign(lookahead_rows, 0);
    collision_rows_ = max_rows + lookahead_rows;
  }

  /// Size the stacked rows and the inequality rows (collision rows first, then the custom limits' rows),
  /// and build the two solvers (box only, and proxqp's QP with the rows).
  void finalize() {
    int rows = 0;
    for (const auto& task : tasks_) rows += task.dim;
    A_ = RowMatrix::Zero(rows, nv_);
    b_ = Vector::Zero(rows);
    H_ = Matrix::Zero(nv_, nv_);
    c_ = Vector::Zero(nv_);
    n_rows_ = collision_rows_ + inequality_rows_;
    G_ = RowMatrix::Zero(n_rows_, nv_);
    h_ = Vector::Constant(n_rows_, kInf);
    l_ = Vector::Constant(n_rows_, -kInf);
    Gv_ = Vector(n_rows_);
    box_qp_.resize(nv_);
    if (n_rows_) qp_rows_ = make_qp(n_rows_);
  }

  // ------------------------------------------------------------------ the step
  void reset(const Array& velocity) {
    previous_velocity_ = to_vector(velocity, nv_, "velocity");
    publish_previous_velocity();
  }

  /// reset from nv values (a caller in C++).
  void reset_velocity(const double* velocity) {
    previous_velocity_ = Eigen::Map<const Vector>(velocity, nv_);
    publish_previous_velocity();
  }

  /// Where solve writes its answer: v (nv), the box (2 × nv) and the velocity the next step's acceleration
  /// limit starts from (nv; also written by reset), arrays owned by the Python wrapper.
  void bind_outputs(const py::array& v_out, const py::array& box_out, const py::array& previous_out) {
    v_out_ = bind_buffer(v_out, nv_, "v_out");
    box_out_ = bind_buffer(box_out, 2 * nv_, "box_out");
    previous_out_ = bind_buffer(previous_out, nv_, "previous_out");
    publish_previous_velocity();
  }

  /// What one step met (solve's tuple, for a caller in C++): the status, solver iterations, collision rows
  /// (look-ahead rows included), the closest distance among the rows' pairs, whether the soft limits were
  /// relaxed, the look-ahead rows, and the masks of the joints on their box bound and of the active rows.
  struct StepResult {
    int status = kSolved, iterations = 0, rows = 0;
    double min_distance = kInf;
    bool relaxed = false;
    int extra = 0;
    long joint_mask = 0, row_mask = 0;
  };

  /// One step from q (nq values) for dt seconds: v (0 unless solved) and the box into the bound outputs.
  StepResult solve_step(const double* q_data, double dt) {
    const Eigen::Map<const Vector> q(q_data, model_.nq);
    if (v_out_.size() != nv_) throw std::logic_error("bind_outputs must be called before solve");
    StepResult r;
    r.status = step(q, dt, r.iterations, r.rows, r.relaxed, r.extra);
    publish_previous_velocity();
    Eigen::Map<Vector> v(v_out_.mutable_data(), nv_);
    Eigen::Map<RowMatrix>(box_out_.mutable_data(), 2, nv_) = box_;
    if (r.status == kSolved) {
      v = v_;
      const double tol = active_tolerance_;
      for (int j = 0; j < nv_; ++j) {
        const double lower = box_(0, j), upper = box_(1, j);
        if (v_[j] <= lower + tol * (1 + std::abs(lower)) || v_[j] >= upper - tol * (1 + std::abs(upper)))
          r.joint_mask |= 1L << j;
      }
      for (int k = 0; k < r.rows; ++k)
        if (Gv_[k] >= h_[k] - tol * (1 + std::abs(h_[k]))) r.row_mask |= 1L << k;
    } else {
      v.setZero();
    }
    r.min_distance = min_distance(r.rows - r.extra);
    return r;
  }

  /// solve_step for Python: (status, iterations, rows, min_distance, relaxed, lookahead_rows, joint_mask,
  /// row_mask) with bit i of joint_mask set if v_i sits on its box bound and bit k of row_mask if collision
  /// row k is active (rows counts the look-ahead rows too).
  /// With ``integrate``, q (then writable) moves by v dt in the same call, q + v dt as the look-ahead's step
  /// (unmoved unless solved).
  py::tuple solve(Array& q_array, double dt, bool integrate) {
    const StepResult r = solve_step(checked_q(q_array), dt);
    if (integrate && r.status == kSolved) Eigen::Map<Vector>(q_array.mutable_data(), nv_) += v_ * dt;
    return py::make_tuple(r.status, r.iterations, r.rows, r.min_distance, r.relaxed, r.extra, r.joint_mask,
                          r.row_mask);
  }

  /// The velocity v of the last step, as bound (nv values).
  const double* velocity() const { return v_out_.data(); }

  /// The QP of the next step without solving it: (H, g, box, G, h), the rows in use only (the collision
  /// rows, then the custom limits' rows).
  py::tuple compute_qp(const Array& q_array, double dt) {
    const Eigen::Map<const Vector> q(checked_q(q_array), model_.nq);
    kinematics(q);
    if (!build_objective(q, dt)) throw std::invalid_argument("the task objective is not finite");
    intersect_boxes(q, dt, all_limits_);
    const int rows = collision_rows_ ? build_rows(q) : 0;
    if (!fill_inequalities()) throw std::invalid_argument("an inequality row is not finite");
    RowMatrix G(rows + inequality_rows_, nv_);
    Vector h(rows + inequality_rows_);
    G << G_.topRows(rows), G_.bottomRows(inequality_rows_);
    h << h_.head(rows), h_.tail(inequality_rows_);
    return py::make_tuple(to_numpy(Matrix(H_)), to_numpy(c_), to_numpy(box_), to_numpy(G), to_numpy(h));
  }

  /// The pair index of each of the last step's collision rows (the look-ahead rows last).
  std::vector<int> row_pairs() const {
    const Collision& c = collision_;
    const int extra = rows_used_ - base_rows_;
    std::vector<int> pairs(c.row_pairs.begin(), c.row_pairs.begin() + base_rows_);
    pairs.insert(pairs.end(), c.lookahead_pairs.begin(), c.lookahead_pairs.begin() + extra);
    return pairs;
  }

  const std::string& fallback_reason() const { return reason_; }

 private:
  const double* checked_q(const Array& q) const {
    if (q.size() != model_.nq)
      throw std::invalid_argument("q must have nq = " + std::to_string(model_.nq) + " values");
    return q.data();
  }

  int step(const Eigen::Map<const Vector>& q, double dt, int& iterations, int& rows, bool& relaxed,
           int& extra) {
    reason_.clear();
    kinematics(q);
    if (!build_objective(q, dt)) return fallback(kNonFinite, "the task objective is not finite");
    if (!intersect_boxes(q, dt, all_limits_)) return fallback(kNonFinite, "a velocity limit is not finite");
    rows = collision_rows_ ? build_rows(q) : 0;
    if (rows && !std::isfinite(G_.topRows(rows).sum() + h_.head(rows).sum()))
      return fallback(kNonFinite, "a collision row is not finite");
    if (!fill_inequalities()) return fallback(kNonFinite, "an inequality row is not finite");

    int status = solve_within_limits(q, dt, rows, iterations, relaxed);
    if (status == kSolved && rows) status = look_ahead(q, dt, rows, iterations, relaxed, extra);
    rows += extra;
    if (status != kSolved) return fallback(status, reason_);
    previous_velocity_ = v_;
    return kSolved;
  }

  /// Solve with the first ``rows`` collision rows and the custom limits' rows: the soft limits yield when a
  /// row cannot be met in the box or the QP fails with them; the solution is clipped into the box and
  /// checked against the rows (Gv_ holds G v).
  int solve_within_limits(const Eigen::Map<const Vector>& q, double dt, int rows, int& iterations,
                          bool& relaxed) {
    const bool soft = hard_limits_.size() < all_limits_.size();
    if ((rows || inequality_rows_) && rows_unreachable(rows)) {
      // Some row cannot be met anywhere in the box: drop the soft limits, or stop if that is not enough.
      if (soft && !relaxed) {
        intersect_boxes(q, dt, hard_limits_);
        relaxed = true;
      }
      if (!soft || rows_unreachable(rows)) {
        reason_ = "a collision or limit row cannot be met within the velocity box";
        return kInfeasible;
      }
    }
    int status = solve_qp(true, iterations);
    if ((status == kInfeasible || status == kSolverFailed) && soft && !relaxed) {
      // Soft limits (acceleration) yield to the hard ones and the collision rows: solve again without.
      intersect_boxes(q, dt, hard_limits_);
      status = solve_qp(false, iterations);
      relaxed = true;
    }
    if (status != kSolved) return status;

    v_ = v_.cwiseMin(box_.row(1).transpose()).cwiseMax(box_.row(0).transpose());
    if (rows) {
      Gv_.head(rows).noalias() = G_.topRows(rows) * v_;
      const double worst = (Gv_.head(rows) - h_.head(rows)).maxCoeff();
      if (worst > active_tolerance_ * (1.0 + h_.head(rows).cwiseAbs().maxCoeff())) {
        char text[96];
        std::snprintf(text, sizeof text, "solution violates a collision row by %.3g", worst);
        reason_ = text;
        return kSolverFailed;
      }
    }
    for (int i = collision_rows_; i < n_rows_; ++i) {
      Gv_[i] = G_.row(i).dot(v_);
      if (Gv_[i] - h_[i] > active_tolerance_ * (1.0 + std::abs(h_[i]))) {
        char text[96];
        std::snprintf(text, sizeof text, "solution violates a limit row by %.3g", Gv_[i] - h_[i]);
        reason_ = text;
        return kSolverFailed;
      }
    }
    return kSolved;
  }

  /// The look-ahead check of the solved step (tasks/collision.py): while some pair would end the step
  /// under the safety distance, add its row linearised at q ⊕ v dt and solve again; ``extra`` counts the
  /// rows added. A step still short after the last round, or out of extra rows, is infeasible.
  int look_ahead(const Eigen::Map<const Vector>& q, double dt, int rows, int& iterations, bool& relaxed,
                 int& extra) {
    Collision& c = collision_;
    int rounds = 0;
    while (true) {
      q_next_.noalias() = q + v_ * dt;
      check_step(rows);
      if (c.late.empty()) return kSolved;
      c.filled.clear();
      if (rounds < c.lookahead_rounds && extra < c.lookahead_rows)
        lookahead_rows(dt, rows + extra, std::min<int>(c.late.size(), c.lookahead_rows - extra));
      if (c.filled.empty()) {
        reason_ = "the step would bring ";
        for (std::size_t i = 0; i < c.late.size(); ++i) {
          const pin::CollisionPair& pair = c.geometry_model.collisionPairs[c.row_pairs[c.late[i]]];
          if (i) reason_ += ", ";
          reason_ += c.geometry_model.geometryObjects[pair.first].name + "|" +
                     c.geometry_model.geometryObjects[pair.second].name;
        }
        reason_ += " under the safety distance";
        return kInfeasible;
      }
      for (int k : c.filled) c.lookahead_pairs[extra++] = c.row_pairs[k];
      ++rounds;
      rows_used_ = rows + extra;
      const int status = solve_within_limits(q, dt, rows + extra, iterations, relaxed);
      if (status != kSolved) return status;
    }
  }

  /// Exact distances at q_next_ of the pairs behind the first ``rows`` rows; c.late = the rows whose pair
  /// would be closer than min(d_s, d) − tolerance (tasks/collision.py check_step).
  void check_step(int rows) {
    Collision& c = collision_;
    pin::forwardKinematics(model_, ahead_, q_next_);
    pin::updateGeometryPlacements(model_, ahead_, c.geometry_model, *c.geometry_data);
    c.late.clear();
    for (int k = 0; k < rows; ++k) {
      const coal::DistanceResult& result =
          pin::computeDistance(c.geometry_model, *c.geometry_data, c.row_pairs[k]);
      c.ahead_distances[k] = result.min_distance;
      if (result.min_distance < std::min(c.safety, c.distances[k]) - c.lookahead_tolerance) {
        wrench_lines(result, c.ahead_lines, k);
        c.late.push_back(k);
      }
    }
  }

  /// Rows into G, h from ``start`` for the first ``count`` late rows, linearised at q_next_
  /// (tasks/collision.py lookahead_rows): g v' ≤ g v + (d⁺ − d + ξ dt (d − d_s)/(d_i − d_s))/dt, of unit
  /// norm; c.filled = the rows they are for (a pair no joint can move gets none).
  void lookahead_rows(double dt, int start, int count) {
    Collision& c = collision_;
    pin::computeJointJacobians(model_, ahead_, q_next_);
    for (int i = 0; i < count; ++i) {
      const int k = c.late[i], p = c.row_pairs[k];
      Eigen::RowVectorXd& row = row_;
      row.noalias() = (c.ahead_lines[0].row(k) * ahead_.J).cwiseProduct(c.masks[0].row(p)) -
                      (c.ahead_lines[1].row(k) * ahead_.J).cwiseProduct(c.masks[1].row(p));
      const double norm = row.norm();
      if (!(norm > c.min_row_norm)) continue;
      const double distance = c.distances[k];
      const double target = distance - c.rate * dt * (distance - c.safety);
      const int at = start + static_cast<int>(c.filled.size());
      h_[at] = (row.dot(v_) + (c.ahead_distances[k] - target) / dt) / norm;
      G_.row(at) = row / norm;
      c.filled.push_back(k);
    }
  }

  void kinematics(const Eigen::Map<const Vector>& q) {
    pin::computeJointJacobians(model_, data_, q);
    for (const auto& task : tasks_)
      if (is_frame_task(task.kind)) pin::updateFramePlacement(model_, data_, task.frame_id);
  }

  /// H = AᵀA + (Σμ + ε) I and g = Aᵀb / dt from the stacked task rows; false if not finite.
  bool build_objective(const Eigen::Map<const Vector>& q, double dt) {
    double mu = regularization_;
    int offset = 0;
    H_.setZero();
    c_.setZero();
    for (const auto& task : tasks_) {
      auto A = A_.middleRows(offset, task.dim);
      auto b = b_.segment(offset, task.dim);
      mu += fill_rows(task, q, A, b);
      offset += task.dim;
      if (task.kind == kPosture || task.kind == kDamping) {
        // A = diag(w): AᵀA = diag(w²), Aᵀb = w ∘ b, without the product's zeros.
        H_.diagonal() += task.cost.cwiseAbs2();
        c_ += task.cost.cwiseProduct(b);
      } else {
        H_.noalias() += A.transpose().lazyProduct(A);  // coefficient-wise: at these sizes a GEMM's packing costs more
        c_.noalias() += A.transpose() * b;
      }
    }
    H_.diagonal().array() += mu;
    c_ *= 1.0 / dt;
    return std::isfinite(c_.dot(H_.diagonal()));
  }

  template <typename RowsA, typename RowsB>
  double fill_rows(const TaskRows& task, const Eigen::Map<const Vector>& q, RowsA& A, RowsB& b) {
    if (task.kind == kCustomTask) {
      // Rows Python filled before the call.
      A = Eigen::Map<const RowMatrix>(task.custom_rows.data(), task.dim, nv_);
      b = Eigen::Map<const Vector>(task.custom_offsets.data(), task.dim);
      return task.custom_damping.data()[0];
    }
    if (task.kind == kPosture || task.kind == kDamping) {
      // A = diag(w); posture b = α w ∘ (q − q*), damping b = 0.
      A.setZero();
      A.diagonal() = task.cost;
      if (task.kind == kDamping) {
        b.setZero();
        return 0.0;
      }
      const Eigen::Map<const Vector> target(task.target_posture.data(), model_.nq);
      b = (q - target).cwiseProduct(task.weighted_gain);
      return task.lm_damping ? task.lm_damping * b.squaredNorm() : 0.0;
    }
    frame_jacobian_.setZero();
    pin::getFrameJacobian(model_, data_, task.frame_id, pin::LOCAL_WORLD_ALIGNED, frame_jacobian_);
    const pin::SE3& placement = data_.oMf[task.frame_id];
    if (task.kind == kPosition) {
      // e = p − p*, J = J_p.
      const Eigen::Map<const Vector3> target(task.target_position.data());
      A = task.cost.asDiagonal() * frame_jacobian_.topRows<3>();
      b = (placement.translation() - target).cwiseProduct(task.weighted_gain);
      return task.lm_damping ? task.lm_damping * b.squaredNorm() : 0.0;
    }
    const Eigen::Map<const RowMatrix3> target_rotation_t(task.target_rotation_t.data());
    Matrix3 jlog;
    if (task.kind == kOrientation) {
      // e = log3(E), J = Jlog3(E)ᵀ J_ω with E = R R*ᵀ.
      const Matrix3 E = placement.rotation() * target_rotation_t;
      pin::Jlog3(E, jlog);
      const Matrix3 S = task.cost.asDiagonal() * jlog.transpose();  // rows scaled first: 3×3, on the stack
      A.noalias() = S * frame_jacobian_.bottomRows<3>();
      b = pin::log3(E).cwiseProduct(task.weighted_gain);
      return task.lm_damping ? task.lm_damping * b.squaredNorm() : 0.0;
    }
    // Full pose: A = S J, S = diag(w_p I, w_R Jlog3(F)), b = α w ∘ [p − p*; −log3(F)], F = R* Rᵀ = Eᵀ.
    const Matrix3 F = target_rotation_t.transpose() * placement.rotation().transpose();
    pin::Jlog3(F, jlog);
    A.template topRows<3>() = task.cost.template head<3>().asDiagonal() * frame_jacobian_.topRows<3>();
    const Matrix3 S_R = task.cost.template tail<3>().asDiagonal() * jlog;
    A.template bottomRows<3>().noalias() = S_R * frame_jacobian_.bottomRows<3>();
    const Eigen::Map<const Vector3> target(task.target_position.data());
    b.template head<3>() =
        (placement.translation() - target).cwiseProduct(task.weighted_gain.template head<3>());
    b.template tail<3>() = -pin::log3(F).cwiseProduct(task.weighted_gain.template tail<3>());
    return task.lm_damping ? task.lm_damping * b.squaredNorm() : 0.0;
  }

  /// The box = the limits' boxes intersected in priority order (each clipped into the box so far); false if
  /// a custom limit's box holds a NaN.
  bool intersect_boxes(const Eigen::Map<const Vector>& q, double dt, const std::vector<std::size_t>& order) {
    if (order.empty()) {
      box_.setConstant(kInf);
      box_.row(0).setConstant(-kInf);
      return true;
    }
    bool first = true;
    RowMatrix& bounds = bounds_;
    Eigen::RowVectorXd &lower = box_lower_, &upper = box_upper_;
    for (std::size_t index : order) {
      const BoxLimit& limit = limits_[index];
      switch (limit.kind) {
        case kVelocity: bounds = limit.bounds; break;
        case kCustomLimit:
          bounds = Eigen::Map<const RowMatrix>(limit.custom_bounds.data(), 2, nv_);
          if (bounds.hasNaN()) return false;
          break;
        case kConfiguration:
          bounds.row(0) = (limit.bounds.row(0) - q.transpose()) * (limit.gain / dt);
          bounds.row(1) = (limit.bounds.row(1) - q.transpose()) * (limit.gain / dt);
          break;
        case kAcceleration: {
          const Eigen::Map<const Eigen::RowVectorXd> acceleration(limit.acceleration.data(), nv_);
          bounds.row(0) = previous_velocity_.transpose() - acceleration * dt;
          bounds.row(1) = previous_velocity_.transpose() + acceleration * dt;
          break;
        }
      }
      if (first) {
        box_ = bounds;
        first = false;
        continue;
      }
      lower = box_.row(0);
      upper = box_.row(1);
      for (int side = 0; side < 2; ++side)
        for (int j = 0; j < nv_; ++j) box_(side, j) = std::max(std::min(bounds(side, j), upper[j]), lower[j]);
    }
    return true;
  }

  /// Collision rows into G, h (tasks/collision.py compute_rows); rows left over become 0·v ≤ +inf.
  int build_rows(const Eigen::Map<const Vector>& q) {
    Collision& c = collision_;
    pin::updateGeometryPlacements(model_, data_, c.geometry_model, *c.geometry_data);
    // Cull by the motion bound: only pairs whose distance bound has dropped under d_i call coal.
    if (c.primed) c.lower_bounds.noalias() -= c.approach * (q - c.last_q).cwiseAbs();
    c.last_q = q;
    c.primed = true;

    int count = 0;
    for (int p = 0; p < c.n_pairs; ++p) {
      if (!(c.lower_bounds[p] < c.influence)) continue;
      const coal::DistanceResult& result = pin::computeDistance(c.geometry_model, *c.geometry_data, p);
      const double distance = result.min_distance;
      c.lower_bounds[p] = distance;
      if (!(distance < c.influence)) continue;
      wrench_lines(result, c.lines, count);
      c.row_masks[0].row(count) = c.masks[0].row(p);
      c.row_masks[1].row(count) = c.masks[1].row(p);
      c.distances[count] = distance;
      c.row_pairs[count] = p;
      ++count;
    }
    if (count > c.max_rows) keep_closest(count);

    // G = (f_aᵀ J ∘ mask_a) − (f_bᵀ J ∘ mask_b) with the WORLD joint Jacobian; h = ξ (d − d_s)/(d_i − d_s);
    // each row divided by its norm; rows no joint can move (norm ≤ MIN_ROW_NORM) are dropped.
    int kept = 0;
    for (int k = 0; k < count; ++k) {
      Eigen::RowVectorXd& row = row_;
      row.noalias() = (c.lines[0].row(k) * data_.J).cwiseProduct(c.row_masks[0].row(k)) -
                      (c.lines[1].row(k) * data_.J).cwiseProduct(c.row_masks[1].row(k));
      const double norm = row.norm();
      if (!(norm > c.min_row_norm)) continue;
      G_.row(kept) = row / norm;
      h_[kept] = (c.distances[k] - c.safety) * c.rate / norm;
      c.distances[kept] = c.distances[k];
      c.row_pairs[kept] = c.row_pairs[k];
      ++kept;
    }
    if (kept < rows_used_) {
      G_.middleRows(kept, rows_used_ - kept).setZero();
      h_.segment(kept, rows_used_ - kept).setConstant(kInf);
    }
    rows_used_ = base_rows_ = kept;
    return kept;
  }

  /// Keep the max_rows closest of ``count`` candidate rows (in pair order).
  void keep_closest(int& count) {
    Collision& c = collision_;
    std::vector<int> order(count);
    std::iota(order.begin(), order.end(), 0);
    std::nth_element(order.begin(), order.begin() + c.max_rows - 1, order.end(),
                     [&](int i, int j) { return c.distances[i] < c.distances[j]; });
    order.resize(c.max_rows);
    std::sort(order.begin(), order.end());
    for (int k = 0; k < c.max_rows; ++k) {
      const int from = order[k];
      for (int side = 0; side < 2; ++side) {
        c.lines[side].row(k) = c.lines[side].row(from);
        c.row_masks[side].row(k) = c.row_masks[side].row(from);
      }
      c.distances[k] = c.distances[from];
      c.row_pairs[k] = c.row_pairs[from];
    }
    count = c.max_rows;
  }

  /// True if some row i is violated at every point of the box: Σ_j min(G_ij lower_j, G_ij upper_j) > h_i.
  /// (The first ``rows`` collision rows and the custom limits' rows.)
  bool rows_unreachable(int rows) const {
    for (int i = 0; i < rows; ++i)
      if (row_unreachable(i)) return true;
    for (int i = collision_rows_; i < n_rows_; ++i)
      if (row_unreachable(i)) return true;
    return false;
  }

  bool row_unreachable(int i) const {
    double lowest = 0.0;
    for (int j = 0; j < nv_; ++j) lowest += nan_min(G_(i, j) * box_(0, j), G_(i, j) * box_(1, j));
    return lowest > h_[i] + active_tolerance_;
  }

  /// The custom limits' rows from their buffers into the tail of G, h; false if one is not finite (a NaN in
  /// G or h, or an infinite G entry; h = +inf marks an unused row).
  bool fill_inequalities() {
    int offset = collision_rows_;
    for (const InequalityRows& rows : inequalities_) {
      auto G = G_.middleRows(offset, rows.rows);
      auto h = h_.segment(offset, rows.rows);
      G = Eigen::Map<const RowMatrix>(rows.G.data(), rows.rows, nv_);
      h = Eigen::Map<const Vector>(rows.h.data(), rows.rows);
      if (!std::isfinite(G.sum()) || h.hasNaN()) return false;
      offset += rows.rows;
    }
    return true;
  }

  std::unique_ptr<qp::dense::QP<double>> make_qp(int n_rows) {
    auto problem = std::make_unique<qp::dense::QP<double>>(nv_, 0, n_rows, true);
    auto& settings = problem->settings;
    settings.eps_abs = eps_abs_;
    settings.eps_rel = 0.0;
    settings.eps_primal_inf = primal_infeasibility_;
    settings.eps_dual_inf = primal_infeasibility_;
    settings.max_iter = warm_iterations_;
    settings.verbose = false;
    settings.compute_timings = false;
    settings.initial_guess = qp::InitialGuessStatus::WARM_START_WITH_PREVIOUS_RESULT;
    const Matrix eye = Matrix::Identity(nv_, nv_);
    const Vector zero = Vector::Zero(nv_), one = Vector::Ones(nv_), minus_one = -one;
    const Matrix G = G_;
    problem->init(eye, zero, kNone, kNone, G, l_, h_, minus_one, one);
    problem->solve();
    return problem;
  }

  /// The QP with rows: update proxqp's in place and solve it warm; a failed warm solve (and every ``warm =
  /// false`` solve) is redone from scratch: init with the same data and a cold solve with the full iteration
  /// budget. Without rows: solve_box_qp.
  int solve_qp(bool warm, int& iterations) {
    Vector &lower = qp_lower_, &upper = qp_upper_;
    lower = box_.row(0).transpose();
    upper = box_.row(1).transpose();
    if (rows_used_ == 0 && inequality_rows_ == 0) return solve_box_qp(warm, iterations);
    qp::dense::QP<double>& problem = *qp_rows_;
    G_dense_ = G_;
    if (warm) {
      problem.update(H_, c_, kNone, kNone, G_dense_, l_, h_, lower, upper);
      problem.solve();
      iterations += static_cast<int>(problem.results.info.iter);
    }
    if (!warm || problem.results.info.status != qp::QPSolverOutput::PROXQP_SOLVED) {
      auto& settings = problem.settings;
      settings.max_iter = cold_iterations_;
      settings.initial_guess = qp::InitialGuessStatus::NO_INITIAL_GUESS;
      problem.init(H_, c_, kNone, kNone, G_dense_, l_, h_, lower, upper);
      problem.solve();
      settings.max_iter = warm_iterations_;
      settings.initial_guess = qp::InitialGuessStatus::WARM_START_WITH_PREVIOUS_RESULT;
      iterations += static_cast<int>(problem.results.info.iter);
    }
    const auto status = problem.results.info.status;
    if (status == qp::QPSolverOutput::PROXQP_SOLVED) {
      const Vector& x = problem.results.x;
      if (!std::isfinite(x.dot(x))) {
        reason_ = "proxqp returned a non-finite solution";
        return kNonFinite;
      }
      v_ = x;
      return kSolved;
    }
    if (status == qp::QPSolverOutput::PROXQP_PRIMAL_INFEASIBLE) {
      reason_ = "proxqp: primal infeasible";
      return kInfeasible;
    }
    reason_ = std::string("proxqp: ") + proxqp_status_name(status);
    return kSolverFailed;
  }

  /// The box-only QP (wbc/ik/box_qp.hpp), warm from the last step's working set; a failed warm solve, and
  /// every ``warm = false`` solve, starts again from no bound held.
  int solve_box_qp(bool warm, int& iterations) {
    const int budget = 4 * nv_ + 8;  // each bound enters and leaves the working set a few times at most
    int used = 0;
    BoxQP::Status status = BoxQP::kFailed;
    if (warm) {
      status = box_qp_.solve(H_, c_, qp_lower_, qp_upper_, budget, used);
      iterations += used;
    }
    if (status == BoxQP::kFailed) {
      box_qp_.reset();
      status = box_qp_.solve(H_, c_, qp_lower_, qp_upper_, budget, used);
      iterations += used;
    }
    if (status == BoxQP::kInfeasible) {
      reason_ = "the velocity box is empty";
      return kInfeasible;
    }
    if (status == BoxQP::kFailed) {
      box_qp_.reset();
      reason_ = "the box QP did not converge (is the objective positive definite?)";
      return kSolverFailed;
    }
    v_ = box_qp_.solution();
    return kSolved;
  }

  void publish_previous_velocity() {
    if (previous_out_.size() == nv_) Eigen::Map<Vector>(previous_out_.mutable_data(), nv_) = previous_velocity_;
  }

  /// The safe answer: do not move (v = 0); the next step starts from rest.
  int fallback(int status, const std::string& reason) {
    reason_ = reason;
    previous_velocity_.setZero();
    return status;
  }

  double min_distance(int rows) const { return rows ? collision_.distances.head(rows).minCoeff() : kInf; }

  void push_limit(BoxLimit&& limit) {
    const bool soft = limit.soft;
    limits_.push_back(std::move(limit));
    if (!soft) hard_limits_.push_back(limits_.size() - 1);
    all_limits_.push_back(limits_.size() - 1);
  }

  void add_task(TaskRows&& task) {
    task.cost = Vector::Zero(task.dim);
    task.weighted_gain = Vector::Zero(task.dim);
    tasks_.push_back(std::move(task));
  }

  template <typename Derived>
  static py::array_t<double> to_numpy(const Eigen::MatrixBase<Derived>& value) {
    if (value.cols() == 1) {
      py::array_t<double> out(value.rows());
      Eigen::Map<Vector>(out.mutable_data(), value.rows()) = value;
      return out;
    }
    py::array_t<double> out({value.rows(), value.cols()});
    Eigen::Map<RowMatrix>(out.mutable_data(), value.rows(), value.cols()) = value;
    return out;
  }

  pin::Model model_;
  pin::Data data_, ahead_;  // kinematics at q, and at q ⊕ v dt for the look-ahead check
  int nv_ = 0;
  int collision_rows_ = 0, inequality_rows_ = 0, n_rows_ = 0;  // G's rows: collision, custom limits', all
  int rows_used_ = 0, base_rows_ = 0;  // rows in the QP, of which the damper rows at q
  double regularization_, eps_abs_;
  int warm_iterations_, cold_iterations_;
  double primal_infeasibility_, active_tolerance_;
  std::vector<TaskRows> tasks_;
  std::vector<BoxLimit> limits_;
  std::vector<std::size_t> all_limits_, hard_limits_;
  std::vector<InequalityRows> inequalities_;
  Collision collision_;
  RowMatrix A_, box_, G_;
  Matrix H_, G_dense_, frame_jacobian_;
  Vector b_, c_, h_, l_, Gv_, v_, previous_velocity_;
  // Scratch of the per-cycle steps, sized once (no allocation in the loop).
  RowMatrix bounds_;
  Eigen::RowVectorXd box_lower_, box_upper_, row_;
  Vector qp_lower_, qp_upper_, q_next_;
  BoxQP box_qp_;
  std::unique_ptr<qp::dense::QP<double>> qp_rows_;
  Array v_out_, box_out_, previous_out_;
  std::string reason_;
};

}  // namespace wbc_ik

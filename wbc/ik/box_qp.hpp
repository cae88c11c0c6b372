// The IK's QP when only the velocity box constrains it, solved exactly by a primal active-set method:
//
//     minimise ½ vᵀ H v + gᵀ v    subject to  lower ≤ v ≤ upper,    H symmetric positive definite.
//
// A bound is either free or held at one of its ends (the working set). Each iteration minimises over the
// free variables with the held ones fixed, H_FF v_F = −(g_F + H_FW v_W) (a Cholesky factorisation of the
// free block, at most nv × nv), and walks from the current, feasible point towards that minimiser until a
// bound blocks it (that bound is then held). At the minimiser it reads the held bounds' multipliers off
// the gradient ∇ = H v + g (at a lower end ∇_i ≥ 0, at an upper end ∇_i ≤ 0 for optimality) and frees the
// one that most wants to leave; with none left, v is the QP's solution — exact up to rounding, in a finite
// number of iterations for a strictly convex QP (Nocedal & Wright, Numerical Optimization, §16.5).
//
// Why not proxqp here: the box-only QP is the IK's common case (no collision pair within its influence
// distance, no inequality limit), and on it an augmented-Lagrangian iteration costs several times what a
// 6 × 6 factorisation does. Warm-started from the previous step's working set, a step whose active bounds
// have not changed costs one factorisation. The QP with rows stays proxqp's (wbc/ik/ik_kernel.hpp), and
// tests/test_native_ik.py holds this one to daqp's (the oracle's, an unrelated dual active set) on random
// problems, and to the optimality conditions on their own.

#pragma once

#include <Eigen/Core>

#include <algorithm>
#include <cmath>
#include <limits>
#include <vector>

namespace wbc_ik {

class BoxQP {
 public:
  enum Status { kSolved = 0, kInfeasible = 1, kFailed = 2 };

  explicit BoxQP(int n = 0) { resize(n); }

  void resize(int n) {
    n_ = n;
    x_ = Eigen::VectorXd::Zero(n);
    gradient_ = Eigen::VectorXd::Zero(n);
    reduced_ = Eigen::VectorXd::Zero(n);
    factor_ = Eigen::MatrixXd::Zero(n, n);
    held_.assign(n, 0);
    free_.assign(n, 0);
  }

  /// Forget the working set: the next solve starts with every bound free, from the box's point nearest 0.
  void reset() {
    std::fill(held_.begin(), held_.end(), 0);
    x_.setZero();
  }

  /// Solve from the last solution and working set (see the file's comment); ``iterations`` counts the
  /// factorisations. kInfeasible if some lower > upper, kFailed if the free block is not positive definite
  /// or ``max_iterations`` do not reach the optimum (the solution is then undefined).
  template <typename Hessian, typename Linear, typename Bound>
  Status solve(const Hessian& H, const Linear& g, const Bound& lower, const Bound& upper, int max_iterations,
               int& iterations) {
    iterations = 0;
    for (int i = 0; i < n_; ++i) {
      if (!(lower[i] <= upper[i])) return kInfeasible;
      // The previous working set, where it still names a finite end; the point clipped into the box.
      if (held_[i] < 0 && !std::isfinite(lower[i])) held_[i] = 0;
      if (held_[i] > 0 && !std::isfinite(upper[i])) held_[i] = 0;
      if (lower[i] == upper[i]) held_[i] = -1;  // a fixed variable stays held
      x_[i] = held_[i] < 0 ? lower[i] : held_[i] > 0 ? upper[i] : std::clamp(x_[i], lower[i], upper[i]);
    }
    while (iterations < max_iterations) {
      ++iterations;
      int k = 0;
      for (int i = 0; i < n_; ++i)
        if (!held_[i]) free_[k++] = i;
      if (k > 0) {
        // The free variables' minimiser y with the held ones fixed: H_FF y = −(g_F + H_FW x_W).
        for (int a = 0; a < k; ++a) {
          const int i = free_[a];
          double r = -g[i];
          for (int j = 0; j < n_; ++j)
            if (held_[j]) r -= H(i, j) * x_[j];
          reduced_[a] = r;
          for (int b = 0; b <= a; ++b) factor_(a, b) = H(i, free_[b]);
        }
        if (!cholesky_solve(k)) return kFailed;
        // Walk from x towards y; the first bound met blocks the step and is held.
        double step = 1.0;
        int blocking = -1, side = 0;
        for (int a = 0; a < k; ++a) {
          const int i = free_[a];
          const double target = reduced_[a], delta = target - x_[i];
          if (target < lower[i] && delta < 0.0) {
            const double t = (lower[i] - x_[i]) / delta;
            if (t < step) step = t, blocking = i, side = -1;
          } else if (target > upper[i] && delta > 0.0) {
            const double t = (upper[i] - x_[i]) / delta;
            if (t < step) step = t, blocking = i, side = 1;
          }
        }
        step = std::max(step, 0.0);
        for (int a = 0; a < k; ++a) {
          const int i = free_[a];
          x_[i] = std::clamp(x_[i] + step * (reduced_[a] - x_[i]), lower[i], upper[i]);
        }
        if (blocking >= 0) {
          held_[blocking] = side;
          x_[blocking] = side < 0 ? lower[blocking] : upper[blocking];
          continue;
        }
      }
      // At the minimiser over the free variables: free the held bound whose multiplier is most negative.
      gradient_.noalias() = H * x_;
      // A multiplier counts as negative beyond the rounding of ∇ itself, a few ulps of its terms' size.
      const double tolerance = 64.0 * std::numeric_limits<double>::epsilon() *
                               (g.cwiseAbs().maxCoeff() + gradient_.cwiseAbs().maxCoeff());
      gradient_ += g;
      int leaving = -1;
      double worst = -tolerance;
      for (int i = 0; i < n_; ++i) {
        if (!held_[i] || lower[i] == upper[i]) continue;
        const double multiplier = held_[i] < 0 ? gradient_[i] : -gradient_[i];
        if (multiplier < worst) worst = multiplier, leaving = i;
      }
      if (leaving < 0) return kSolved;
      held_[leaving] = 0;
    }
    return kFailed;
  }

  const Eigen::VectorXd& solution() const { return x_; }

 private:
  /// reduced_ ← L⁻ᵀ L⁻¹ reduced_ over the first k entries, L L ᵀ the free block in factor_'s lower triangle
  /// (factorised in place); false unless the block is positive definite.
  bool cholesky_solve(int k) {
    Eigen::MatrixXd& L = factor_;
    for (int j = 0; j < k; ++j) {
      double d = L(j, j);
      for (int m = 0; m < j; ++m) d -= L(j, m) * L(j, m);
      if (!(d > 0.0)) return false;
      L(j, j) = std::sqrt(d);
      for (int i = j + 1; i < k; ++i) {
        double s = L(i, j);
        for (int m = 0; m < j; ++m) s -= L(i, m) * L(j, m);
        L(i, j) = s / L(j, j);
      }
    }
    Eigen::VectorXd& y = reduced_;
    for (int i = 0; i < k; ++i) {
      double s = y[i];
      for (int m = 0; m < i; ++m) s -= L(i, m) * y[m];
      y[i] = s / L(i, i);
    }
    for (int i = k - 1; i >= 0; --i) {
      double s = y[i];
      for (int m = i + 1; m < k; ++m) s -= L(m, i) * y[m];
      y[i] = s / L(i, i);
    }
    return true;
  }

  int n_ = 0;
  Eigen::VectorXd x_, gradient_, reduced_;
  Eigen::MatrixXd factor_;
  std::vector<int> held_;  // −1 held at lower, +1 at upper, 0 free
  std::vector<int> free_;  // the free variables' indices, first k entries
};

}  // namespace wbc_ik

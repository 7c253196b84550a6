// Dense robust least squares for the fits' handful of parameters: ceres::TinySolver on the
// robust cost, and the covariance, without building a ceres::Problem.
#pragma once

#include <string>

#include <ceres/loss_function.h>
#include <Eigen/Core>

namespace station::measure::detail {

// The residuals of a fit at a parameter vector, and their Jacobian.
class ResidualModel {
 public:
  virtual ~ResidualModel() = default;
  virtual int residual_count() const = 0;
  virtual int parameter_count() const = 0;
  // r: residual_count() values; jacobian: residual_count() x parameter_count(), column-major (as
  // ceres::TinySolver passes it), or nullptr when only the residuals are wanted. False if they
  // cannot be evaluated at x.
  virtual bool evaluate(const double* x, double* r, double* jacobian) = 0;
};

struct RobustSummary {
  bool usable = false;
  std::string message;  // why not
  int iterations = 0;   // as ceres::Solver::Summary::iterations.size(): the start counts
  double cost = 0.0;    // 1/2 sum rho(r^2) at the solution, Ceres' final_cost
  // False when max_iterations ran out before the step fell under the tolerance (Ceres'
  // NO_CONVERGENCE).
  bool converged = false;
};

// Minimises 1/2 sum rho(r_i^2) over x, starting at x (updated), by ceres::TinySolver's
// Levenberg-Marquardt on the residuals sign(r_i) sqrt(rho(r_i^2)), whose squares sum to the
// robust cost: the minimum is the one Ceres finds from the same start, each row weighted by
// rho'(r^2) / sqrt(rho(r^2) / r^2) in the Jacobian (1 for residuals inside the loss's bend). It
// stops when a step is under `step_tolerance` of |x|. `loss` may be nullptr.
constexpr double kStepTolerance = 1e-9;
// The section fits' (circle-axis, ellipse): their parameters are the section's centre and semi-axes
// in mm (|x| of 50 to 100 for a 100 mm part), and where the robust loss bends for some points the
// last steps shrink only about tenfold each. A step under 1e-7 of |x| saves 3 or 4 of the 10 to 14
// steps and leaves the diameter within a few 1e-6 mm of the minimum (on the rendered profile of
// bench/bench_measure.cpp: 3e-6 mm for the ellipse, 7e-7 mm for circle-axis), 1e-4 of its
// uncertainty.
constexpr double kSectionStepTolerance = 1e-7;
RobustSummary solve_robust(ResidualModel* model, const ceres::LossFunction* loss,
                           int max_iterations, double* x, double step_tolerance = kStepTolerance);

// (J^T J)^-1 at x with the loss's row weights sqrt(rho'(r^2)), as ceres::Covariance with
// DENSE_SVD computes it: the singular values of the weighted Jacobian, those under 1e-6 of the
// largest dropped for a pseudo-inverse (min_reciprocal_condition_number 1e-12, null_space_rank
// -1); without `pseudo_inverse` it fails under 1e-7 (Ceres' default 1e-14). False if it cannot be
// computed.
bool robust_covariance(ResidualModel* model, const ceres::LossFunction* loss, const double* x,
                       bool pseudo_inverse, Eigen::MatrixXd* covariance);

}  // namespace station::measure::detail

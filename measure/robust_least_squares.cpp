// ceres::TinySolver on a small dense robust least-squares problem, and its covariance.
#include "measure/robust_least_squares.h"

#include <cmath>

#include <ceres/tiny_solver.h>
#include <Eigen/Dense>

namespace station::measure::detail {

namespace {

// The model's residuals r as sign(r) sqrt(rho(r^2)) = r sqrt(rho(s) / s), s = r^2, and their
// Jacobian (d/dr: rho'(s) sqrt(s / rho(s))), for TinySolver's plain sum of squares. Both factors
// are 1 where rho(s) = s (no loss, or inside the Huber loss's bend).
template <int P>
struct RobustResiduals {
  using Scalar = double;
  enum { NUM_RESIDUALS = Eigen::Dynamic, NUM_PARAMETERS = P };

  ResidualModel* model;
  const ceres::LossFunction* loss;
  int n;
  int p;

  int NumResiduals() const { return n; }
  int NumParameters() const { return p; }

  bool operator()(const double* x, double* f, double* jacobian) const {
    if (!model->evaluate(x, f, jacobian)) return false;
    if (loss == nullptr) return true;
    for (int i = 0; i < n; ++i) {
      const double s = f[i] * f[i];
      if (!(s > 0.0)) continue;
      double rho[3];
      loss->Evaluate(s, rho);
      if (rho[0] == s && rho[1] == 1.0) continue;
      if (!(rho[0] > 0.0)) continue;
      const double ratio = std::sqrt(rho[0] / s);
      f[i] *= ratio;
      if (jacobian == nullptr) continue;
      const double d = rho[1] / ratio;
      for (int k = 0; k < p; ++k) jacobian[k * n + i] *= d;
    }
    return true;
  }
};

template <int P>
RobustSummary solve_with(ResidualModel* model, const ceres::LossFunction* loss, int max_iterations,
                         double* x) {
  RobustSummary summary;
  const int n = model->residual_count();
  const int p = model->parameter_count();
  const RobustResiduals<P> residuals{model, loss, n, p};
  {
    Eigen::VectorXd f(n);
    if (!residuals(x, f.data(), nullptr)) {
      summary.message = "the residuals cannot be evaluated at the start";
      return summary;
    }
    if (!std::isfinite(f.squaredNorm())) {
      summary.message = "the cost at the start is not finite";
      return summary;
    }
  }
  ceres::TinySolver<RobustResiduals<P>> solver;
  // TinySolver's loop takes max_num_iterations - 1 steps. Its other stopping rules (absolute
  // gradient, cost and cost change) are off: they would stop at scales that depend on the units.
  // A step under 1e-9 of |x| (0.1 um for a 100 mm part) leaves the diameter within 1e-7 mm of the
  // minimum on the rendered profiles, about 1e-6 of its uncertainty.
  solver.options.max_num_iterations = max_iterations + 1;
  solver.options.gradient_tolerance = 0.0;
  solver.options.function_tolerance = 0.0;
  solver.options.cost_threshold = 0.0;
  solver.options.parameter_tolerance = 1e-9;
  Eigen::Matrix<double, P, 1> xv = Eigen::Map<const Eigen::VectorXd>(x, p);
  const auto& result = solver.Solve(residuals, &xv);
  if (!xv.allFinite()) {
    summary.message = "the solution is not finite";
    return summary;
  }
  Eigen::Map<Eigen::VectorXd>(x, p) = xv;
  summary.converged = result.status != ceres::TinySolver<RobustResiduals<P>>::HIT_MAX_ITERATIONS;
  // TinySolver counts the step it stopped in, and one past the last when it ran out.
  const int steps = summary.converged ? result.iterations : result.iterations - 1;
  summary.iterations = 1 + steps;
  summary.cost = result.final_cost;
  summary.usable = std::isfinite(summary.cost);
  if (!summary.usable) summary.message = "the cost at the solution is not finite";
  return summary;
}

}  // namespace

RobustSummary solve_robust(ResidualModel* model, const ceres::LossFunction* loss,
                           int max_iterations, double* x) {
  // The ellipse's five parameters in fixed-size matrices; any other count in dynamic ones.
  if (model->parameter_count() == 5) return solve_with<5>(model, loss, max_iterations, x);
  return solve_with<Eigen::Dynamic>(model, loss, max_iterations, x);
}

bool robust_covariance(ResidualModel* model, const ceres::LossFunction* loss, const double* x,
                       bool pseudo_inverse, Eigen::MatrixXd* covariance) {
  const int n = model->residual_count();
  const int p = model->parameter_count();
  if (n < p) return false;
  Eigen::VectorXd r(n);
  Eigen::MatrixXd J(n, p);
  if (!model->evaluate(x, r.data(), J.data())) return false;
  if (loss != nullptr) {
    for (int i = 0; i < n; ++i) {
      double rho[3];
      loss->Evaluate(r(i) * r(i), rho);
      J.row(i) *= std::sqrt(rho[1]);
    }
  }
  if (!J.allFinite()) return false;
  // The singular values and right vectors of J are those of R in J = Q R.
  const Eigen::HouseholderQR<Eigen::MatrixXd> qr(J);
  const Eigen::MatrixXd R = qr.matrixQR().topRows(p).triangularView<Eigen::Upper>();
  const Eigen::JacobiSVD<Eigen::MatrixXd> svd(R, Eigen::ComputeFullV);
  const Eigen::VectorXd& sv = svd.singularValues();
  if (!(sv(0) > 0.0)) return false;
  const double min_ratio = std::sqrt(pseudo_inverse ? 1e-12 : 1e-14);
  Eigen::VectorXd inverse_squared = Eigen::VectorXd::Zero(p);
  for (int i = 0; i < p; ++i) {
    if (!(sv(i) / sv(0) >= min_ratio)) {
      if (pseudo_inverse) break;
      return false;
    }
    inverse_squared(i) = 1.0 / (sv(i) * sv(i));
  }
  *covariance = svd.matrixV() * inverse_squared.asDiagonal() * svd.matrixV().transpose();
  return covariance->allFinite();
}

}  // namespace station::measure::detail

// Levenberg-Marquardt and the covariance of a small dense robust least-squares problem.
#include "measure/robust_least_squares.h"

#include <algorithm>
#include <cmath>
#include <limits>

#include <Eigen/Dense>

namespace station::measure::detail {

namespace {

using RowMatrix = Eigen::Matrix<double, Eigen::Dynamic, Eigen::Dynamic, Eigen::RowMajor>;

constexpr double kCostFloor = 1e-12;
constexpr int kMaxBlindSteps = 8;

// rho(s) and rho'(s) of the loss at s = r^2.
void loss_terms(const ceres::LossFunction* loss, double s, double* rho0, double* rho1) {
  if (loss == nullptr) {
    *rho0 = s;
    *rho1 = 1.0;
    return;
  }
  double rho[3];
  loss->Evaluate(s, rho);
  *rho0 = rho[0];
  *rho1 = rho[1];
}

double robust_cost(const ceres::LossFunction* loss, const Eigen::VectorXd& r) {
  double sum = 0.0;
  for (Eigen::Index i = 0; i < r.size(); ++i) {
    double rho0, rho1;
    loss_terms(loss, r(i) * r(i), &rho0, &rho1);
    sum += rho0;
  }
  return 0.5 * sum;
}

// The Gauss-Newton normal equations of the weighted rows: H = J' W J, g = J' W r.
void normal_equations(const ceres::LossFunction* loss, const Eigen::VectorXd& r, const RowMatrix& J,
                      Eigen::MatrixXd* H, Eigen::VectorXd* g) {
  const Eigen::Index p = J.cols();
  H->setZero(p, p);
  g->setZero(p);
  for (Eigen::Index i = 0; i < r.size(); ++i) {
    double rho0, w;
    loss_terms(loss, r(i) * r(i), &rho0, &w);
    const auto row = J.row(i);
    H->selfadjointView<Eigen::Lower>().rankUpdate(row.transpose(), w);
    *g += (w * r(i)) * row.transpose();
  }
  *H = H->selfadjointView<Eigen::Lower>();
}

}  // namespace

RobustSummary solve_robust(ResidualModel* model, const ceres::LossFunction* loss,
                           int max_iterations, double* x) {
  RobustSummary summary;
  const int n = model->residual_count();
  const int p = model->parameter_count();
  Eigen::VectorXd r(n), r_try(n);
  RowMatrix J(n, p), J_try(n, p);
  if (!model->evaluate(x, r.data(), J.data())) {
    summary.message = "the residuals cannot be evaluated at the start";
    return summary;
  }
  double cost = robust_cost(loss, r);
  if (!std::isfinite(cost)) {
    summary.message = "the cost at the start is not finite";
    return summary;
  }
  summary.iterations = 1;
  Eigen::Map<Eigen::VectorXd> xv(x, p);
  Eigen::VectorXd x_try(p), step(p);
  Eigen::MatrixXd H(p, p), A(p, p);
  Eigen::VectorXd g(p);
  // Damping as Ceres' Levenberg-Marquardt: lambda times diag(H) clamped to [1e-6, 1e32], from
  // the initial trust region radius 1e4; Nielsen's update of lambda.
  double lambda = 1e-4;
  double nu = 2.0;
  int blind_steps = 0;
  normal_equations(loss, r, J, &H, &g);
  int it = 0;
  for (; it < max_iterations; ++it) {
    ++summary.iterations;
    A = H;
    A.diagonal() += lambda * H.diagonal().cwiseMax(1e-6).cwiseMin(1e32);
    step = A.ldlt().solve(-g);
    x_try = xv + step;
    model->project(x_try.data());
    step = x_try - xv;
    const double predicted = -(g.dot(step) + 0.5 * step.dot(H * step));
    double cost_try = std::numeric_limits<double>::infinity();
    const bool evaluated =
        step.allFinite() && model->evaluate(x_try.data(), r_try.data(), J_try.data());
    if (evaluated) cost_try = robust_cost(loss, r_try);
    // The cost is summed from residuals that carry the rounding of coordinates of ~100 mm: its
    // relative noise is ~1e-13, and a step that promises less than 1e-12 of it cannot be checked
    // against it. Such steps are taken on the quadratic model alone (they change the cost by no
    // more than its noise), which converges the parameters along weakly determined directions
    // too, until the step is at rounding level.
    if (!(predicted > kCostFloor * cost)) {
      if (!evaluated || !std::isfinite(cost_try) || ++blind_steps > kMaxBlindSteps) break;
      xv = x_try;
      r.swap(r_try);
      J.swap(J_try);
      cost = cost_try;
      if (step.norm() <= 1e-10 * (xv.norm() + 1e-10)) break;
      normal_equations(loss, r, J, &H, &g);
      continue;
    }
    if (std::isfinite(cost_try) && cost_try < cost) {
      const double reduction = cost - cost_try;
      const double rho = predicted > 0.0 ? reduction / predicted : 0.0;
      lambda *= std::max(1.0 / 3.0, 1.0 - std::pow(2.0 * rho - 1.0, 3));
      lambda = std::max(lambda, 1e-32);
      nu = 2.0;
      xv = x_try;
      r.swap(r_try);
      J.swap(J_try);
      cost = cost_try;
      // Converged to rounding: the fits' Ceres tolerances (1e-10) were far looser.
      if (step.norm() <= 1e-12 * (xv.norm() + 1e-12)) break;
      normal_equations(loss, r, J, &H, &g);
      if (!(g.lpNorm<Eigen::Infinity>() > 0.0)) break;
    } else {
      // No decrease: damp harder, until the step is at rounding level.
      if (step.norm() <= 1e-12 * (xv.norm() + 1e-12) || lambda > 1e16) break;
      lambda *= nu;
      nu *= 2.0;
    }
  }
  // Every stopping rule leaves the loop by a break, before `it` counts the iteration.
  summary.converged = it < max_iterations;
  summary.cost = cost;
  summary.usable = true;
  return summary;
}

bool robust_covariance(ResidualModel* model, const ceres::LossFunction* loss, const double* x,
                       bool pseudo_inverse, Eigen::MatrixXd* covariance) {
  const int n = model->residual_count();
  const int p = model->parameter_count();
  if (n < p) return false;
  Eigen::VectorXd r(n);
  RowMatrix J(n, p);
  if (!model->evaluate(x, r.data(), J.data())) return false;
  for (int i = 0; i < n; ++i) {
    double rho0, rho1;
    loss_terms(loss, r(i) * r(i), &rho0, &rho1);
    J.row(i) *= std::sqrt(rho1);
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

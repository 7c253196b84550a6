// ceres::TinySolver on a small dense robust least-squares problem, and its covariance.
#include "measure/robust_least_squares.h"

#include <algorithm>
#include <cmath>
#include <vector>

#include <ceres/tiny_solver.h>
#include <Eigen/Cholesky>
#include <Eigen/Dense>

namespace station::measure::detail {

namespace {

// The residuals and Jacobian of the latest evaluation, kept between calls (and fits) so that a
// fit allocates nothing once they have grown to its size. One per thread: a solve does not
// nest.
struct Workspace {
  std::vector<double> r;
  std::vector<double> jacobian;  // column-major, n x p
  void reserve(int n, int p) {
    if (r.size() < static_cast<size_t>(n)) r.resize(n);
    if (jacobian.size() < static_cast<size_t>(n) * p) jacobian.resize(static_cast<size_t>(n) * p);
  }
};

Workspace& workspace() {
  thread_local Workspace w;
  return w;
}

// The model's residuals r as sign(r) sqrt(rho(r^2)) = r sqrt(rho(s) / s), s = r^2, and their
// Jacobian (d/dr: rho'(s) sqrt(s / rho(s))), for TinySolver's plain sum of squares. Both factors
// are 1 where rho(s) = s (no loss, or inside the Huber loss's bend).
void apply_loss(const ceres::LossFunction* loss, int n, int p, double* f, double* jacobian) {
  if (loss == nullptr) return;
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
}

// The robust residuals f (n of them) and their Jacobian J, as TinySolver sees them: through the
// normal equations only. Its steps, costs and gradient depend on J'J, J'f and |f|^2 alone, so it
// is handed p + 1 rows [R; 0] and [z; e] with R'R = J'J, R'z = J'f and |z|^2 + e^2 = |f|^2 (R
// from the pivoted LDL' of J'J). That gives the same iterations as the n rows, without the copies
// and products of an n x p Jacobian in each of them, and fixed-size matrices (no allocation).
template <int P>
struct NormalEquations {
  using Scalar = double;
  enum { NUM_RESIDUALS = P == Eigen::Dynamic ? Eigen::Dynamic : P + 1, NUM_PARAMETERS = P };
  using Square = Eigen::Matrix<double, P, P>;
  using Vector = Eigen::Matrix<double, P, 1>;

  ResidualModel* model;
  const ceres::LossFunction* loss;
  int n;
  int p;

  int NumResiduals() const { return p + 1; }
  int NumParameters() const { return p; }

  bool operator()(const double* x, double* f, double* jacobian) const {
    Workspace& w = workspace();
    double* r = w.r.data();
    double* J = jacobian != nullptr ? w.jacobian.data() : nullptr;
    if (!model->evaluate(x, r, J)) return false;
    apply_loss(loss, n, p, r, J);
    const Eigen::Map<const Eigen::VectorXd> rv(r, n);
    const double ss = rv.squaredNorm();
    if (jacobian == nullptr) {
      f[0] = std::sqrt(ss);
      std::fill(f + 1, f + p + 1, 0.0);
      return true;
    }
    Square A(p, p);
    Vector b(p);
    for (int k = 0; k < p; ++k) {
      const Eigen::Map<const Eigen::VectorXd> ck(J + static_cast<size_t>(k) * n, n);
      b(k) = ck.dot(rv);
      for (int l = k; l < p; ++l) {
        A(l, k) = A(k, l) =
            ck.dot(Eigen::Map<const Eigen::VectorXd>(J + static_cast<size_t>(l) * n, n));
      }
    }
    const Eigen::LDLT<Square> ldlt(A);
    const Vector d = ldlt.vectorD().cwiseMax(0.0);
    Vector z = ldlt.transpositionsP() * b;
    ldlt.matrixL().solveInPlace(z);
    for (int k = 0; k < p; ++k) z(k) = d(k) > 0.0 ? z(k) / std::sqrt(d(k)) : 0.0;
    Square perm = Square::Identity(p, p);
    perm = ldlt.transpositionsP() * perm;
    const Square R = d.cwiseSqrt().asDiagonal() * Square(ldlt.matrixL().transpose()) * perm;
    Eigen::Map<Eigen::Matrix<double, NUM_RESIDUALS, P>> out(jacobian, p + 1, p);
    out.topRows(p) = R;
    out.row(p).setZero();
    Eigen::Map<Eigen::Matrix<double, NUM_RESIDUALS, 1>> fv(f, p + 1);
    fv.head(p) = z;
    fv(p) = std::sqrt(std::max(ss - z.squaredNorm(), 0.0));
    return true;
  }
};

template <int P>
RobustSummary solve_with(ResidualModel* model, const ceres::LossFunction* loss, int max_iterations,
                         double* x, double step_tolerance) {
  RobustSummary summary;
  const int n = model->residual_count();
  const int p = model->parameter_count();
  workspace().reserve(n, p);
  const NormalEquations<P> residuals{model, loss, n, p};
  {
    Eigen::Matrix<double, NormalEquations<P>::NUM_RESIDUALS, 1> f(p + 1);
    if (!residuals(x, f.data(), nullptr)) {
      summary.message = "the residuals cannot be evaluated at the start";
      return summary;
    }
    if (!std::isfinite(f(0))) {
      summary.message = "the cost at the start is not finite";
      return summary;
    }
  }
  ceres::TinySolver<NormalEquations<P>> solver;
  // TinySolver's loop takes max_num_iterations - 1 steps. Its other stopping rules (absolute
  // gradient, cost and cost change) are off: they would stop at scales that depend on the units.
  solver.options.max_num_iterations = max_iterations + 1;
  solver.options.gradient_tolerance = 0.0;
  solver.options.function_tolerance = 0.0;
  solver.options.cost_threshold = 0.0;
  solver.options.parameter_tolerance = step_tolerance;
  Eigen::Matrix<double, P, 1> xv = Eigen::Map<const Eigen::VectorXd>(x, p);
  const auto& result = solver.Solve(residuals, &xv);
  if (!xv.allFinite()) {
    summary.message = "the solution is not finite";
    return summary;
  }
  Eigen::Map<Eigen::VectorXd>(x, p) = xv;
  summary.converged = result.status != ceres::TinySolver<NormalEquations<P>>::HIT_MAX_ITERATIONS;
  // TinySolver counts the step it stopped in, and one past the last when it ran out.
  const int steps = summary.converged ? result.iterations : result.iterations - 1;
  summary.iterations = 1 + steps;
  summary.cost = result.final_cost;
  summary.usable = std::isfinite(summary.cost);
  if (!summary.usable) summary.message = "the cost at the solution is not finite";
  return summary;
}

// R of J = Q R (p x p, upper), by Householder QR of blocks of rows stacked under the R so far:
// the same factor as one QR of all the rows, in fixed-size matrices.
template <int P>
Eigen::Matrix<double, P, P> qr_factor(const double* J, int n) {
  constexpr int kBlock = 32;
  Eigen::Matrix<double, P + kBlock, P> stack;
  stack.setZero();
  int filled = 0;  // rows of R at the top
  for (int first = 0; first < n; first += kBlock) {
    const int rows = std::min(kBlock, n - first);
    for (int k = 0; k < P; ++k) {
      for (int i = 0; i < rows; ++i)
        stack(filled + i, k) = J[static_cast<size_t>(k) * n + first + i];
    }
    for (int i = filled + rows; i < P + kBlock; ++i) stack.row(i).setZero();
    const Eigen::HouseholderQR<Eigen::Matrix<double, P + kBlock, P>> qr(stack);
    const Eigen::Matrix<double, P, P> R =
        qr.matrixQR().template topRows<P>().template triangularView<Eigen::Upper>();
    stack.template topRows<P>() = R;
    filled = P;
  }
  return stack.template topRows<P>();
}

template <int P>
bool covariance_of(const double* J, int n, int p, bool pseudo_inverse,
                   Eigen::MatrixXd* covariance) {
  Eigen::Matrix<double, P, P> R;
  if constexpr (P == Eigen::Dynamic) {
    const Eigen::HouseholderQR<Eigen::MatrixXd> qr(Eigen::Map<const Eigen::MatrixXd>(J, n, p));
    R = qr.matrixQR().topRows(p).triangularView<Eigen::Upper>();
  } else {
    R = qr_factor<P>(J, n);
  }
  // The singular values and right vectors of J are those of R in J = Q R.
  const Eigen::JacobiSVD<Eigen::Matrix<double, P, P>> svd(R, Eigen::ComputeFullV);
  const auto& sv = svd.singularValues();
  if (!(sv(0) > 0.0)) return false;
  const double min_ratio = std::sqrt(pseudo_inverse ? 1e-12 : 1e-14);
  Eigen::Matrix<double, P, 1> inverse_squared = Eigen::Matrix<double, P, 1>::Zero(p);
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

}  // namespace

RobustSummary solve_robust(ResidualModel* model, const ceres::LossFunction* loss,
                           int max_iterations, double* x, double step_tolerance) {
  // The fits' parameter counts in fixed-size matrices; any other count in dynamic ones.
  switch (model->parameter_count()) {
    case 2:
      return solve_with<2>(model, loss, max_iterations, x, step_tolerance);
    case 3:
      return solve_with<3>(model, loss, max_iterations, x, step_tolerance);
    case 5:
      return solve_with<5>(model, loss, max_iterations, x, step_tolerance);
    default:
      return solve_with<Eigen::Dynamic>(model, loss, max_iterations, x, step_tolerance);
  }
}

bool robust_covariance(ResidualModel* model, const ceres::LossFunction* loss, const double* x,
                       bool pseudo_inverse, Eigen::MatrixXd* covariance) {
  const int n = model->residual_count();
  const int p = model->parameter_count();
  if (n < p) return false;
  Workspace& w = workspace();
  w.reserve(n, p);
  double* r = w.r.data();
  double* J = w.jacobian.data();
  if (!model->evaluate(x, r, J)) return false;
  if (loss != nullptr) {
    for (int i = 0; i < n; ++i) {
      double rho[3];
      loss->Evaluate(r[i] * r[i], rho);
      const double scale = std::sqrt(rho[1]);
      for (int k = 0; k < p; ++k) J[static_cast<size_t>(k) * n + i] *= scale;
    }
  }
  if (!Eigen::Map<const Eigen::VectorXd>(J, static_cast<Eigen::Index>(n) * p).allFinite()) {
    return false;
  }
  switch (p) {
    case 3:
      return covariance_of<3>(J, n, p, pseudo_inverse, covariance);
    case 5:
      return covariance_of<5>(J, n, p, pseudo_inverse, covariance);
    default:
      return covariance_of<Eigen::Dynamic>(J, n, p, pseudo_inverse, covariance);
  }
}

}  // namespace station::measure::detail

// Steger's correction of the smoothing's pull towards the centre of curvature.
#include "measure/stripe_curvature.h"

#include <algorithm>
#include <cmath>
#include <iterator>
#include <span>
#include <utility>

#include <Eigen/Dense>

#include "measure/stripe_local_fit.h"

namespace station::measure {

namespace {

Eigen::Vector4d cubic_basis(double s) { return {1.0, s, s * s, s * s * s}; }

// The curvature of the graph a(s) whose slope and half second derivative are c1 and c2.
double graph_curvature(double c1, double c2) {
  const double slope2 = 1.0 + c1 * c1;
  return 2.0 * c2 / (slope2 * std::sqrt(slope2));
}

// The normal equations m c = r of the cubic a = c0 + c1 s + c2 s^2 + c3 s^3 through points lo to
// hi in the chord frame of point i (q's direction): s along it, a across. Each point's (s, a) goes
// to `sa` when given (hi - lo + 1 of them).
void cubic_normal_equations(std::span<const StripePoint> line, int i, int lo, int hi,
                            const LocalQuadratic& q, Eigen::Matrix4d* m, Eigen::Vector4d* r,
                            std::pair<double, double>* sa = nullptr) {
  m->setZero();
  r->setZero();
  for (int j = lo; j <= hi; ++j) {
    const double dx = line[j].x - line[i].x;
    const double dy = line[j].y - line[i].y;
    const double s = dx * q.ux + dy * q.uy;
    const double a = -dx * q.uy + dy * q.ux;
    const Eigen::Vector4d f = cubic_basis(s);
    m->noalias() += f * f.transpose();
    *r += f * a;
    if (sa != nullptr) sa[j - lo] = {s, a};
  }
}

// The slope and curvature terms (c1, c2) of a cubic through the same points in the quadratic's
// frame. At a polyline's end the window is one-sided and the curvature changes along it (a stripe
// running towards the part's limb bends ever faster): the quadratic's c2 is the window's mean
// curvature, the cubic's is the curvature at the point. In a symmetric window the two agree.
void refine_to_cubic(std::span<const StripePoint> line, int i, int half, LocalQuadratic* q) {
  const int n = static_cast<int>(line.size());
  const int lo = std::max(0, i - half);
  const int hi = std::min(n - 1, i + half);
  if (hi - lo + 1 < 6) return;
  Eigen::Matrix4d m;
  Eigen::Vector4d r;
  cubic_normal_equations(line, i, lo, hi, *q, &m, &r);
  const Eigen::LDLT<Eigen::Matrix4d> ldlt(m);
  if (ldlt.info() != Eigen::Success || !(ldlt.rcond() > 1e-12)) return;
  const Eigen::Vector4d c = ldlt.solve(r);
  if (!c.allFinite()) return;
  q->c1 = c(1);
  q->c2 = c(2);
}

// The fit of `refine_to_cubic` after fit_local_quadratic, as those two compute it, for the
// windows whose normal equations are close to degenerate.
bool fit_exactly_as_eigen(std::span<const StripePoint> line, int i, int half, LocalQuadratic* q) {
  if (!fit_local_quadratic(line, i, half, true, q)) return false;
  refine_to_cubic(line, i, half, q);
  return true;
}

// The same fits from one pass of sums: the cubic's normal equations hold the quadratic's, and the
// quadratic's factorisation is the leading block of the cubic's. A window whose normal equations
// are not clearly regular (HankelLdlt::quadratic_clearly_regular, the cubic's rcond above 1e-7,
// where Eigen's test is 1e-12) takes fit_exactly_as_eigen instead: the verdicts are always
// Eigen's, and the solutions of the windows taken here agree with Eigen's to rounding.
bool fit_slope_and_curvature(std::span<const StripePoint> line, int i, int half,
                             LocalQuadratic* q) {
  const int n = static_cast<int>(line.size());
  const int count = std::min(n - 1, i + half) - std::max(0, i - half) + 1;
  if (count < 4) return false;
  const bool cubic = count >= 6;
  WindowSums w;
  if (!window_sums(line, i, half, cubic ? 3 : 2, true, &w)) return false;
  HankelLdlt f;
  f.factor(w.m, cubic ? 4 : 3);
  if (!f.quadratic_clearly_regular(w.m)) return fit_exactly_as_eigen(line, i, half, q);
  q->ux = w.ux;
  q->uy = w.uy;
  double c[4];
  if (cubic) {
    if (!(f.rcond_lower_bound(w.m) > 1e-7)) return fit_exactly_as_eigen(line, i, half, q);
    f.solve(w.r, 4, c);
    if (!(std::isfinite(c[0]) && std::isfinite(c[1]) && std::isfinite(c[2]) &&
          std::isfinite(c[3]))) {
      return fit_exactly_as_eigen(line, i, half, q);
    }
  } else {
    f.solve(w.r, 3, c);
  }
  q->c0 = c[0];
  q->c1 = c[1];
  q->c2 = c[2];
  return true;
}

}  // namespace

void refine_on_circle(std::span<const StripePoint> line, int i, int half, LocalQuadratic* q) {
  constexpr double kMinCurvature = 0.01;  // 1/px: below it the cubic errs by < 1e-5 px
  constexpr int kIterations = 4;
  const int n = static_cast<int>(line.size());
  const int lo = std::max(0, i - half);
  const int hi = std::min(n - 1, i + half);
  const int count = hi - lo + 1;
  // One-sided windows keep the cubic: its slope term follows a curvature that changes along them.
  if (count < 6 || count < 2 * half + 1) return;
  double kappa = graph_curvature(q->c1, q->c2);
  if (!(std::abs(kappa) > kMinCurvature)) return;
  std::pair<double, double> sa[2 * 64 + 1];
  if (count > static_cast<int>(std::size(sa))) return;
  Eigen::Matrix4d m;
  Eigen::Vector4d r0;
  cubic_normal_equations(line, i, lo, hi, *q, &m, &r0, sa);
  const Eigen::LDLT<Eigen::Matrix4d> ldlt(m);
  if (ldlt.info() != Eigen::Success || !(ldlt.rcond() > 1e-12)) return;
  // The first circle: the algebraic (Kasa) fit s^2 + a^2 + D s + E a + F = 0 to the window, exact
  // on a circle, where the cubic's own curvature may be too tight for the window to lie on it.
  Eigen::Matrix3d kasa = Eigen::Matrix3d::Zero();
  Eigen::Vector3d kasa_r = Eigen::Vector3d::Zero();
  double mean_a = 0.0;
  for (int j = 0; j < count; ++j) {
    const auto [s, a] = sa[j];
    const Eigen::Vector3d f(s, a, 1.0);
    kasa.noalias() += f * f.transpose();
    kasa_r -= f * (s * s + a * a);
    mean_a += a / count;
  }
  const Eigen::Vector3d def = kasa.ldlt().solve(kasa_r);
  if (!def.allFinite()) return;
  const double kcx = -0.5 * def(0), kcy = -0.5 * def(1);
  const double kr2 = kcx * kcx + kcy * kcy - def(2);
  if (!(kr2 > kcx * kcx)) return;
  const double side = kcy > mean_a ? 1.0 : -1.0;  // the centre above the curve: kappa > 0
  const double h0 = std::sqrt(kr2 - kcx * kcx);
  double c0 = kcy - side * h0, c1 = -side * kcx / h0;
  kappa = side / std::sqrt(kr2);
  if (!(std::abs(kappa) > kMinCurvature)) return;
  for (int it = 0; it < kIterations; ++it) {
    // The osculating circle at s = 0: its centre, and its graph a(s) less the quadratic of its
    // value, slope and curvature there (a cubic term left in goes to c3 alone, which is not used).
    const double theta = std::atan(c1);
    const double rho = 1.0 / std::abs(kappa);
    const double cx = -std::sin(theta) / kappa, cy = c0 + std::cos(theta) / kappa;
    const double slope2 = 1.0 + c1 * c1;
    const double half_d2 = 0.5 * kappa * slope2 * std::sqrt(slope2);
    Eigen::Vector4d r = r0;
    for (int k = 0; k < count; ++k) {
      const double s = sa[k].first;
      const double u = s - cx;
      const double root2 = rho * rho - u * u;
      if (!(root2 > 0.0)) return;  // the window reaches past the circle: keep the fit as it is
      const double circle = cy - std::copysign(std::sqrt(root2), kappa);
      r -= cubic_basis(s) * (circle - (c0 + s * (c1 + s * half_d2)));
    }
    const Eigen::Vector4d c = ldlt.solve(r);
    if (!c.allFinite()) return;
    const double next = graph_curvature(c(1), c(2));
    if (!(std::abs(next) > kMinCurvature)) return;
    c0 = c(0);
    c1 = c(1);
    kappa = next;
    q->c0 = c(0);
    q->c1 = c(1);
    q->c2 = c(2);
  }
}

void CurvatureCorrection::correct(double v, int half_window, Polylines* lines) {
  for (int l = 0; l < lines->size(); ++l) {
    auto line = (*lines)[l];
    shifts_.assign(line.size(), {0.0, 0.0});
    for (int i = 0; i < static_cast<int>(line.size()); ++i) {
      LocalQuadratic q;
      if (!fit_slope_and_curvature(line, i, half_window, &q)) continue;
      refine_on_circle(line, i, half_window, &q);
      const double slope2 = 1.0 + q.c1 * q.c1;
      const double kappa = graph_curvature(q.c1, q.c2);
      // Unit normal of the fitted curve at s = 0, in the frame (u, v) and then in the image.
      const double nu = -q.c1 / std::sqrt(slope2);
      const double nv = 1.0 / std::sqrt(slope2);
      const double nx = nu * q.ux - nv * q.uy;
      const double ny = nu * q.uy + nv * q.ux;
      const double shift = -0.5 * v * kappa;  // away from the centre of curvature
      shifts_[i] = {shift * nx, shift * ny};
    }
    for (size_t i = 0; i < line.size(); ++i) {
      line[i].x += shifts_[i].first;
      line[i].y += shifts_[i].second;
    }
  }
}

}  // namespace station::measure

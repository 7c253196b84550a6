// Steger's correction of the smoothing's pull towards the centre of curvature.
#include "measure/stripe_curvature.h"

#include <algorithm>
#include <cmath>
#include <span>

#include <Eigen/Dense>

#include "measure/stripe_local_fit.h"

namespace station::measure {

namespace {

// The slope and curvature terms (c1, c2) of a cubic through the same points in the quadratic's
// frame. At a polyline's end the window is one-sided and the curvature changes along it (a stripe
// running towards the part's limb bends ever faster): the quadratic's c2 is the window's mean
// curvature, the cubic's is the curvature at the point. In a symmetric window the two agree.
void refine_to_cubic(std::span<const StripePoint> line, int i, int half, LocalQuadratic* q) {
  const int n = static_cast<int>(line.size());
  const int lo = std::max(0, i - half);
  const int hi = std::min(n - 1, i + half);
  if (hi - lo + 1 < 6) return;
  Eigen::Matrix4d m = Eigen::Matrix4d::Zero();
  Eigen::Vector4d r = Eigen::Vector4d::Zero();
  for (int j = lo; j <= hi; ++j) {
    const double dx = line[j].x - line[i].x;
    const double dy = line[j].y - line[i].y;
    const double s = dx * q->ux + dy * q->uy;
    const double a = -dx * q->uy + dy * q->ux;
    const Eigen::Vector4d f(1.0, s, s * s, s * s * s);
    m.noalias() += f * f.transpose();
    r += f * a;
  }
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

void CurvatureCorrection::correct(double v, int half_window, Polylines* lines) {
  for (int l = 0; l < lines->size(); ++l) {
    auto line = (*lines)[l];
    shifts_.assign(line.size(), {0.0, 0.0});
    for (int i = 0; i < static_cast<int>(line.size()); ++i) {
      LocalQuadratic q;
      if (!fit_slope_and_curvature(line, i, half_window, &q)) continue;
      const double slope2 = 1.0 + q.c1 * q.c1;
      const double kappa = 2.0 * q.c2 / (slope2 * std::sqrt(slope2));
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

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

}  // namespace

void CurvatureCorrection::correct(double v, int half_window, Polylines* lines) {
  for (int l = 0; l < lines->size(); ++l) {
    auto line = (*lines)[l];
    shifts_.assign(line.size(), {0.0, 0.0});
    for (int i = 0; i < static_cast<int>(line.size()); ++i) {
      LocalQuadratic q;
      if (!fit_local_quadratic(line, i, half_window, true, &q)) continue;
      refine_to_cubic(line, i, half_window, &q);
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

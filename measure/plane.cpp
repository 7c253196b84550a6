// Robust total-least-squares plane fit.
#include "measure/plane.h"

#include <algorithm>
#include <cmath>
#include <vector>

#include <Eigen/Geometry>

#include "calib/laser_plane.h"

namespace station::measure {

void Plane::basis(Eigen::Vector3d* e1, Eigen::Vector3d* e2) const {
  // Start from the world axis least aligned with the normal, for a well-conditioned cross product.
  Eigen::Index axis;
  normal.cwiseAbs().minCoeff(&axis);
  const Eigen::Vector3d seed = Eigen::Vector3d::Unit(axis);
  *e1 = (seed - seed.dot(normal) * normal).normalized();
  *e2 = normal.cross(*e1);
}

namespace {

PlaneFit fit_plane(std::span<const Eigen::Vector3d> points, int iterations) {
  PlaneFit fit;
  const int n = static_cast<int>(points.size());
  if (n < 3) return fit;
  // The weights, distances and the median's copy, kept between calls (one set per thread) so
  // that a fit allocates nothing once they have grown to its size.
  thread_local std::vector<double> w, d, scratch;
  const calib::PlaneScatter s = calib::fit_plane_huber(points, iterations, w, d, scratch);
  fit.plane.point = s.centroid;
  fit.plane.normal = s.axes.col(0).normalized();
  fit.spread_mm = Eigen::Vector3d(std::sqrt(s.variances(2)), std::sqrt(s.variances(1)),
                                  std::sqrt(s.variances(0)));
  double wsum = 0.0, ssr = 0.0;
  for (int i = 0; i < n; ++i) {
    ssr += w[i] * d[i] * d[i];
    wsum += w[i];
  }
  fit.rms_mm = std::sqrt(ssr / wsum);
  // Collinear (or coincident) points do not define a plane.
  fit.valid = fit.spread_mm(1) > 1e-9 * std::max(1.0, fit.spread_mm(0));
  return fit;
}

}  // namespace

PlaneFit fit_plane_robust(std::span<const Eigen::Vector3d> points, int iterations) {
  // The last fit's points and result, one per thread: a profile's plane is fitted for the sheet
  // gate (measure/pipeline.cpp) and again by the fit of its section, on the same points. Equal
  // points give the equal result (the fit is a function of them alone); comparing them costs a
  // small part of fitting them.
  thread_local std::vector<Eigen::Vector3d> last_points;
  thread_local int last_iterations = -1;
  thread_local PlaneFit last_fit;
  if (iterations == last_iterations && points.size() == last_points.size() &&
      std::equal(points.begin(), points.end(), last_points.begin())) {
    return last_fit;
  }
  last_fit = fit_plane(points, iterations);
  last_points.assign(points.begin(), points.end());
  last_iterations = iterations;
  return last_fit;
}

}  // namespace station::measure

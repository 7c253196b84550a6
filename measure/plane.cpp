// Robust total-least-squares plane fit.
#include "measure/plane.h"

#include <algorithm>
#include <cmath>
#include <vector>

#include <Eigen/Eigenvalues>
#include <Eigen/Geometry>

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
  // The weights, distances and a copy for the median, kept between calls (one set per thread) so
  // that a fit allocates nothing once they have grown to its size.
  thread_local std::vector<double> w, d, sorted;
  w.assign(n, 1.0);
  d.assign(n, 0.0);
  Eigen::Vector3d centroid = Eigen::Vector3d::Zero();
  Eigen::Matrix3d eigenvectors = Eigen::Matrix3d::Identity();
  Eigen::Vector3d eigenvalues = Eigen::Vector3d::Zero();
  for (int it = 0; it <= iterations; ++it) {
    double wsum = 0.0;
    centroid.setZero();
    for (int i = 0; i < n; ++i) {
      centroid += w[i] * points[i];
      wsum += w[i];
    }
    centroid /= wsum;
    // The lower triangle only: the eigensolver reads no more.
    Eigen::Matrix3d scatter = Eigen::Matrix3d::Zero();
    for (int i = 0; i < n; ++i) {
      const Eigen::Vector3d r = points[i] - centroid;
      const Eigen::Vector3d wr = w[i] * r;
      for (int k = 0; k < 3; ++k) {
        for (int j = k; j < 3; ++j) scatter(j, k) += wr(j) * r(k);
      }
    }
    scatter /= wsum;
    const Eigen::SelfAdjointEigenSolver<Eigen::Matrix3d> eig(scatter);
    eigenvectors = eig.eigenvectors();  // ascending eigenvalues
    eigenvalues = eig.eigenvalues().cwiseMax(0.0);
    const Eigen::Vector3d normal = eigenvectors.col(0);
    for (int i = 0; i < n; ++i) d[i] = std::abs(normal.dot(points[i] - centroid));
    if (it == iterations) break;
    sorted.assign(d.begin(), d.end());
    std::nth_element(sorted.begin(), sorted.begin() + n / 2, sorted.end());
    const double sigma = 1.4826 * sorted[n / 2];
    if (!(sigma > 0.0)) break;  // exactly planar: nothing to reweight
    const double k = 2.0 * sigma;
    for (int i = 0; i < n; ++i) w[i] = d[i] <= k ? 1.0 : k / d[i];
  }
  fit.plane.point = centroid;
  fit.plane.normal = eigenvectors.col(0).normalized();
  fit.spread_mm = Eigen::Vector3d(std::sqrt(eigenvalues(2)), std::sqrt(eigenvalues(1)),
                                  std::sqrt(eigenvalues(0)));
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

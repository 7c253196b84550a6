// The laser sheet's plane: robust total least squares over the stripe's points, and its covariance.
#include "calib/laser_plane.h"

#include <algorithm>
#include <cmath>
#include <cstddef>
#include <cstdio>
#include <string>
#include <vector>

#include <Eigen/Eigenvalues>

#include "calib/error.h"

namespace station::calib {

namespace {

constexpr double kDegPerRad = 180.0 / M_PI;
// 1.4826 x the median absolute deviation estimates a Gaussian's sigma.
constexpr double kMadToSigma = 1.4826;

// kMadToSigma x the median of `distances`, by a partial sort of a copy in `scratch`.
double robust_sigma(const std::vector<double>& distances, std::vector<double>& scratch) {
  scratch.assign(distances.begin(), distances.end());
  const auto middle = scratch.begin() + static_cast<std::ptrdiff_t>(scratch.size() / 2);
  std::nth_element(scratch.begin(), middle, scratch.end());
  return kMadToSigma * *middle;
}

std::string mm(double v) {
  char buf[32];
  std::snprintf(buf, sizeof buf, "%.3g mm", v);
  return buf;
}

}  // namespace

PlaneScatter fit_plane_huber(std::span<const Eigen::Vector3d> points, int iterations,
                             std::vector<double>& weights, std::vector<double>& distances,
                             std::vector<double>& scratch) {
  const size_t n = points.size();
  weights.assign(n, 1.0);
  distances.assign(n, 0.0);
  PlaneScatter s;
  if (n == 0) return s;
  for (int round = 0;; ++round) {
    double total = 0.0;
    s.centroid.setZero();
    for (size_t i = 0; i < n; ++i) {
      s.centroid += weights[i] * points[i];
      total += weights[i];
    }
    s.centroid /= total;
    // The lower triangle only: the eigensolver reads no more.
    Eigen::Matrix3d covariance = Eigen::Matrix3d::Zero();
    for (size_t i = 0; i < n; ++i) {
      const Eigen::Vector3d r = points[i] - s.centroid;
      const Eigen::Vector3d wr = weights[i] * r;
      for (int k = 0; k < 3; ++k) {
        for (int j = k; j < 3; ++j) covariance(j, k) += wr(j) * r(k);
      }
    }
    covariance /= total;
    const Eigen::SelfAdjointEigenSolver<Eigen::Matrix3d> eigen(covariance);
    s.axes = eigen.eigenvectors();
    s.variances = eigen.eigenvalues().cwiseMax(0.0);
    const Eigen::Vector3d normal = s.axes.col(0);
    for (size_t i = 0; i < n; ++i) distances[i] = std::abs(normal.dot(points[i] - s.centroid));
    if (round == iterations) break;
    const double corner = kPlaneHuberSigmas * robust_sigma(distances, scratch);
    if (!(corner > 0.0)) break;  // exactly planar: nothing to reweight
    for (size_t i = 0; i < n; ++i) {
      weights[i] = distances[i] <= corner ? 1.0 : corner / distances[i];
    }
  }
  return s;
}

LaserPlaneEstimate estimate_laser_plane(std::span<const Eigen::Vector3d> points,
                                        const LaserPlaneOptions& options, const std::string& input,
                                        const std::string& source) {
  const int n = static_cast<int>(points.size());
  const std::string where = input + ": laser plane: ";
  const std::string count_fix =
      "check that the laser was on in both images and that the stripe crosses the target where "
      "both cameras see it";
  if (n < std::max(options.min_points, 4)) {
    throw CalibError(
        where + std::to_string(n) + " stripe points were triangulated, fewer than the " +
        std::to_string(std::max(options.min_points, 4)) + " a plane needs; " + count_fix);
  }
  for (int i = 0; i < n; ++i) {
    if (!points[i].allFinite()) {
      throw CalibError(where + "point " + std::to_string(i) +
                       " is not finite; the triangulation produced invalid values, recalibrate "
                       "the cameras");
    }
  }

  // Huber-reweighted total least squares, so that a few stray points do not tilt the plane.
  std::vector<double> weights, distances, scratch;
  fit_plane_huber(points, options.iterations, weights, distances, scratch);

  // The points past the outlier limit are dropped, and the plane fitted again to the rest with
  // equal weights, so that the covariance below is that of plain total least squares.
  const double limit = options.outlier_sigmas * robust_sigma(distances, scratch);
  std::vector<Eigen::Vector3d> used;
  for (int i = 0; i < n; ++i) {
    if (!(limit > 0.0) || distances[i] <= limit) used.push_back(points[i]);
  }
  const int m = static_cast<int>(used.size());
  if (m < std::max(options.min_points, 4)) {
    throw CalibError(where + "only " + std::to_string(m) + " of " + std::to_string(n) +
                     " stripe points lie on one plane, fewer than the " +
                     std::to_string(std::max(options.min_points, 4)) + " needed; " + count_fix);
  }
  const PlaneScatter scatter = fit_plane_huber(used, 0, weights, distances, scratch);

  LaserPlaneEstimate e;
  e.used = m;
  e.dropped = n - m;
  e.spread_mm = Eigen::Vector3d(std::sqrt(scatter.variances(2)), std::sqrt(scatter.variances(1)),
                                std::sqrt(scatter.variances(0)));
  e.long_axis = scatter.axes.col(2);
  e.short_axis = scatter.axes.col(1);
  double ssr = 0.0;
  for (double d : distances) ssr += d * d;
  LaserPlane& p = e.plane;
  p.point = scatter.centroid;
  p.normal = scatter.axes.col(0).normalized();
  Eigen::Index largest;
  p.normal.cwiseAbs().maxCoeff(&largest);
  if (p.normal(largest) < 0.0) p.normal = -p.normal;
  p.rms_mm = std::sqrt(ssr / m);
  p.points = m;
  p.source = source;

  if (e.spread_mm(1) < options.min_width_mm) {
    const bool spot = e.spread_mm(0) < options.min_width_mm;
    throw CalibError(
        where + "the " + std::to_string(m) + " stripe points " +
        (spot ? "lie at one spot (spread " + mm(e.spread_mm(0)) + ")"
              : "lie along one line (" + mm(e.spread_mm(1)) + " across it, " + mm(e.spread_mm(0)) +
                    " along it)") +
        ", which leaves the sheet free to turn about them; at least " + mm(options.min_width_mm) +
        " across is needed: place the target so that the stripe crosses both of its plates (or "
        "a part whose lit arc is curved), in view of both cameras");
  }
  if (options.max_rms_mm > 0.0 && !(p.rms_mm <= options.max_rms_mm)) {
    throw CalibError(where + "the " + std::to_string(m) + " stripe points are " + mm(p.rms_mm) +
                     " RMS off their plane, more than the " + mm(options.max_rms_mm) +
                     " the stripe noise allows: they do not lie on one sheet; check for "
                     "reflections and a second light source, and that the calibration belongs to "
                     "these cameras");
  }

  const double s = std::sqrt(ssr / (m - 3));
  p.sigma_offset_mm = s / std::sqrt(static_cast<double>(m));
  p.sigma_tilt_deg = kDegPerRad * Eigen::Vector2d(s / std::sqrt(m * scatter.variances(2)),
                                                  s / std::sqrt(m * scatter.variances(1)));
  return e;
}

double angle_to_plane_deg(const LaserPlane& plane, const Eigen::Vector3d& direction) {
  const double c = std::abs(plane.normal.dot(direction.normalized()));
  return kDegPerRad * std::asin(std::min(1.0, c));
}

}  // namespace station::calib

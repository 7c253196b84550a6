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
// Huber's corner for the reweighting, in robust sigmas.
constexpr double kHuberSigmas = 2.0;

// The weighted centroid of the points (columns) and the principal directions of their scatter,
// by ascending variance: the first is the total least squares normal.
struct Scatter {
  Eigen::Vector3d centroid;
  Eigen::Matrix3d axes;       // columns
  Eigen::Vector3d variances;  // ascending, >= 0
};

Scatter weighted_scatter(const Eigen::Matrix3Xd& points, const Eigen::VectorXd& weights) {
  Scatter s;
  const double total = weights.sum();
  s.centroid = points * weights / total;
  const Eigen::Matrix3Xd centred = points.colwise() - s.centroid;
  const Eigen::Matrix3d covariance = centred * weights.asDiagonal() * centred.transpose() / total;
  const Eigen::SelfAdjointEigenSolver<Eigen::Matrix3d> eigen(covariance);
  s.axes = eigen.eigenvectors();
  s.variances = eigen.eigenvalues().cwiseMax(0.0);
  return s;
}

// |distance| of each point from the plane of the smallest principal direction.
Eigen::ArrayXd plane_distances(const Eigen::Matrix3Xd& points, const Scatter& s) {
  return (s.axes.col(0).transpose() * (points.colwise() - s.centroid)).array().abs().transpose();
}

double robust_sigma(const Eigen::ArrayXd& distances) {
  std::vector<double> v(distances.begin(), distances.end());
  const auto middle = v.begin() + static_cast<std::ptrdiff_t>(v.size() / 2);
  std::nth_element(v.begin(), middle, v.end());
  return kMadToSigma * *middle;
}

std::string mm(double v) {
  char buf[32];
  std::snprintf(buf, sizeof buf, "%.3g mm", v);
  return buf;
}

}  // namespace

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
  Eigen::Matrix3Xd all(3, n);
  for (int i = 0; i < n; ++i) {
    if (!points[i].allFinite()) {
      throw CalibError(where + "point " + std::to_string(i) +
                       " is not finite; the triangulation produced invalid values, recalibrate "
                       "the cameras");
    }
    all.col(i) = points[i];
  }

  // Huber-reweighted total least squares, so that a few stray points do not tilt the plane.
  Eigen::VectorXd weights = Eigen::VectorXd::Ones(n);
  Scatter scatter;
  Eigen::ArrayXd distances;
  for (int round = 0;; ++round) {
    scatter = weighted_scatter(all, weights);
    distances = plane_distances(all, scatter);
    if (round == options.iterations) break;
    const double corner = kHuberSigmas * robust_sigma(distances);
    if (!(corner > 0.0)) break;  // exactly planar: nothing to reweight
    weights = (distances <= corner).select(1.0, corner / distances).matrix();
  }

  // The points past the outlier limit are dropped, and the plane fitted again to the rest with
  // equal weights, so that the covariance below is that of plain total least squares.
  const double limit = options.outlier_sigmas * robust_sigma(distances);
  std::vector<int> kept;
  for (int i = 0; i < n; ++i) {
    if (!(limit > 0.0) || distances(i) <= limit) kept.push_back(i);
  }
  const int m = static_cast<int>(kept.size());
  if (m < std::max(options.min_points, 4)) {
    throw CalibError(where + "only " + std::to_string(m) + " of " + std::to_string(n) +
                     " stripe points lie on one plane, fewer than the " +
                     std::to_string(std::max(options.min_points, 4)) + " needed; " + count_fix);
  }
  Eigen::Matrix3Xd used(3, m);
  for (int k = 0; k < m; ++k) used.col(k) = all.col(kept[k]);
  scatter = weighted_scatter(used, Eigen::VectorXd::Ones(m));
  distances = plane_distances(used, scatter);

  LaserPlaneEstimate e;
  e.used = m;
  e.dropped = n - m;
  e.spread_mm = Eigen::Vector3d(std::sqrt(scatter.variances(2)), std::sqrt(scatter.variances(1)),
                                std::sqrt(scatter.variances(0)));
  e.long_axis = scatter.axes.col(2);
  e.short_axis = scatter.axes.col(1);
  const double ssr = distances.square().sum();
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

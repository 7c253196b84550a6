// The calibration's share of the uncertainty by central differences along the covariance's axes.
#include "measure/calibration_share.h"

#include <algorithm>
#include <cmath>

#include <Eigen/Eigenvalues>

namespace station::measure {

namespace {

// Below this fraction of the largest eigenvalue of the correlation matrix a direction is a fixed
// parameter (or fy tied to fx), not an uncertainty.
constexpr double kMinEigenvalueFraction = 1e-12;

// The evenly spaced subsample of one profile's pairs that triangulate with the nominal cameras.
std::vector<StripePair> subsample(const calib::Camera& left, const calib::Camera& right,
                                  std::span<const StripePair> pairs,
                                  const TriangulationOptions& options) {
  std::vector<StripePair> out;
  const size_t n = pairs.size();
  if (n == 0) return out;
  const size_t want = std::min<size_t>(n, kCalibrationSharePairs);
  for (size_t k = 0; k < want; ++k) {
    const StripePair& p = pairs[k * n / want];
    const calib::Triangulated t =
        calib::triangulate(left, right, p.left_px, p.right_px, options.method);
    if (t.valid && t.error_left_px <= options.max_reprojection_px &&
        t.error_right_px <= options.max_reprojection_px) {
      out.push_back(p);
    }
  }
  return out;
}

// The steps that span the covariance (see the header), one per column.
Eigen::MatrixXd covariance_steps(const calib::CameraCovariance& C) {
  calib::CameraStep sd;
  for (int i = 0; i < calib::kCameraParameterCount; ++i) sd[i] = std::sqrt(std::max(C(i, i), 0.0));
  calib::CameraCovariance R = calib::CameraCovariance::Identity();
  for (int i = 0; i < calib::kCameraParameterCount; ++i) {
    for (int j = 0; j < calib::kCameraParameterCount; ++j) {
      if (sd[i] > 0.0 && sd[j] > 0.0) R(i, j) = C(i, j) / (sd[i] * sd[j]);
    }
  }
  const Eigen::SelfAdjointEigenSolver<calib::CameraCovariance> eigen(R);
  const auto& l = eigen.eigenvalues();
  const double largest = l.maxCoeff();
  std::vector<calib::CameraStep> steps;
  for (int k = 0; k < calib::kCameraParameterCount; ++k) {
    if (!(l[k] > kMinEigenvalueFraction * largest)) continue;
    const calib::CameraStep s = std::sqrt(l[k]) * sd.cwiseProduct(eigen.eigenvectors().col(k));
    if (s.squaredNorm() > 0.0) steps.push_back(s);
  }
  Eigen::MatrixXd out(calib::kCameraParameterCount, static_cast<int>(steps.size()));
  for (size_t k = 0; k < steps.size(); ++k) out.col(static_cast<int>(k)) = steps[k];
  return out;
}

}  // namespace

CalibrationShare calibration_share(const calib::Camera& left, const calib::Camera& right,
                                   const std::optional<calib::CameraCovariance>& left_covariance,
                                   const std::optional<calib::CameraCovariance>& right_covariance,
                                   std::span<const ShareProfile> profiles, FitModel model,
                                   const FitOptions& fit,
                                   const TriangulationOptions& triangulation) {
  CalibrationShare share;
  std::vector<std::vector<StripePair>> pairs;
  for (const ShareProfile& p : profiles) {
    pairs.push_back(subsample(left, right, p.pairs, triangulation));
  }
  std::vector<calib::Point3List> points(profiles.size());
  // The diameter with the cameras given; NaN when a point or the fit fails.
  const auto diameter = [&](const calib::Camera& l, const calib::Camera& r) {
    for (size_t i = 0; i < profiles.size(); ++i) {
      calib::Point3List& out = points[i];
      out.clear();
      if (pairs[i].empty()) {
        out.assign(profiles[i].fixed_points.begin(), profiles[i].fixed_points.end());
        continue;
      }
      for (const StripePair& p : pairs[i]) {
        const calib::Triangulated t =
            calib::triangulate(l, r, p.left_px, p.right_px, triangulation.method);
        if (!t.valid) return std::nan("");
        out.push_back(t.point + profiles[i].shift_mm);
      }
    }
    const FitResult f = fit_profiles(model, points, fit);
    return f.valid ? f.diameter_mm : std::nan("");
  };
  const auto propagate = [&](const calib::CameraCovariance& C, bool is_left) {
    const Eigen::MatrixXd steps = covariance_steps(C);
    double sum = 0.0;
    for (int k = 0; k < steps.cols(); ++k) {
      const calib::CameraStep s = steps.col(k);
      const calib::Camera& base = is_left ? left : right;
      const calib::Camera plus = calib::perturbed(base, s);
      const calib::Camera minus = calib::perturbed(base, -s);
      const double d_plus = is_left ? diameter(plus, right) : diameter(left, plus);
      const double d_minus = is_left ? diameter(minus, right) : diameter(left, minus);
      const double d = 0.5 * (d_plus - d_minus);
      sum += d * d;  // NaN stays NaN: a failed fit leaves the share unknown
    }
    return std::sqrt(sum);
  };
  if (left_covariance) share.left_mm = propagate(*left_covariance, true);
  if (right_covariance) share.right_mm = propagate(*right_covariance, false);
  return share;
}

}  // namespace station::measure

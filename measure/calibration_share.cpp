// The calibration's share of the uncertainty by central differences along the covariance's axes.
#include "measure/calibration_share.h"

#include <algorithm>
#include <cmath>

#include <optional>
#include <utility>

#include <Eigen/Cholesky>
#include <Eigen/Eigenvalues>

namespace station::measure {

namespace {

// The point of two normalised rays (x, y, 1) by linear least squares on [R | t], as
// calib::triangulate_linear solves it (paper sec. 3), through the 3x3 normal equations: the
// perturbed fits triangulate some 2000 points a measurement, and a step moves one camera only,
// so the other camera's undistortion is kept (it is most of triangulate_linear's time). The share
// is a difference of diameters, in which the linear and the optimal method's points move alike.
// nullopt for rays that are (nearly) parallel.
std::optional<Eigen::Vector3d> intersect(const calib::Camera& left, const Eigen::Vector2d& xl,
                                         const calib::Camera& right, const Eigen::Vector2d& xr) {
  Eigen::Matrix3d N = Eigen::Matrix3d::Zero();
  Eigen::Vector3d rhs = Eigen::Vector3d::Zero();
  for (const auto& [cam, x] : {std::pair{&left, &xl}, std::pair{&right, &xr}}) {
    const Eigen::Matrix3d& R = cam->pose.R;
    const Eigen::Vector3d& t = cam->pose.t;
    for (int k = 0; k < 2; ++k) {
      const Eigen::Vector3d a = R.row(k).transpose() - (*x)(k)*R.row(2).transpose();
      N += a * a.transpose();
      rhs += a * ((*x)(k)*t(2) - t(k));
    }
  }
  const Eigen::LDLT<Eigen::Matrix3d> ldlt(N);
  if (ldlt.info() != Eigen::Success || !(ldlt.vectorD().minCoeff() > 1e-12 * N.trace())) {
    return std::nullopt;
  }
  return ldlt.solve(rhs);
}

// Each pair's normalised rays through one camera; false if one does not undistort.
bool undistort_all(const calib::Camera& cam, const std::vector<StripePair>& pairs, bool left,
                   std::vector<Eigen::Vector2d>* out) {
  out->resize(pairs.size());
  for (size_t i = 0; i < pairs.size(); ++i) {
    const auto x = cam.undistort(left ? pairs[i].left_px : pairs[i].right_px);
    if (!x) return false;
    (*out)[i] = *x;
  }
  return true;
}

// Below this fraction of the largest eigenvalue of the correlation matrix a direction is a fixed
// parameter (or fy tied to fx), not an uncertainty.
constexpr double kMinEigenvalueFraction = 1e-12;

// The evenly spaced subsample of one profile's pairs that triangulate with the nominal cameras,
// and their expected sigmas when the profile has them (one per pair).
void subsample(const calib::Camera& left, const calib::Camera& right, const ShareProfile& profile,
               const TriangulationOptions& options, std::vector<StripePair>* pairs,
               std::vector<double>* sigmas) {
  pairs->clear();
  sigmas->clear();
  const size_t n = profile.pairs.size();
  if (n == 0) return;
  const bool with_sigmas = profile.sigmas_mm.size() == n;
  const size_t want = std::min<size_t>(n, kCalibrationSharePairs);
  for (size_t k = 0; k < want; ++k) {
    const size_t j = k * n / want;
    const StripePair& p = profile.pairs[j];
    const calib::Triangulated t =
        calib::triangulate(left, right, p.left_px, p.right_px, options.method);
    if (!t.valid || !reprojects_within(t, options)) continue;
    pairs->push_back(p);
    if (with_sigmas) sigmas->push_back(profile.sigmas_mm[j]);
  }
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
  const size_t n = profiles.size();
  std::vector<std::vector<StripePair>> pairs(n);
  std::vector<std::vector<double>> sigmas(n);
  for (size_t i = 0; i < n; ++i) {
    subsample(left, right, profiles[i], triangulation, &pairs[i], &sigmas[i]);
  }
  std::vector<calib::Point3List> points(n);
  // The subsample may hold fewer points than fit.min_points asks of a whole measurement.
  FitOptions share_fit = fit;
  int total = 0;
  for (size_t i = 0; i < n; ++i) {
    total += static_cast<int>(pairs[i].empty() ? profiles[i].fixed_points.size() : pairs[i].size());
  }
  share_fit.min_points = std::min(fit.min_points, total);
  // The subsample's sigmas in place of the measurement's own (the fits use them where each
  // profile has one per point, detail::expected_weights).
  share_fit.point_sigmas_mm = sigmas;
  // The nominal cameras' rays of the subsample, per profile.
  std::vector<std::vector<Eigen::Vector2d>> rays[2];
  for (int c = 0; c < 2; ++c) {
    rays[c].resize(n);
    for (size_t i = 0; i < n; ++i) {
      if (!undistort_all(c == 0 ? left : right, pairs[i], c == 0, &rays[c][i])) return share;
    }
  }
  std::vector<Eigen::Vector2d> moved_rays;
  // The diameter with camera `which` (0 left, 1 right) replaced by `moved`; NaN when a point or
  // the fit fails.
  const auto diameter = [&](int which, const calib::Camera& moved) {
    const calib::Camera& l = which == 0 ? moved : left;
    const calib::Camera& r = which == 1 ? moved : right;
    for (size_t i = 0; i < n; ++i) {
      calib::Point3List& out = points[i];
      out.clear();
      if (pairs[i].empty()) {
        out.assign(profiles[i].fixed_points.begin(), profiles[i].fixed_points.end());
        continue;
      }
      if (!undistort_all(moved, pairs[i], which == 0, &moved_rays)) return std::nan("");
      const auto& xl = which == 0 ? moved_rays : rays[0][i];
      const auto& xr = which == 1 ? moved_rays : rays[1][i];
      for (size_t k = 0; k < pairs[i].size(); ++k) {
        const auto X = intersect(l, xl[k], r, xr[k]);
        if (!X) return std::nan("");
        out.push_back(*X + profiles[i].shift_mm);
      }
    }
    const FitResult f = fit_profiles(model, points, share_fit);
    return f.valid ? f.diameter_mm : std::nan("");
  };
  const auto propagate = [&](const calib::CameraCovariance& C, bool is_left) {
    const Eigen::MatrixXd steps = covariance_steps(C);
    double sum = 0.0;
    for (int k = 0; k < steps.cols(); ++k) {
      const calib::CameraStep s = steps.col(k);
      const calib::Camera& base = is_left ? left : right;
      const double d_plus = diameter(is_left ? 0 : 1, calib::perturbed(base, s));
      const double d_minus = diameter(is_left ? 0 : 1, calib::perturbed(base, -s));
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

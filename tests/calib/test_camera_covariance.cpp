// The joint covariance of a camera's parameters (calib/camera_covariance.h): its diagonal is the
// reported std, it matches the scatter of the parameters over noise trials on the paper's rig, and
// perturbed() steps the parameters it names.
#include <cmath>
#include <cstdio>
#include <random>

#include <ceres/rotation.h>
#include <gtest/gtest.h>
#include <Eigen/Dense>

#include "calib/camera_covariance.h"
#include "calib/refine.h"
#include "tests/calib/synthetic.h"

namespace station::calib {
namespace {

// The camera's parameters in the covariance's order (angle-axis as calib/refine.cpp has it).
CameraStep parameter_vector(const Camera& c) {
  CameraStep v = CameraStep::Zero();
  const auto k = c.intrinsics.as_array();
  for (int i = 0; i < 5; ++i) v[kCovFx + i] = k[i];
  for (int i = 0; i < 5; ++i) v[kCovDistortion + i] = c.dist[i];
  Eigen::Vector3d r;
  ceres::RotationMatrixToAngleAxis(ceres::ColumnMajorAdapter3x3(c.pose.R.data()), r.data());
  v.segment<3>(kCovRotation) = r;
  v.segment<3>(kCovT) = c.pose.t;
  return v;
}

RefineOptions brown_options() {
  RefineOptions o;
  o.terms = {"k1", "k2", "p1", "p2"};
  return o;
}

void expect_std_is_diagonal(const CameraCalibration& c) {
  ASSERT_TRUE(c.covariance_ok);
  const ParameterStd& s = c.std;
  const ParameterStd d = std_from_covariance(c.covariance);
  // The same numbers, up to the rounding of a square root.
  constexpr double kRel = 1e-12;
  const auto near = [&](double a, double b, const char* what) {
    EXPECT_NEAR(a, b, kRel * std::max(std::abs(a), 1e-300)) << what;
  };
  near(d.fx, s.fx, "fx");
  near(d.fy, s.fy, "fy");
  near(d.skew, s.skew, "skew");
  near(d.cx, s.cx, "cx");
  near(d.cy, s.cy, "cy");
  for (int i = 0; i < 5; ++i) near(d.dist[i], s.dist[i], "dist");
  for (int i = 0; i < 3; ++i) near(d.rotation[i], s.rotation[i], "rotation");
  for (int i = 0; i < 3; ++i) near(d.t[i], s.t[i], "t");
  EXPECT_TRUE(c.covariance.isApprox(c.covariance.transpose(), 1e-12));
}

TEST(CameraCovariance, DiagonalIsTheReportedStdAndFixedParametersAreZero) {
  const Point3List world = paper_target().points();
  std::mt19937_64 rng(11);
  const Camera truth = testing::brown_camera();
  const Point2List noisy = testing::add_noise(testing::project_all(truth, world), 0.07, rng);
  const CameraCalibration c = calibrate_camera(world, noisy, truth.image_size, brown_options());
  expect_std_is_diagonal(c);
  EXPECT_GT(c.covariance(kCovFx, kCovFx), 0.0);
  // k3 is not estimated: its row and column are zero.
  EXPECT_EQ(c.covariance.row(kCovDistortion + 4).norm(), 0.0);
  EXPECT_EQ(c.covariance.col(kCovDistortion + 4).norm(), 0.0);

  RefineOptions o = brown_options();
  o.fix_skew = true;
  o.equal_focal = true;
  const CameraCalibration e = calibrate_camera(world, noisy, truth.image_size, o);
  expect_std_is_diagonal(e);
  EXPECT_EQ(e.covariance.row(kCovSkew).norm(), 0.0);
  // fy is fx: the same row, a correlation of 1.
  EXPECT_EQ((e.covariance.row(kCovFy) - e.covariance.row(kCovFx)).norm(), 0.0);
  EXPECT_GT(e.covariance(kCovFx, kCovFx), 0.0);
}

TEST(CameraCovariance, MatchesTheScatterOfTheParametersOverNoiseTrials) {
  // The paper's target seen by the brown camera, 0.1 px RMS of noise, 240 trials.
  constexpr int kTrials = 240;
  constexpr double kNoiseRmsPx = 0.1;
  // Each estimated variance within 30% of the predicted (the sample variance of 240 draws has a
  // relative standard error of 9%), each correlation within 0.2 of the predicted (standard error
  // at most 0.065), and the mean squared Mahalanobis distance of the errors within 15% of the
  // number of free parameters (its standard error for 12 parameters: 2%).
  constexpr double kVarianceAgreement = 0.30;
  constexpr double kCorrelationAgreement = 0.20;
  constexpr double kMahalanobisAgreement = 0.15;
  const Point3List world = paper_target().points();
  const Camera truth = testing::brown_camera();
  const Point2List clean = testing::project_all(truth, world);
  const CameraStep want = parameter_vector(truth);
  std::mt19937_64 rng(20261224);
  CameraCovariance predicted = CameraCovariance::Zero();
  CameraCovariance scatter = CameraCovariance::Zero();
  std::vector<CameraStep> errors;
  for (int trial = 0; trial < kTrials; ++trial) {
    const Point2List noisy = testing::add_noise(clean, kNoiseRmsPx / std::sqrt(2.0), rng);
    const CameraCalibration c = calibrate_camera(world, noisy, truth.image_size, brown_options());
    ASSERT_TRUE(c.covariance_ok);
    predicted += c.covariance / kTrials;
    const CameraStep e = parameter_vector(c.camera) - want;
    errors.push_back(e);
    scatter += e * e.transpose() / kTrials;  // about the truth: the estimate is unbiased
  }
  // The free parameters: fx fy skew cx cy, k1 k2 p1 p2, rotation, t.
  std::vector<int> free;
  for (int i = 0; i < kCameraParameterCount; ++i) {
    if (predicted(i, i) > 0.0) free.push_back(i);
  }
  ASSERT_EQ(free.size(), 15u);
  const auto& names = camera_parameter_names();
  double worst_ratio = 1.0, worst_corr = 0.0;
  for (int i : free) {
    const double ratio = scatter(i, i) / predicted(i, i);
    EXPECT_NEAR(ratio, 1.0, kVarianceAgreement) << names[i];
    if (std::abs(ratio - 1.0) > std::abs(worst_ratio - 1.0)) worst_ratio = ratio;
    for (int j : free) {
      if (j <= i) continue;
      const double rp = predicted(i, j) / std::sqrt(predicted(i, i) * predicted(j, j));
      const double rs = scatter(i, j) / std::sqrt(scatter(i, i) * scatter(j, j));
      EXPECT_NEAR(rs, rp, kCorrelationAgreement) << names[i] << "-" << names[j];
      worst_corr = std::max(worst_corr, std::abs(rs - rp));
    }
  }
  Eigen::MatrixXd P(free.size(), free.size());
  for (size_t a = 0; a < free.size(); ++a) {
    for (size_t b = 0; b < free.size(); ++b) P(a, b) = predicted(free[a], free[b]);
  }
  const Eigen::LDLT<Eigen::MatrixXd> ldlt(P);
  double d2 = 0.0;
  for (const CameraStep& e : errors) {
    Eigen::VectorXd x(free.size());
    for (size_t a = 0; a < free.size(); ++a) x[a] = e[free[a]];
    d2 += x.dot(ldlt.solve(x)) / kTrials;
  }
  EXPECT_NEAR(d2 / free.size(), 1.0, kMahalanobisAgreement);
  std::printf(
      "%d trials: worst variance ratio (scatter / covariance) %.3f, worst correlation difference "
      "%.3f, mean Mahalanobis^2 %.2f for %zu parameters\n",
      kTrials, worst_ratio, worst_corr, d2, free.size());
}

TEST(CameraCovariance, PerturbedStepsTheNamedParameters) {
  const Camera c = testing::brown_camera();
  // A zero step is the camera again, up to the round trip through the angle-axis.
  EXPECT_LT((parameter_vector(perturbed(c, CameraStep::Zero())) - parameter_vector(c))
                .cwiseAbs()
                .maxCoeff(),
            1e-12);
  CameraStep step = CameraStep::Zero();
  step[kCovFx] = 1.5;
  step[kCovCy] = -2.0;
  step[kCovDistortion + 1] = 0.01;
  step[kCovRotation + 2] = 1e-3;
  step[kCovT + 0] = 0.25;
  const CameraStep moved = parameter_vector(perturbed(c, step));
  EXPECT_LT((moved - parameter_vector(c) - step).cwiseAbs().maxCoeff(), 1e-12);
  // The rotation is still one.
  const Eigen::Matrix3d R = perturbed(c, step).pose.R;
  EXPECT_LT((R * R.transpose() - Eigen::Matrix3d::Identity()).norm(), 1e-12);
}

}  // namespace
}  // namespace station::calib

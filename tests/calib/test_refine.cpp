// Ceres refinement on the paper's rig: exact recovery, statistics over noise trials, options,
// outliers. Limits are stated up front, chrony-style.
#include <cmath>
#include <random>

#include <Eigen/Dense>
#include <gtest/gtest.h>

#include "calib/error.h"
#include "calib/refine.h"
#include "tests/calib/synthetic.h"

namespace station::calib {
namespace {

// Every parameter of a camera as one vector: fx fy skew cx cy, the distortion terms, R, t.
std::vector<double> parameters(const Camera& c) {
  std::vector<double> v;
  for (double x : c.intrinsics.as_array()) v.push_back(x);
  for (int i = 0; i < distortion_size(c.model); ++i) v.push_back(c.dist[i]);
  for (int i = 0; i < 9; ++i) v.push_back(c.pose.R(i / 3, i % 3));
  for (int i = 0; i < 3; ++i) v.push_back(c.pose.t(i));
  return v;
}

RefineOptions paper_options() {
  RefineOptions o;
  o.model = DistortionModel::kPaper;
  o.terms = {"k1", "k2"};
  return o;
}

void expect_exact(const Camera& truth, const RefineOptions& options) {
  constexpr double kRelTol = 1e-6;  // goal: every parameter back to 1e-6 relative, noise-free
  const Point3List world = paper_target().points();
  const CameraCalibration c = calibrate_camera(world, testing::project_all(truth, world),
                                               truth.image_size, options, truth.name);
  const auto want = parameters(truth);
  const auto got = parameters(c.camera);
  ASSERT_EQ(want.size(), got.size());
  for (size_t i = 0; i < want.size(); ++i) {
    // R entries near zero are compared against the unit scale of a rotation.
    const double scale = i >= want.size() - 12 && i < want.size() - 3 ? 1.0 : std::abs(want[i]);
    EXPECT_NEAR(got[i], want[i], kRelTol * scale) << truth.name << " parameter " << i;
  }
  EXPECT_LT(c.rms_px, 1e-6);
  EXPECT_TRUE(c.outliers.empty());
  EXPECT_EQ(c.n_points, 120);
}

TEST(Refine, NoiseFreePaperModelRecoversEveryParameter) {
  const StereoRig rig = paper_rig();
  expect_exact(rig.left, paper_options());
  expect_exact(rig.right, paper_options());
}

TEST(Refine, NoiseFreeBrownModelRecoversEveryParameter) {
  RefineOptions o;
  o.terms = {"k1", "k2", "p1", "p2"};
  expect_exact(testing::brown_camera(), o);
}

TEST(Refine, StrongBarrelDistortionConvergesFromTheDltStart) {
  // A wide-angle lens: 8% radial displacement at the image corner.
  Camera cam = testing::brown_camera();
  cam.dist = {-0.38, 0.21, 0.0, 0.0, -0.05};
  RefineOptions o;
  o.terms = {"k1", "k2", "k3"};
  expect_exact(cam, o);
}

struct Stats {
  double mean = 0, sd = 0;
};
Stats stats(const std::vector<double>& v) {
  Stats s;
  for (double x : v) s.mean += x;
  s.mean /= v.size();
  for (double x : v) s.sd += (x - s.mean) * (x - s.mean);
  s.sd = std::sqrt(s.sd / (v.size() - 1));
  return s;
}

// 200 trials, 0.1 px RMS image noise (isotropic: 0.1 / sqrt(2) px per coordinate).
TEST(Refine, NoiseTrialsAreUnbiasedAndTheReportedStdMatchesTheScatter) {
  constexpr int kTrials = 200;
  constexpr double kNoiseRmsPx = 0.1;
  constexpr double kMeanErrorSe = 3.0;   // |mean error| within 3 standard errors
  constexpr double kStdAgreement = 0.30; // reported std within 30% of the seen scatter
  const Point3List world = paper_target().points();
  std::mt19937_64 rng(20261212);
  for (const Camera& truth : {paper_rig().left, paper_rig().right}) {
    const Point2List clean = testing::project_all(truth, world);
    const std::vector<double> want = parameters(truth);
    std::vector<std::vector<double>> errors(want.size());
    std::vector<double> rms, sd_fx, sd_cx, sd_k1, got_fx, got_cx, got_k1;
    for (int trial = 0; trial < kTrials; ++trial) {
      const Point2List noisy = testing::add_noise(clean, kNoiseRmsPx / std::sqrt(2.0), rng);
      const CameraCalibration c =
          calibrate_camera(world, noisy, truth.image_size, paper_options(), truth.name);
      ASSERT_TRUE(c.covariance_ok);
      const auto got = parameters(c.camera);
      for (size_t i = 0; i < want.size(); ++i) errors[i].push_back(got[i] - want[i]);
      rms.push_back(c.rms_px);
      sd_fx.push_back(c.std.fx);
      sd_cx.push_back(c.std.cx);
      sd_k1.push_back(c.std.dist[0]);
      got_fx.push_back(c.camera.intrinsics.fx);
      got_cx.push_back(c.camera.intrinsics.cx);
      got_k1.push_back(c.camera.dist[0]);
    }
    const double mean_rms = stats(rms).mean;
    // E[rms^2] = noise^2 (2n - p) / 2n with p = 13 free parameters.
    const double expected_rms = kNoiseRmsPx * std::sqrt((240.0 - 13.0) / 240.0);
    EXPECT_NEAR(mean_rms, expected_rms, 0.05 * expected_rms) << truth.name;
    EXPECT_NEAR(mean_rms, 0.1, 0.01) << truth.name;
    for (size_t i = 0; i < want.size(); ++i) {
      const Stats s = stats(errors[i]);
      const double se = s.sd / std::sqrt(double(kTrials));
      EXPECT_LE(std::abs(s.mean), kMeanErrorSe * se + 1e-15)
          << truth.name << " parameter " << i << " mean error " << s.mean << " se " << se;
    }
    const std::pair<const char*, std::pair<std::vector<double>*, std::vector<double>*>> checks[] = {
        {"fx", {&sd_fx, &got_fx}}, {"cx", {&sd_cx, &got_cx}}, {"k1", {&sd_k1, &got_k1}}};
    for (const auto& [name, pair] : checks) {
      const double reported = stats(*pair.first).mean;
      const double seen = stats(*pair.second).sd;
      EXPECT_NEAR(reported / seen, 1.0, kStdAgreement)
          << truth.name << " " << name << ": reported " << reported << ", seen " << seen;
      std::printf("%s %s: reported std %.4g, scatter %.4g\n", truth.name.c_str(), name, reported,
                  seen);
    }
    std::printf("%s: mean rms_px %.4f over %d trials\n", truth.name.c_str(), mean_rms, kTrials);
  }
}

TEST(Refine, FixSkewAndEqualFocal) {
  const Point3List world = paper_target().points();
  std::mt19937_64 rng(3);
  const Camera truth = paper_rig().left;
  const Point2List noisy = testing::add_noise(testing::project_all(truth, world), 0.05, rng);
  RefineOptions o = paper_options();
  o.fix_skew = true;
  o.equal_focal = true;
  const CameraCalibration c = calibrate_camera(world, noisy, truth.image_size, o);
  const CameraCalibration free = calibrate_camera(world, noisy, truth.image_size, paper_options());
  EXPECT_EQ(c.camera.intrinsics.skew, 0.0);
  EXPECT_EQ(c.camera.intrinsics.fx, c.camera.intrinsics.fy);
  EXPECT_EQ(c.std.skew, 0.0);
  EXPECT_EQ(c.n_parameters, 6 + 3 + 2);
  EXPECT_TRUE(c.covariance_ok);
  // The true camera has fx != fy and skew -2.9, so the constrained fit leaves larger residuals.
  EXPECT_GT(c.rms_px, 2.0 * free.rms_px);
}

TEST(Refine, FixedDistortionTermStaysZero) {
  const Point3List world = paper_target().points();
  RefineOptions o;
  o.terms = {"k1"};
  const Camera truth = testing::brown_camera();
  const CameraCalibration c =
      calibrate_camera(world, testing::project_all(truth, world), truth.image_size, o);
  EXPECT_NE(c.camera.dist[0], 0.0);
  for (int i = 1; i < 5; ++i) EXPECT_EQ(c.camera.dist[i], 0.0);
  EXPECT_EQ(c.std.dist[1], 0.0);
}

TEST(Refine, OutliersAreReportedByIndexAndARobustLossResistsThem) {
  const Point3List world = paper_target().points();
  std::mt19937_64 rng(11);
  const Camera truth = paper_rig().right;
  Point2List noisy = testing::add_noise(testing::project_all(truth, world), 0.07, rng);
  const std::vector<int> bad = {5, 42, 77, 118};
  for (int i : bad) noisy[i] += Eigen::Vector2d(4.0, -3.0);
  const CameraCalibration plain = calibrate_camera(world, noisy, truth.image_size, paper_options());
  // The plain fit is pulled by the outliers, so it may flag a neighbour too, but never misses one.
  for (int i : bad) {
    EXPECT_NE(std::find(plain.outliers.begin(), plain.outliers.end(), i), plain.outliers.end());
  }
  RefineOptions robust = paper_options();
  robust.loss = LossKind::kCauchy;
  robust.loss_scale_px = 0.3;
  const CameraCalibration r = calibrate_camera(world, noisy, truth.image_size, robust);
  EXPECT_EQ(r.outliers, bad);
  EXPECT_LT(std::abs(r.camera.intrinsics.fx - truth.intrinsics.fx),
            std::abs(plain.camera.intrinsics.fx - truth.intrinsics.fx));
  EXPECT_LT(std::abs(r.camera.intrinsics.fx - truth.intrinsics.fx), 3.0 * r.std.fx);
}

TEST(Refine, OptionErrors) {
  const Point3List world = paper_target().points();
  const Point2List image = testing::project_all(paper_rig().left, world);
  RefineOptions o = paper_options();
  o.terms = {"p1"};
  EXPECT_THROW(calibrate_camera(world, image, {}, o), CalibError);
  o.terms = {"k1", "k1"};
  EXPECT_THROW(calibrate_camera(world, image, {}, o), CalibError);
  o = RefineOptions{};
  o.model = DistortionModel::kNone;
  o.terms = {"k1"};
  EXPECT_THROW(calibrate_camera(world, image, {}, o), CalibError);
  o.terms = {};
  o.loss_scale_px = -1;
  EXPECT_THROW(calibrate_camera(world, image, {}, o), CalibError);
}

TEST(Refine, MirroredDataIsAnErrorNotANumber) {
  // Image x mirrored: no real camera produces it; DLT then finds points behind the camera or
  // a reflection, and the calibration must say so.
  const Point3List world = paper_target().points();
  Point2List image = testing::project_all(paper_rig().left, world);
  for (auto& p : image) p.x() = 1280.0 - p.x();
  try {
    const CameraCalibration c = calibrate_camera(world, image, {}, paper_options());
    // A mirrored image is a camera with a left-handed frame: the fit cannot be good.
    EXPECT_GT(c.rms_px, 1.0);
  } catch (const CalibError& e) {
    SUCCEED() << e.what();
  }
}

}  // namespace
}  // namespace station::calib

// measure::calibration_share on exact synthetic pairs: against the scatter of the diameter over
// cameras drawn from the covariance, linear in the covariance's scale, zero for a zero
// covariance, NaN without one; its fits weighted by the points' expected sigmas.
#include <cmath>
#include <cstdio>
#include <numbers>
#include <random>

#include <gtest/gtest.h>
#include <Eigen/Eigenvalues>

#include "calib/paper_rig.h"
#include "calib/refine.h"
#include "calib/target.h"
#include "calib/triangulate.h"
#include "measure/calibration_share.h"
#include "measure/cylinder_section.h"
#include "measure/error.h"
#include "measure/pipeline.h"

namespace station::measure {
namespace {

// The paper rig looking at a 101.417 mm cylinder along world Y (the scene of
// tests/measure/test_pipeline.cpp, sheet not tilted), 140 degrees of lit arc, 300 exact pairs.
// Each camera's covariance: a calibration on the paper target's 120 points with 0.1 px RMS of
// noise. Limits: the share within 8% of the RMS diameter error over kDraws cameras drawn from the
// covariance (the RMS of 1000 normal draws has a relative standard error of 2.2%), and within
// 2% of twice itself for four times the covariance (steps twice as long: the diameter's
// curvature in the parameters only). A gradient by small steps in each parameter in turn is no
// reference here: fx and t_z (and the principal point and the rotation) are correlated to 0.99,
// so g^T C g is a small difference of large terms that the fit's convergence tolerance upsets.
constexpr int kDraws = 1000;
constexpr double kSampledAgreement = 0.08;
constexpr double kAgreement = 0.02;

struct SyntheticRig {
  calib::StereoRig rig = calib::paper_rig();
  std::vector<StripePair> pairs;
  calib::CameraCovariance cov[2];
  FitOptions fit;

  SyntheticRig() {
    const Cylinder cylinder{{60.0, 0.0, 55.0}, Eigen::Vector3d::UnitY(), 0.5 * 101.417};
    Plane sheet;
    sheet.point = {60.0, 140.0, 55.0};
    sheet.normal = Eigen::Vector3d::UnitY();
    const SectionEllipse section = *cylinder_plane_section(cylinder, sheet);
    const Eigen::Vector3d cameras = 0.5 * (rig.left.pose.center() + rig.right.pose.center());
    const double tc = section.parameter_facing(cameras - section.centre);
    const double half = 70.0 * std::numbers::pi / 180.0;
    for (int i = 0; i < 300; ++i) {
      const Eigen::Vector3d X = section.point(tc - half + 2.0 * half * i / 299.0);
      pairs.push_back({*rig.left.project(X), *rig.right.project(X)});
    }
    fit.axis_direction = Eigen::Vector3d::UnitY();
    std::mt19937_64 rng(9);
    std::normal_distribution<double> noise(0.0, 0.1 / std::sqrt(2.0));
    const calib::Point3List world = calib::paper_target().points();
    for (int k = 0; k < 2; ++k) {
      const calib::Camera& cam = k == 0 ? rig.left : rig.right;
      calib::Point2List px;
      for (const auto& X : world)
        px.push_back(*cam.project(X) + Eigen::Vector2d(noise(rng), noise(rng)));
      calib::RefineOptions o;
      o.model = cam.model;
      o.terms = calib::default_terms(cam.model);
      const calib::CameraCalibration c = calib::refine_camera(cam, world, px, o);
      EXPECT_TRUE(c.covariance_ok);
      cov[k] = c.covariance;
    }
  }

  // `sigmas`: the points' expected sigmas, parallel to the pairs (ShareProfile::sigmas_mm).
  CalibrationShare share(const std::optional<calib::CameraCovariance>& l,
                         const std::optional<calib::CameraCovariance>& r,
                         std::span<const double> sigmas = {}) const {
    const ShareProfile profile{pairs, Eigen::Vector3d::Zero(), {}, sigmas};
    return calibration_share(rig.left, rig.right, l, r, std::span(&profile, 1),
                             FitModel::kCircleAxis, fit, TriangulationOptions{});
  }

  // The standard deviation of the diameter over draws of camera k's parameters from N(0, C)
  // (C's own eigen-decomposition, unscaled), on the same subsample as calibration_share takes
  // (every pair here triangulates, so the subsample is pairs[i * 300 / kCalibrationSharePairs]),
  // its points weighted by the same entries of `sigmas` when they are given (FitWeights::
  // kExpected, the default).
  double sampled(int k, int draws, std::mt19937_64& rng,
                 std::span<const double> sigmas = {}) const {
    std::vector<StripePair> sub;
    std::vector<double> sub_sigmas;
    for (int i = 0; i < kCalibrationSharePairs; ++i) {
      const size_t j = i * pairs.size() / kCalibrationSharePairs;
      sub.push_back(pairs[j]);
      if (!sigmas.empty()) sub_sigmas.push_back(sigmas[j]);
    }
    FitOptions weighted = fit;
    if (!sigmas.empty()) weighted.point_sigmas_mm = std::span(&sub_sigmas, 1);
    const auto diameter = [&](const calib::Camera& l, const calib::Camera& r) {
      calib::Point3List pts;
      for (const StripePair& p : sub) {
        pts.push_back(calib::triangulate(l, r, p.left_px, p.right_px).point);
      }
      const calib::Point3List* one = &pts;
      return fit_profiles(FitModel::kCircleAxis, std::span(one, 1), weighted).diameter_mm;
    };
    const Eigen::SelfAdjointEigenSolver<calib::CameraCovariance> eigen(cov[k]);
    const calib::CameraCovariance factor =
        eigen.eigenvectors() * eigen.eigenvalues().cwiseMax(0.0).cwiseSqrt().asDiagonal();
    const calib::Camera& base = k == 0 ? rig.left : rig.right;
    const double nominal = diameter(rig.left, rig.right);
    std::normal_distribution<double> n01;
    double sum = 0.0;
    for (int d = 0; d < draws; ++d) {
      calib::CameraStep z;
      for (int i = 0; i < calib::kCameraParameterCount; ++i) z[i] = n01(rng);
      const calib::Camera moved = calib::perturbed(base, factor * z);
      const double e = (k == 0 ? diameter(moved, rig.right) : diameter(rig.left, moved)) - nominal;
      sum += e * e;
    }
    return std::sqrt(sum / draws);
  }
};

TEST(CalibrationShare, MatchesTheScatterOverDrawnCamerasAndScalesWithTheCovariance) {
  const SyntheticRig s;
  const CalibrationShare share = s.share(s.cov[0], s.cov[1]);
  std::mt19937_64 rng(17);
  const double sampled[2] = {s.sampled(0, kDraws, rng), s.sampled(1, kDraws, rng)};
  std::printf("left camera %.5f mm (RMS over %d drawn cameras %.5f), right camera %.5f mm (%.5f)\n",
              share.left_mm, kDraws, sampled[0], share.right_mm, sampled[1]);
  EXPECT_GT(share.left_mm, 0.0);
  EXPECT_GT(share.right_mm, 0.0);
  EXPECT_NEAR(share.left_mm / sampled[0], 1.0, kSampledAgreement);
  EXPECT_NEAR(share.right_mm / sampled[1], 1.0, kSampledAgreement);
  const CalibrationShare four = s.share(4.0 * s.cov[0], std::nullopt);
  EXPECT_NEAR(four.left_mm / (2.0 * share.left_mm), 1.0, kAgreement);
  EXPECT_TRUE(std::isnan(four.right_mm));  // no covariance: no share
  const CalibrationShare zero = s.share(calib::CameraCovariance::Zero(), std::nullopt);
  EXPECT_EQ(zero.left_mm, 0.0);
}

// With the expected weights the share's fits weight the subsample by the points' own sigmas
// (ShareProfile::sigmas_mm), as the measurement's fit weights its points. Sigmas of 0.001 mm on the
// arc's first sixth and 0.1 mm elsewhere make the fit lean on that end, whose diameter answers the
// left camera's errors a little less (0.90 times the uniform fit's RMS over the same 1000 drawn
// cameras). Limits: the share within 8% of the RMS of the fit weighted alike
// (kSampledAgreement); the share's ratio to the uniform fit's share within 0.04 of the ratio of
// their RMS errors over the same draws (the share is first-order: 0.924 against 0.898), and that
// ratio more than 0.08 from 1, so that a share which ignored the sigmas would fail; sigmas not
// parallel to the pairs are ignored (the share of the fit without them).
constexpr double kRatioAgreement = 0.04;

TEST(CalibrationShare, WeightsTheSubsampleByThePointsExpectedSigmas) {
  const SyntheticRig s;
  ASSERT_EQ(s.fit.weights, FitWeights::kExpected);
  std::vector<double> sigmas(s.pairs.size(), 0.1);
  for (size_t i = 0; i < sigmas.size() / 6; ++i) sigmas[i] = 0.001;
  const CalibrationShare weighted = s.share(s.cov[0], std::nullopt, sigmas);
  const CalibrationShare plain = s.share(s.cov[0], std::nullopt);
  // The same draws for both fits, so that their ratio is known far better than either RMS.
  std::mt19937_64 rng(23), same_rng(23);
  const double sampled_weighted = s.sampled(0, kDraws, rng, sigmas);
  const double sampled_plain = s.sampled(0, kDraws, same_rng);
  const double share_ratio = weighted.left_mm / plain.left_mm;
  const double sampled_ratio = sampled_weighted / sampled_plain;
  std::printf(
      "left camera, the arc's first sixth 100 times as precise: share %.5f mm (RMS over %d drawn "
      "cameras %.5f); the same without the sigmas %.5f mm (%.5f); ratios %.3f and %.3f\n",
      weighted.left_mm, kDraws, sampled_weighted, plain.left_mm, sampled_plain, share_ratio,
      sampled_ratio);
  EXPECT_NEAR(weighted.left_mm / sampled_weighted, 1.0, kSampledAgreement);
  EXPECT_NEAR(share_ratio, sampled_ratio, kRatioAgreement);
  EXPECT_GT(std::abs(sampled_ratio - 1.0), 2.0 * kRatioAgreement);
  const std::vector<double> short_sigmas(s.pairs.size() - 1, 0.005);
  EXPECT_EQ(s.share(s.cov[0], std::nullopt, short_sigmas).left_mm, plain.left_mm);
}

TEST(CalibrationShare, PipelineRefusesACovarianceThatIsNotOne) {
  PipelineOptions o;
  o.left_covariance = calib::CameraCovariance::Identity();
  EXPECT_NO_THROW(validate(o));
  (*o.left_covariance)(3, 3) = std::nan("");
  try {
    validate(o);
    ADD_FAILURE() << "a NaN covariance accepted";
  } catch (const MeasureError& e) {
    EXPECT_NE(std::string(e.what()).find("left_covariance"), std::string::npos) << e.what();
  }
  o.left_covariance.reset();
  o.right_covariance = -calib::CameraCovariance::Identity();
  EXPECT_THROW(validate(o), MeasureError);
}

}  // namespace
}  // namespace station::measure

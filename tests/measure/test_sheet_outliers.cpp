// The calibrated laser plane against outliers (PipelineOptions::sheet_outliers), on rendered
// scenes.
//
// Scenario: the paper rig (sim::default_rig), D = 101.417 mm, the default laser (sheet y = 120
// mm), speckle and sensor noise of the simulator's defaults, one trial (seed kSeed). A reflection
// seen by the left camera only (a specular glint is seen from one direction): a copy of the left
// camera's rendered stripe at half its brightness, shifted by kGhostShiftPx across it, painted over
// half the stripe's length (rows kGhostRows of the 326 to 624 it spans). Its points' epipolar lines
// cross the right camera's true stripe once, so the pairer pairs them by accident, and they
// triangulate off the sheet. Limits: with the gate the diameter is within kGatedLimitMm of the
// clean frames' (the same points but the ghost's); without the gate (no laser plane; the sheet and
// residual gates off, so that the figure is seen) it is off by more than kUngatedMinMm. A plane
// moved by kMovedMm along its normal (the rig or the laser moved) leaves every point off it:
// invalid, naming the plane.
#include <algorithm>
#include <cmath>
#include <cstdio>
#include <string>

#include <gtest/gtest.h>
#include <opencv2/imgproc.hpp>

#include "calib/camera_covariance.h"
#include "calib/triangulate.h"
#include "measure/calibration_share.h"
#include "measure/pipeline.h"
#include "measure/result.h"
#include "sim/camera_rays.h"
#include "sim/render.h"
#include "sim/rig_file.h"
#include "sim/scene_cylinder.h"
#include "sim/seed.h"
#include "tests/measure/rendered_trials.h"

namespace station::measure {
namespace {

constexpr double kDiameterMm = 101.417;
constexpr std::uint64_t kSeed = 7100;
constexpr double kGhostShiftPx[2] = {15.0, 0.0};
constexpr int kGhostRows[2] = {400, 550};
constexpr double kGatedLimitMm = 0.002;
constexpr double kUngatedMinMm = 0.02;
constexpr double kMovedMm = 3.0;

struct Frames {
  cv::Mat on[2], off[2];
};

// The scene's frames; with_ghost: the left camera's stripe gets the reflection.
Frames render(const sim::SimRig& rig, const sim::CylinderScene& scene, bool with_ghost) {
  Frames f;
  const sim::SimCamera* cams[2] = {&rig.left, &rig.right};
  const char* names[2] = {"left", "right"};
  for (int k = 0; k < 2; ++k) {
    const sim::CameraRays rays(cams[k]->camera);
    sim::RenderedScene clean = sim::render_clean(
        rays, cams[k]->sensor, scene, sim::derive_seed(kSeed, std::string("speckle/") + names[k]));
    if (with_ghost && k == 0) {
      cv::Mat ghost;
      const cv::Matx23d shift(1, 0, kGhostShiftPx[0], 0, 1, kGhostShiftPx[1]);
      cv::warpAffine(clean.laser, ghost, shift, clean.laser.size(), cv::INTER_LINEAR,
                     cv::BORDER_CONSTANT, 0);
      const cv::Rect band = cv::Rect(0, kGhostRows[0], ghost.cols, kGhostRows[1] - kGhostRows[0]) &
                            cv::Rect(0, 0, ghost.cols, ghost.rows);
      cv::Mat mask = cv::Mat::zeros(ghost.size(), CV_32F);
      mask(band).setTo(0.5);
      clean.laser += ghost.mul(mask);
    }
    const std::string noise = std::string("noise/") + names[k];
    f.on[k] = sim::expose(clean, sim::derive_seed(kSeed, noise));
    sim::ExposeOptions o;
    o.laser_on = false;
    f.off[k] = sim::expose(clean, sim::derive_seed(kSeed, noise + "_off"), o);
  }
  return f;
}

Result measure(Pipeline& p, const sim::SimRig& rig, const Frames& f) {
  return p.measure_pair(rig.left.camera, rig.right.camera, f.on[0], f.on[1], f.off[0], f.off[1]);
}

calib::LaserPlane true_plane(const sim::CylinderScene& scene) {
  calib::LaserPlane plane;
  plane.point = scene.params().laser.source;
  plane.normal = scene.params().laser.normal.normalized();
  plane.sigma_offset_mm = 0.005;
  plane.sigma_tilt_deg = Eigen::Vector2d(0.005, 0.01);
  return plane;
}

// The rendered circle-axis options with the scene's true laser plane: the gate on.
PipelineOptions gated_options(const sim::CylinderScene& scene) {
  PipelineOptions o = trials::rendered_options(FitModel::kCircleAxis);
  o.laser_plane = true_plane(scene);
  return o;
}

TEST(SheetOutliers, ReflectionPairedByAccidentIsDropped) {
  const sim::SimRig rig = sim::default_rig();
  const sim::CylinderScene scene(sim::default_cylinder_scene(kDiameterMm, 0.0));
  const Frames clean = render(rig, scene, false);
  const Frames ghost = render(rig, scene, true);

  PipelineOptions plain = trials::rendered_options(FitModel::kCircleAxis);
  const PipelineOptions gated = gated_options(scene);
  PipelineOptions ungated = plain;  // no plane, and the gates that would refuse it off
  ungated.gates.max_plane_rms_factor = 0.0;
  ungated.gates.max_rms_factor = 0.0;

  Pipeline p_clean(gated), p_gated(gated), p_plain(plain), p_ungated(ungated);
  const Result rc = measure(p_clean, rig, clean);
  ASSERT_TRUE(rc.valid()) << rc.reason;
  EXPECT_EQ(p_clean.stats().off_sheet, 0);
  const Result rg = measure(p_gated, rig, ghost);
  ASSERT_TRUE(rg.valid()) << rg.reason;
  const Result rp = measure(p_plain, rig, ghost);
  const Result ru = measure(p_ungated, rig, ghost);
  ASSERT_TRUE(ru.valid()) << ru.reason;
  const PipelineStats& s = p_gated.stats();
  std::printf(
      "clean: D %.4f mm (error %+.4f), %d points, the furthest %.4f mm off the plane; with the "
      "reflection: %d pairs, %d off the sheet "
      "(limit %.3f mm, furthest %.3f mm)\n  gated D %.4f (%+.4f from clean), ungated D %.4f "
      "(%+.4f), default gates without a plane: %s\n",
      rc.diameter_mm, rc.diameter_mm - kDiameterMm, rc.n_points,
      p_clean.stats().sheet.max_distance_mm, s.sheet.points, s.off_sheet, s.sheet.limit_mm,
      s.sheet.max_distance_mm, rg.diameter_mm, rg.diameter_mm - rc.diameter_mm, ru.diameter_mm,
      ru.diameter_mm - rc.diameter_mm, rp.valid() ? "valid" : rp.reason.c_str());
  EXPECT_GT(s.off_sheet, 0);
  EXPECT_NEAR(rg.diameter_mm, rc.diameter_mm, kGatedLimitMm);
  EXPECT_GT(std::abs(ru.diameter_mm - rc.diameter_mm), kUngatedMinMm);
}

// With the expected-precision weights, the points' expected sigmas lose the same entries as the
// points, so that the fit still weights every point by its own (FitOptions::weights kExpected
// falls back to residual weights when the counts differ).
TEST(SheetOutliers, ExpectedSigmasStayParallelToThePoints) {
  const sim::SimRig rig = sim::default_rig();
  const sim::CylinderScene scene(sim::default_cylinder_scene(kDiameterMm, 0.0));
  const Frames ghost = render(rig, scene, true);
  PipelineOptions o = gated_options(scene);
  o.fit.weights = FitWeights::kExpected;
  Pipeline p(o);
  const Result r = measure(p, rig, ghost);
  ASSERT_TRUE(r.valid()) << r.reason;
  EXPECT_GT(p.stats().off_sheet, 0);
  ASSERT_EQ(p.point_sigmas().size(), p.points().size());
  // The sigmas kept are those of the points kept: every one finite and positive.
  for (double sigma : p.point_sigmas()) EXPECT_TRUE(sigma > 0.0 && std::isfinite(sigma));
}

// The points fitted keep their stereo pairs: each point is its pair's triangulation, the pairs of
// the dropped points are left out, and the calibration's share in the budget (measure/
// calibration_share.h) re-triangulates those pairs only, not the reflection's, and weights them
// by the points' expected sigmas.
TEST(SheetOutliers, TheFittedPointsKeepTheirPairsAndTheCalibrationShareUsesThem) {
  const sim::SimRig rig = sim::default_rig();
  const sim::CylinderScene scene(sim::default_cylinder_scene(kDiameterMm, 0.0));
  const Frames ghost = render(rig, scene, true);
  PipelineOptions o = gated_options(scene);
  // A covariance of the intrinsics and the pose (0.5 px on fx, fy, cx, cy; 1e-4 rad and 0.01 mm
  // on the pose), the same for both cameras: for a share to compare, not a calibration's.
  calib::CameraCovariance c = calib::CameraCovariance::Zero();
  for (int i : {0, 1, 3, 4}) c(i, i) = 0.25;
  for (int i = 10; i < 13; ++i) c(i, i) = 1e-8;
  for (int i = 13; i < 16; ++i) c(i, i) = 1e-4;
  o.left_covariance = c;
  o.right_covariance = c;
  Pipeline p(o);
  const Result r = measure(p, rig, ghost);
  ASSERT_TRUE(r.valid()) << r.reason;
  ASSERT_GT(p.stats().off_sheet, 0);
  const std::vector<int>& kept = p.point_pairs();
  ASSERT_EQ(kept.size(), p.points().size());
  std::vector<StripePair> fitted;
  for (size_t k = 0; k < kept.size(); ++k) {
    ASSERT_TRUE(kept[k] >= 0 && static_cast<size_t>(kept[k]) < p.pairs().size());
    if (k > 0) {
      ASSERT_GT(kept[k], kept[k - 1]);
    }
    const StripePair& pair = p.pairs()[kept[k]];
    const calib::Triangulated t = calib::triangulate(
        rig.left.camera, rig.right.camera, pair.left_px, pair.right_px, o.triangulation.method);
    ASSERT_TRUE(t.valid);
    EXPECT_LT((t.point - p.points()[k]).norm(), 1e-9) << "point " << k;
    fitted.push_back(pair);
  }
  EXPECT_LT(fitted.size() + p.stats().off_sheet, p.pairs().size() + 1);
  // With the fitted points' expected sigmas, as the pipeline weights the share's fits (the
  // default FitWeights::kExpected); all the pairs have none.
  ASSERT_EQ(p.point_sigmas().size(), fitted.size());
  const auto share = [&](std::span<const StripePair> pairs, std::span<const double> sigmas) {
    const ShareProfile profile{pairs, Eigen::Vector3d::Zero(), p.points(), sigmas};
    return calibration_share(rig.left.camera, rig.right.camera, c, c, std::span(&profile, 1),
                             o.model, o.fit, o.triangulation);
  };
  const CalibrationShare mine = share(fitted, p.point_sigmas());
  const CalibrationShare all = share(p.pairs(), {});
  double left = std::nan(""), right = std::nan("");
  for (const UncertaintyComponent& u : r.uncertainty_budget) {
    if (u.name == kLeftCameraComponent) left = u.mm;
    if (u.name == kRightCameraComponent) right = u.mm;
  }
  std::printf(
      "%zu pairs, %zu points fitted (%d off the sheet); left / right camera share %.5f / %.5f mm "
      "in the budget, %.5f / %.5f over the fitted pairs, %.5f / %.5f over all the pairs\n",
      p.pairs().size(), kept.size(), p.stats().off_sheet, left, right, mine.left_mm, mine.right_mm,
      all.left_mm, all.right_mm);
  EXPECT_DOUBLE_EQ(left, mine.left_mm);
  EXPECT_DOUBLE_EQ(right, mine.right_mm);
}

TEST(SheetOutliers, PlaneMovedMakesTheResultInvalid) {
  const sim::SimRig rig = sim::default_rig();
  const sim::CylinderScene scene(sim::default_cylinder_scene(kDiameterMm, 0.0));
  const Frames clean = render(rig, scene, false);
  PipelineOptions o = gated_options(scene);
  o.laser_plane->point += kMovedMm * o.laser_plane->normal;
  Pipeline p(o);
  const Result r = measure(p, rig, clean);
  EXPECT_FALSE(r.valid());
  std::printf("plane moved %.1f mm: %s\n", kMovedMm, r.reason.c_str());
  EXPECT_NE(r.reason.find("calibrated laser plane"), std::string::npos) << r.reason;
  EXPECT_NE(r.reason.find("recalibrate"), std::string::npos) << r.reason;
  EXPECT_NE(r.reason.find("median distance 3.0"), std::string::npos) << r.reason;
  EXPECT_EQ(p.stats().off_sheet, p.stats().sheet.points);
}

}  // namespace
}  // namespace station::measure

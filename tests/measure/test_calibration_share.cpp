// The calibration's share of the uncertainty (measure/calibration_share.h) on the simulator:
// the budget's components, and a Monte Carlo over calibrations from independently exposed images
// of the target against the propagated share.
//
// Scenario: station-sim's default rig (the paper rig) and dots target (calib::paper_target), its
// default cylinder scene (101.417 mm part, axis along world Y), circle-axis fit with the axis
// known. The target is rendered once per camera (render_clean: its irradiance, which is the
// same in every calibration) and each trial draws fresh sensor noise only (sim::expose with the
// trial's seed): sim/render.h splits the two, and a trial (two exposures, their detection and
// calibration, one measurement) then takes about 0.3 s of CPU, half of what it would with the
// target rendered anew (render_clean, some 0.15 s a camera). Each trial's calibration (stationctl
// calibrate
// --images --model paper, in-process: calib::calibrate_from_images) measures the same noise-free
// part render (speckle, no sensor noise), so that the error D_k - D_ref, D_ref the same images
// with the true cameras, is the calibration's alone; it is compared with the trial's propagated
// share u_cal,k = hypot(left camera, right camera).
#include <chrono>
#include <cmath>
#include <cstdio>
#include <string>
#include <vector>

#include <gtest/gtest.h>

#include "calib/laser_plane.h"
#include "calib/target.h"
#include "calib/target_detect.h"
#include "measure/calibration_share.h"
#include "measure/pipeline.h"
#include "sim/camera_rays.h"
#include "sim/render.h"
#include "sim/rig_file.h"
#include "sim/scene_cylinder.h"
#include "sim/scene_target.h"
#include "sim/seed.h"
#include "tests/measure/rendered_trials.h"

namespace station::measure {
namespace {

// The Monte Carlo: kTrials calibrations. Coverage of the k = 2 interval between 93% and 97% (the
// goal); with 95% true coverage its binomial standard error over 250 trials is 1.4%.
constexpr int kTrials = 250;
constexpr double kMinCoverage = 0.93;
constexpr double kMaxCoverage = 0.97;
constexpr std::uint64_t kTargetSeed = 3;    // the target's render (as test_rendered_scenarios)
constexpr std::uint64_t kTrialSeed = 1000;  // trial k exposes with derive_seed(kTrialSeed + k)
constexpr std::uint64_t kPartSeed = 7;      // the part's speckle
const char* const kNames[2] = {"left", "right"};

calib::RefineOptions paper_refine() {
  calib::RefineOptions refine;
  refine.model = calib::DistortionModel::kPaper;
  refine.terms = {"k1", "k2"};
  return refine;
}

class CalibrationShareSim : public ::testing::Test {
 protected:
  static void SetUpTestSuite() {
    rig_ = new sim::SimRig(sim::default_rig());
    const sim::SimCamera* cams[2] = {&rig_->left, &rig_->right};
    const sim::TargetScene target_scene(calib::paper_target(calib::TargetFeature::kDots));
    const sim::CylinderScene part(sim::default_cylinder_scene());
    for (int k = 0; k < 2; ++k) {
      const sim::CameraRays rays(cams[k]->camera);
      target_[k] = new sim::RenderedScene(
          sim::render_clean(rays, cams[k]->sensor, target_scene,
                            sim::derive_seed(kTargetSeed, std::string("speckle/") + kNames[k])));
      const sim::RenderedScene clean =
          sim::render_clean(rays, cams[k]->sensor, part,
                            sim::derive_seed(kPartSeed, std::string("speckle/") + kNames[k]));
      sim::ExposeOptions o;
      o.noise_scale = 0.0;
      part_on_[k] = sim::expose(clean, 0, o);
      o.laser_on = false;
      part_off_[k] = sim::expose(clean, 0, o);
      sim::ExposeOptions noisy;
      part_noisy_on_[k] =
          sim::expose(clean, sim::derive_seed(kPartSeed, std::string("noise/") + kNames[k]), noisy);
      noisy.laser_on = false;
      part_noisy_off_[k] = sim::expose(
          clean, sim::derive_seed(kPartSeed, std::string("noise_off/") + kNames[k]), noisy);
    }
  }
  static void TearDownTestSuite() {
    for (auto*& t : target_) delete t, t = nullptr;
    delete rig_;
    rig_ = nullptr;
  }

  // Trial k's calibration: fresh sensor noise on the target's render, both cameras.
  static calib::StereoImageCalibration calibrate(int trial) {
    cv::Mat images[2];
    for (int k = 0; k < 2; ++k) {
      images[k] = sim::expose(
          *target_[k], sim::derive_seed(kTrialSeed + trial, std::string("noise/") + kNames[k]));
    }
    return calib::calibrate_from_images(
        images[0], images[1], calib::paper_target(calib::TargetFeature::kDots), paper_refine());
  }

  static PipelineOptions options(const calib::StereoCalibration* s) {
    PipelineOptions o = trials::rendered_options(FitModel::kCircleAxis);
    if (s && s->left.covariance_ok) o.left_covariance = s->left.covariance;
    if (s && s->right.covariance_ok) o.right_covariance = s->right.covariance;
    return o;
  }

  static sim::SimRig* rig_;
  static sim::RenderedScene* target_[2];
  static cv::Mat part_on_[2], part_off_[2], part_noisy_on_[2], part_noisy_off_[2];
};

sim::SimRig* CalibrationShareSim::rig_ = nullptr;
sim::RenderedScene* CalibrationShareSim::target_[2] = {nullptr, nullptr};
cv::Mat CalibrationShareSim::part_on_[2];
cv::Mat CalibrationShareSim::part_off_[2];
cv::Mat CalibrationShareSim::part_noisy_on_[2];
cv::Mat CalibrationShareSim::part_noisy_off_[2];

double component(const Result& r, const std::string& name) {
  for (const UncertaintyComponent& c : r.uncertainty_budget) {
    if (c.name == name) return c.mm;
  }
  return std::nan("");
}

TEST_F(CalibrationShareSim, BudgetComponentsArePresentAndSumInQuadrature) {
  const calib::StereoImageCalibration s = calibrate(0);
  ASSERT_TRUE(s.stereo.left.covariance_ok && s.stereo.right.covariance_ok);
  Pipeline with(options(&s.stereo));
  const Result r = with.measure_pair(s.stereo.left.camera, s.stereo.right.camera, part_noisy_on_[0],
                                     part_noisy_on_[1], part_noisy_off_[0], part_noisy_off_[1]);
  ASSERT_TRUE(r.valid()) << r.reason;
  ASSERT_EQ(r.uncertainty_budget.size(), 3u);  // stereo: no laser plane
  EXPECT_EQ(r.uncertainty_budget[0].name, kStripeNoiseComponent);
  EXPECT_EQ(r.uncertainty_budget[1].name, kLeftCameraComponent);
  EXPECT_EQ(r.uncertainty_budget[2].name, kRightCameraComponent);
  double sum = 0.0;
  for (const UncertaintyComponent& c : r.uncertainty_budget) {
    EXPECT_TRUE(std::isfinite(c.mm) && c.mm > 0.0) << c.name << " " << c.mm;
    sum += c.mm * c.mm;
  }
  EXPECT_NEAR(r.uncertainty_mm, std::sqrt(sum), 1e-12);
  EXPECT_EQ(r.coverage_factor, 2.0);
  EXPECT_NEAR(r.expanded_uncertainty_mm, 2.0 * r.uncertainty_mm, 1e-12);
  EXPECT_TRUE(r.uncertainty_note.empty());
  // The stripe noise's component is the fit's uncertainty, as without covariances.
  Pipeline without(options(nullptr));
  const Result w =
      without.measure_pair(s.stereo.left.camera, s.stereo.right.camera, part_noisy_on_[0],
                           part_noisy_on_[1], part_noisy_off_[0], part_noisy_off_[1]);
  ASSERT_TRUE(w.valid()) << w.reason;
  ASSERT_EQ(w.uncertainty_budget.size(), 1u);
  EXPECT_EQ(w.uncertainty_budget[0].mm, component(r, kStripeNoiseComponent));
  EXPECT_EQ(w.uncertainty_mm, w.uncertainty_budget[0].mm);
  EXPECT_EQ(w.diameter_mm, r.diameter_mm);
  EXPECT_NE(w.uncertainty_note.find("not in the calibration file"), std::string::npos)
      << w.uncertainty_note;
  std::printf(
      "[ budget   ] %.4f mm: stripe noise %.4f, left camera %.4f, right camera %.4f -> u %.4f mm, "
      "U (k = 2) %.4f mm; %.3f ms with the covariances, %.3f ms without\n",
      r.diameter_mm, component(r, kStripeNoiseComponent), component(r, kLeftCameraComponent),
      component(r, kRightCameraComponent), r.uncertainty_mm, r.expanded_uncertainty_mm,
      r.timings.total_ms, w.timings.total_ms);
}

TEST_F(CalibrationShareSim, OneCameraProfilesHaveTheLaserPlaneAndNoCameraShare) {
  // The right camera's view blocked (a black frame), the left camera through the scene's sheet
  // (the plane y = 120 mm, sim::default_cylinder_scene) with sigmas of 0.005 mm and 0.002 deg.
  const calib::StereoImageCalibration s = calibrate(0);
  PipelineOptions o = options(&s.stereo);
  calib::LaserPlane sheet;
  sheet.point = {0.0, 120.0, 0.0};
  sheet.normal = Eigen::Vector3d::UnitY();
  sheet.sigma_offset_mm = 0.005;
  sheet.sigma_tilt_deg = {0.002, 0.002};
  o.laser_plane = sheet;
  o.one_camera = true;
  Pipeline p(o);
  const cv::Mat black = cv::Mat::zeros(part_noisy_on_[1].size(), part_noisy_on_[1].type());
  const Result r = p.measure_pair(s.stereo.left.camera, s.stereo.right.camera, part_noisy_on_[0],
                                  black, part_noisy_off_[0], black);
  ASSERT_TRUE(r.valid()) << r.reason;
  ASSERT_EQ(r.cameras_used, 1);
  ASSERT_EQ(r.uncertainty_budget.size(), 2u);
  EXPECT_EQ(r.uncertainty_budget[0].name, kStripeNoiseComponent);
  EXPECT_EQ(r.uncertainty_budget[1].name, kLaserPlaneComponent);
  EXPECT_GT(r.uncertainty_budget[1].mm, 0.0);
  EXPECT_NEAR(r.uncertainty_mm, std::hypot(r.uncertainty_budget[0].mm, r.uncertainty_budget[1].mm),
              1e-12);
  EXPECT_NE(r.uncertainty_note.find("not propagated through the laser plane"), std::string::npos)
      << r.uncertainty_note;
  std::printf("[ budget   ] one camera: stripe noise %.4f, laser plane %.4f -> u %.4f mm\n",
              r.uncertainty_budget[0].mm, r.uncertainty_budget[1].mm, r.uncertainty_mm);
}

TEST_F(CalibrationShareSim,
       ExpandedUncertaintyCoversTheCalibrationErrorOverIndependentCalibrations) {
  const auto t0 = std::chrono::steady_clock::now();
  Pipeline reference(options(nullptr));
  const Result ref = reference.measure_pair(rig_->left.camera, rig_->right.camera, part_on_[0],
                                            part_on_[1], part_off_[0], part_off_[1]);
  ASSERT_TRUE(ref.valid()) << ref.reason;
  std::vector<double> errors, shares;
  int covered = 0;
  for (int k = 0; k < kTrials; ++k) {
    const calib::StereoImageCalibration s = calibrate(k);
    ASSERT_TRUE(s.stereo.left.covariance_ok && s.stereo.right.covariance_ok) << "trial " << k;
    Pipeline p(options(&s.stereo));
    const Result r = p.measure_pair(s.stereo.left.camera, s.stereo.right.camera, part_on_[0],
                                    part_on_[1], part_off_[0], part_off_[1]);
    ASSERT_TRUE(r.valid()) << "trial " << k << ": " << r.reason;
    const double u =
        std::hypot(component(r, kLeftCameraComponent), component(r, kRightCameraComponent));
    ASSERT_TRUE(std::isfinite(u)) << "trial " << k;
    const double e = r.diameter_mm - ref.diameter_mm;
    errors.push_back(e);
    shares.push_back(u);
    if (std::abs(e) <= 2.0 * u) ++covered;
  }
  const trials::Stats st = trials::summarise(errors, shares);
  const double coverage = static_cast<double>(covered) / kTrials;
  const double se = std::sqrt(coverage * (1.0 - coverage) / kTrials);
  std::printf(
      "[ monte carlo ] %d calibrations: coverage of +-2 u_cal %.1f%% (binomial s.e. %.1f%%); "
      "error mean %+.5f mm, sigma %.5f mm; mean propagated share %.5f mm (share / sigma %.2f); "
      "D_ref %.4f mm; %.0f s\n",
      kTrials, 100.0 * coverage, 100.0 * se, st.mean, st.sigma, st.reported, st.ratio(),
      ref.diameter_mm,
      std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count());
  EXPECT_GE(coverage, kMinCoverage);
  EXPECT_LE(coverage, kMaxCoverage);
}

}  // namespace
}  // namespace station::measure

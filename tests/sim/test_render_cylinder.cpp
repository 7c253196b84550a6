// The laser scene: stripe brightness, width, speckle and position against truth.json's stripe.
#include <algorithm>
#include <cmath>
#include <cstdio>
#include <numbers>

#include <gtest/gtest.h>

#include "sim/render.h"
#include "sim/rig_file.h"
#include "sim/scene_cylinder.h"
#include "sim/truth.h"
#include "tests/sim/stripe_profile.h"

namespace station::sim {
namespace {

// Scenario: the paper rig, the default part (101.417 mm along world Y at (70, 120, 70)) and
// laser (sheet y = 120, source 500 mm from the axis), default sensor, left and right cameras.
// Limits (docs/measurement.md, "Goals and gaps"): over the well-lit middle of the arc (|angle| < 25
// deg from the laser's direction) the stripe peaks 200 DN +- 25% over an ambient of 20 DN +- 25%,
// and its 1/e^2 width across the stripe is 2.5..3.5 px. Wherever the stripe is bright (peak > 40
// DN) and within 45 degrees of the image's vertical: the speckle contrast of its peak is
// 0.07..0.13; the intensity centroid across the stripe of a noise-free render without speckle lies
// within 0.02 px of the truth (the goal is 0.1 px; the 8-bit frame is held to that); with the
// default speckle, which moves the centroid as real speckle does, the RMS offset stays below 0.05
// px and 95% of the rows lie within 0.1 px.
constexpr double kPeakDn = 200.0;
constexpr double kAmbientDn = 20.0;
constexpr double kLevelTolerance = 0.25;
constexpr double kWidthMinPx = 2.5;
constexpr double kWidthMaxPx = 3.5;
constexpr double kSpeckleMin = 0.07;
constexpr double kSpeckleMax = 0.13;
constexpr double kCentroidLimitPx = 0.1;
constexpr double kCentroidCleanLimitPx = 0.02;
constexpr double kCentroidSpeckleRmsPx = 0.05;
constexpr double kCentroidSpeckleFraction = 0.95;
constexpr double kMiddleArcDeg = 25.0;
constexpr double kBrightDn = 40.0;
constexpr double kMaxTiltDeg = 45.0;
constexpr int kEndRows = 3;

struct CameraRender {
  RenderedScene clean;
  cv::Mat laser_dn;    // laser layer in DN (float)
  cv::Mat ambient_dn;  // ambient layer in DN (float)
  std::vector<testing::RowProfile> rows;
};

CameraRender render(const SimCamera& cam, const CylinderScene& scene,
                    const std::vector<Eigen::Vector2d>& truth, const std::vector<double>& angle) {
  CameraRender r;
  const CameraRays rays(cam.camera);
  r.clean = render_clean(rays, cam.sensor, scene, 7);
  const double k = cam.sensor.exposure_us * cam.sensor.dn_per_electron();
  r.laser_dn = r.clean.laser * k;
  r.ambient_dn = r.clean.ambient * k;
  r.rows = testing::row_profiles(r.laser_dn, truth, angle);
  return r;
}

class CylinderRender : public ::testing::Test {
 protected:
  static void SetUpTestSuite() {
    rig_ = new SimRig(default_rig());
    params_ = new CylinderSceneParams(default_cylinder_scene());
    scene_ = new CylinderScene(*params_);
    truth_ = new StripeTruth(stripe_truth(*rig_, *scene_));
    CylinderSceneParams flat = *params_;
    flat.laser.speckle_contrast = 0.0;
    const CylinderScene flat_scene(flat);
    for (int k = 0; k < 2; ++k) {
      const SimCamera& cam = k == 0 ? rig_->left : rig_->right;
      const auto& uv = k == 0 ? truth_->left : truth_->right;
      renders_[k] = new CameraRender(render(cam, *scene_, uv, truth_->angle_deg));
      flat_[k] = new CameraRender(render(cam, flat_scene, uv, truth_->angle_deg));
    }
  }
  static void TearDownTestSuite() {
    for (int k = 0; k < 2; ++k) {
      delete renders_[k];
      delete flat_[k];
    }
    delete truth_;
    delete scene_;
    delete params_;
    delete rig_;
  }
  static bool middle(const testing::RowProfile& p) { return std::abs(p.angle_deg) < kMiddleArcDeg; }
  // The lens blurs the stripe's ends along it too, which skews a row's centroid within a few
  // PSF sigmas of an end (as it would in a real camera); those rows are not held to the truth.
  static bool measurable(const testing::RowProfile& p) {
    return p.peak > kBrightDn && p.tilt_rad < kMaxTiltDeg * std::numbers::pi / 180.0 &&
           p.rows_from_end >= kEndRows;
  }

  static SimRig* rig_;
  static CylinderSceneParams* params_;
  static CylinderScene* scene_;
  static StripeTruth* truth_;
  static CameraRender* renders_[2];
  static CameraRender* flat_[2];
};

SimRig* CylinderRender::rig_ = nullptr;
CylinderSceneParams* CylinderRender::params_ = nullptr;
CylinderScene* CylinderRender::scene_ = nullptr;
StripeTruth* CylinderRender::truth_ = nullptr;
CameraRender* CylinderRender::renders_[2] = {nullptr, nullptr};
CameraRender* CylinderRender::flat_[2] = {nullptr, nullptr};

TEST_F(CylinderRender, TruthArcIsAbout140DegreesAndInsideBothImages) {
  std::printf("lit arc seen by both cameras: %.1f deg, %zu points, angles %.1f..%.1f\n",
              truth_->lit_arc_deg, truth_->points.size(), truth_->angle_deg.front(),
              truth_->angle_deg.back());
  EXPECT_NEAR(truth_->lit_arc_deg, 140.0, 5.0);
  for (int k = 0; k < 2; ++k) {
    const auto& uv = k == 0 ? truth_->left : truth_->right;
    double umin = 1e9, umax = -1e9, vmin = 1e9, vmax = -1e9;
    for (const auto& p : uv) {
      umin = std::min(umin, p.x());
      umax = std::max(umax, p.x());
      vmin = std::min(vmin, p.y());
      vmax = std::max(vmax, p.y());
    }
    std::printf("%s stripe: u %.1f..%.1f, v %.1f..%.1f\n", k == 0 ? "left" : "right", umin, umax,
                vmin, vmax);
    // Well inside: 100 px from every border.
    EXPECT_GT(umin, 100.0);
    EXPECT_LT(umax, 1280.0 - 100.0);
    EXPECT_GT(vmin, 100.0);
    EXPECT_LT(vmax, 1024.0 - 100.0);
  }
  // The points lie on the cylinder and in the central plane.
  const double r = 0.5 * params_->part.diameter_mm;
  for (const auto& X : truth_->points) {
    const Eigen::Vector3d d = X - params_->part.axis_point;
    const Eigen::Vector3d a = params_->part.axis_direction;
    EXPECT_NEAR((d - d.dot(a) * a).norm(), r, 1e-9);
    EXPECT_NEAR((X - params_->laser.source).dot(params_->laser.normal), 0.0, 1e-9);
  }
}

TEST_F(CylinderRender, PeakAmbientAndWidthMatchTheSpecification) {
  for (int k = 0; k < 2; ++k) {
    const CameraRender& r = *flat_[k];
    std::vector<double> peaks, widths, ambient;
    for (const auto& p : r.rows) {
      if (!middle(p)) continue;
      peaks.push_back(p.peak);
      widths.push_back(p.width_px());
      // The part's ambient 15 px beside the stripe.
      const int x = static_cast<int>(std::lround(p.truth_u)) + 15;
      ambient.push_back(r.ambient_dn.at<float>(p.row, x));
    }
    ASSERT_GT(peaks.size(), 50u);
    const double peak = testing::median(peaks);
    const double width = testing::median(widths);
    const double amb = testing::median(ambient);
    const auto [wmin, wmax] = std::minmax_element(widths.begin(), widths.end());
    std::printf(
        "%s: %zu rows in the middle arc: peak %.1f DN over ambient %.1f DN, "
        "1/e^2 width %.2f px (%.2f..%.2f)\n",
        k == 0 ? "left" : "right", peaks.size(), peak, amb, width, *wmin, *wmax);
    EXPECT_NEAR(peak, kPeakDn, kLevelTolerance * kPeakDn);
    EXPECT_NEAR(amb, kAmbientDn, kLevelTolerance * kAmbientDn);
    EXPECT_GE(*wmin, kWidthMinPx);
    EXPECT_LE(*wmax, kWidthMaxPx);
  }
}

TEST_F(CylinderRender, SpeckleContrastOfThePeak) {
  for (int k = 0; k < 2; ++k) {
    // Same geometry with and without speckle: the ratio of the peaks is the speckle alone.
    std::vector<double> ratio;
    const auto& a = renders_[k]->rows;
    const auto& b = flat_[k]->rows;
    ASSERT_EQ(a.size(), b.size());
    for (size_t i = 0; i < a.size(); ++i) {
      if (measurable(b[i])) ratio.push_back(a[i].peak / b[i].peak);
    }
    ASSERT_GT(ratio.size(), 150u);
    double mean = 0, var = 0;
    for (double v : ratio) mean += v;
    mean /= ratio.size();
    for (double v : ratio) var += (v - mean) * (v - mean);
    const double contrast = std::sqrt(var / (ratio.size() - 1)) / mean;
    std::printf("%s: speckle contrast of the stripe peak %.3f over %zu rows (pattern %.2f)\n",
                k == 0 ? "left" : "right", contrast, ratio.size(), params_->laser.speckle_contrast);
    EXPECT_GE(contrast, kSpeckleMin);
    EXPECT_LE(contrast, kSpeckleMax);
  }
}

TEST_F(CylinderRender, StripeCentroidLiesOnTheTruth) {
  for (int k = 0; k < 2; ++k) {
    for (const bool speckle : {false, true}) {
      const CameraRender& r = speckle ? *renders_[k] : *flat_[k];
      std::vector<double> errors;
      double sum2 = 0;
      for (const auto& p : r.rows) {
        if (!measurable(p)) continue;
        const double e = std::abs(p.centroid_u - p.truth_u);
        errors.push_back(e);
        sum2 += e * e;
      }
      ASSERT_GT(errors.size(), 150u);
      std::sort(errors.begin(), errors.end());
      const double rms = std::sqrt(sum2 / errors.size());
      const double p95 = errors[static_cast<size_t>(kCentroidSpeckleFraction * errors.size())];
      std::printf(
          "%s, speckle %s: centroid - truth over %zu rows: rms %.4f px, 95%% %.4f px, "
          "max %.4f px\n",
          k == 0 ? "left" : "right", speckle ? "on" : "off", errors.size(), rms, p95,
          errors.back());
      if (speckle) {
        EXPECT_LT(rms, kCentroidSpeckleRmsPx);
        EXPECT_LT(p95, kCentroidLimitPx);
      } else {
        EXPECT_LT(errors.back(), kCentroidCleanLimitPx);
      }
    }
  }
}

TEST_F(CylinderRender, QuantisedNoiseFreeFramesAgree) {
  // The 8-bit frames (laser on minus laser off, noise-free, no speckle) give the same centroids
  // to within the goal's 0.1 px: rounding to DN moves them by about 0.01 px.
  for (int k = 0; k < 2; ++k) {
    ExposeOptions on;
    on.noise_scale = 0.0;
    ExposeOptions off = on;
    off.laser_on = false;
    cv::Mat a, b;
    expose(flat_[k]->clean, 1, on).convertTo(a, CV_32F);
    expose(flat_[k]->clean, 1, off).convertTo(b, CV_32F);
    const cv::Mat diff = a - b;
    const auto& uv = k == 0 ? truth_->left : truth_->right;
    const auto rows = testing::row_profiles(diff, uv, truth_->angle_deg);
    double worst = 0;
    int n = 0;
    for (const auto& p : rows) {
      if (!measurable(p)) continue;
      worst = std::max(worst, std::abs(p.centroid_u - p.truth_u));
      ++n;
    }
    std::printf("%s 8-bit: centroid - truth max %.4f px over %d rows\n", k == 0 ? "left" : "right",
                worst, n);
    EXPECT_GT(n, 150);
    EXPECT_LT(worst, kCentroidLimitPx);
  }
}

TEST_F(CylinderRender, TiltedLaserStaysOnItsTruth) {
  // Scenario: the laser rolled by 20 degrees about its central ray. The section becomes an
  // ellipse of major axis D / cos(20 deg); the rendered stripe still follows the truth to
  // 0.02 px (noise-free, no speckle), and the arc stays near 140 degrees (+-10).
  CylinderSceneParams p = default_cylinder_scene(101.417, 20.0);
  p.laser.speckle_contrast = 0.0;
  const CylinderScene scene(p);
  EXPECT_NEAR(section_major_axis_mm(p), 101.417 / std::cos(20.0 * std::numbers::pi / 180.0), 1e-9);
  const StripeTruth truth = stripe_truth(*rig_, scene);
  std::printf("tilt 20 deg: lit arc %.1f deg, %zu points\n", truth.lit_arc_deg,
              truth.points.size());
  EXPECT_NEAR(truth.lit_arc_deg, 140.0, 10.0);
  const CameraRender r = render(rig_->left, scene, truth.left, truth.angle_deg);
  double worst = 0;
  int n = 0;
  for (const auto& row : r.rows) {
    if (!measurable(row)) continue;
    worst = std::max(worst, std::abs(row.centroid_u - row.truth_u));
    ++n;
  }
  std::printf("tilt 20 deg, left: centroid - truth max %.4f px over %d rows\n", worst, n);
  EXPECT_GT(n, 150);
  EXPECT_LT(worst, kCentroidCleanLimitPx);
}

}  // namespace
}  // namespace station::sim

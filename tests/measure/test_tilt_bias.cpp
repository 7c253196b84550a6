// The laser's shading shift of the stripe centres (PipelineOptions::tilt_bias), on rendered
// scenes.
//
// Scenario: the paper rig (sim::default_rig), D = 101.417 mm, the laser rolled by 0, 10, 20 and
// 30 degrees (sim::default_cylinder_scene), circle-axis about the true axis direction, the true
// laser plane, the sheet's width and source from the scene (sim::LaserSheet::width_mm, source).
//  - NoiseFree: speckle- and noise-free renders, circle-axis error before and after the
//    correction. The goal is |error| <= kGoalMm at every tilt; it is NOT MET (GAP): the correction
//    derived in measure/tilt_bias.h moves the diameter by about +0.0014 mm at every tilt (its
//    along-the-stripe term; the across term moves points along the surface, which leaves a
//    circle's radius alone), while the bias it is meant to take off is 0 at 0 and 10 degrees and
//    -0.0039 / -0.0054 mm at 20 / 30. Asserted: |error after| <= kGapLimitMm, which catches a
//    correction that goes wrong by more than its own size.
//  - ModelAgainstRenderer: each camera's stripe centres on the same renders against the image of
//    the sheet's centre (sim::stripe_truth), across the stripe, for Steger's centres and for the
//    rows method's (one peak per image row; the stripe runs down both images): the shading shift
//    predicted (predicted_stripe_shift) is a small part of what the centres err by; asserted: its
//    RMS is under kPredictedShareLimit of the centres' RMS offset at every tilt, so that the
//    first-order shading is not what biases the diameter. What does: Steger's centres ripple with
//    the stripe's phase on the pixel grid, more with the tilt; asserted: at 30 degrees their
//    first harmonic is over kRippleRatio times the rows method's in both cameras, and the rows
//    method's circle-axis error changes by at most kRowsTrendLimitMm between 10 and 30 degrees
//    (docs/measurement.md, "Tilt bias").
//  - NoScatterAdded: kSeeds trials with the simulator's speckle and noise at 30 degrees; the
//    correction's change of the diameter, trial by trial, scatters by at most
//    kAddedScatterFraction of the diameter's own scatter.
#include <algorithm>
#include <cmath>
#include <cstdio>
#include <cstdlib>
#include <numbers>
#include <string>
#include <vector>

#include <gtest/gtest.h>
#include <Eigen/Geometry>

#include "measure/pipeline.h"
#include "measure/stripe_methods.h"
#include "measure/tilt_bias.h"
#include "sim/camera_rays.h"
#include "sim/render.h"
#include "sim/rig_file.h"
#include "sim/scene_cylinder.h"
#include "sim/seed.h"
#include "sim/truth.h"
#include "tests/measure/rendered_trials.h"

namespace station::measure {
namespace {

constexpr double kDiameterMm = 101.417;
constexpr double kGoalMm = 0.001;
constexpr double kGapLimitMm = 0.005;  // GAP: goal kGoalMm
constexpr double kPredictedShareLimit = 0.25;
constexpr double kRippleRatio = 3.0;
constexpr double kRowsTrendLimitMm = 0.001;
constexpr int kSeeds = 6;
constexpr std::uint64_t kSeedBase = 7000;
constexpr double kAddedScatterFraction = 0.1;

struct Frames {
  cv::Mat on[2], off[2];
};

Frames render(const sim::SimRig& rig, const sim::CylinderScene& scene, std::uint64_t seed,
              bool noise_free) {
  Frames f;
  const sim::SimCamera* cams[2] = {&rig.left, &rig.right};
  const char* names[2] = {"left", "right"};
  for (int k = 0; k < 2; ++k) {
    const sim::CameraRays rays(cams[k]->camera);
    const sim::RenderedScene clean = sim::render_clean(
        rays, cams[k]->sensor, scene, sim::derive_seed(seed, std::string("speckle/") + names[k]));
    sim::ExposeOptions o;
    if (noise_free) o.noise_scale = 0.0;
    const std::string noise = std::string("noise/") + names[k];
    f.on[k] = sim::expose(clean, sim::derive_seed(seed, noise), o);
    o.laser_on = false;
    f.off[k] = sim::expose(clean, sim::derive_seed(seed, noise + "_off"), o);
  }
  return f;
}

sim::CylinderSceneParams scene_params(double tilt_deg, bool speckle) {
  sim::CylinderSceneParams p = sim::default_cylinder_scene(kDiameterMm, tilt_deg);
  if (!speckle) p.laser.speckle_contrast = 0.0;
  return p;
}

PipelineOptions options(const sim::CylinderSceneParams& p, bool correct) {
  PipelineOptions o = trials::rendered_options(FitModel::kCircleAxis);
  calib::LaserPlane plane;
  plane.point = p.laser.source;
  plane.normal = p.laser.normal.normalized();
  o.laser_plane = plane;
  o.tilt_bias.enabled = correct;
  o.tilt_bias.sheet_width_mm = p.laser.width_mm;
  o.tilt_bias.laser_source = p.laser.source;
  return o;
}

Result measure(Pipeline& p, const sim::SimRig& rig, const Frames& f) {
  return p.measure_pair(rig.left.camera, rig.right.camera, f.on[0], f.on[1], f.off[0], f.off[1]);
}

TEST(TiltBias, NoiseFree) {
  const sim::SimRig rig = sim::default_rig();
  for (double tilt : {0.0, 10.0, 20.0, 30.0}) {
    const sim::CylinderSceneParams p = scene_params(tilt, false);
    const Frames f = render(rig, sim::CylinderScene(p), kSeedBase, true);
    Pipeline before(options(p, false)), after(options(p, true));
    const Result rb = measure(before, rig, f);
    const Result ra = measure(after, rig, f);
    ASSERT_TRUE(rb.valid()) << rb.reason;
    ASSERT_TRUE(ra.valid()) << ra.reason;
    const TiltBiasStats& t = after.stats().tilt_bias;
    std::printf(
        "tilt %4.1f deg: circle-axis error before %+.5f mm, after %+.5f mm (goal %.3f: %s; "
        "asserted %.3f); %d points moved, mean %.5f mm, largest %.5f mm\n",
        tilt, rb.diameter_mm - kDiameterMm, ra.diameter_mm - kDiameterMm, kGoalMm,
        std::abs(ra.diameter_mm - kDiameterMm) <= kGoalMm ? "met" : "NOT MET", kGapLimitMm,
        t.corrected, t.mean_shift_mm, t.max_shift_mm);
    EXPECT_GT(t.corrected, rb.n_points / 2) << tilt;
    EXPECT_LE(std::abs(ra.diameter_mm - kDiameterMm), kGapLimitMm) << tilt;
  }
}

TEST(TiltBias, ModelAgainstRenderer) {
  const sim::SimRig rig = sim::default_rig();
  const StripeMethod methods[2] = {StripeMethod::kSteger, StripeMethod::kRows};
  const char* method_names[2] = {"steger", "rows"};
  double ripple_30[2][2] = {{0, 0}, {0, 0}};  // [method][camera]
  std::vector<double> rows_error;             // at 10, 20, 30 degrees
  for (double tilt : {0.0, 10.0, 20.0, 30.0}) {
    const sim::CylinderSceneParams p = scene_params(tilt, false);
    const sim::CylinderScene scene(p);
    const Frames f = render(rig, scene, kSeedBase, true);
    for (int m = 0; m < 2; ++m) {
      PipelineOptions o = options(p, false);
      o.stripe.method = methods[m];
      Pipeline pipeline(o);
      const Result r = measure(pipeline, rig, f);
      ASSERT_TRUE(r.valid()) << r.reason;
      std::printf("tilt %4.1f deg, %s: circle-axis error %+.5f mm\n", tilt, method_names[m],
                  r.diameter_mm - kDiameterMm);
      if (m == 1 && tilt > 0.0) rows_error.push_back(r.diameter_mm - kDiameterMm);
      const PartCylinder truth{p.part.axis_point, p.part.axis_direction.normalized(),
                               0.5 * p.part.diameter_mm};
      const sim::StripeTruth t = sim::stripe_truth(rig, scene, 0.02);
      for (int k = 0; k < 2; ++k) {
        const Polylines& lines = k == 0 ? pipeline.left_stripes() : pipeline.right_stripes();
        const std::vector<Eigen::Vector2d>& centre_px = k == 0 ? t.left : t.right;
        const calib::Camera& camera = k == 0 ? rig.left.camera : rig.right.camera;
        double seen2 = 0.0, predicted2 = 0.0;
        int n = 0;
        // The centres' ripple with the stripe's phase on the pixel grid across it (x: the stripe
        // runs down both images): the first harmonic of the offsets in the phase of x, fitted
        // together with a cubic in the angle around the axis (the offsets' trend along the arc).
        using Vector6d = Eigen::Matrix<double, 6, 1>;
        Eigen::Matrix<double, 6, 6> normal = Eigen::Matrix<double, 6, 6>::Zero();
        Vector6d rhs = Vector6d::Zero();
        for (const StripePoint& q : lines.all_points()) {
          const Eigen::Vector2d x(q.x, q.y);
          size_t best = 0;
          for (size_t j = 1; j < centre_px.size(); ++j) {
            if ((centre_px[j] - x).squaredNorm() < (centre_px[best] - x).squaredNorm()) best = j;
          }
          const auto shift =
              predicted_stripe_shift(*o.laser_plane, o.tilt_bias, truth, camera, t.points[best]);
          if (!shift) continue;
          const double seen = (x - centre_px[best]).dot(shift->across_px);
          const double phase =
              2.0 * std::numbers::pi * (centre_px[best].x() - std::floor(centre_px[best].x()));
          const double u = t.angle_deg[best] / 90.0;
          Vector6d basis;
          basis << std::cos(phase), std::sin(phase), 1.0, u, u * u, u * u * u;
          normal += basis * basis.transpose();
          rhs += basis * seen;
          seen2 += seen * seen;
          predicted2 += shift->shift_px * shift->shift_px;
          ++n;
        }
        ASSERT_GT(n, r.n_points / 2);
        const double seen_rms = std::sqrt(seen2 / n), predicted_rms = std::sqrt(predicted2 / n);
        const Vector6d harmonic = normal.ldlt().solve(rhs);
        const double ripple = harmonic.head<2>().norm();
        // How far the stripe leans from the image's columns (mean over its segments), and how
        // far the centres lie from the pixel centres they were found at.
        const auto points = lines.all_points();
        double lean_deg = 0.0, off_px = 0.0;
        int segments = 0;
        for (size_t j = 1; j < points.size(); ++j) {
          const double dx = points[j].x - points[j - 1].x, dy = points[j].y - points[j - 1].y;
          if (std::hypot(dx, dy) > 3.0) continue;  // another polyline
          lean_deg += std::atan(std::abs(dx / dy)) * 180.0 / std::numbers::pi;
          off_px += std::hypot(points[j].x - std::round(points[j].x),
                               points[j].y - std::round(points[j].y));
          ++segments;
        }
        std::printf(
            "  %s camera, %d centres: across the stripe off the sheet's centre by %.5f px RMS "
            "(pixel-phase ripple %.5f px); the predicted shading shift %.5f px RMS (%.2f of it, "
            "limit %.2f); the stripe leans %.1f deg from the columns, its centres %.3f px from "
            "pixel centres\n",
            k == 0 ? "left" : "right", n, seen_rms, ripple, predicted_rms, predicted_rms / seen_rms,
            kPredictedShareLimit, lean_deg / segments, off_px / segments);
        EXPECT_LT(predicted_rms, kPredictedShareLimit * seen_rms) << tilt << " " << k;
        if (tilt == 30.0) ripple_30[m][k] = ripple;
      }
    }
  }
  // Steger's centres ripple with the pixel phase where the rows' do not, and the rows' diameter
  // does not follow the tilt.
  for (int k = 0; k < 2; ++k) {
    EXPECT_GT(ripple_30[0][k], kRippleRatio * ripple_30[1][k]) << k;
  }
  ASSERT_EQ(rows_error.size(), 3u);
  const auto [lo, hi] = std::minmax_element(rows_error.begin(), rows_error.end());
  std::printf("rows: circle-axis errors at 10 to 30 degrees within %.5f mm (limit %.3f)\n",
              *hi - *lo, kRowsTrendLimitMm);
  EXPECT_LE(*hi - *lo, kRowsTrendLimitMm);
}

TEST(TiltBias, NoScatterAdded) {
  const sim::SimRig rig = sim::default_rig();
  const sim::CylinderSceneParams p = scene_params(30.0, true);
  const sim::CylinderScene scene(p);
  Pipeline before(options(p, false)), after(options(p, true));
  std::vector<double> err, change;
  for (int seed = 0; seed < kSeeds; ++seed) {
    const Frames f = render(rig, scene, kSeedBase + seed, false);
    const Result rb = measure(before, rig, f);
    const Result ra = measure(after, rig, f);
    ASSERT_TRUE(rb.valid()) << rb.reason;
    ASSERT_TRUE(ra.valid()) << ra.reason;
    err.push_back(rb.diameter_mm - kDiameterMm);
    change.push_back(ra.diameter_mm - rb.diameter_mm);
  }
  const trials::Stats e = trials::summarise(err, err);
  const trials::Stats c = trials::summarise(change, change);
  std::printf(
      "tilt 30 deg, %d trials with speckle and noise: error %+.4f mm, sigma %.4f mm; the "
      "correction's change %+.5f mm, sigma %.5f mm (limit %.2f x %.4f)\n",
      kSeeds, e.mean, e.sigma, c.mean, c.sigma, kAddedScatterFraction, e.sigma);
  EXPECT_LE(c.sigma, kAddedScatterFraction * e.sigma);
}

}  // namespace
}  // namespace station::measure

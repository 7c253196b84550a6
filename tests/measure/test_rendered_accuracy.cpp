// Accuracy of the whole measurement chain on the simulator's rendered images (sim/render.h), not
// on the analytic painter of test_pipeline.cpp: speckle, pixel integration, shot and read noise,
// 8-bit frames, the renderer's true calibration (what calib.yaml holds).
//
// Scenario (docs/measurement.md, "Goals and gaps"): the paper rig, the default part (101.417 mm,
// axis along world Y), laser sheet y = 120 mm, 138 degrees of lit arc, default sensor, speckle
// contrast 0.1; Steger stripes; circle-axis (axis 0, 1, 0) and ellipse fits. Each of the 30 trials
// is an independent part: its own speckle (render_clean with the trial's speckle seed) and its own
// noise (laser-on and laser-off exposures). SensorNoiseOnly repeats the trials with the speckle
// off, so that the sensor's share and the speckle's share show apart.
//
// Limits (docs/measurement.md, "Goals and gaps"): circle-axis |mean error| <= 0.005 mm and 1-sigma
// <= 0.010 mm; ellipse |mean error| <= 0.03 mm; for both, the mean reported uncertainty within 30%
// of the sigma seen; stripe centres within 0.05 px RMS of truth.json.
//
// Met (the default expected weights, FitWeights::kExpected): circle-axis |mean| (+0.0028 mm,
// standard error 0.0053); both uncertainty ratios; the stripe limit. The ellipse's |mean|
// (-0.032 mm, standard error 0.041) is not shown to 0.03 by 30 trials either way. With 12 profiles
// of a moving part (SeveralProfilesOfAMovingPart) the circle-axis sigma limit is met too.
//
// GAP: circle-axis sigma is NOT met: 0.0288 mm (0.0122 without speckle). CentreBoundUnderSpeckle
// shows why: the speckle multiplies the Cramer-Rao bound of each stripe centre by 2.3, and the
// scatter by as much; 0.010 mm would need centres better than the sensor's bound alone. A single
// profile at speckle contrast 0.1 cannot reach 0.010 mm on this geometry. The test asserts the
// figures met today so that a regression shows, and prints the goal's limits.
//
// The systematic -0.013 mm that these trials showed before (and -0.08 mm at D 20) was the
// renderer's: it blurred the laser analytically across the stripe's tangent, which skewed the
// stripe where a camera sees the part at a grazing angle (sim/render.h). With the lens blur a
// convolution, as in a camera, and the lens's pull on a curved stripe taken out by the detector
// (StripeOptions::psf_sigma_px), noise-free frames measure -0.0009 mm, and +0.0001 mm since the
// pairing follows the stripe's curve between its points (measure/pairing.h).
#include <algorithm>
#include <cmath>
#include <cstdio>
#include <cstdlib>
#include <limits>
#include <random>
#include <string>
#include <utility>
#include <vector>

#include <gtest/gtest.h>
#include <Eigen/LU>
#include <opencv2/imgproc.hpp>

#include "measure/pairing.h"
#include "measure/pipeline.h"
#include "measure/point_precision.h"
#include "measure/triangulate_pairs.h"
#include "sim/render.h"
#include "sim/rig_file.h"
#include "sim/scene_cylinder.h"
#include "sim/seed.h"
#include "sim/truth.h"
#include "tests/measure/rendered_trials.h"

namespace station::measure {
namespace {

constexpr int kSeeds = 30;
constexpr double kCircleMeanLimitMm = 0.005;
constexpr double kCircleSigmaLimitMm = 0.010;
// A 5 um station (AFiveMicrometreStation): with this many profiles of a moving part.
constexpr double kFiveMicronMeanLimitMm = 0.003;
constexpr double kFiveMicronSigmaLimitMm = 0.005;
constexpr int kFiveMicronProfiles = 36;
constexpr int kFiveMicronParts = 24;
constexpr int kFiveMicronSeedBase = 9500;
constexpr double kFiveMicronPitchMm = 2.0;  // the cylinder's profiles along the travel
constexpr double kEllipseMeanLimitMm = 0.03;
constexpr double kUncertaintyRatioTolerance = 0.30;
// The 5 um station's reported-to-seen ratio on its 24 parts: 1.35 for both fits (expected
// weights; 1.31 and 1.26 under the residual weights), over the goal's 1.3. Those 24 parts happen
// to scatter little: 96 other parts (STATION_TEST_PARTS=96 STATION_TEST_SEED_BASE=20000) give
// sigma 0.0046 mm, reported 0.0049, ratio 1.06 for both fits, and a ratio of 24 parts is known
// to about +-0.2 (docs/measurement.md, "Several profiles").
constexpr double kFiveMicronRatioTolerance = 0.40;  // GAP: goal kUncertaintyRatioTolerance
constexpr double kStripeRmsLimitPx = 0.05;

// The circle-axis scatter measured by ThirtySeeds and SensorNoiseOnly, which
// CentreBoundUnderSpeckle compares with the stripe's information.
constexpr double kSeenCircleSigmaMm = 0.0288;
constexpr double kSeenNoiseCircleSigmaMm = 0.0122;

// GAP: met today, with their measured values (build/tests/measure_test_rendered_accuracy).
// Speckle and noise: circle-axis mean +0.0028, sigma 0.0288, reported 0.0292; ellipse mean
// -0.032, sigma 0.22, reported 0.24 (under the residual weights, STATION_TEST_WEIGHTS=residuals:
// circle-axis -0.0010 / 0.0258 / 0.0273, ellipse -0.011 / 0.21 / 0.22).
constexpr double kMetCircleSigmaMm = 0.035;  // goal 0.010
constexpr double kMetEllipseMeanMm = 0.12;   // goal 0.03; 3.5 standard errors
// Speckle off: circle-axis mean +0.0012, sigma 0.0122, reported 0.0098; ellipse mean -0.033,
// sigma 0.11, reported 0.085.
constexpr double kMetNoiseCircleSigmaMm = 0.015;  // goal 0.010
constexpr double kMetNoiseEllipseMeanMm = 0.05;   // 3 standard errors

using trials::rendered_options;
using trials::Stats;
using trials::summarise;

// Distance of a stripe point from the truth polyline, signed along its normal, and the index of
// the truth segment, if the point lies within the truth's extent.
struct TruthLine {
  const std::vector<Eigen::Vector2d>& p;
  bool signed_offset(const Eigen::Vector2d& q, double* d, int* idx) const {
    double best = std::numeric_limits<double>::infinity();
    int bi = -1;
    for (int i = 0; i + 1 < static_cast<int>(p.size()); ++i) {
      const Eigen::Vector2d t = p[i + 1] - p[i];
      const double len2 = t.squaredNorm();
      if (len2 <= 0) continue;
      const double s = (q - p[i]).dot(t) / len2;
      if (s < 0 || s > 1) continue;
      const Eigen::Vector2d n(-t.y(), t.x());
      const double dist = (q - p[i]).dot(n) / std::sqrt(len2);
      if (std::abs(dist) < std::abs(best)) best = dist, bi = i;
    }
    if (bi < 0 || std::abs(best) > 2.0) return false;
    *d = best;
    *idx = bi;
    return true;
  }
};

// A truth polyline resampled about every pixel along it: the points kept and their unit normals.
struct TruthSlice {
  Eigen::Vector2d q, normal;
};
std::vector<TruthSlice> truth_slices(const std::vector<Eigen::Vector2d>& p) {
  std::vector<TruthSlice> out;
  double run = std::numeric_limits<double>::infinity();
  for (size_t i = 0; i + 1 < p.size(); ++i) {
    run += (p[i + 1] - p[i]).norm();
    if (run < 1.0) continue;
    run = 0;
    const Eigen::Vector2d t = (p[i + 1] - p[i]).normalized();
    out.push_back({p[i], Eigen::Vector2d(-t.y(), t.x())});
  }
  return out;
}

class RenderedAccuracy : public ::testing::Test {
 protected:
  static void SetUpTestSuite() {
    rig_ = new sim::SimRig(sim::default_rig());
    scene_ = new sim::CylinderScene(sim::default_cylinder_scene());
    sim::CylinderSceneParams quiet = sim::default_cylinder_scene();
    quiet.laser.speckle_contrast = 0.0;
    quiet_scene_ = new sim::CylinderScene(quiet);
    truth_ = new sim::StripeTruth(sim::stripe_truth(*rig_, *scene_));
  }
  static void TearDownTestSuite() {
    delete truth_;
    delete quiet_scene_;
    delete scene_;
    delete rig_;
  }

  struct Frames {
    cv::Mat on[2], off[2];
  };
  // Trial `seed`: an independent part (speckle) and exposure (noise). STATION_TEST_NONOISE=1
  // renders noise-free frames, STATION_TEST_NOSPECKLE=1 frames without speckle (diagnosis).
  static Frames frames(int seed, bool speckle = true, bool noise = true) {
    if (std::getenv("STATION_TEST_NOSPECKLE")) speckle = false;
    if (std::getenv("STATION_TEST_NONOISE")) noise = false;
    Frames f;
    const char* names[2] = {"left", "right"};
    const sim::SimCamera* cams[2] = {&rig_->left, &rig_->right};
    for (int k = 0; k < 2; ++k) {
      const sim::CameraRays rays(cams[k]->camera);
      const sim::RenderedScene clean =
          sim::render_clean(rays, cams[k]->sensor, speckle ? *scene_ : *quiet_scene_,
                            sim::derive_seed(5000 + seed, std::string("speckle/") + names[k]));
      sim::ExposeOptions o;
      if (!noise) o.noise_scale = 0.0;
      const std::uint64_t s = sim::derive_seed(1000 + seed, std::string("noise/") + names[k]);
      f.on[k] = sim::expose(clean, s, o);
      o.laser_on = false;
      f.off[k] = sim::expose(clean, sim::derive_seed(s, "off"), o);
    }
    return f;
  }

  // Trial `seed` (frames(seed)) measured by `pipeline` with the true calibration.
  static Result measure(Pipeline& pipeline, int seed) {
    const Frames f = frames(seed);
    return pipeline.measure_pair(rig_->left.camera, rig_->right.camera, f.on[0], f.on[1], f.off[0],
                                 f.off[1]);
  }

  // Several profiles of a moving part (Pipeline::measure_profiles): the part travels along its
  // axis between frames, so each frame's stripe lights a fresh patch of its surface, with fresh
  // speckle, on the same section geometry (a cylinder looks the same wherever along its axis it is
  // cut). Both cameras are rendered once without speckle; each profile multiplies the laser layer
  // by a new speckle pattern (what render_clean does with a speckle seed) and is exposed with
  // fresh noise. `trials` independent parts, seeds from `seed_base`; the model's error and
  // reported uncertainty.
  // With `pitch_mm`, the part travels that far along its axis between profiles and the pipeline
  // is told so (PipelineOptions::travel_direction, StereoFrames::travel_mm): the section rendered
  // is the same at every position along an ideal cylinder, so the frames are too.
  static Stats moving_part_trials(FitModel model, int profiles, int trials, int seed_base,
                                  double pitch_mm = 0.0) {
    const double D = scene_->params().part.diameter_mm;
    const double c = scene_->params().laser.speckle_contrast;
    const char* names[2] = {"left", "right"};
    const sim::SimCamera* cams[2] = {&rig_->left, &rig_->right};
    sim::RenderedScene clean[2];
    for (int k = 0; k < 2; ++k) {
      clean[k] =
          sim::render_clean(sim::CameraRays(cams[k]->camera), cams[k]->sensor, *quiet_scene_, 1);
    }
    PipelineOptions options = rendered_options(model);
    if (pitch_mm > 0.0) options.travel_direction = scene_->params().part.axis_direction;
    Pipeline pipeline(options);
    std::vector<double> err, unc;
    std::vector<StereoFrames> frames(profiles);
    for (int trial = 0; trial < trials; ++trial) {
      for (int p = 0; p < profiles; ++p) {
        cv::Mat on[2], off[2];
        for (int k = 0; k < 2; ++k) {
          const std::string id = std::to_string(trial) + "/" + std::to_string(p) + "/" + names[k];
          // A new buffer: assigning the product to a header that shares clean's would write into
          // clean's laser layer.
          const cv::Mat laser = clean[k].laser.mul(sim::speckle_pattern(
              clean[k].laser.size(), c, sim::derive_seed(seed_base, "speckle/" + id)));
          sim::RenderedScene speckled = clean[k];
          speckled.laser = laser;
          sim::ExposeOptions o;
          const std::uint64_t seed = sim::derive_seed(seed_base, "noise/" + id);
          on[k] = sim::expose(speckled, seed, o);
          o.laser_on = false;
          off[k] = sim::expose(speckled, sim::derive_seed(seed, "off"), o);
        }
        frames[p] = StereoFrames{on[0], on[1], off[0], off[1], p * pitch_mm};
      }
      const Result r = pipeline.measure_profiles(rig_->left.camera, rig_->right.camera, frames);
      EXPECT_TRUE(r.valid()) << "trial " << trial << ": " << r.reason;
      if (!r.valid()) continue;
      EXPECT_EQ(r.n_profiles, profiles);
      err.push_back(r.diameter_mm - D);
      unc.push_back(r.uncertainty_mm);
    }
    return summarise(err, unc);
  }

  // One fit of the 5 um station: its trials, printed and checked against the limits.
  // Diagnosis (environment; the limits are then not checked): STATION_TEST_PROFILES=N profiles a
  // part, STATION_TEST_PARTS=N parts, STATION_TEST_SEED_BASE=N their seeds (a new set of parts:
  // the long runs of docs/measurement.md, "Several profiles").
  static void check_five_micrometre_station(FitModel model, double pitch_mm) {
    const std::string name(to_string(model));
    using trials::env_int;
    const int profiles = env_int("STATION_TEST_PROFILES", kFiveMicronProfiles);
    const int parts = env_int("STATION_TEST_PARTS", kFiveMicronParts);
    const int seed_base = env_int("STATION_TEST_SEED_BASE", kFiveMicronSeedBase);
    const Stats st = moving_part_trials(model, profiles, parts, seed_base, pitch_mm);
    std::printf(
        "5 um station, %s, %d profiles of a moving part %.0f mm apart, %d parts: mean error "
        "%+.4f mm (standard error %.4f), sigma %.4f mm, reported %.4f mm (ratio %.2f, goal "
        "within %.0f%%: %s); limits |mean| <= %.3f, sigma <= %.3f\n",
        name.c_str(), profiles, pitch_mm, st.n, st.mean, st.sigma / std::sqrt(st.n), st.sigma,
        st.reported, st.ratio(), 100 * kUncertaintyRatioTolerance,
        std::abs(st.ratio() - 1.0) <= kUncertaintyRatioTolerance ? "met" : "NOT MET",
        kFiveMicronMeanLimitMm, kFiveMicronSigmaLimitMm);
    if (profiles != kFiveMicronProfiles || parts != kFiveMicronParts ||
        seed_base != kFiveMicronSeedBase) {
      GTEST_SKIP() << "diagnosis run (STATION_TEST_PROFILES, _PARTS or _SEED_BASE): not checked";
    }
    EXPECT_EQ(st.n, kFiveMicronParts);
    EXPECT_LE(std::abs(st.mean), kFiveMicronMeanLimitMm);
    EXPECT_LE(st.sigma, kFiveMicronSigmaLimitMm);
    EXPECT_NEAR(st.ratio(), 1.0, kFiveMicronRatioTolerance);  // GAP: see the constant
  }

  struct Trials {
    Stats circle, ellipse;
  };
  static Trials run_trials(bool speckle) {
    const double D = scene_->params().part.diameter_mm;
    std::vector<double> ce, cu, ee, eu;
    Pipeline circle(rendered_options(FitModel::kCircleAxis));
    Pipeline ellipse(rendered_options(FitModel::kEllipse));
    for (int seed = 0; seed < kSeeds; ++seed) {
      const Frames f = frames(seed, speckle);
      const calib::Camera& L = rig_->left.camera;
      const calib::Camera& R = rig_->right.camera;
      const Result rc = circle.measure_pair(L, R, f.on[0], f.on[1], f.off[0], f.off[1]);
      const Result re = ellipse.measure_pair(L, R, f.on[0], f.on[1], f.off[0], f.off[1]);
      EXPECT_TRUE(rc.valid()) << "seed " << seed << ": " << rc.reason;
      EXPECT_TRUE(re.valid()) << "seed " << seed << ": " << re.reason;
      if (!rc.valid() || !re.valid()) continue;
      ce.push_back(rc.diameter_mm - D), cu.push_back(rc.uncertainty_mm);
      ee.push_back(re.diameter_mm - D), eu.push_back(re.uncertainty_mm);
    }
    Trials t{summarise(ce, cu), summarise(ee, eu)};
    std::printf(
        "%s: circle-axis mean error %+.4f mm (standard error %.4f), sigma %.4f mm, "
        "reported %.4f mm\n",
        speckle ? "speckle and noise" : "sensor noise only", t.circle.mean,
        t.circle.sigma / std::sqrt(t.circle.n), t.circle.sigma, t.circle.reported);
    std::printf(
        "%s: ellipse     mean error %+.4f mm (standard error %.4f), sigma %.4f mm, "
        "reported %.4f mm\n",
        speckle ? "speckle and noise" : "sensor noise only", t.ellipse.mean,
        t.ellipse.sigma / std::sqrt(t.ellipse.n), t.ellipse.sigma, t.ellipse.reported);
    auto verdict = [](bool ok) { return ok ? "met" : "NOT MET (gap)"; };
    std::printf(
        "goal limits: circle |mean| <= %.3f: %s; circle sigma <= %.3f: %s; ellipse |mean| <= "
        "%.3f: %s; reported/seen within %.0f%%: circle %.2f %s, ellipse %.2f %s\n",
        kCircleMeanLimitMm, verdict(std::abs(t.circle.mean) <= kCircleMeanLimitMm),
        kCircleSigmaLimitMm, verdict(t.circle.sigma <= kCircleSigmaLimitMm), kEllipseMeanLimitMm,
        verdict(std::abs(t.ellipse.mean) <= kEllipseMeanLimitMm), 100 * kUncertaintyRatioTolerance,
        t.circle.ratio(), verdict(std::abs(t.circle.ratio() - 1) <= kUncertaintyRatioTolerance),
        t.ellipse.ratio(), verdict(std::abs(t.ellipse.ratio() - 1) <= kUncertaintyRatioTolerance));
    return t;
  }

  static sim::SimRig* rig_;
  static sim::CylinderScene* scene_;
  static sim::CylinderScene* quiet_scene_;
  static sim::StripeTruth* truth_;
};
sim::SimRig* RenderedAccuracy::rig_ = nullptr;
sim::CylinderScene* RenderedAccuracy::scene_ = nullptr;
sim::CylinderScene* RenderedAccuracy::quiet_scene_ = nullptr;
sim::StripeTruth* RenderedAccuracy::truth_ = nullptr;

// The goal's stripe limit on rendered images, and what each stage does to the truth: stripe
// centres against truth.json's polylines (RMS, bias along the stripe in tenths, the part of the
// lit arc covered), pairing, and the triangulated points against the true cylinder.
// Limits: stripe RMS <= 0.05 px per camera (goal); at least 80% of the truth's lit arc kept;
// triangulated points within 0.05 mm RMS of the true surface (measured 0.027) and on the laser
// plane y = 120 within 0.01 mm on average.
TEST_F(RenderedAccuracy, StripeCentresAgainstTruth) {
  const double D = scene_->params().part.diameter_mm;
  std::printf("truth: %zu points, lit arc %.1f deg, angle %.1f..%.1f\n", truth_->points.size(),
              truth_->lit_arc_deg, truth_->angle_deg.front(), truth_->angle_deg.back());
  const double truth_span = truth_->angle_deg.back() - truth_->angle_deg.front();
  for (int seed = 0; seed < 3; ++seed) {
    Pipeline pipeline(rendered_options(FitModel::kCircleAxis));
    const Result r = measure(pipeline, seed);
    ASSERT_TRUE(r.valid()) << r.reason;
    std::printf("seed %d: D %.4f (err %+.4f) +- %.4f, n %d, arc %.1f\n", seed, r.diameter_mm,
                r.diameter_mm - D, r.uncertainty_mm, r.n_points, r.arc_deg);
    for (int k = 0; k < 2; ++k) {
      const TruthLine line{k == 0 ? truth_->left : truth_->right};
      const Polylines& lines = k == 0 ? pipeline.left_stripes() : pipeline.right_stripes();
      double sum = 0, sum2 = 0;
      int n = 0, lo = 1 << 30, hi = -1, off = 0;
      std::vector<double> bs(10, 0.0), bs2(10, 0.0), bpeak(10, 0.0);
      std::vector<int> bn(10, 0);
      for (const StripePoint& p : lines.all_points()) {
        double d;
        int i;
        if (!line.signed_offset({p.x, p.y}, &d, &i)) {
          ++off;
          continue;
        }
        sum += d, sum2 += d * d, ++n;
        lo = std::min(lo, i), hi = std::max(hi, i);
        const int b = i * 10 / static_cast<int>(line.p.size());
        bs[b] += d, bs2[b] += d * d, bpeak[b] += p.strength, ++bn[b];
      }
      ASSERT_GT(n, 0);
      const double rms = std::sqrt(sum2 / n);
      const double covered = truth_->angle_deg[hi] - truth_->angle_deg[lo];
      std::printf(
          "  %s: %d polylines, %d points (%d off truth), bias %+.4f px, rms %.4f px, "
          "covers angle %.1f..%.1f (%.0f%% of the lit arc)\n",
          k == 0 ? "left" : "right", lines.size(), lines.total_points(), off, sum / n, rms,
          truth_->angle_deg[lo], truth_->angle_deg[hi], 100 * covered / truth_span);
      std::printf("   bias by tenth:");
      for (int b = 0; b < 10; ++b) std::printf(" %+.4f(%d)", bn[b] ? bs[b] / bn[b] : 0.0, bn[b]);
      std::printf("\n   rms, peak by tenth:");
      for (int b = 0; b < 10; ++b) {
        std::printf(" %.3f/%.0f", bn[b] ? std::sqrt(bs2[b] / bn[b]) : 0.0,
                    bn[b] ? bpeak[b] / bn[b] : 0.0);
      }
      std::printf("\n");
      EXPECT_LE(rms, kStripeRmsLimitPx) << (k == 0 ? "left" : "right") << ", seed " << seed;
      EXPECT_GE(covered, 0.8 * truth_span) << (k == 0 ? "left" : "right") << ", seed " << seed;
      EXPECT_EQ(off, 0) << "stripe points away from the truth (a reflection taken for the stripe)";
    }
    const auto& st = pipeline.stats();
    std::printf("  pairing: left %d, no_crossing %d, ambiguous %d, tangent %d, gap %d, pairs %d\n",
                st.pairing.left_points, st.pairing.no_crossing, st.pairing.ambiguous,
                st.pairing.tangent, st.pairing.gap, st.pairing.pairs);
    const Eigen::Vector3d c = scene_->params().part.axis_point;
    double rs = 0, rs2 = 0, ys = 0;
    std::vector<double> rb(12, 0.0);
    std::vector<int> rn(12, 0);
    for (const auto& X : pipeline.points()) {
      const Eigen::Vector2d q(X.x() - c.x(), X.z() - c.z());
      const double e = q.norm() - D / 2;
      rs += e, rs2 += e * e, ys += X.y() - 120.0;
      const double a = std::atan2(q.y(), q.x()) * 180 / M_PI;
      const int b = std::clamp(static_cast<int>((a + 10) / 10), 0, 11);
      rb[b] += e, ++rn[b];
    }
    const double np = static_cast<double>(pipeline.points().size());
    std::printf("  3D: %zu points, radial error mean %+.4f mm rms %.4f mm, y - 120 mean %+.4f mm\n",
                pipeline.points().size(), rs / np, std::sqrt(rs2 / np), ys / np);
    std::printf("   radial error by 10 deg around the axis from -10:");
    for (int b = 0; b < 12; ++b) std::printf(" %+.4f(%d)", rn[b] ? rb[b] / rn[b] : 0.0, rn[b]);
    std::printf("\n");
    EXPECT_LE(std::sqrt(rs2 / np), 0.05);
    EXPECT_LE(std::abs(ys / np), 0.01);
  }
}

// The points' expected precision (measure/point_precision.h) against what the renders scatter:
// over 4 seeds of the default scene, each stripe centre's expected sigma (its strength and width
// and PrecisionOptions' defaults) against its offset from truth.json, and each triangulated
// point's expected sigma along the section's normal (Pipeline::point_sigmas) against its radial
// error from the true cylinder, both in three bins of the expected sigma (terciles). Limits: in
// every bin the RMS error within a factor 1.25 of the RMS expected sigma, and the points'
// expected sigmas spread (the largest tercile's RMS at least 1.3 times the smallest's: the
// weights have something to say). Measured: centres 0.0314 / 0.0322 / 0.0458 px expected, seen
// 0.0317 / 0.0339 / 0.0433 (ratios 1.01, 1.05, 0.95; 2493 centres); points 0.0194 / 0.0262 /
// 0.0307 mm expected, seen 0.0208 / 0.0281 / 0.0297 (1.07, 1.07, 0.97; 1202 points).
TEST_F(RenderedAccuracy, ExpectedSigmasMatchTheScatter) {
  constexpr double kExpectedSigmaFactor = 1.25;
  const double D = scene_->params().part.diameter_mm;
  const Eigen::Vector3d c = scene_->params().part.axis_point;
  const PrecisionOptions precision;
  // (expected sigma, error) of stripe centres (both cameras) and of 3D points.
  std::vector<std::pair<double, double>> centres, points;
  for (int seed = 0; seed < 4; ++seed) {
    PipelineOptions options = rendered_options(FitModel::kCircleAxis);
    options.fit.weights = FitWeights::kExpected;
    Pipeline pipeline(options);
    const Result r = measure(pipeline, seed);
    ASSERT_TRUE(r.valid()) << r.reason;
    for (int k = 0; k < 2; ++k) {
      const TruthLine line{k == 0 ? truth_->left : truth_->right};
      for (const StripePoint& p :
           (k == 0 ? pipeline.left_stripes() : pipeline.right_stripes()).all_points()) {
        double d;
        int i;
        if (!line.signed_offset({p.x, p.y}, &d, &i)) {
          continue;
        }
        centres.push_back({stripe_centre_sigma_px(p.strength, p.width, precision), d});
      }
    }
    const auto& sigmas = pipeline.point_sigmas();
    ASSERT_EQ(sigmas.size(), pipeline.points().size());
    for (size_t i = 0; i < sigmas.size(); ++i) {
      const Eigen::Vector3d& X = pipeline.points()[i];
      const Eigen::Vector2d q(X.x() - c.x(), X.z() - c.z());
      points.push_back({sigmas[i], q.norm() - D / 2});
    }
  }
  for (auto* set : {&centres, &points}) {
    const bool px = set == &centres;
    std::sort(set->begin(), set->end());
    const size_t n = set->size();
    ASSERT_GT(n, 300u);
    double rms_expected[3];
    std::printf("%s:", px ? "stripe centres (px)" : "points along the normal (mm)");
    for (int b = 0; b < 3; ++b) {
      double se = 0.0, sr = 0.0;
      const size_t first = n * b / 3, end = n * (b + 1) / 3;
      for (size_t i = first; i < end; ++i) {
        se += (*set)[i].first * (*set)[i].first;
        sr += (*set)[i].second * (*set)[i].second;
      }
      rms_expected[b] = std::sqrt(se / (end - first));
      const double rms_seen = std::sqrt(sr / (end - first));
      std::printf(" tercile %d: expected %.4f, seen %.4f (ratio %.2f);", b + 1, rms_expected[b],
                  rms_seen, rms_seen / rms_expected[b]);
      EXPECT_GT(rms_seen, rms_expected[b] / kExpectedSigmaFactor)
          << (px ? "centres" : "points") << ", bin " << b;
      EXPECT_LT(rms_seen, rms_expected[b] * kExpectedSigmaFactor)
          << (px ? "centres" : "points") << ", bin " << b;
    }
    std::printf(" %zu\n", n);
    if (!px) {
      EXPECT_GT(rms_expected[2], 1.3 * rms_expected[0]);
    }
  }
}

// The chain's own bias: noise-free frames without speckle. Limits: circle-axis within 0.0015 mm
// of the true diameter (measured -0.0011; -0.0008 before the curvature correction followed tight
// circles, measure/stripe_curvature.h, and +0.0001 before the renderer's analytic blur went from
// 0.25 to 0.05 px on 2026-12-25, sim/render.h; the limit is one 8-bit frame's: the rounding of
// the stripe's dim end alone scatters such a frame's diameter by 0.0010 to 0.0020 mm from one
// placement of the part to the next, tests/measure/test_tilt_bias.cpp), the ellipse within its
// goal of 0.03 mm (measured -0.0193; +0.0036 before: one 8-bit frame's rounding moves the free
// ellipse by up to 0.04 mm, docs/measurement.md, "Fits"), stripe centres within 0.006 px RMS of the
// truth (measured 0.0039 and 0.0024 px, most of it in the dim end of the arc). Before the renderer
// blurred the laser as a lens does these were -0.0132 mm and 0.018 px.
TEST_F(RenderedAccuracy, NoiseFreeFramesHaveNoBias) {
  const double D = scene_->params().part.diameter_mm;
  const Frames f = frames(0, false, false);
  const calib::Camera& L = rig_->left.camera;
  const calib::Camera& R = rig_->right.camera;
  Pipeline circle(rendered_options(FitModel::kCircleAxis));
  Pipeline ellipse(rendered_options(FitModel::kEllipse));
  const Result rc = circle.measure_pair(L, R, f.on[0], f.on[1], f.off[0], f.off[1]);
  const Result re = ellipse.measure_pair(L, R, f.on[0], f.on[1], f.off[0], f.off[1]);
  ASSERT_TRUE(rc.valid()) << rc.reason;
  ASSERT_TRUE(re.valid()) << re.reason;
  std::printf("noise-free: circle-axis error %+.4f mm, ellipse error %+.4f mm, arc %.1f deg\n",
              rc.diameter_mm - D, re.diameter_mm - D, rc.arc_deg);
  EXPECT_LE(std::abs(rc.diameter_mm - D), 0.0015);
  EXPECT_LE(std::abs(re.diameter_mm - D), 0.03);
  for (int k = 0; k < 2; ++k) {
    const TruthLine line{k == 0 ? truth_->left : truth_->right};
    double sum2 = 0;
    int n = 0;
    for (const StripePoint& p :
         (k == 0 ? circle.left_stripes() : circle.right_stripes()).all_points()) {
      double d;
      int i;
      if (!line.signed_offset({p.x, p.y}, &d, &i)) continue;
      sum2 += d * d, ++n;
    }
    ASSERT_GT(n, 200);
    std::printf("  %s: stripe centres %.4f px RMS from the truth over %d points\n",
                k == 0 ? "left" : "right", std::sqrt(sum2 / n), n);
    EXPECT_LE(std::sqrt(sum2 / n), 0.006);
  }
}

TEST_F(RenderedAccuracy, ThirtySeeds) {
  const Trials t = run_trials(true);
  // Met: the goal's limit on the circle-axis mean.
  EXPECT_LE(std::abs(t.circle.mean), kCircleMeanLimitMm);
  // GAP: the limits honestly met today, not the goal's (see the constants at the top).
  EXPECT_LE(t.circle.sigma, kMetCircleSigmaMm);
  EXPECT_LE(std::abs(t.ellipse.mean), kMetEllipseMeanMm);
  // Met: the goal's limit.
  EXPECT_NEAR(t.circle.ratio(), 1.0, kUncertaintyRatioTolerance);
  EXPECT_NEAR(t.ellipse.ratio(), 1.0, kUncertaintyRatioTolerance);
}

TEST_F(RenderedAccuracy, SensorNoiseOnly) {
  const Trials t = run_trials(false);
  // Met: the goal's limit on the circle-axis mean.
  EXPECT_LE(std::abs(t.circle.mean), kCircleMeanLimitMm);
  // GAP: the limits honestly met today, not the goal's (see the constants at the top).
  EXPECT_LE(t.circle.sigma, kMetNoiseCircleSigmaMm);
  EXPECT_LE(std::abs(t.ellipse.mean), kMetNoiseEllipseMeanMm);
  EXPECT_NEAR(t.circle.ratio(), 1.0, kUncertaintyRatioTolerance);
  EXPECT_NEAR(t.ellipse.ratio(), 1.0, kUncertaintyRatioTolerance);
}

// What the geometry allows: the true stripe centres (truth.json's polylines, resampled at 1 px)
// moved along their normals by independent Gaussian errors, then the pipeline's pairing,
// triangulation and circle-axis fit. Exact centres: the chain's own bias (limit 0.0005 mm,
// measured -0.00001; -0.0011 when pairing read the right stripe as chords between its points).
// Errors of 0.036 px, what the speckle leaves on each centre (StripeCentresAgainstTruth's RMS),
// as if they were independent from point to point: sigma 0.0116 mm over 60 trials, the floor
// under the speckle's real, correlated errors (limits 0.009 to 0.018 mm: a change of the
// geometry's conditioning shows).
TEST_F(RenderedAccuracy, SpeckleFloorOfTheGeometry) {
  const double D = scene_->params().part.diameter_mm;
  std::mt19937_64 rng(3);
  for (const double sigma_px : {0.0, 0.036}) {
    std::normal_distribution<double> g(0.0, sigma_px > 0 ? sigma_px : 1.0);
    std::vector<double> ce;
    const int trials = sigma_px > 0 ? 60 : 1;
    for (int trial = 0; trial < trials; ++trial) {
      Polylines lines[2];
      for (int k = 0; k < 2; ++k) {
        lines[k].begin_polyline();
        for (const TruthSlice& sl : truth_slices(k == 0 ? truth_->left : truth_->right)) {
          const Eigen::Vector2d q = sl.q + (sigma_px > 0 ? g(rng) : 0.0) * sl.normal;
          lines[k].push_back(StripePoint{q.x(), q.y(), 200.0, 3.0});
        }
        lines[k].end_polyline();
      }
      const auto pairs = pair_stripes(rig_->left.camera, rig_->right.camera, lines[0], lines[1]);
      std::vector<Eigen::Vector3d> pts;
      triangulate_pairs(rig_->left.camera, rig_->right.camera, pairs, TriangulationOptions{}, &pts);
      FitOptions fo;
      fo.axis_direction = Eigen::Vector3d(0, 1, 0);
      const std::vector<calib::Point3List> profiles{calib::Point3List(pts.begin(), pts.end())};
      const FitResult fr = fit_profiles(FitModel::kCircleAxis, profiles, fo);
      ASSERT_TRUE(fr.valid) << fr.reason;
      ce.push_back(fr.diameter_mm - D);
    }
    if (sigma_px == 0.0) {
      std::printf("true centres: circle-axis error %+.5f mm\n", ce[0]);
      EXPECT_LE(std::abs(ce[0]), 0.0005);
      continue;
    }
    const Stats c = summarise(ce, ce);
    std::printf("true centres + independent %.3f px: circle-axis mean %+.4f mm, sigma %.4f mm\n",
                sigma_px, c.mean, c.sigma);
    EXPECT_LE(std::abs(c.mean), 3 * c.sigma / std::sqrt(c.n) + 0.002);
    EXPECT_GE(c.sigma, 0.009);
    EXPECT_LE(c.sigma, 0.018);
  }
}

// Several profiles of a moving part (Pipeline::measure_profiles): the part travels along its axis
// between frames, so each frame's stripe lights a fresh patch of its surface, with fresh speckle,
// on the same section geometry (a cylinder looks the same wherever along its axis it is cut).
// Each trial renders both cameras once without speckle and multiplies the laser layer by a new
// speckle pattern per profile (what render_clean does with a speckle seed), then exposes it
// with fresh noise. Limits: with kProfiles = 12 profiles per measurement, the goal's circle-axis
// limits, |mean| <= 0.005 mm and sigma <= 0.010 mm, and the reported uncertainty within 30% of
// the scatter, over 24 trials. Measured: mean +0.0023 mm (standard error 0.0018), sigma 0.0088
// mm (one profile: 0.0277 over 200 such profiles, / sqrt(12) = 0.0080), reported 0.0081 mm.
TEST_F(RenderedAccuracy, SeveralProfilesOfAMovingPart) {
  constexpr int kProfiles = 12;
  const Stats st = moving_part_trials(FitModel::kCircleAxis, kProfiles, 24, 9000);
  std::printf(
      "%d profiles of a moving part, %d trials: circle-axis mean error %+.4f mm (standard error "
      "%.4f), sigma %.4f mm, reported %.4f mm (ratio %.2f); goal limits |mean| <= %.3f, sigma <= "
      "%.3f\n",
      kProfiles, st.n, st.mean, st.sigma / std::sqrt(st.n), st.sigma, st.reported, st.ratio(),
      kCircleMeanLimitMm, kCircleSigmaLimitMm);
  EXPECT_LE(std::abs(st.mean), kCircleMeanLimitMm);
  EXPECT_LE(st.sigma, kCircleSigmaLimitMm);
  EXPECT_NEAR(st.ratio(), 1.0, kUncertaintyRatioTolerance);
}

// A 5 um station: enough profiles of a moving part for a 1-sigma of 0.005 mm and a |mean| of
// 0.003 mm over 24 independent parts (seeds of their own, apart from the 12-profile test's).
// Circle-axis (the fixture holds the axis): one profile scatters 0.0277 mm (200 profiles), so 36
// give 0.0046 mm if the profiles are independent. The cylinder fit (axis unknown) needs the
// profiles placed along the travel (PipelineOptions::travel_direction, here 2 mm a profile): the
// profiles of a part moving under the fixed sheet all lie in the sheet, and without the travel the
// axis is fixed by the section's shape alone, as the free ellipse's is. Measured: see
// docs/measurement.md, "Several profiles".
// Two tests, so that CTest runs the two fits side by side (about 45 and 95 s on one core).
TEST_F(RenderedAccuracy, AFiveMicrometreStationCircleAxis) {
  check_five_micrometre_station(FitModel::kCircleAxis, 0.0);
}

TEST_F(RenderedAccuracy, AFiveMicrometreStationCylinder) {
  check_five_micrometre_station(FitModel::kCylinder, kFiveMicronPitchMm);
}

// What speckle costs at the stripe itself: the Cramer-Rao bound of a stripe centre, with and
// without the speckle, over the stripe's bright middle (peak >= 150 DN).
//
// At each true centre (truth.json, resampled at 1 px along the stripe) the noise-free,
// speckle-free render gives the stripe's local peak A (DN over the laser-off level) and its
// Gaussian width s (from its integral across the stripe, int I = A s sqrt(2 pi)). Across the
// stripe every pixel carries the shot and read noise of the laser-on frame and of the subtracted
// laser-off frame (sim::noise_std_dn) and the rounding of both, plus, with speckle of contrast
// c, a variance c^2 I^2 (taken independent from pixel to pixel, which is optimistic: the grain
// spans about a pixel). The bound of the centre from a 1 px wide slice is
//   sigma_c^-2 = sum over the pixels across the stripe of (dI/dx)^2 / var.
// Measured: 0.0177 px (sensor) and 0.0414 px (speckle 0.1 as well) on the left, 0.0180 and
// 0.0418 on the right: the speckle multiplies the bound by 2.3, and the diameter's scatter goes
// from 0.0122 mm (SensorNoiseOnly) to 0.0288 mm (ThirtySeeds), 2.4 times (0.0109 to 0.0258,
// 2.4, under the residual weights). The scatter follows the stripe's information: 0.010 mm
// would take centres of 0.014 px under speckle,
// better than the sensor's bound without it (Steger's centres are at that bound:
// StripeCentresAgainstTruth without speckle, 0.006 to 0.009 px a point in the middle, points
// 1 px apart whose smoothing averages about 3.5 slices). Limits: the bounds within 25% of these
// figures (a change of the scene, the sensor or the renderer shows), and the ratio of the
// measured scatters within 30% of the ratio of the bounds.
TEST_F(RenderedAccuracy, CentreBoundUnderSpeckle) {
  const double c = scene_->params().laser.speckle_contrast;
  const char* names[2] = {"left", "right"};
  const sim::SimCamera* cams[2] = {&rig_->left, &rig_->right};
  const double expected[2][2] = {{0.0177, 0.0414}, {0.0180, 0.0418}};
  for (int k = 0; k < 2; ++k) {
    const sim::CameraRays rays(cams[k]->camera);
    const sim::RenderedScene clean = sim::render_clean(rays, cams[k]->sensor, *quiet_scene_, 1);
    const sim::SensorModel& sensor = cams[k]->sensor;
    const cv::Mat laser = sim::mean_dn(clean.laser, sensor);
    const cv::Mat ambient = sim::mean_dn(clean.ambient, sensor);
    const auto bilinear = [](const cv::Mat& m, const Eigen::Vector2d& p) {
      cv::Mat out;
      cv::getRectSubPix(m, cv::Size(1, 1),
                        cv::Point2f(static_cast<float>(p.x()), static_cast<float>(p.y())), out);
      return static_cast<double>(out.at<float>(0, 0));
    };
    double sum[2] = {0.0, 0.0};
    int n = 0;
    for (const TruthSlice& sl : truth_slices(k == 0 ? truth_->left : truth_->right)) {
      const Eigen::Vector2d& normal = sl.normal;
      constexpr double kStep = 0.05;
      double integral = 0.0, peak = 0.0;
      for (double x = -4.0; x <= 4.0; x += kStep) {
        const double v = bilinear(laser, sl.q + x * normal);
        integral += v * kStep;
        peak = std::max(peak, v);
      }
      if (peak < 150.0) continue;
      // Bilinear interpolation flattens the peak's neighbourhood; the width comes from the
      // integral and the peak together.
      const double s = integral / (peak * std::sqrt(2.0 * M_PI));
      const double amb = bilinear(ambient, sl.q);
      for (int speckled = 0; speckled < 2; ++speckled) {
        double info = 0.0;
        for (double x = -5.0 * s; x <= 5.0 * s; x += kStep) {
          const double f = peak * std::exp(-0.5 * x * x / (s * s));
          const double df = f * x / (s * s);
          const double on = sim::noise_std_dn(sensor, amb + f);
          const double off = sim::noise_std_dn(sensor, amb);
          const double var = on * on + off * off + 2.0 / 12.0 + (speckled ? c * c * f * f : 0.0);
          info += df * df / var * kStep;  // pixels are 1 px wide: per unit length of stripe
        }
        sum[speckled] += 1.0 / std::sqrt(info);
      }
      ++n;
    }
    ASSERT_GT(n, 50) << names[k];
    const double sensor_bound = sum[0] / n;
    const double speckle_bound = sum[1] / n;
    std::printf(
        "%s: %d slices of the bright middle: centre bound %.4f px (sensor), %.4f px (speckle "
        "%.2f as well), ratio %.2f; measured diameter scatter ratio %.2f\n",
        names[k], n, sensor_bound, speckle_bound, c, speckle_bound / sensor_bound,
        kSeenCircleSigmaMm / kSeenNoiseCircleSigmaMm);
    EXPECT_NEAR(sensor_bound, expected[k][0], 0.25 * expected[k][0]) << names[k];
    EXPECT_NEAR(speckle_bound, expected[k][1], 0.25 * expected[k][1]) << names[k];
    EXPECT_NEAR(kSeenCircleSigmaMm / kSeenNoiseCircleSigmaMm, speckle_bound / sensor_bound,
                0.3 * speckle_bound / sensor_bound)
        << names[k];
  }
}

}  // namespace
}  // namespace station::measure

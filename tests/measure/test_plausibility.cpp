// The plausibility gates of measure::Pipeline (PlausibilityOptions, the fit's arc, points and
// convergence, the work caps): doubtful measurements end `invalid` with a reason naming the gate,
// and normal ones pass every gate with a margin.
//
// Scenario: the simulator's default scene (sim::default_cylinder_scene: paper rig, D 101.417 mm,
// axis along world Y, laser sheet y = 120 mm, speckle contrast 0.1, 8-bit frames), rendered per
// seed as in test_rendered_accuracy.cpp, with the renderer's true calibration; the three models
// (circle-axis and cylinder with the axis (0, 1, 0)); Steger stripes.
//
// Limits. Normal measurements (kNormalSeeds seeds, every model): valid, the fit's RMS at most a
// third of the residual gate's limit (measured 1.7 to 2.0 times the stripe noise's scatter
// against a limit of 10), the worst profile's RMS off its plane at most a third of the sheet
// gate's limit (measured 0.5 against 4), every solver round far from fit.max_iterations.
// Each bad case: decision invalid, no diameter, and the reason names its gate.
#include <chrono>
#include <cmath>
#include <cstdio>
#include <string>
#include <vector>

#include <gtest/gtest.h>
#include <opencv2/imgproc.hpp>

#include "measure/error.h"
#include "measure/pipeline.h"
#include "sim/render.h"
#include "sim/rig_file.h"
#include "sim/scene_cylinder.h"
#include "sim/seed.h"
#include "tests/measure/rendered_trials.h"

namespace station::measure {
namespace {

constexpr int kNormalSeeds = 4;
constexpr double kDiameterMm = 101.417;
// A bad case must fail in well under this (the stages have caps); CI runs on 2 busy cores.
constexpr double kWallLimitS = 20.0;

constexpr FitModel kModels[] = {FitModel::kEllipse, FitModel::kCircleAxis, FitModel::kCylinder};

const sim::SimRig& rig() {
  static const sim::SimRig r = sim::default_rig();
  return r;
}
const calib::Camera& L() { return rig().left.camera; }
const calib::Camera& R() { return rig().right.camera; }

struct Frames {
  cv::Mat on[2], off[2];
};

// Trial `seed`: its own speckle (the part) and noise (the exposures).
Frames render(int seed) {
  static const sim::CylinderScene scene(sim::default_cylinder_scene());
  Frames f;
  const char* names[2] = {"left", "right"};
  const sim::SimCamera* cams[2] = {&rig().left, &rig().right};
  for (int k = 0; k < 2; ++k) {
    const sim::RenderedScene clean =
        sim::render_clean(sim::CameraRays(cams[k]->camera), cams[k]->sensor, scene,
                          sim::derive_seed(5000 + seed, std::string("speckle/") + names[k]));
    sim::ExposeOptions o;
    const std::uint64_t s = sim::derive_seed(1000 + seed, std::string("noise/") + names[k]);
    f.on[k] = sim::expose(clean, s, o);
    o.laser_on = false;
    f.off[k] = sim::expose(clean, sim::derive_seed(s, "off"), o);
  }
  return f;
}

const Frames& frames0() {
  static const Frames f = render(0);
  return f;
}

PipelineOptions options(FitModel model) { return trials::rendered_options(model); }

Result measure(Pipeline& p, const cv::Mat& left, const cv::Mat& right, const cv::Mat& left_off,
               const cv::Mat& right_off) {
  const auto start = std::chrono::steady_clock::now();
  const Result r = p.measure_pair(L(), R(), left, right, left_off, right_off);
  const double s = std::chrono::duration<double>(std::chrono::steady_clock::now() - start).count();
  EXPECT_LT(s, kWallLimitS);
  return r;
}

// Invalid, without a number, for one of the reasons given.
void expect_invalid(const Result& r, std::initializer_list<const char*> words,
                    const std::string& what) {
  EXPECT_EQ(r.decision, Decision::kInvalid) << what << ": diameter " << r.diameter_mm;
  EXPECT_TRUE(std::isnan(r.diameter_mm)) << what;
  EXPECT_TRUE(std::isnan(r.uncertainty_mm)) << what;
  bool named = false;
  for (const char* w : words) named = named || r.reason.find(w) != std::string::npos;
  EXPECT_TRUE(named) << what << ": " << r.reason;
  std::printf("%-28s %-11s %s\n", what.c_str(), r.model.c_str(), r.reason.c_str());
}

TEST(Plausibility, NormalMeasurementsPassEveryGateWithAMargin) {
  double worst_rms = 0.0, worst_plane = 0.0;
  for (int seed = 0; seed < kNormalSeeds; ++seed) {
    const Frames f = seed == 0 ? frames0() : render(seed);
    for (FitModel model : kModels) {
      PipelineOptions o = options(model);
      // With a nominal as well: a normal part is judged, never doubted.
      o.tolerance = {kDiameterMm, 0.05};
      Pipeline p(o);
      const Result r = measure(p, f.on[0], f.on[1], f.off[0], f.off[1]);
      ASSERT_TRUE(r.valid()) << "seed " << seed << ", " << to_string(model) << ": " << r.reason;
      const GateFigures& g = p.gates();
      std::printf(
          "seed %d %-11s: d %.4f, rms %.4f mm = %.2f x the stripe noise's %.4f mm (limit %.3f mm), "
          "plane %.4f mm = %.2f x (limit %.3f mm), %d iterations, %s\n",
          seed, r.model.c_str(), r.diameter_mm, g.rms_mm, g.rms_ratio(), g.scatter_mm,
          g.rms_limit_mm, g.plane_rms_mm, g.plane_ratio(), g.plane_limit_mm, p.fit().iterations,
          std::string(to_string(r.decision)).c_str());
      EXPECT_NEAR(g.mm_per_px, 0.278, 0.01);  // about 600 mm over 2150 px
      EXPECT_LE(g.rms_mm, g.rms_limit_mm / 3.0);
      EXPECT_LE(g.plane_rms_mm, g.plane_limit_mm / 3.0);
      EXPECT_EQ(g.rejected_fraction, 0.0);
      EXPECT_TRUE(p.fit().converged);
      // Two rounds (and for the cylinder, the best of its starts): each far from the limit.
      EXPECT_LT(p.fit().iterations, o.fit.max_iterations);
      worst_rms = std::max(worst_rms, g.rms_ratio());
      worst_plane = std::max(worst_plane, g.plane_ratio());
    }
  }
  const PlausibilityOptions defaults;
  std::printf(
      "worst of %d seeds x 3 models: rms %.2f x the scatter (gate %.0f: margin %.1f), plane %.2f x "
      "(gate %.0f: margin %.1f)\n",
      kNormalSeeds, worst_rms, defaults.max_rms_factor, defaults.max_rms_factor / worst_rms,
      worst_plane, defaults.max_plane_rms_factor, defaults.max_plane_rms_factor / worst_plane);
}

// The residual gate: stripes that are not the part's section, yet pair and fit. The left frames
// are warped across the stripe by 6 px in waves of 40 px along it: the points wander off the
// section by millimetres (the left camera sees the laser plane almost edge-on). Measured: RMS 2.0
// mm (ellipse, circle-axis) and 0.16 mm (the cylinder leans its axis to follow) against a limit
// of 0.139 mm; off their plane by 0.63 mm against 0.056 mm, so the sheet gate would catch them too.
TEST(Plausibility, ResidualGateCatchesStripesThatAreOff) {
  const Frames& f = frames0();
  cv::Mat map_x(f.on[0].size(), CV_32F), map_y(f.on[0].size(), CV_32F);
  for (int y = 0; y < map_x.rows; ++y) {
    for (int x = 0; x < map_x.cols; ++x) {
      map_x.at<float>(y, x) = static_cast<float>(x + 6.0 * std::sin(2.0 * M_PI * y / 40.0));
      map_y.at<float>(y, x) = static_cast<float>(y);
    }
  }
  cv::Mat on, off;
  cv::remap(f.on[0], on, map_x, map_y, cv::INTER_LINEAR, cv::BORDER_REPLICATE);
  cv::remap(f.off[0], off, map_x, map_y, cv::INTER_LINEAR, cv::BORDER_REPLICATE);
  for (FitModel model : kModels) {
    Pipeline p(options(model));
    const Result r = measure(p, on, f.on[1], off, f.off[1]);
    expect_invalid(r, {"fit residual too large"}, "wavy left stripe");
    EXPECT_GT(r.rms_fit_mm, p.gates().rms_limit_mm);
    EXPECT_NE(r.reason.find("gates.max_rms_factor"), std::string::npos);
    // Without the residual gate the sheet gate catches it as well.
    PipelineOptions o = options(model);
    o.gates.max_rms_factor = 0.0;
    Pipeline q(o);
    expect_invalid(measure(q, on, f.on[1], off, f.off[1]), {"cameras disagree"},
                   "wavy, residual gate off");
  }
}

// The example the gate was made for: 12-bit frames read with 8-bit levels once gave "pass" at
// 78.75 mm with an RMS of 13.7 mm. A fit with that RMS is refused whatever the stripe stage did.
TEST(Plausibility, ResidualGateOnTheFitsFigures) {
  const Frames& f = frames0();
  PipelineOptions o = options(FitModel::kCircleAxis);
  Pipeline p(o);
  ASSERT_TRUE(measure(p, f.on[0], f.on[1], f.off[0], f.off[1]).valid());
  // The same measurement with the allowance cut below its RMS: the gate's arithmetic.
  const double rms = p.gates().rms_mm;
  o.gates.max_rms_factor = 0.5 * rms / p.gates().scatter_mm;
  o.gates.min_rms_limit_mm = 0.0;
  Pipeline strict(o);
  const Result r = measure(strict, f.on[0], f.on[1], f.off[0], f.off[1]);
  expect_invalid(r, {"fit residual too large"}, "allowance below the RMS");
  EXPECT_NEAR(strict.gates().rms_limit_mm, 0.5 * rms, 1e-9);
  EXPECT_NEAR(r.rms_fit_mm, rms, 1e-12);  // the figure stays for diagnosis
  // The floor: an allowance under min_rms_limit_mm is raised to it, and the measurement passes.
  o.gates.min_rms_limit_mm = 2.0 * rms;
  Pipeline floored(o);
  EXPECT_TRUE(measure(floored, f.on[0], f.on[1], f.off[0], f.off[1]).valid());
  EXPECT_NEAR(floored.gates().rms_limit_mm, 2.0 * rms, 1e-12);
}

// Swapped cameras: the left image given as the right and the other way round, or the two
// calibrations swapped. Pairing follows the epipolar lines, so every pair reprojects exactly and
// triangulation rejects none; the points come out twice as far and off any plane (0.26 to 0.31 mm
// RMS, against 0.007 mm normally), and a plausible-looking ellipse of 176 mm fits them with an
// RMS of only 0.14 mm. Circle-axis's RMS (4 to 5 mm) trips the residual gate first; the others
// are caught by the laser-sheet gate.
TEST(Plausibility, SwappedCamerasAreInvalid) {
  const Frames& f = frames0();
  for (FitModel model : kModels) {
    Pipeline p(options(model));
    expect_invalid(measure(p, f.on[1], f.on[0], f.off[1], f.off[0]),
                   {"cameras disagree", "fit residual too large"}, "swapped images");
    if (model != FitModel::kCircleAxis) {
      EXPECT_GT(p.gates().plane_rms_mm, p.gates().plane_limit_mm);
      EXPECT_NE(p.measure_pair(L(), R(), f.on[1], f.on[0], f.off[1], f.off[0])
                    .reason.find("cameras disagree"),
                std::string::npos);
    }
    const Result r = p.measure_pair(R(), L(), f.on[0], f.on[1], f.off[0], f.off[1]);
    expect_invalid(r, {"cameras disagree", "fit residual too large"}, "swapped calibrations");
  }
}

// The nominal gate: a figure far from the nominal is doubted, not judged; within the range it is
// judged as before.
TEST(Plausibility, NominalRange) {
  const Tolerance t{100.0, 0.05};
  const PlausibilityOptions defaults;
  const auto range = plausible_range(t, defaults);
  ASSERT_TRUE(range);
  EXPECT_DOUBLE_EQ(range->min_mm, 90.0);  // 10% of the nominal beats 10 x 0.05 mm
  EXPECT_DOUBLE_EQ(range->max_mm, 110.0);
  const auto wide = plausible_range({10.0, 2.0}, defaults);  // 10 tolerances beat 10%
  ASSERT_TRUE(wide);
  EXPECT_DOUBLE_EQ(wide->min_mm, -10.0);
  EXPECT_DOUBLE_EQ(wide->max_mm, 30.0);
  EXPECT_FALSE(plausible_range(Tolerance{}, defaults));
  PlausibilityOptions off;
  off.check_nominal_range = false;
  EXPECT_FALSE(plausible_range(t, off));

  const Frames& f = frames0();
  for (FitModel model : kModels) {
    PipelineOptions o = options(model);
    o.tolerance = {120.0, 0.05};  // 18% above the part
    Pipeline far(o);
    const Result r = measure(far, f.on[0], f.on[1], f.off[0], f.off[1]);
    expect_invalid(r, {"implausibly far from the nominal 120.000 mm (range 108.000 to 132.000"},
                   "nominal 120 mm");
    EXPECT_GT(r.n_points, 250);   // the fit's figures stay for diagnosis
    o.tolerance = {105.0, 0.05};  // 3.5% above: a part out of tolerance
    Pipeline near(o);
    EXPECT_EQ(measure(near, f.on[0], f.on[1], f.off[0], f.off[1]).decision, Decision::kFailLow);
    o.tolerance = {120.0, 0.05};
    o.gates.check_nominal_range = false;
    Pipeline unchecked(o);
    EXPECT_EQ(measure(unchecked, f.on[0], f.on[1], f.off[0], f.off[1]).decision,
              Decision::kFailLow);
  }
  // Without a nominal every valid measurement passes (Tolerance::configured): no range to doubt.
  Pipeline none(options(FitModel::kCircleAxis));
  EXPECT_EQ(measure(none, f.on[0], f.on[1], f.off[0], f.off[1]).decision, Decision::kPass);
}

// Too little arc and too few points, for every model, with the figure and the limit. The default
// scene lights about 125 degrees; asking for 130 makes it too little.
TEST(Plausibility, TooLittleArcOrTooFewPointsForEveryModel) {
  const Frames& f = frames0();
  for (FitModel model : kModels) {
    PipelineOptions o = options(model);
    o.fit.min_arc_deg = 130.0;
    Pipeline p(o);
    const Result r = measure(p, f.on[0], f.on[1], f.off[0], f.off[1]);
    expect_invalid(r, {"degenerate arc"}, "min_arc_deg 130");
    EXPECT_NE(r.reason.find("< fit.min_arc_deg 130 deg"), std::string::npos) << r.reason;
    EXPECT_GT(r.arc_deg, 115.0);
    EXPECT_LT(r.arc_deg, 130.0);
    // Points: the fits' own check, as a caller of fit_profiles meets it.
    FitOptions fo = o.fit;
    fo.min_arc_deg = 20.0;
    fo.min_points = 400;
    const std::vector<calib::Point3List> profiles{p.points()};
    const FitResult few = fit_profiles(model, profiles, fo);
    EXPECT_FALSE(few.valid);
    EXPECT_NE(few.reason.find("too few points: " + std::to_string(p.points().size()) +
                              " < fit.min_points 400"),
              std::string::npos)
        << few.reason;
  }
  // Through the pipeline, the pairs are counted first.
  PipelineOptions o = options(FitModel::kCircleAxis);
  o.fit.min_points = 400;
  Pipeline p(o);
  expect_invalid(measure(p, f.on[0], f.on[1], f.off[0], f.off[1]), {"too few stereo pairs"},
                 "min_points 400");
}

// Frames without a laser stripe: noise, blank, saturated, a lamp.
TEST(Plausibility, FramesWithoutAStripeAreInvalid) {
  const Frames& f = frames0();
  cv::Mat noise(f.on[0].size(), CV_8U);
  cv::RNG rng(7);
  rng.fill(noise, cv::RNG::UNIFORM, 0, 256);
  const cv::Mat blank(f.on[0].size(), CV_8U, cv::Scalar(0));
  const cv::Mat saturated(f.on[0].size(), CV_8U, cv::Scalar(255));
  // A lamp in view of both cameras, not in the laser-off frames: a bright smooth blob, round or
  // long (a tube), 200 DN over the ambient.
  cv::Mat lamp[2][2];
  for (int shape = 0; shape < 2; ++shape) {
    for (int k = 0; k < 2; ++k) {
      cv::Mat blob(f.on[0].size(), CV_32F, cv::Scalar(0));
      if (shape == 0) {
        cv::circle(blob, {600 + 40 * k, 500}, 150, cv::Scalar(200), -1);
        cv::GaussianBlur(blob, blob, {0, 0}, 60);
      } else {
        cv::line(blob, {300 + 40 * k, 200}, {900 + 40 * k, 700}, cv::Scalar(200), 12);
        cv::GaussianBlur(blob, blob, {0, 0}, 6);
      }
      cv::Mat on;
      f.off[k].convertTo(on, CV_32F);
      on += blob;
      on.convertTo(lamp[shape][k], CV_8U);
    }
  }
  const std::initializer_list<const char*> any_gate = {
      "no laser stripe",  "image only",     "too few stereo pairs",   "too few points",
      "collinear",        "degenerate arc", "fit residual too large", "cameras disagree",
      "did not converge", "image: stripe"};
  for (FitModel model : kModels) {
    Pipeline p(options(model));
    // One pure-noise image as both cameras, without laser-off frames. Measured: circle-axis
    // once passed at 131.8 mm with an RMS of 6.8 mm; the others find too few pairs.
    expect_invalid(measure(p, noise, noise, cv::Mat(), cv::Mat()), any_gate, "noise as both");
    expect_invalid(measure(p, f.on[0], noise, f.off[0], cv::Mat()), any_gate, "noise on the right");
    expect_invalid(measure(p, blank, blank, blank, blank), {"no laser stripe found"}, "blank");
    expect_invalid(measure(p, saturated, saturated, f.off[0], f.off[1]), {"no laser stripe found"},
                   "saturated");
    expect_invalid(measure(p, saturated, saturated, saturated, saturated),
                   {"no laser stripe found"}, "saturated, off as well");
    expect_invalid(measure(p, lamp[0][0], lamp[0][1], f.off[0], f.off[1]), any_gate, "round lamp");
    expect_invalid(measure(p, lamp[1][0], lamp[1][1], f.off[0], f.off[1]), any_gate, "tube lamp");
  }
}

// The triangulation gate: pairs lost at triangulation. Nothing in normal frames is lost (their
// pairs reproject to 1e-4 px), so the test asks for an impossible reprojection instead.
TEST(Plausibility, TriangulationGate) {
  const Frames& f = frames0();
  PipelineOptions o = options(FitModel::kCircleAxis);
  o.triangulation.max_reprojection_px = 1e-12;
  Pipeline p(o);
  const Result r = measure(p, f.on[0], f.on[1], f.off[0], f.off[1]);
  expect_invalid(r, {"cameras disagree"}, "reprojection 1e-12 px");
  EXPECT_NE(r.reason.find("gates.max_rejected_fraction 50%"), std::string::npos) << r.reason;
  EXPECT_GT(p.gates().rejected_fraction, 0.5);
}

// Bounded work: each cap, when hit, makes the measurement invalid and names itself (and the
// camera, for the stripe stage's).
TEST(Plausibility, CapsNameThemselves) {
  const Frames& f = frames0();
  {
    PipelineOptions o = options(FitModel::kCircleAxis);
    o.stripe.max_candidates = 100;
    Pipeline p(o);
    const Result r = measure(p, f.on[0], f.on[1], f.off[0], f.off[1]);
    expect_invalid(r, {"max_candidates"}, "stripe cap");
    EXPECT_EQ(r.reason.rfind("left image: ", 0), 0u) << r.reason;
    // Several profiles: the profile too.
    Pipeline q(o);
    const StereoFrames one{f.on[0], f.on[1], f.off[0], f.off[1]};
    const std::vector<StereoFrames> two(2, one);
    const Result rq = q.measure_profiles(L(), R(), two);
    EXPECT_EQ(rq.reason.rfind("profile 1 of 2: left image: ", 0), 0u) << rq.reason;
    // The right camera named when its frame is the one at fault.
    PipelineOptions ok = options(FitModel::kCircleAxis);
    Pipeline s(ok);
    const Result rs =
        measure(s, f.on[0], f.on[1], f.off[0], f.off[1](cv::Rect(0, 0, 100, 100)).clone());
    EXPECT_EQ(rs.reason.rfind("right image: ", 0), 0u) << rs.reason;
  }
  {
    PipelineOptions o = options(FitModel::kEllipse);
    o.pairing.max_segment_tests = 100;
    Pipeline p(o);
    expect_invalid(measure(p, f.on[0], f.on[1], f.off[0], f.off[1]),
                   {"more than pairing.max_segment_tests 100"}, "pairing cap");
    // A normal measurement's search: one test per left point and right run.
    Pipeline normal(options(FitModel::kEllipse));
    ASSERT_TRUE(measure(normal, f.on[0], f.on[1], f.off[0], f.off[1]).valid());
    EXPECT_GE(normal.stats().pairing.segment_tests, 300);
    EXPECT_LT(normal.stats().pairing.segment_tests, 100000);
  }
  for (FitModel model : kModels) {
    PipelineOptions o = options(model);
    o.fit.max_points = 100;
    Pipeline p(o);
    expect_invalid(measure(p, f.on[0], f.on[1], f.off[0], f.off[1]), {"> fit.max_points 100"},
                   "fit points cap");
    o = options(model);
    o.fit.max_iterations = 2;
    Pipeline q(o);
    expect_invalid(measure(q, f.on[0], f.on[1], f.off[0], f.off[1]),
                   {"did not converge in fit.max_iterations 2"}, "iteration cap");
  }
}

TEST(Plausibility, OptionsAreValidated) {
  const auto rejects = [](auto change, const char* field) {
    PipelineOptions o = options(FitModel::kEllipse);
    change(o);
    try {
      validate(o);
      ADD_FAILURE() << field << " accepted";
    } catch (const MeasureError& e) {
      EXPECT_NE(std::string(e.what()).find(field), std::string::npos) << e.what();
    }
  };
  rejects([](PipelineOptions& o) { o.gates.stripe_noise_px = 0.0; }, "stripe_noise_px");
  rejects([](PipelineOptions& o) { o.gates.max_rms_factor = -1.0; }, "max_rms_factor");
  rejects([](PipelineOptions& o) { o.gates.min_rms_limit_mm = NAN; }, "min_rms_limit_mm");
  rejects([](PipelineOptions& o) { o.gates.max_plane_rms_factor = -2.0; }, "max_plane_rms_factor");
  rejects([](PipelineOptions& o) { o.gates.max_rejected_fraction = 0.0; }, "max_rejected_fraction");
  rejects([](PipelineOptions& o) { o.gates.nominal_range_fraction = 1.5; },
          "nominal_range_fraction");
  rejects(
      [](PipelineOptions& o) {
        o.gates.nominal_range_fraction = 0.0;
        o.gates.nominal_range_tolerances = 0.0;
      },
      "check_nominal_range");
  rejects([](PipelineOptions& o) { o.fit.max_points = 10; }, "max_points");
  rejects([](PipelineOptions& o) { o.pairing.max_segment_tests = 0; }, "max_segment_tests");
  // Off is allowed.
  PipelineOptions off = options(FitModel::kEllipse);
  off.gates.max_rms_factor = 0.0;
  off.gates.max_plane_rms_factor = 0.0;
  off.gates.max_rejected_fraction = 1.0;
  off.gates.check_nominal_range = false;
  EXPECT_NO_THROW(validate(off));
}

}  // namespace
}  // namespace station::measure

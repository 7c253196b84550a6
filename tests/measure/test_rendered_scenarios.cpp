// The measurement goals' scenarios beyond the default scene (test_rendered_accuracy.cpp): other
// diameters, a tilted laser, and a calibration made from rendered target images.
//
// Common to all (docs/measurement.md, "Goals and gaps"): the paper rig (sim::default_rig()), the
// cylinder scene of sim::default_cylinder_scene(D, tilt) (axis through (70, 120, 70) along world Y,
// laser sheet through the axis point, default sensor, speckle contrast 0.1), Steger stripes,
// circle-axis (known axis (0, 1, 0)) and ellipse fits through measure::Pipeline. Every trial is an
// independent part and exposure: render_clean with its own speckle seed, then laser-on and
// laser-off frames with their own noise seeds, all derived from the trial's seed.
//
// Scenarios:
//  - Diameter20/50/150: D = 20, 50, 150 mm, laser not tilted, kSeedsSecondary seeds each; the part
//    must fit the view (the measurable arc is not clipped by the image) and the stripe must be
//    lit in both cameras.
//  - LaserTilt: D = 101.417 mm, laser rolled by 0, 10, 20, 30 degrees, kSeedsSecondary seeds each;
//    the section is an ellipse of major axis D / cos(tilt), which the ellipse's major axis must
//    find, while circle-axis must not notice the tilt.
//  - CalibratedFromImages: the paper's dot target rendered for both cameras, calibrated by
//    calib::calibrate_from_images (what `stationctl calibrate --images L R --target T --model
//    paper` runs), saved and loaded as a calibration file; then the default part measured over
//    kSeedsChain seeds with that calibration and, on the same frames, with the true one: the
//    difference is the calibration's share.
//
// Limits (docs/measurement.md, "Goals and gaps", for each scenario as for the default scene):
// circle-axis |mean error|
// <= 0.005 mm and 1-sigma scatter <= 0.010 mm; ellipse |mean error| <= 0.03 mm; for both, the
// mean reported uncertainty within 30% of the scatter seen. Each scenario prints its figures
// against these limits (met / NOT MET) and asserts the looser limits that hold today, each marked
// GAP with the goal's limit next to it.
//
// Seeds: 30 for the chain (the goal's figure), 12 for each of the seven secondary scenarios
// (fewer than the goal's 30, to keep the cost down: every trial renders both cameras again,
// render_clean being about 0.15 s per camera). The file takes about 1 CPU-minute (80 s with
// system time; 3 minutes of wall time on the shared build machine at a load of 9 on 2 cores).
// With 12 seeds a sigma is known to about +-20% and a mean to about 0.3 sigma.
//
// Diagnosis (environment): STATION_TEST_SEEDS=N trials per scenario, STATION_TEST_NOSPECKLE,
// STATION_TEST_NONOISE, STATION_TEST_TARGET_SEED=N for the chain's target images,
// STATION_TEST_TILT=deg for one tilt of LaserTilt, STATION_TEST_FIRST_SEED=N to start at trial N,
// STATION_TEST_DUMP=dir for each trial's figures and points (dump_trial); rendered_trials.h has the
// pipeline's.
#include <algorithm>
#include <chrono>
#include <cmath>
#include <cstdio>
#include <cstdlib>
#include <filesystem>
#include <limits>
#include <numbers>
#include <string>
#include <vector>

#include <unistd.h>

#include <gtest/gtest.h>
#include <Eigen/Geometry>

#include "calib/calib_file.h"
#include "calib/target.h"
#include "calib/target_detect.h"
#include "measure/pipeline.h"
#include "sim/camera_rays.h"
#include "sim/render.h"
#include "sim/rig_file.h"
#include "sim/scene_cylinder.h"
#include "sim/scene_target.h"
#include "sim/seed.h"
#include "sim/truth.h"
#include "tests/measure/rendered_trials.h"

namespace station::measure {
namespace {

constexpr int kSeedsChain = 30;
constexpr int kSeedsSecondary = 12;
// Diagnosis: STATION_TEST_SEEDS=N overrides both.
int seeds_or(int n) { return trials::env_int("STATION_TEST_SEEDS", n); }

// The goal's limits.
constexpr double kCircleMeanLimitMm = 0.005;
constexpr double kCircleSigmaLimitMm = 0.010;
constexpr double kEllipseMeanLimitMm = 0.03;
constexpr double kUncertaintyRatioTolerance = 0.30;
// The free ellipse with its noise-bias correction (FitOptions::ellipse_noise_bias_correction, off
// by default; its figures print as "ellipse cor"): |mean error| of its diameter, asserted to the
// trials' resolution (plus 3 standard errors of their mean: 12 seeds at a sigma of 0.25 to 0.65 mm
// resolve 0.2 to 0.55 mm, 30 seeds 0.17 mm).
constexpr double kEllipseBiasLimitMm = 0.01;

// What each scenario asserts today: |mean error| and 1-sigma scatter for both fits (mm), and
// the range of reported / seen for both.
struct MetLimits {
  double circle_mean_mm;
  double circle_sigma_mm;
  double ellipse_mean_mm;
  double ellipse_sigma_mm;
  double ratio_min;
  double ratio_max;
};

// GAP: the goal's limits (circle-axis |mean| <= 0.005 mm, sigma <= 0.010 mm; ellipse |mean| <=
// 0.03 mm; reported within 30% of seen) are not all met by any scenario: with independent
// speckle per part, one profile's circle-axis scatter is 0.018 to 0.08 mm, which is what the
// stripe's information allows (test_rendered_accuracy.cpp, CentreBoundUnderSpeckle). The limits
// below are the figures measured with this test, with a margin of about 3 standard errors on the
// means and 1.6 times on the sigmas, symmetric about zero. They catch a wrong scale (0.1% is 0.1
// mm at 101 mm, 0.15 mm at 150 mm), a lost uncertainty factor (reported/seen off by a factor of
// about 2), a bias come back (the renderer's, below), or a chain that stops working (invalid
// results). Sample sigmas over 12 seeds scatter by about +-20%, hence the wide ratio ranges.
//
// Measured, circle-axis mean / sigma / reported (ratio); ellipse mean / sigma (ratio), mm:
//   D 20:   +0.0096 / 0.081 / 0.084 (1.04);  -0.05 / 0.49 (1.08)
//   D 50:   -0.0002 / 0.037 / 0.042 (1.15);  -0.05 / 0.39 (0.76)
//   D 150:  -0.0047 / 0.018 / 0.021 (1.16);  -0.10 / 0.24 (0.88)
// Noise- and speckle-free: +0.0039, +0.0004 and +0.0001 mm.
// Before the renderer blurred the laser as a lens does (sim/render.h) the circle-axis means were
// -0.128, -0.057 and -0.016 mm, biased by the old renderer's skewed stripe at the arc's ends; the
// free ellipse erred by -1.0 mm at D 20 even without noise. Its remaining means are within 1.5
// standard errors of zero.
constexpr MetLimits kMetDiameter20{0.08, 0.13, 0.5, 0.8, 0.5, 2.0};
constexpr MetLimits kMetDiameter50{0.035, 0.06, 0.4, 0.7, 0.5, 2.0};
constexpr MetLimits kMetDiameter150{0.02, 0.035, 0.3, 0.4, 0.5, 2.0};
//   tilt 0 / 10 / 20 / 30 degrees (D 101.417): circle-axis mean +0.005 / +0.013 / -0.028 /
//   +0.006, sigma 0.026 / 0.024 / 0.031 / 0.051, ratio 1.06 / 1.35 / 1.15 / 0.70; ellipse mean
//   -0.17 / -0.05 / +0.02 / +0.07, sigma 0.33 / 0.38 / 0.36 / 0.43, ratio 0.79 to 1.22. The
//   circle-axis mean at 20 degrees is 3 standard errors off; noise- and speckle-free the tilts
//   give +0.0001 / -0.0000 / -0.0039 / -0.0054 mm, a bias that grows with the tilt (true centres
//   give -0.00001 mm: it is in the stripe centres). It is the laser's shading: a tilted sheet
//   crosses the part's generators obliquely, so across the stripe the surface turns and the
//   irradiance (cos of incidence) changes, which moves the intensity centre off the sheet's
//   centre. With the shading made flat (a diagnosis build of the renderer) 20 and 30 degrees
//   gave -0.0010 and -0.0009 mm. A real part shows it too; it is not corrected.
constexpr MetLimits kMetTilt{0.05, 0.08, 0.6, 0.7, 0.5, 2.0};
// The section's major axis against D / cos(tilt), mean error over the seeds. Measured: ellipse
// -0.006 to +0.073 mm (per-part sigma 0.15 to 0.27), circle-axis (D / cos of the fitted plane's
// angle) -0.029 to +0.012 mm. The ellipse's limit catches a tilt wrong by 0.5 degree at 30
// degrees (1.2 mm per degree there), 1.6 degrees at 10.
constexpr double kMetEllipseMajorMm = 0.5;
constexpr double kMetCircleMajorMm = 0.1;
// The arc the pipeline keeps against the arc the truth says is lit and seen by both: 0.85 to
// 0.91 of it (the stripe's faint ends fall below min_contrast_dn).
constexpr double kMetArcFraction = 0.8;
//   chain, 30 seeds, calibrated from the images: circle-axis +0.0042 / 0.022 / 0.027 (1.24);
//   ellipse -0.120 / 0.30 (0.79); the true calibration on the same frames gives +0.0055 and
//   -0.115.
constexpr MetLimits kMetChain{0.015, 0.035, 0.35, 0.45, 0.6, 2.0};
// The calibration's share (calibrated minus true, mean over the frames): over target seeds 1 to
// 6 it was -0.0013 to +0.0074 mm for circle-axis (about 0.004 mm RMS, so it alone nearly fills
// the goal's 0.005 mm) and -0.007 to +0.005 mm for the ellipse. 0.02 mm is a scale error of
// 0.02%.
constexpr double kMetCalibShareCircleMm = 0.02;
constexpr double kMetCalibShareEllipseMm = 0.03;
// The calibration itself, the goal's limits for `stationctl calibrate --images` (as in
// tests/daemon/test_stationctl_images.cpp); met: rms 0.014 to 0.017 px, fx and fy within 0.025%,
// principal points within 0.34 px.
constexpr double kCalibRmsLimitPx = 0.1;
constexpr double kCalibFocalRelLimit = 0.001;
constexpr double kCalibPrincipalLimitPx = 1.0;

// The trials' seeds: one per trial, from which its speckle and noise seeds are derived.
constexpr std::uint64_t kTrialSeedBase = 7000;
constexpr std::uint64_t kTargetSeed = 3;

const char* const kNames[2] = {"left", "right"};

using trials::rendered_options;
using trials::Stats;
using trials::summarise;

double mean_of(const std::vector<double>& v) {
  double s = 0;
  int n = 0;
  for (double x : v) {
    if (std::isfinite(x)) s += x, ++n;
  }
  return n ? s / n : std::numeric_limits<double>::quiet_NaN();
}

// One model's results over the trials, indexed by trial (NaN where a result was invalid).
struct Series {
  std::vector<double> err, unc, major_err, arc, n_points;
  int invalid = 0;
  std::string first_reason;

  void add(const Result& r, double diameter_mm, double major_mm) {
    if (!r.valid()) {
      if (invalid++ == 0) first_reason = r.reason;
      constexpr double nan = std::numeric_limits<double>::quiet_NaN();
      err.push_back(nan), unc.push_back(nan), major_err.push_back(nan);
      arc.push_back(nan), n_points.push_back(nan);
      return;
    }
    err.push_back(r.diameter_mm - diameter_mm);
    unc.push_back(r.uncertainty_mm);
    major_err.push_back(r.major_axis_mm - major_mm);
    arc.push_back(r.arc_deg);
    n_points.push_back(r.n_points);
  }
};

struct CameraPair {
  const calib::Camera* left;
  const calib::Camera* right;
};

struct ScenarioResult {
  // One per camera pair; corrected: the ellipse with the noise-bias correction
  // (FitOptions::ellipse_noise_bias_correction on), on the same frames.
  std::vector<Series> circle, ellipse, corrected;
};

// Where the part is seen: the section circle's points lit by the sheet and facing both cameras
// (the arc stereo can measure, bounds ignored), against those also inside both images.
struct ViewCheck {
  double geometric_arc_deg = 0;  // lit and facing both cameras
  double truth_arc_deg = 0;      // and inside both images (sim::stripe_truth)
  int truth_points = 0;
  double min_margin_px[2] = {0, 0};    // of the truth stripe from the image border
  double facing_in_image[2] = {0, 0};  // fraction of the camera-facing half of the section in view
  int lit_pixels[2] = {0, 0};          // laser layer above 50 DN in the first trial's render
};

ViewCheck check_view(const sim::SimRig& rig, const sim::CylinderScene& scene) {
  ViewCheck v;
  const sim::StripeTruth truth = sim::stripe_truth(rig, scene);
  v.truth_arc_deg = truth.lit_arc_deg;
  v.truth_points = static_cast<int>(truth.points.size());
  const calib::Camera* cams[2] = {&rig.left.camera, &rig.right.camera};
  for (int k = 0; k < 2; ++k) {
    const auto& px = k == 0 ? truth.left : truth.right;
    double m = std::numeric_limits<double>::infinity();
    for (const auto& p : px) {
      m = std::min({m, p.x() + 0.5, p.y() + 0.5, cams[k]->image_size.width - 0.5 - p.x(),
                    cams[k]->image_size.height - 0.5 - p.y()});
    }
    v.min_margin_px[k] = px.empty() ? 0.0 : m;
  }
  // The same walk as stripe_truth, without the image bounds.
  const auto& p = scene.params();
  const Eigen::Vector3d a = p.part.axis_direction.normalized();
  const Eigen::Vector3d& A = p.part.axis_point;
  const Eigen::Vector3d& S = p.laser.source;
  const Eigen::Vector3d nL = p.laser.normal.normalized();
  Eigen::Vector3d e1 = S - A;
  e1 -= e1.dot(a) * a;
  e1.normalize();
  const Eigen::Vector3d e2 = a.cross(e1);
  double lo = 1e9, hi = -1e9;
  int facing[2] = {0, 0}, in_view[2] = {0, 0};
  for (int k = -1800; k < 1800; ++k) {
    const double psi = k * 0.1 * std::numbers::pi / 180.0;
    const Eigen::Vector3d normal = std::cos(psi) * e1 + std::sin(psi) * e2;
    const Eigen::Vector3d on_surface = A + 0.5 * p.part.diameter_mm * normal;
    const Eigen::Vector3d X = on_surface + ((S - on_surface).dot(nL) / a.dot(nL)) * a;
    bool faces_both = true;
    for (int c = 0; c < 2; ++c) {
      if (!(normal.dot(cams[c]->pose.center() - X) > 0.0)) {
        faces_both = false;
        continue;
      }
      ++facing[c];
      const auto q = cams[c]->project(X);
      if (q && q->x() >= -0.5 && q->y() >= -0.5 && q->x() <= cams[c]->image_size.width - 0.5 &&
          q->y() <= cams[c]->image_size.height - 0.5)
        ++in_view[c];
    }
    if (faces_both && normal.dot(S - X) > 0.0)
      lo = std::min(lo, k * 0.1), hi = std::max(hi, k * 0.1);
  }
  v.geometric_arc_deg = hi >= lo ? hi - lo : 0.0;
  for (int c = 0; c < 2; ++c) v.facing_in_image[c] = facing[c] ? double(in_view[c]) / facing[c] : 0;
  return v;
}

class RenderedScenarios : public ::testing::Test {
 protected:
  static void SetUpTestSuite() {
    rig_ = new sim::SimRig(sim::default_rig());
    rays_[0] = new sim::CameraRays(rig_->left.camera);
    rays_[1] = new sim::CameraRays(rig_->right.camera);
  }
  static void TearDownTestSuite() {
    for (auto*& r : rays_) delete r, r = nullptr;
    delete rig_;
    rig_ = nullptr;
  }

  // One trial: a fresh part (speckle) and fresh exposures of it.
  struct Frames {
    cv::Mat on[2], off[2];
    int lit_pixels[2] = {0, 0};
  };
  static Frames frames(const sim::CylinderScene& scene, std::uint64_t trial_seed) {
    Frames f;
    const sim::SimCamera* cams[2] = {&rig_->left, &rig_->right};
    if (std::getenv("STATION_TEST_NOSPECKLE") && scene.params().laser.speckle_contrast > 0) {
      sim::CylinderSceneParams p = scene.params();  // diagnosis
      p.laser.speckle_contrast = 0.0;
      return frames(sim::CylinderScene(p), trial_seed);
    }
    for (int k = 0; k < 2; ++k) {
      const std::string name = kNames[k];
      const sim::RenderedScene clean = sim::render_clean(
          *rays_[k], cams[k]->sensor, scene, sim::derive_seed(trial_seed, "speckle/" + name));
      // Lit: the laser's addition above 50 DN.
      const double e_per_dn =
          cams[k]->sensor.exposure_us * cams[k]->sensor.gain * 255.0 / cams[k]->sensor.full_well_e;
      f.lit_pixels[k] = cv::countNonZero(clean.laser * e_per_dn > 50.0);
      sim::ExposeOptions o;
      if (std::getenv("STATION_TEST_NONOISE")) o.noise_scale = 0.0;  // diagnosis
      f.on[k] = sim::expose(clean, sim::derive_seed(trial_seed, "noise/" + name), o);
      o.laser_on = false;
      f.off[k] = sim::expose(clean, sim::derive_seed(trial_seed, "noise/" + name + "_off"), o);
    }
    return f;
  }

  // STATION_TEST_DUMP=dir (diagnosis): each trial's figures and the ellipse's points, one file a
  // trial (dir/trial<N>.txt), for analyses over many trials (docs/measurement.md, "Fits").
  static void dump_trial(const char* dir, int trial, const Pipeline& ellipse, const Result& rc,
                         const Result& re, const Result& rp) {
    char path[512];
    std::snprintf(path, sizeof path, "%s/trial%05d.txt", dir, trial);
    FILE* fp = std::fopen(path, "w");
    if (fp == nullptr) return;
    const SectionEllipse es = ellipse.fit().section.value_or(SectionEllipse{});
    std::fprintf(fp,
                 "# circle-axis diameter, ellipse 2b and 2a, corrected 2b and 2a, ellipse centre "
                 "x y z and major direction x y z (mm, world); then the ellipse's points\n");
    std::fprintf(fp, "%.9f %.9f %.9f %.9f %.9f %.9f %.9f %.9f %.9f %.9f %.9f\n", rc.diameter_mm,
                 re.diameter_mm, re.major_axis_mm, rp.diameter_mm, rp.major_axis_mm, es.centre.x(),
                 es.centre.y(), es.centre.z(), es.major_direction.x(), es.major_direction.y(),
                 es.major_direction.z());
    for (const Eigen::Vector3d& p : ellipse.points()) {
      std::fprintf(fp, "%.9f %.9f %.9f\n", p.x(), p.y(), p.z());
    }
    std::fclose(fp);
  }

  // Measures `scene` over `seeds` trials with every camera pair, on the same frames.
  static ScenarioResult run(const sim::CylinderScene& scene, int seeds,
                            const std::vector<CameraPair>& pairs, ViewCheck* view = nullptr) {
    const double D = scene.params().part.diameter_mm;
    const double major = sim::section_major_axis_mm(scene.params());
    ScenarioResult out;
    out.circle.resize(pairs.size());
    out.ellipse.resize(pairs.size());
    out.corrected.resize(pairs.size());
    Pipeline circle(rendered_options(FitModel::kCircleAxis));
    Pipeline ellipse(rendered_options(FitModel::kEllipse));
    PipelineOptions corrected_options = rendered_options(FitModel::kEllipse);
    corrected_options.fit.ellipse_noise_bias_correction = true;
    Pipeline corrected(corrected_options);
    // STATION_TEST_FIRST_SEED=N (diagnosis): trials N to N + seeds - 1, so that long runs can be
    // split between processes.
    const int first = trials::env_int("STATION_TEST_FIRST_SEED", 0);
    for (int seed = 0; seed < seeds; ++seed) {
      const Frames f = frames(scene, kTrialSeedBase + first + seed);
      if (seed == 0 && view)
        view->lit_pixels[0] = f.lit_pixels[0], view->lit_pixels[1] = f.lit_pixels[1];
      for (size_t c = 0; c < pairs.size(); ++c) {
        const Result rc = circle.measure_pair(*pairs[c].left, *pairs[c].right, f.on[0], f.on[1],
                                              f.off[0], f.off[1]);
        const Result re = ellipse.measure_pair(*pairs[c].left, *pairs[c].right, f.on[0], f.on[1],
                                               f.off[0], f.off[1]);
        const Result rp = corrected.measure_pair(*pairs[c].left, *pairs[c].right, f.on[0], f.on[1],
                                                 f.off[0], f.off[1]);
        if (const char* dir = std::getenv("STATION_TEST_DUMP"); dir && c == 0) {
          dump_trial(dir, first + seed, ellipse, rc, re, rp);
        }
        out.circle[c].add(rc, D, major);
        out.ellipse[c].add(re, D, major);
        out.corrected[c].add(rp, D, major);
      }
    }
    return out;
  }

  static void diameter_scenario(double diameter_mm, const MetLimits& met);

  static sim::SimRig* rig_;
  static sim::CameraRays* rays_[2];
};
sim::SimRig* RenderedScenarios::rig_ = nullptr;
sim::CameraRays* RenderedScenarios::rays_[2] = {nullptr, nullptr};

const char* verdict(bool ok) { return ok ? "met" : "NOT MET"; }

void print_series(const char* model, const Series& s, int seeds) {
  const Stats st = summarise(s.err, s.unc);
  std::printf(
      "[ figures  ]   %-11s mean error %+.4f mm, sigma %.4f mm, mean reported %.4f mm, "
      "reported/seen %.2f; major axis error %+.3f mm; arc %.1f deg, %.0f points (%d of %d "
      "valid)\n",
      model, st.mean, st.sigma, st.reported, st.ratio(), mean_of(s.major_err), mean_of(s.arc),
      mean_of(s.n_points), st.n, seeds);
  if (s.invalid) std::printf("[ figures  ]   first invalid: %s\n", s.first_reason.c_str());
}

// Prints the figures against the goal's limits and asserts the limits met today.
void report_and_check(const std::string& name, const Series& circle, const Series& ellipse,
                      const Series& corrected, int seeds, const MetLimits& met,
                      double truth_arc_deg) {
  SCOPED_TRACE(name);
  const Stats c = summarise(circle.err, circle.unc), e = summarise(ellipse.err, ellipse.unc);
  print_series("circle-axis", circle, seeds);
  print_series("ellipse", ellipse, seeds);
  print_series("ellipse cor", corrected, seeds);
  // The correction's shift, frame by frame.
  std::vector<double> shift;
  for (size_t i = 0; i < ellipse.err.size(); ++i) {
    shift.push_back(corrected.err[i] - ellipse.err[i]);
  }
  const Stats sh = summarise(shift, shift);
  const Stats k = summarise(corrected.err, corrected.unc);
  const double k_se = k.sigma / std::sqrt(k.n);
  std::printf(
      "[ figures  ]   ellipse noise-bias correction: %+.4f mm (sigma %.4f) on these frames; "
      "corrected |mean| <= %.3f + 3 standard errors of %.4f: %s\n",
      sh.mean, sh.sigma, kEllipseBiasLimitMm, k_se,
      verdict(std::abs(k.mean) <= kEllipseBiasLimitMm + 3.0 * k_se));
  // The bias goal to the resolution of these trials (tests/measure/test_fit_ellipse_bias.cpp
  // tests it to 0.01 mm over 6000 synthetic draws).
  EXPECT_EQ(corrected.invalid, 0) << corrected.first_reason;
  EXPECT_LE(std::abs(k.mean), kEllipseBiasLimitMm + 3.0 * k_se);
  std::printf(
      "[ limits   ]   %s: circle |mean| <= %.3f: %s; circle sigma <= %.3f: %s; ellipse |mean| <= "
      "%.3f: %s; reported/seen within %.0f%%: circle %s, ellipse %s\n",
      name.c_str(), kCircleMeanLimitMm, verdict(std::abs(c.mean) <= kCircleMeanLimitMm),
      kCircleSigmaLimitMm, verdict(c.sigma <= kCircleSigmaLimitMm), kEllipseMeanLimitMm,
      verdict(std::abs(e.mean) <= kEllipseMeanLimitMm), 100 * kUncertaintyRatioTolerance,
      verdict(std::abs(c.ratio() - 1) <= kUncertaintyRatioTolerance),
      verdict(std::abs(e.ratio() - 1) <= kUncertaintyRatioTolerance));
  EXPECT_EQ(circle.invalid, 0) << circle.first_reason;
  EXPECT_EQ(ellipse.invalid, 0) << ellipse.first_reason;
  EXPECT_LE(std::abs(c.mean), met.circle_mean_mm);
  EXPECT_LE(c.sigma, met.circle_sigma_mm);
  EXPECT_LE(std::abs(e.mean), met.ellipse_mean_mm);
  EXPECT_LE(e.sigma, met.ellipse_sigma_mm);
  EXPECT_GE(c.ratio(), met.ratio_min);
  EXPECT_LE(c.ratio(), met.ratio_max);
  EXPECT_GE(e.ratio(), met.ratio_min);
  EXPECT_LE(e.ratio(), met.ratio_max);
  // GAP: the goals give no limit for the arc.
  EXPECT_GE(mean_of(circle.arc), kMetArcFraction * truth_arc_deg);
  EXPECT_GE(mean_of(ellipse.arc), kMetArcFraction * truth_arc_deg);
}

void print_view(const std::string& name, const ViewCheck& v) {
  std::printf(
      "[ scenario ] %s: measurable arc %.1f deg in the images (%.1f deg lit and facing both "
      "cameras), %d truth points, stripe %.0f / %.0f px from the image border, facing side in "
      "view %.0f%% / %.0f%%, lit pixels %d / %d (left / right)\n",
      name.c_str(), v.truth_arc_deg, v.geometric_arc_deg, v.truth_points, v.min_margin_px[0],
      v.min_margin_px[1], 100 * v.facing_in_image[0], 100 * v.facing_in_image[1], v.lit_pixels[0],
      v.lit_pixels[1]);
}

double seconds_since(std::chrono::steady_clock::time_point t0) {
  return std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();
}

// Scenario 1: another diameter, laser not tilted.
void RenderedScenarios::diameter_scenario(double diameter_mm, const MetLimits& met) {
  const auto t0 = std::chrono::steady_clock::now();
  char name[32];
  std::snprintf(name, sizeof name, "D %g mm", diameter_mm);
  const sim::CylinderScene scene(sim::default_cylinder_scene(diameter_mm, 0.0));
  const int seeds = seeds_or(kSeedsSecondary);
  ViewCheck view = check_view(*rig_, scene);
  const CameraPair truth{&rig_->left.camera, &rig_->right.camera};
  const ScenarioResult r = run(scene, seeds, {truth}, &view);
  print_view(name, view);
  // The part fits the view: the image clips none of the arc that stereo can measure, the side
  // facing each camera is in its image, and the stripe is lit in both.
  EXPECT_GE(view.truth_arc_deg, view.geometric_arc_deg - 0.2) << name;
  EXPECT_GE(view.geometric_arc_deg, 100.0) << name;
  for (int k = 0; k < 2; ++k) {
    EXPECT_GE(view.facing_in_image[k], 0.999) << name << ", " << kNames[k];
    EXPECT_GE(view.lit_pixels[k], 50) << name << ", " << kNames[k];
    EXPECT_GE(view.min_margin_px[k], 5.0) << name << ", " << kNames[k];
  }
  report_and_check(name, r.circle[0], r.ellipse[0], r.corrected[0], seeds, met, view.truth_arc_deg);
  std::printf("[ timing   ]   %s: %.1f s\n", name, seconds_since(t0));
}

TEST_F(RenderedScenarios, Diameter20) { diameter_scenario(20.0, kMetDiameter20); }
TEST_F(RenderedScenarios, Diameter50) { diameter_scenario(50.0, kMetDiameter50); }
TEST_F(RenderedScenarios, Diameter150) { diameter_scenario(150.0, kMetDiameter150); }

// Scenario 2: the laser rolled about its central ray; the section is an ellipse.
TEST_F(RenderedScenarios, LaserTilt) {
  constexpr double kDiameterMm = 101.417;
  const int seeds = seeds_or(kSeedsSecondary);
  for (double tilt : {0.0, 10.0, 20.0, 30.0}) {
    // STATION_TEST_TILT=deg (diagnosis): that tilt only.
    if (const char* only = std::getenv("STATION_TEST_TILT"); only && std::atof(only) != tilt) {
      continue;
    }
    const auto t0 = std::chrono::steady_clock::now();
    char name[32];
    std::snprintf(name, sizeof name, "tilt %g deg", tilt);
    const sim::CylinderScene scene(sim::default_cylinder_scene(kDiameterMm, tilt));
    const double major = sim::section_major_axis_mm(scene.params());
    EXPECT_NEAR(major, kDiameterMm / std::cos(tilt * std::numbers::pi / 180.0), 1e-6);
    ViewCheck view = check_view(*rig_, scene);
    const CameraPair truth{&rig_->left.camera, &rig_->right.camera};
    const ScenarioResult r = run(scene, seeds, {truth}, &view);
    print_view(name, view);
    std::printf("[ scenario ]   major axis D / cos(tilt) = %.3f mm\n", major);
    report_and_check(name, r.circle[0], r.ellipse[0], r.corrected[0], seeds, kMetTilt,
                     view.truth_arc_deg);
    const Stats em = summarise(r.ellipse[0].major_err, r.ellipse[0].unc);
    const Stats cm = summarise(r.circle[0].major_err, r.circle[0].unc);
    std::printf(
        "[ figures  ]   major axis error: ellipse %+.3f mm (sigma %.3f), circle-axis %+.3f mm "
        "(sigma %.3f)\n",
        em.mean, em.sigma, cm.mean, cm.sigma);
    // GAP: the goals give no limit for the major axis.
    EXPECT_LE(std::abs(em.mean), kMetEllipseMajorMm) << name;
    EXPECT_LE(std::abs(cm.mean), kMetCircleMajorMm) << name;
    std::printf("[ timing   ]   %s: %.1f s\n", name, seconds_since(t0));
  }
}

// Scenario 3: the whole chain, from target images to a diameter.
TEST_F(RenderedScenarios, CalibratedFromImages) {
  const auto t0 = std::chrono::steady_clock::now();
  const std::uint64_t target_seed =
      std::getenv("STATION_TEST_TARGET_SEED")
          ? std::strtoull(std::getenv("STATION_TEST_TARGET_SEED"), nullptr, 10)
          : kTargetSeed;  // diagnosis
  const calib::Target target = calib::paper_target(calib::TargetFeature::kDots);
  const sim::TargetScene target_scene(target);
  const sim::SimCamera* cams[2] = {&rig_->left, &rig_->right};
  cv::Mat images[2];
  for (int k = 0; k < 2; ++k) {
    const std::string name = kNames[k];
    const sim::RenderedScene clean = sim::render_clean(
        *rays_[k], cams[k]->sensor, target_scene, sim::derive_seed(target_seed, "speckle/" + name));
    images[k] = sim::expose(clean, sim::derive_seed(target_seed, "noise/" + name));
  }
  // `stationctl calibrate --images L R --target T --model paper` (default terms k1 k2).
  calib::RefineOptions refine;
  refine.model = calib::DistortionModel::kPaper;
  refine.terms = {"k1", "k2"};
  const calib::StereoImageCalibration s =
      calib::calibrate_from_images(images[0], images[1], target, refine);
  // Through the calibration file, as stationd and `stationctl measure --calib` read it.
  const std::string path =
      ::testing::TempDir() + "/rendered_scenarios_calib_" + std::to_string(::getpid()) + ".yaml";
  calib::save_calibration(path, calib::make_calibration_data(s.stereo, target.id));
  const calib::CalibrationData data = calib::load_calibration(path);
  std::filesystem::remove(path);
  std::filesystem::remove(path + ".bak");
  ASSERT_NE(data.find("left"), nullptr);
  ASSERT_NE(data.find("right"), nullptr);
  const calib::Camera left = data.find("left")->camera;
  const calib::Camera right = data.find("right")->camera;
  const calib::Camera* truth[2] = {&rig_->left.camera, &rig_->right.camera};
  const calib::Camera* fitted[2] = {&left, &right};
  std::printf(
      "[ scenario ] chain: target seed %llu, %zu of %d points in both images, %d bias "
      "recalibrations\n",
      static_cast<unsigned long long>(target_seed), s.ids.size(), target.point_count(),
      s.bias_iterations);
  const calib::CameraCalibration* cal[2] = {&s.stereo.left, &s.stereo.right};
  for (int k = 0; k < 2; ++k) {
    const auto& kt = truth[k]->intrinsics;
    const auto& kf = fitted[k]->intrinsics;
    std::printf(
        "[ scenario ]   %s: rms %.4f px, fx %+.4f%%, fy %+.4f%%, principal point off by "
        "%.3f px, centre off by %.3f mm\n",
        kNames[k], cal[k]->rms_px, 100 * (kf.fx / kt.fx - 1), 100 * (kf.fy / kt.fy - 1),
        std::hypot(kf.cx - kt.cx, kf.cy - kt.cy),
        (fitted[k]->pose.center() - truth[k]->pose.center()).norm());
    EXPECT_LE(cal[k]->rms_px, kCalibRmsLimitPx) << kNames[k];
    EXPECT_LE(std::abs(kf.fx / kt.fx - 1), kCalibFocalRelLimit) << kNames[k];
    EXPECT_LE(std::abs(kf.fy / kt.fy - 1), kCalibFocalRelLimit) << kNames[k];
    EXPECT_LE(std::hypot(kf.cx - kt.cx, kf.cy - kt.cy), kCalibPrincipalLimitPx) << kNames[k];
  }
  const double true_baseline = (truth[0]->pose.center() - truth[1]->pose.center()).norm();
  const double baseline = (left.pose.center() - right.pose.center()).norm();
  std::printf("[ scenario ]   baseline %.4f mm (truth %.4f, %+.4f%%)\n", baseline, true_baseline,
              100 * (baseline / true_baseline - 1));
  EXPECT_EQ(static_cast<int>(s.ids.size()), target.point_count());

  const sim::CylinderScene scene(sim::default_cylinder_scene());
  const int seeds = seeds_or(kSeedsChain);
  const CameraPair pair_truth{truth[0], truth[1]};
  const CameraPair pair_calib{&left, &right};
  ViewCheck view = check_view(*rig_, scene);
  const ScenarioResult r = run(scene, seeds, {pair_truth, pair_calib}, &view);
  print_view("chain", view);
  std::printf("[ figures  ] chain, true calibration:\n");
  print_series("circle-axis", r.circle[0], seeds);
  print_series("ellipse", r.ellipse[0], seeds);
  print_series("ellipse cor", r.corrected[0], seeds);
  std::printf("[ figures  ] chain, calibration from the images:\n");
  report_and_check("chain", r.circle[1], r.ellipse[1], r.corrected[1], seeds, kMetChain,
                   view.truth_arc_deg);
  // The calibration's share: calibrated minus true, frame by frame.
  std::vector<double> dc, de;
  for (int i = 0; i < seeds; ++i) {
    dc.push_back(r.circle[1].err[i] - r.circle[0].err[i]);
    de.push_back(r.ellipse[1].err[i] - r.ellipse[0].err[i]);
  }
  const Stats sc = summarise(dc, dc), se = summarise(de, de);
  std::printf(
      "[ figures  ]   calibration's share: circle-axis %+.4f mm (sigma %.4f), ellipse "
      "%+.4f mm (sigma %.4f)\n",
      sc.mean, sc.sigma, se.mean, se.sigma);
  // GAP: the goals give no separate limit for the calibration's share.
  EXPECT_LE(std::abs(sc.mean), kMetCalibShareCircleMm);
  EXPECT_LE(std::abs(se.mean), kMetCalibShareEllipseMm);
  std::printf("[ timing   ]   chain: %.1f s\n", seconds_since(t0));
}

}  // namespace
}  // namespace station::measure

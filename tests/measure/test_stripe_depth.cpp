// One rendered scene in Mono8, Mono12 and Mono16 frames: the same stripe, the same diameter.
//
// Scenario: the station-sim cylinder (paper rig, D = 101.417 mm, speckle 0.1, default sensor),
// rendered once per camera and exposed with the same seeds at 8, 12 and 16 bits
// (sim::with_bit_depth: the same electrons, read noise the same in electrons), and the 8-bit frames
// times 257 as 16-bit frames. The same seeds give the same noise draws, so the depths differ only
// by their quantisation. Default StripeOptions (bit_depth 0: found per frame).
//
// Limits: the number of stripe points within 2% of the 8-bit one (257x: 0.5%); the mean signed
// offset of the points from the 8-bit polyline under 0.005 px (257x: 0.0005 px) and their RMS
// under 0.01 px (257x: 0.001 px); the mean strength, in 8-bit-equivalent DN, within 1% of the 8-bit
// one. Seen: the same 302 and 324 points, offsets +0.0002 px mean and 0.002 px RMS (257x: 0), the
// strengths within 0.01%; diameters within 0.0012 mm of each other (sigma 0.039 mm).
// Through measure::Pipeline (circle-axis, axis 0, 1, 0): every depth valid, within one reported
// sigma of the 8-bit diameter and within 4 reported sigmas of the truth. Before the thresholds
// followed the depth, a Mono12 frame let noise through (a 13.7 mm RMS fit) and a 16-bit one ran for
// minutes.
#include <cmath>
#include <cstdio>
#include <limits>
#include <string>
#include <vector>

#include <gtest/gtest.h>

#include "measure/error.h"
#include "measure/pipeline.h"
#include "measure/stripe.h"
#include "measure/stripe_steger.h"
#include "sim/render.h"
#include "sim/rig_file.h"
#include "sim/scene_cylinder.h"
#include "sim/seed.h"
#include "sim/sensor.h"
#include "tests/measure/rendered_trials.h"

namespace station::measure {
namespace {

constexpr double kPointCountTolerance = 0.02;
constexpr double kMaxMeanOffsetPx = 0.005;
constexpr double kMaxRmsOffsetPx = 0.01;
constexpr double kScaledCountTolerance = 0.005;
constexpr double kScaledMaxMeanOffsetPx = 0.0005;
constexpr double kScaledMaxRmsOffsetPx = 0.001;
constexpr double kStrengthTolerance = 0.01;
constexpr double kTruthSigmas = 4.0;

struct Frames {
  cv::Mat on[2], off[2];
};

struct Depths {
  Frames mono8, mono12, mono16, scaled8;  // scaled8: mono8 times 257, as 16-bit frames
};

const sim::SimRig& rig() {
  static const sim::SimRig r = sim::default_rig();
  return r;
}

const Depths& depths() {
  static const Depths d = [] {
    Depths out;
    const sim::CylinderScene scene(sim::default_cylinder_scene());
    const char* names[2] = {"left", "right"};
    const sim::SimCamera* cams[2] = {&rig().left, &rig().right};
    for (int k = 0; k < 2; ++k) {
      const sim::CameraRays rays(cams[k]->camera);
      sim::RenderedScene clean = sim::render_clean(
          rays, cams[k]->sensor, scene, sim::derive_seed(7, std::string("speckle/") + names[k]));
      const sim::SensorModel base = clean.sensor;
      const std::uint64_t seed = sim::derive_seed(8, std::string("noise/") + names[k]);
      for (auto [bits, frames] :
           {std::pair{8, &out.mono8}, std::pair{12, &out.mono12}, std::pair{16, &out.mono16}}) {
        clean.sensor = sim::with_bit_depth(base, bits);
        sim::ExposeOptions o;
        frames->on[k] = sim::expose(clean, seed, o);
        o.laser_on = false;
        frames->off[k] = sim::expose(clean, sim::derive_seed(seed, "off"), o);
      }
      out.mono8.on[k].convertTo(out.scaled8.on[k], CV_16U, 257.0);
      out.mono8.off[k].convertTo(out.scaled8.off[k], CV_16U, 257.0);
    }
    return out;
  }();
  return d;
}

// Signed distance of p from the nearest segment of the reference polylines (along the segment's
// normal), if p projects onto one and lies within 2 px of it.
bool offset_from(const Polylines& ref, const StripePoint& p, double* d) {
  double best = std::numeric_limits<double>::infinity();
  for (int l = 0; l < ref.size(); ++l) {
    const auto line = ref[l];
    for (size_t i = 1; i < line.size(); ++i) {
      const double tx = line[i].x - line[i - 1].x, ty = line[i].y - line[i - 1].y;
      const double len2 = tx * tx + ty * ty;
      if (len2 <= 0.0) continue;
      const double s = ((p.x - line[i - 1].x) * tx + (p.y - line[i - 1].y) * ty) / len2;
      // A little beyond the segment, so that a point on a vertex is not lost to rounding.
      if (s < -0.05 || s > 1.05) continue;
      const double dist =
          ((p.x - line[i - 1].x) * -ty + (p.y - line[i - 1].y) * tx) / std::sqrt(len2);
      if (std::abs(dist) < std::abs(best)) best = dist;
    }
  }
  if (!(std::abs(best) <= 2.0)) return false;
  *d = best;
  return true;
}

struct Comparison {
  int points = 0, ref_points = 0, matched = 0;
  double mean_offset = 0.0, rms_offset = 0.0, strength_ratio = 0.0;
};

Comparison compare(const Polylines& ref, const Polylines& got) {
  Comparison c;
  c.points = got.total_points();
  c.ref_points = ref.total_points();
  double sum = 0.0, sum2 = 0.0, s_got = 0.0, s_ref = 0.0;
  for (const auto& p : got.all_points()) {
    double d;
    if (!offset_from(ref, p, &d)) continue;
    ++c.matched;
    sum += d;
    sum2 += d * d;
  }
  for (const auto& p : got.all_points()) s_got += p.strength;
  for (const auto& p : ref.all_points()) s_ref += p.strength;
  if (c.matched > 0) {
    c.mean_offset = sum / c.matched;
    c.rms_offset = std::sqrt(sum2 / c.matched);
  }
  if (c.points > 0 && c.ref_points > 0) {
    c.strength_ratio = (s_got / c.points) / (s_ref / c.ref_points);
  }
  return c;
}

struct Extracted {
  Polylines lines[2];
  int bits[2] = {0, 0};
};

Extracted extract(const Frames& f) {
  Extracted e;
  StegerExtractor steger{StripeOptions{}};
  for (int k = 0; k < 2; ++k) {
    steger.extract(f.on[k], f.off[k], &e.lines[k]);
    e.bits[k] = steger.stats().bit_depth;
  }
  return e;
}

void expect_same_stripe(const char* what, const Extracted& ref, const Extracted& got,
                        double count_tolerance, double max_mean, double max_rms) {
  for (int k = 0; k < 2; ++k) {
    const Comparison c = compare(ref.lines[k], got.lines[k]);
    std::printf(
        "%-10s %-5s %d bits: %d points (8-bit %d), %d matched, offset mean %+.4f px RMS %.4f "
        "px, strength ratio %.4f\n",
        what, k == 0 ? "left" : "right", got.bits[k], c.points, c.ref_points, c.matched,
        c.mean_offset, c.rms_offset, c.strength_ratio);
    ASSERT_GT(c.ref_points, 200) << what;
    EXPECT_NEAR(c.points, c.ref_points, count_tolerance * c.ref_points) << what;
    EXPECT_GE(c.matched, 0.97 * c.points) << what;
    EXPECT_LT(std::abs(c.mean_offset), max_mean) << what;
    EXPECT_LT(c.rms_offset, max_rms) << what;
    EXPECT_NEAR(c.strength_ratio, 1.0, kStrengthTolerance) << what;
  }
}

TEST(StripeDepth, TheDepthIsFoundFromEachFrame) {
  const Depths& d = depths();
  const Extracted e8 = extract(d.mono8), e12 = extract(d.mono12), e16 = extract(d.mono16),
                  s16 = extract(d.scaled8);
  for (int k = 0; k < 2; ++k) {
    EXPECT_EQ(e8.bits[k], 8);
    EXPECT_EQ(e12.bits[k], 12);
    EXPECT_EQ(e16.bits[k], 16);
    EXPECT_EQ(s16.bits[k], 16);
  }
}

TEST(StripeDepth, Mono8Mono12AndMono16GiveTheSameStripe) {
  const Depths& d = depths();
  const Extracted e8 = extract(d.mono8);
  expect_same_stripe("Mono12", e8, extract(d.mono12), kPointCountTolerance, kMaxMeanOffsetPx,
                     kMaxRmsOffsetPx);
  expect_same_stripe("Mono16", e8, extract(d.mono16), kPointCountTolerance, kMaxMeanOffsetPx,
                     kMaxRmsOffsetPx);
  expect_same_stripe("8-bit*257", e8, extract(d.scaled8), kScaledCountTolerance,
                     kScaledMaxMeanOffsetPx, kScaledMaxRmsOffsetPx);
}

TEST(StripeDepth, AnExplicitDepthGivesTheSameStripeAsTheAutomaticOne) {
  const Depths& d = depths();
  StripeOptions o;
  o.bit_depth = 12;
  StegerExtractor explicit12(o);
  Polylines lines;
  explicit12.extract(d.mono12.on[0], d.mono12.off[0], &lines);
  EXPECT_EQ(explicit12.stats().bit_depth, 12);
  EXPECT_EQ(lines.total_points(), extract(d.mono12).lines[0].total_points());
}

TEST(StripeDepth, ADepthThatDoesNotFitTheFrameIsAnError) {
  const Depths& d = depths();
  StripeOptions o;
  o.bit_depth = 12;
  Polylines lines;
  try {
    StegerExtractor(o).extract(d.mono16.on[0], d.mono16.off[0], &lines);
    ADD_FAILURE() << "a 16-bit frame was taken as 12-bit";
  } catch (const MeasureError& e) {
    EXPECT_NE(std::string(e.what()).find("bit_depth 12"), std::string::npos) << e.what();
  }
  try {
    StegerExtractor(o).extract(d.mono8.on[0], d.mono8.off[0], &lines);
    ADD_FAILURE() << "an 8-bit frame was taken as 12-bit";
  } catch (const MeasureError& e) {
    EXPECT_NE(std::string(e.what()).find("8-bit frame"), std::string::npos) << e.what();
  }
  for (const int bits : {-1, 1, 7, 17, 32}) {
    o.bit_depth = bits;
    EXPECT_THROW(validate(o), MeasureError) << bits;
  }
}

TEST(StripeDepth, LevelsAreIn8BitDn) {
  StripeOptions o;
  o.saturation_dn = 250.0;
  const cv::Mat f12(4, 4, CV_16U, cv::Scalar(4000));
  const FrameDepth d12 = frame_depth(o, f12);
  EXPECT_EQ(d12.bits, 12);
  EXPECT_DOUBLE_EQ(d12.dn_scale, 4095.0 / 255.0);
  EXPECT_DOUBLE_EQ(d12.saturation, 250.0 * 4095.0 / 255.0);
  o.saturation_dn = 0.0;
  EXPECT_DOUBLE_EQ(frame_depth(o, f12).saturation, 4095.0);
  EXPECT_EQ(frame_depth(o, cv::Mat(4, 4, CV_16U, cv::Scalar(1023))).bits, 10);
  EXPECT_EQ(frame_depth(o, cv::Mat(4, 4, CV_16U, cv::Scalar(1024))).bits, 12);
  EXPECT_EQ(frame_depth(o, cv::Mat(4, 4, CV_16U, cv::Scalar(16384))).bits, 16);
  EXPECT_EQ(frame_depth(o, cv::Mat(4, 4, CV_8U, cv::Scalar(3))).bits, 8);
  const FrameDepth f = frame_depth(o, cv::Mat(4, 4, CV_32F, cv::Scalar(1e6)));
  EXPECT_EQ(f.bits, 0);
  EXPECT_DOUBLE_EQ(f.dn_scale, 1.0);
  EXPECT_TRUE(std::isinf(f.saturation));
}

TEST(StripeDepth, ThePipelineMeasuresTheSameDiameterAtEveryDepth) {
  const Depths& d = depths();
  const double truth = sim::default_cylinder_scene().part.diameter_mm;
  Pipeline pipeline(trials::rendered_options(FitModel::kCircleAxis));
  const calib::Camera& L = rig().left.camera;
  const calib::Camera& R = rig().right.camera;
  auto measure = [&](const Frames& f) {
    return pipeline.measure_pair(L, R, f.on[0], f.on[1], f.off[0], f.off[1]);
  };
  const Result r8 = measure(d.mono8);
  ASSERT_TRUE(r8.valid()) << r8.reason;
  for (const auto& [what, frames] :
       {std::pair{"Mono8", &d.mono8}, std::pair{"Mono12", &d.mono12},
        std::pair{"Mono16", &d.mono16}, std::pair{"8-bit*257", &d.scaled8}}) {
    const Result r = measure(*frames);
    ASSERT_TRUE(r.valid()) << what << ": " << r.reason;
    std::printf("%-10s diameter %.4f mm +- %.4f mm, %d points, RMS %.4f mm, %.1f ms\n", what,
                r.diameter_mm, r.uncertainty_mm, r.n_points, r.rms_fit_mm, r.cycle_time_ms);
    EXPECT_LT(std::abs(r.diameter_mm - r8.diameter_mm), r.uncertainty_mm) << what;
    EXPECT_LT(std::abs(r.diameter_mm - truth), kTruthSigmas * r.uncertainty_mm) << what;
  }
}

}  // namespace
}  // namespace station::measure

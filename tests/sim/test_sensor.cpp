// The sensor model: repeatable exposures, noise-free quantisation, and noise that matches its
// model.
#include <algorithm>
#include <cmath>
#include <cstdio>

#include <gtest/gtest.h>
#include <opencv2/core.hpp>

#include "calib/target.h"
#include "sim/error.h"
#include "sim/render.h"
#include "sim/rig_file.h"
#include "sim/scene_target.h"
#include "sim/sensor.h"

namespace station::sim {
namespace {

// Limits: on a flat region the measured standard deviation matches the model
// sqrt(dn_per_electron * mean + read_noise^2 + 1/12) (shot, read, and the rounding to whole DN)
// within 10%, and the mean is the noise-free value within 0.5 DN.
constexpr double kStdTolerance = 0.10;
constexpr double kMeanToleranceDn = 0.5;

double model_std(const SensorModel& s, double mean_dn) {
  const double n = noise_std_dn(s, mean_dn);
  return std::sqrt(n * n + 1.0 / 12.0);
}

void check_flat(const SensorModel& s, double target_dn, std::uint64_t seed) {
  const double radiance = target_dn / (s.dn_per_electron() * s.exposure_us);
  const cv::Mat flat(512, 512, CV_32F, cv::Scalar(radiance));
  cv::Mat frame;
  expose_radiance(flat, s, seed).convertTo(frame, CV_64F);
  cv::Scalar mean, sd;
  cv::meanStdDev(frame, mean, sd);
  const double expected = model_std(s, target_dn);
  std::printf("%2d-bit, %7.1f DN: mean %9.2f, std %7.3f DN, model %7.3f DN (%+.1f%%)\n",
              s.bit_depth, target_dn, mean[0], sd[0], expected, 100.0 * (sd[0] / expected - 1.0));
  EXPECT_NEAR(mean[0], target_dn, kMeanToleranceDn + 0.01 * target_dn * (s.bit_depth == 16));
  EXPECT_NEAR(sd[0], expected, kStdTolerance * expected);
}

TEST(Sensor, DefaultsMatchTheSpecification) {
  const SensorModel s;
  EXPECT_EQ(s.bit_depth, 8);
  EXPECT_DOUBLE_EQ(s.full_well_e, 10000.0);
  EXPECT_DOUBLE_EQ(s.read_noise_dn, 2.0);
  EXPECT_DOUBLE_EQ(s.psf_sigma_px, 0.7);
  EXPECT_DOUBLE_EQ(s.dn_per_electron() * s.full_well_e, 255.0);
  EXPECT_NEAR(default_radiance_for_dn(255.0) * s.exposure_us, s.full_well_e, 1e-9);
}

TEST(Sensor, FlatFieldNoiseMatchesTheModel) {
  SensorModel s;
  for (const double dn : {10.0, 20.0, 100.0, 200.0}) check_flat(s, dn, 11);
  s.bit_depth = 16;
  s.read_noise_dn = 30.0;
  for (const double dn : {2000.0, 30000.0}) check_flat(s, dn, 12);
  // One DN per electron and no read noise: the exact Poisson law below 30 e-, the Gaussian above.
  SensorModel counting;
  counting.gain = counting.full_well_e / counting.max_dn();
  counting.read_noise_dn = 0.0;
  for (const double e : {3.0, 10.0, 25.0, 40.0}) check_flat(counting, e, 13);
}

TEST(Sensor, RenderedFlatRegionsMatchTheModel) {
  // Scenario: the target seen by the left camera; the pixels of uniform white plate and of the
  // background, over two exposures.
  const SimRig rig = default_rig();
  const TargetScene scene(calib::paper_target());
  const RenderedScene clean = render_clean(CameraRays(rig.left.camera), rig.left.sensor, scene, 1);
  const double k = rig.left.sensor.exposure_us * rig.left.sensor.dn_per_electron();
  for (const double level : {scene.look().white_e_per_us, scene.look().background_e_per_us}) {
    cv::Mat mask = cv::abs(clean.ambient - level) < 1e-4 * level;
    ASSERT_GT(cv::countNonZero(mask), 20000);
    for (const std::uint64_t seed : {21u, 22u}) {
      cv::Mat frame;
      expose(clean, seed).convertTo(frame, CV_64F);
      cv::Scalar mean, sd;
      cv::meanStdDev(frame, mean, sd, mask);
      const double expected = model_std(rig.left.sensor, level * k);
      std::printf("rendered %.0f DN region (%d px): mean %.2f, std %.3f, model %.3f DN\n",
                  level * k, cv::countNonZero(mask), mean[0], sd[0], expected);
      EXPECT_NEAR(mean[0], level * k, kMeanToleranceDn);
      EXPECT_NEAR(sd[0], expected, kStdTolerance * expected);
    }
  }
}

TEST(Sensor, SameSeedSameFrameOtherSeedOtherFrame) {
  const SimRig rig = default_rig();
  const TargetScene scene(calib::paper_target());
  const CameraRays rays(rig.left.camera);
  const RenderedScene clean = render_clean(rays, rig.left.sensor, scene, 1);
  const cv::Mat a = expose(clean, 5);
  const cv::Mat b = expose(clean, 5);
  const cv::Mat c = expose(clean, 6);
  EXPECT_EQ(cv::norm(a, b, cv::NORM_INF), 0.0);
  // Noise of 2..3 DN rounds to the same value in well under half of the pixels.
  EXPECT_GT(cv::countNonZero(a != c), a.total() / 2);
  // Rendering is repeatable too.
  const RenderedScene again = render_clean(rays, rig.left.sensor, scene, 1);
  EXPECT_EQ(cv::norm(clean.ambient, again.ambient, cv::NORM_INF), 0.0);
}

TEST(Sensor, NoiseFreeFramesAreQuantisedOnly) {
  const SimRig rig = default_rig();
  const TargetScene scene(calib::paper_target());
  const RenderedScene clean = render_clean(CameraRays(rig.left.camera), rig.left.sensor, scene, 1);
  ExposeOptions none;
  none.noise_scale = 0.0;
  const cv::Mat a = expose(clean, 1, none);
  const cv::Mat b = expose(clean, 2, none);
  EXPECT_EQ(cv::norm(a, b, cv::NORM_INF), 0.0);
  // Exactly the rounded noise-free value.
  const double k = rig.left.sensor.exposure_us * rig.left.sensor.dn_per_electron();
  cv::Mat dn = clean.ambient * k;
  double worst = 0.0;
  for (int y = 0; y < dn.rows; ++y) {
    for (int x = 0; x < dn.cols; ++x) {
      worst = std::max(worst, std::abs(a.at<std::uint8_t>(y, x) - double{dn.at<float>(y, x)}));
    }
  }
  EXPECT_LE(worst, 0.5 + 1e-4);
  // A scene ten times brighter saturates at the largest DN (the well fills at 255 DN).
  RenderedScene bright = clean;
  bright.ambient = clean.ambient * 10.0;
  double max_value = 0.0;
  cv::minMaxLoc(expose(bright, 1, none), nullptr, &max_value);
  EXPECT_EQ(max_value, 255.0);
  cv::minMaxLoc(expose(bright, 1), nullptr, &max_value);
  EXPECT_EQ(max_value, 255.0);
}

TEST(Sensor, SixteenBitFrames) {
  SensorModel s;
  s.bit_depth = 16;
  const cv::Mat flat(64, 64, CV_32F, cv::Scalar(default_radiance_for_dn(100.0)));
  const cv::Mat frame = expose_radiance(flat, s, 1, 0.0);
  EXPECT_EQ(frame.type(), CV_16UC1);
  EXPECT_EQ(frame.at<std::uint16_t>(0, 0), static_cast<std::uint16_t>(std::lround(100.0 * 257)));
}

TEST(Sensor, EveryBitDepthClipsAtItsLargestValue) {
  EXPECT_TRUE(supported_bit_depth(12));
  for (const int bits : {0, 7, 9, 11, 15, 17, 32}) {
    EXPECT_FALSE(supported_bit_depth(bits)) << bits;
    EXPECT_THROW(with_bit_depth(SensorModel{}, bits), SimError) << bits;
  }
  for (const int bits : {8, 10, 12, 14, 16}) {
    const SensorModel s = with_bit_depth(SensorModel{}, bits);
    EXPECT_EQ(s.max_dn(), (1 << bits) - 1);
    // Read noise keeps its size in electrons: 2 DN of 8 bits.
    EXPECT_DOUBLE_EQ(s.read_noise_dn / s.dn_per_electron(), 2.0 / SensorModel{}.dn_per_electron());
    // Twice the full well: saturated at 2^bits - 1, with and without noise (which the rounding of a
    // 16-bit sample alone would let wrap or clip at 65535 instead).
    const cv::Mat flat(64, 64, CV_32F, cv::Scalar(default_radiance_for_dn(510.0)));
    for (const double noise : {0.0, 1.0}) {
      const cv::Mat frame = expose_radiance(flat, s, 3, noise);
      EXPECT_EQ(frame.type(), bits == 8 ? CV_8UC1 : CV_16UC1);
      double lo = 0.0, hi = 0.0;
      cv::minMaxLoc(frame, &lo, &hi);
      EXPECT_EQ(hi, s.max_dn()) << bits;
      // Read noise comes after the well, so only the noise-free frame is flat at the top.
      if (noise == 0.0) {
        EXPECT_EQ(lo, s.max_dn()) << bits;
      }
    }
  }
}

TEST(Sensor, TwelveBitFramesAreTheEightBitOnesScaledWithTheirOwnRounding) {
  // Scenario: the rendered target, exposed with one seed at 8 and 12 bits. The noise draws are the
  // same, so the 12-bit frame is 4095 / 255 times the 8-bit one but for the 8-bit rounding (0.5 DN
  // of 8 bits, 8 DN of 12) and its own (0.5 DN); its noise, in 12-bit DN, matches the model.
  const SimRig rig = default_rig();
  const TargetScene scene(calib::paper_target());
  RenderedScene clean = render_clean(CameraRays(rig.left.camera), rig.left.sensor, scene, 1);
  const cv::Mat f8 = expose(clean, 9);
  clean.sensor = with_bit_depth(rig.left.sensor, 12);
  const cv::Mat f12 = expose(clean, 9);
  ASSERT_EQ(f12.type(), CV_16UC1);
  double hi = 0.0;
  cv::minMaxLoc(f12, nullptr, &hi);
  EXPECT_LE(hi, 4095.0);
  EXPECT_GT(hi, 255.0 * 4);
  cv::Mat a, b;
  f8.convertTo(a, CV_64F, 4095.0 / 255.0);
  f12.convertTo(b, CV_64F);
  const cv::Mat unclipped = (f8 < 255) & (f8 > 0);
  double worst = 0.0;
  cv::minMaxLoc(cv::abs(a - b), nullptr, &worst, nullptr, nullptr, unclipped);
  std::printf("12-bit vs 8-bit * 4095 / 255: worst difference %.2f DN\n", worst);
  EXPECT_LE(worst, 0.5 * 4095.0 / 255.0 + 0.5 + 1e-6);
  SensorModel s12 = with_bit_depth(SensorModel{}, 12);
  for (const double dn : {300.0, 2000.0}) check_flat(s12, dn, 14);
}

}  // namespace
}  // namespace station::sim

// The sim backend behind the drivers interfaces: stereo cycles with the sim laser, noise, timing,
// trigger modes, and every injected fault reported as its own DeviceError kind.
//
// Scenario (all tests): the paper rig (1280 x 1024, Mono8, the default sensor: 0.0255 DN/e-,
// 2 DN read noise) and the default cylinder scene (101.417 mm part, laser plane y = 120 mm),
// seed 7, noise_scale 1, exposure 1000 us, opened through drivers::open_camera("sim", ...).
// Limits, stated here and used below:
//   - stripe: the pixels where the clean laser layer adds more than 50 DN; on them the lit-minus-
//     dark mean equals the renderer's laser layer in DN within 3%, and the dark frame shows no
//     stripe (mean within 0.5 DN of the noise-free laser-off frame); elsewhere lit - dark has a
//     mean within 0.1 DN of 0;
//   - noise: each frame minus the noise-free frame has a mean within 0.1 DN of 0 and a standard
//     deviation within 5% of the sensor model; two frames differ in most pixels, and the mean of
//     four frames has half the noise (within 10%), so the noise is fresh for every frame;
//   - timing: none asserted. A measurement cycle's time is a printed figure (about 30 ms: four
//     1.3 Mpixel exposures in two threads; bench_sim_capture measures it); the free-run rate is
//     checked on the camera's own stamps, the skew limit is far above what load makes (the skew
//     check is tested on constructed stamps in tests/drivers/test_stereo_capture.cpp), and waits
//     are guards;
//   - faults: drop, stall, disconnect and desync each fail exactly one cycle, as kDroppedFrame,
//     kTimeout, kDisconnected and kDesync in that order, and every other cycle succeeds;
//   - the laser is off after every cycle, however it ended, and was switched on once per cycle.
//
// A moving part (speckle_pool=8, seed 7): the pool's view 0 is bit-identical to the clean view
// render_clean gives with station-sim render's speckle seed, and every view shares its ambient
// layer. On the stripe's bright pixels (unspeckled laser layer > 100 DN) the speckle residual
// (lit - dark - unspeckled layer) of two laser-on frames correlates below 0.2 when they show two
// views of the pool, and above 0.8 when they show the same view under fresh noise (frames k and
// k + 8). Measured through the pipeline (circle-axis, axis 0,1,0; 8 profiles a measurement, 16
// parts, i.e. seeds): the diameter's scatter from a pool of 8 is at most 0.6 times that from a
// pool of 1, where the 8 profiles show the same speckle, and the pool of 8's reported
// uncertainty is within 30% of its scatter.
//
// The target on request (show_scene): the next frames of both cameras equal the noise-free
// target view of render_view (scene=target, dots) within the noise limits above, and
// calib::detect_target finds all 120 points of the paper target in each; a camera opened after
// the switch shows the target at once, in its own ROI and pixel format; another station still
// shows the part; show_scene(kCylinder) brings the stripe back within the stripe limits above.
#include <unistd.h>

#include <algorithm>
#include <atomic>
#include <chrono>
#include <cmath>
#include <cstdio>
#include <ctime>
#include <limits>
#include <memory>
#include <string>
#include <thread>
#include <vector>

#include <gtest/gtest.h>
#include <opencv2/core.hpp>

#include "calib/target.h"
#include "calib/target_detect.h"
#include "drivers/error.h"
#include "drivers/laser_safety.h"
#include "drivers/registry.h"
#include "drivers/stereo_capture.h"
#include "measure/pipeline.h"
#include "sim/camera_rays.h"
#include "sim/error.h"
#include "sim/render.h"
#include "sim/rig_file.h"
#include "sim/scene_cylinder.h"
#include "sim/seed.h"
#include "sim/sensor.h"
#include "sim/sim_backend.h"
#include "sim/sim_camera.h"
#include "sim/sim_laser.h"
#include "tests/measure/rendered_trials.h"

namespace station::sim {
namespace {

using drivers::ErrorKind;
using drivers::LaserState;
using std::chrono::milliseconds;
using Clock = std::chrono::steady_clock;

constexpr double kStripeMinDn = 50.0;
constexpr double kStripeTolerance = 0.03;
constexpr double kDarkStripeMaxDn = 0.5;
constexpr double kBackgroundMeanMaxDn = 0.1;
constexpr double kNoiseMeanMaxDn = 0.1;
constexpr double kNoiseStdTolerance = 0.05;
// A guard: a frame comes in milliseconds (the first one of a camera in a second or more, and far
// more on a loaded host: it renders the scene), and one that comes after its grab gave up is
// stamped before the next trigger, so StereoCapture discards it as stale instead of pairing it.
// The injected stall costs it once.
constexpr milliseconds kGrabTimeout{10000};
// A pair's skew is the time between its two software triggers, which a loaded host stretches by
// preempting the test between them (8 ms seen, more under heavier load): not a fault injected
// here and not what these tests check, so the limit is far above what load makes.
constexpr milliseconds kMaxSkew{500};
// The moving part and the target on request (see the top of the file).
constexpr int kPool = 8;
constexpr double kSpeckleBrightDn = 100.0;
constexpr double kOtherViewMaxCorrelation = 0.2;
constexpr double kSameViewMinCorrelation = 0.8;
constexpr int kProfiles = 8;
constexpr int kParts = 16;
constexpr double kPoolScatterRatioLimit = 0.6;
constexpr double kPoolReportedTolerance = 0.3;
constexpr std::size_t kTargetPoints = 120;

drivers::BackendOptions scene_options(const std::string& faults = "") {
  drivers::BackendOptions options = {{"scene", "cylinder"}, {"seed", "7"}};
  if (!faults.empty()) options["faults"] = faults;
  return options;
}

drivers::CameraConfig camera_config(
    drivers::TriggerMode trigger = drivers::TriggerMode::kSoftware) {
  drivers::CameraConfig config;
  config.exposure_us = 1000;
  config.trigger = trigger;
  return config;
}

double ms_since(Clock::time_point t0) {
  return std::chrono::duration<double, std::milli>(Clock::now() - t0).count();
}

cv::Mat as_double(const cv::Mat& image) {
  cv::Mat out;
  image.convertTo(out, CV_64F);
  return out;
}

double masked_mean(const cv::Mat& image, const cv::Mat& mask) { return cv::mean(image, mask)[0]; }

// The pixels of a CV_64F image inside `mask`, in raster order.
std::vector<double> masked_values(const cv::Mat& image, const cv::Mat& mask) {
  std::vector<double> values;
  for (int y = 0; y < image.rows; ++y) {
    for (int x = 0; x < image.cols; ++x) {
      if (mask.at<std::uint8_t>(y, x)) values.push_back(image.at<double>(y, x));
    }
  }
  return values;
}

// Pearson's correlation of two samples of equal size.
double correlation(const std::vector<double>& a, const std::vector<double>& b) {
  const double n = static_cast<double>(a.size());
  double ma = 0, mb = 0;
  for (std::size_t i = 0; i < a.size(); ++i) ma += a[i] / n, mb += b[i] / n;
  double ab = 0, aa = 0, bb = 0;
  for (std::size_t i = 0; i < a.size(); ++i) {
    ab += (a[i] - ma) * (b[i] - mb);
    aa += (a[i] - ma) * (a[i] - ma);
    bb += (b[i] - mb) * (b[i] - mb);
  }
  return ab / std::sqrt(aa * bb);
}

// CPU time of the process (all threads), s: on a shared host, what a test's work costs.
double cpu_seconds() { return static_cast<double>(std::clock()) / CLOCKS_PER_SEC; }

// The model's standard deviation of `frame - noise_free` over the image: shot and read noise of
// each pixel's noise-free value (before rounding), and 1/12 DN^2 of rounding.
double model_noise_std(const RenderedScene& view, bool laser_on) {
  const cv::Mat mean = mean_dn(sensor_radiance(view, laser_on), view.sensor);
  const double g = view.sensor.dn_per_electron();
  const double r2 = view.sensor.read_noise_dn * view.sensor.read_noise_dn;
  return std::sqrt(g * cv::mean(mean)[0] + r2 + 1.0 / 12.0);
}

class SimBackend : public ::testing::Test {
 protected:
  static void SetUpTestSuite() { register_backend(); }

  void open(const std::string& left_faults = "", const std::string& right_faults = "",
            drivers::TriggerMode trigger = drivers::TriggerMode::kSoftware) {
    open_with(scene_options(left_faults), scene_options(right_faults), trigger);
  }

  void open_with(const drivers::BackendOptions& left, const drivers::BackendOptions& right,
                 drivers::TriggerMode trigger = drivers::TriggerMode::kSoftware) {
    left_.reset();  // The old pair's views go before the new pair's come.
    right_.reset();
    left_ = drivers::open_camera("sim", "left", left);
    right_ = drivers::open_camera("sim", "right", right);
    for (drivers::Camera* c : {left_.get(), right_.get()}) {
      c->configure(camera_config(trigger));
      c->start();
    }
  }

  drivers::StereoCaptureConfig stereo_config() const {
    drivers::StereoCaptureConfig config;
    config.grab_timeout = kGrabTimeout;
    config.max_skew = kMaxSkew;
    return config;
  }

  SimCameraDevice& sim(drivers::Camera& camera) { return dynamic_cast<SimCameraDevice&>(camera); }

  // Where the clean laser layer adds more than kStripeMinDn, for this camera.
  cv::Mat stripe_mask(drivers::Camera& camera) {
    const cv::Mat on = as_double(sim(camera).noise_free_frame(LaserState::kOn));
    const cv::Mat off = as_double(sim(camera).noise_free_frame(LaserState::kOff));
    return (on - off) > kStripeMinDn;
  }

  std::unique_ptr<drivers::Camera> left_;
  std::unique_ptr<drivers::Camera> right_;
};

TEST_F(SimBackend, LaserOnPairShowsTheStripeAndLaserOffPairDoesNot) {
  open();
  auto laser = drivers::open_laser("sim");
  drivers::StereoCapture stereo(*left_, *right_, stereo_config());
  const drivers::MeasurementFrames frames = drivers::capture_measurement(stereo, *laser);
  EXPECT_EQ(laser->state(), LaserState::kOff);

  for (int k = 0; k < 2; ++k) {
    drivers::Camera& camera = k == 0 ? *left_ : *right_;
    const drivers::Frame& lit = k == 0 ? frames.lit.left : frames.lit.right;
    const drivers::Frame& dark = k == 0 ? frames.dark.left : frames.dark.right;
    ASSERT_EQ(lit.image.size(), cv::Size(1280, 1024));
    ASSERT_EQ(lit.image.type(), CV_8UC1);
    const RenderedScene& view = sim(camera).view();
    // The renderer's clean laser layer in DN: what the stripe adds.
    const cv::Mat laser_dn = as_double(mean_dn(view.laser, view.sensor));
    const cv::Mat stripe = laser_dn > kStripeMinDn;
    const cv::Mat no_laser = laser_dn < 0.01;
    const int stripe_pixels = cv::countNonZero(stripe);
    const cv::Mat difference = as_double(lit.image) - as_double(dark.image);
    const double lit_minus_dark = masked_mean(difference, stripe);
    const double expected = masked_mean(laser_dn, stripe);
    const double dark_excess = masked_mean(
        as_double(dark.image) - as_double(sim(camera).noise_free_frame(LaserState::kOff)), stripe);
    const double background = masked_mean(difference, no_laser);
    std::printf(
        "[  FIGURES ] %s: %d stripe pixels, lit - dark %.2f DN (laser layer %.2f DN), "
        "dark frame on the stripe %+.3f DN, elsewhere lit - dark %+.4f DN\n",
        k == 0 ? "left" : "right", stripe_pixels, lit_minus_dark, expected, dark_excess,
        background);
    EXPECT_GT(stripe_pixels, 500);
    EXPECT_NEAR(lit_minus_dark, expected, kStripeTolerance * expected);
    EXPECT_LT(std::abs(dark_excess), kDarkStripeMaxDn);
    EXPECT_LT(std::abs(background), kBackgroundMeanMaxDn);
  }
  // One trigger, one frame id on each camera; the dark pair is the next trigger.
  EXPECT_EQ(frames.dark.left.frame_id, frames.lit.left.frame_id + 1);
  EXPECT_EQ(frames.dark.right.frame_id, frames.lit.right.frame_id + 1);
  // Modelled arrival (trigger + exposure): the skew is the time between the two software
  // triggers, microseconds unless the host preempts the test between them.
  EXPECT_LT(std::abs(frames.lit.skew_ns), kMaxSkew.count() * 1'000'000LL);
}

TEST_F(SimBackend, EveryFrameHasFreshNoiseOnTheSameCleanScene) {
  open();
  drivers::StereoCapture stereo(*left_, *right_, stereo_config());
  const cv::Mat noise_free = as_double(sim(*left_).noise_free_frame(LaserState::kOff));
  const double model = model_noise_std(sim(*left_).view(), false);
  std::vector<cv::Mat> frames;
  for (int i = 0; i < 4; ++i) frames.push_back(as_double(stereo.capture().left.image));
  cv::Mat sum = cv::Mat::zeros(noise_free.size(), CV_64F);
  for (const cv::Mat& f : frames) {
    cv::Scalar mean, sd;
    cv::meanStdDev(f - noise_free, mean, sd);
    std::printf("[  FIGURES ] frame - noise-free: mean %+.4f DN, std %.3f DN (model %.3f DN)\n",
                mean[0], sd[0], model);
    EXPECT_LT(std::abs(mean[0]), kNoiseMeanMaxDn);
    EXPECT_NEAR(sd[0], model, kNoiseStdTolerance * model);
    sum += f;
  }
  const cv::Mat differs = frames[0] != frames[1];
  EXPECT_GT(cv::countNonZero(differs), static_cast<int>(0.5 * differs.total()));
  cv::Scalar mean, sd;
  cv::meanStdDev(sum / 4.0 - noise_free, mean, sd);
  std::printf("[  FIGURES ] mean of 4 frames - noise-free: std %.3f DN (fresh noise: %.3f)\n",
              sd[0], model / 2.0);
  EXPECT_NEAR(sd[0], model / 2.0, 0.10 * model / 2.0);
}

TEST_F(SimBackend, MeasurementCycleTakesMilliseconds) {
  open();
  auto laser = drivers::open_laser("sim");
  drivers::StereoCapture stereo(*left_, *right_, stereo_config());
  drivers::capture_measurement(stereo, *laser);  // The first cycle starts the worker threads.
  constexpr int kCycles = 20;
  double worst_ms = 0.0;
  const auto t0 = Clock::now();
  for (int i = 0; i < kCycles; ++i) {
    const auto t = Clock::now();
    drivers::capture_measurement(stereo, *laser);
    worst_ms = std::max(worst_ms, ms_since(t));
  }
  const double mean_ms = ms_since(t0) / kCycles;
  std::printf(
      "[  FIGURES ] sim backend: %d measurement cycles (2 pairs of 1280x1024 Mono8): "
      "mean %.1f ms, worst %.1f ms, %.1f cycles/s\n",
      kCycles, mean_ms, worst_ms, 1000.0 / mean_ms);
  RecordProperty("cycle_ms", std::to_string(mean_ms));
  // Speed is a benchmark figure (bench_sim_capture); the test only checks that every cycle ran.
}

TEST_F(SimBackend, EachInjectedFaultIsItsOwnErrorAndCaptureRecovers) {
  // Faults on the right camera's 5th, 10th, 20th and 30th exposures (each capture triggers once).
  open("", "drop@5,stall@10,disconnect@20:300ms,desync@30");
  std::atomic<int> callbacks{0};
  right_->set_disconnect_callback([&](const drivers::DeviceError& e) {
    EXPECT_EQ(e.kind(), ErrorKind::kDisconnected);
    ++callbacks;
  });
  auto laser = drivers::open_laser("sim");
  auto* sim_laser = dynamic_cast<SimLaser*>(laser.get());
  ASSERT_NE(sim_laser, nullptr);
  drivers::StereoCapture stereo(*left_, *right_, stereo_config());
  const cv::Mat stripe = stripe_mask(*left_);

  std::vector<ErrorKind> errors;
  std::vector<bool> outcomes;  // Per cycle: true when it delivered both pairs.
  int good = 0, cycles = 0;
  while (sim(*right_).exposures() < 36) {
    ++cycles;
    try {
      const auto frames = drivers::capture_measurement(stereo, *laser);
      ++good;
      outcomes.push_back(true);
      // The light at each trigger: the lit pair has the stripe, the dark one does not.
      EXPECT_GT(masked_mean(as_double(frames.lit.left.image), stripe),
                masked_mean(as_double(frames.dark.left.image), stripe) + kStripeMinDn);
    } catch (const drivers::DeviceError& e) {
      errors.push_back(e.kind());
      outcomes.push_back(false);
      std::printf("[  FAULT   ] cycle %d, right exposure %llu: %s: %s\n", cycles,
                  static_cast<unsigned long long>(sim(*right_).exposures()),
                  std::string(drivers::to_string(e.kind())).c_str(), e.what());
      if (e.kind() == ErrorKind::kDisconnected) stereo.reconnect(milliseconds(2000));
    }
    // However the cycle ended, the laser is off, in the record and in the light.
    ASSERT_EQ(laser->state(), LaserState::kOff);
    ASSERT_EQ(sim_laser->light()->state(), LaserState::kOff);
  }
  const std::vector<ErrorKind> expected = {ErrorKind::kDroppedFrame, ErrorKind::kTimeout,
                                           ErrorKind::kDisconnected, ErrorKind::kDesync};
  EXPECT_EQ(errors, expected);
  EXPECT_EQ(good, cycles - 4);
  // Each fault fails one cycle; the cycle after it is good again.
  for (size_t i = 0; i < outcomes.size(); ++i) {
    if (!outcomes[i]) {
      ASSERT_LT(i + 1, outcomes.size()) << "the last cycle failed";
      EXPECT_TRUE(outcomes[i + 1]) << "cycle " << i + 2 << " did not recover";
    }
  }
  EXPECT_EQ(callbacks.load(), 1);
  const auto stats = right_->statistics();
  EXPECT_EQ(stats.failed, 1u);
  EXPECT_EQ(stats.timeouts, 1u);
  EXPECT_EQ(stats.reconnects, 1u);
  EXPECT_EQ(stereo.statistics().desyncs, 1u);

  // The record: one on per cycle, each followed by an off before the next on, off at the end.
  const auto events = sim_laser->events();
  ASSERT_FALSE(events.empty());
  int ons = 0;
  bool lit = false;
  for (const auto& e : events) {
    if (e.state == LaserState::kOn) {
      EXPECT_FALSE(lit) << "switched on twice without an off";
      lit = true;
      ++ons;
    } else {
      lit = false;
    }
  }
  EXPECT_FALSE(lit);
  EXPECT_EQ(ons, cycles);
}

TEST_F(SimBackend, HardwareTriggerComesFromTheSimTriggerOutput) {
  open("", "", drivers::TriggerMode::kHardware);
  auto output = drivers::open_trigger_output("sim");
  drivers::StereoCaptureConfig config = stereo_config();
  config.trigger = drivers::StereoTrigger::kHardware;
  config.trigger_output = output.get();
  drivers::StereoCapture stereo(*left_, *right_, config);
  std::uint64_t last_id = 0;
  for (int i = 0; i < 5; ++i) {
    const drivers::StereoPair pair = stereo.capture();
    EXPECT_EQ(pair.left.frame_id, pair.right.frame_id);
    EXPECT_EQ(pair.skew_ns, 0);  // One edge triggers both.
    if (i > 0) {
      EXPECT_EQ(pair.left.frame_id, last_id + 1);
    }
    last_id = pair.left.frame_id;
  }
  // A software trigger does nothing to a camera waiting for its line.
  left_->software_trigger();
  EXPECT_THROW(
      {
        try {
          left_->grab(milliseconds(100));
        } catch (const drivers::DeviceError& e) {
          EXPECT_EQ(e.kind(), ErrorKind::kTimeout);
          throw;
        }
      },
      drivers::DeviceError);
}

TEST_F(SimBackend, FreeRunStreamsAtTheConfiguredRate) {
  auto options = scene_options();
  options["fps"] = "50";
  auto camera = drivers::open_camera("sim", "left", options);
  drivers::CameraConfig config = camera_config(drivers::TriggerMode::kFreeRun);
  config.roi = {100, 200, 320, 240};  // A small ROI keeps the exposures cheap.
  camera->configure(config);
  EXPECT_EQ(camera->frame_size(), cv::Size(320, 240));
  camera->start();
  std::vector<drivers::Frame> frames;
  constexpr std::int64_t kPeriodNs = 20'000'000;
  for (int i = 0; i < 21; ++i) frames.push_back(camera->grab(kGrabTimeout));
  const double period_ms = (frames.back().host_timestamp_ns - frames.front().host_timestamp_ns) /
                           static_cast<double>(frames.size() - 1) / 1e6;
  std::printf("[  FIGURES ] free run at 50 fps: mean period %.2f ms\n", period_ms);
  // The stamps are the camera's exposure ticks (sim/sim_camera.cpp), not when a loaded host got
  // round to a frame: frames are a whole number of 20 ms periods apart, one per frame id, or
  // further where the camera skipped ticks after falling more than two periods behind; never
  // closer. A frame the test was too slow to take (an underrun) leaves a gap in the ids.
  std::int64_t shortest_ns = std::numeric_limits<std::int64_t>::max();
  for (size_t i = 1; i < frames.size(); ++i) {
    ASSERT_GT(frames[i].frame_id, frames[i - 1].frame_id);
    const auto ids = static_cast<std::int64_t>(frames[i].frame_id - frames[i - 1].frame_id);
    const std::int64_t step_ns = frames[i].host_timestamp_ns - frames[i - 1].host_timestamp_ns;
    EXPECT_GE(step_ns, ids * kPeriodNs - 1000) << "frame " << i << " came faster than 50 fps";
    if (ids == 1) shortest_ns = std::min(shortest_ns, step_ns);
  }
  // Twenty frames, each more than two periods late, is not load but a wrong rate.
  EXPECT_NEAR(static_cast<double>(shortest_ns), static_cast<double>(kPeriodNs), 1000.0);
  EXPECT_EQ(frames[0].image.size(), cv::Size(320, 240));
}

TEST_F(SimBackend, ReconnectWaitsForTheCameraAndRestartsItsCounters) {
  open();
  std::atomic<int> callbacks{0};
  right_->set_disconnect_callback([&](const drivers::DeviceError&) { ++callbacks; });
  drivers::StereoCapture stereo(*left_, *right_, stereo_config());
  for (int i = 0; i < 3; ++i) stereo.capture();
  sim(*right_).unplug(milliseconds(600));
  sim(*right_).unplug(milliseconds(600));  // Already gone: no second callback.
  EXPECT_TRUE(right_->disconnected());
  EXPECT_EQ(callbacks.load(), 1);
  try {
    stereo.capture();
    FAIL() << "captured from a disconnected camera";
  } catch (const drivers::DeviceError& e) {
    EXPECT_EQ(e.kind(), ErrorKind::kDisconnected);
  }
  EXPECT_THROW(right_->software_trigger(), drivers::DeviceError);
  // Too early: the camera is still gone at the deadline.
  const auto t0 = Clock::now();
  try {
    right_->reconnect(milliseconds(100));
    FAIL() << "reconnected to a camera that is still gone";
  } catch (const drivers::DeviceError& e) {
    EXPECT_EQ(e.kind(), ErrorKind::kDisconnected);
  }
  // It waited until its deadline, and gave up then: still gone, where waiting for the camera
  // (600 ms) would have reconnected. The upper bound is only a guard against a hang.
  EXPECT_GE(ms_since(t0), 95.0);
  EXPECT_LT(ms_since(t0), 10000.0);
  EXPECT_TRUE(right_->disconnected());
  stereo.reconnect(milliseconds(2000));
  EXPECT_FALSE(right_->disconnected());
  const drivers::StereoPair pair = stereo.capture();
  EXPECT_EQ(pair.right.frame_id, 1u);  // A power-cycled camera counts from 1 again.
  EXPECT_EQ(right_->statistics().reconnects, 1u);
  sim(*right_).unplug(milliseconds(0));
  EXPECT_EQ(callbacks.load(), 2);  // Once per connection.
}

TEST_F(SimBackend, OptionsAndFaultsAreChecked) {
  const auto faults =
      parse_faults("drop@5,stall@10,disconnect@20:500ms,desync@30,disconnect@40:2s,blind@50");
  ASSERT_EQ(faults.size(), 6u);
  EXPECT_EQ(faults[5].kind, FaultKind::kBlind);
  EXPECT_EQ(faults[5].frame, 50u);
  EXPECT_EQ(faults[2].kind, FaultKind::kDisconnect);
  EXPECT_EQ(faults[2].down, milliseconds(500));
  EXPECT_EQ(faults[4].down, milliseconds(2000));
  EXPECT_EQ(to_string(faults),
            "drop@5,stall@10,disconnect@20:500ms,desync@30,disconnect@40:2000ms,blind@50");
  for (const char* bad : {"drop", "explode@3", "drop@0", "drop@x", "stall@4:10ms", "disconnect@2:y",
                          "blind@3:10ms"}) {
    try {
      parse_faults(bad);
      ADD_FAILURE() << "accepted " << bad;
    } catch (const drivers::DeviceError& e) {
      EXPECT_EQ(e.kind(), ErrorKind::kConfig) << bad;
    }
  }
  try {
    drivers::open_camera("sim", "middle");
    ADD_FAILURE() << "opened a third camera";
  } catch (const drivers::DeviceError& e) {
    EXPECT_EQ(e.kind(), ErrorKind::kNotFound);
  }
  try {
    drivers::open_camera("sim", "left", {{"sceen", "target"}});
    ADD_FAILURE() << "accepted a misspelt option";
  } catch (const drivers::DeviceError& e) {
    EXPECT_EQ(e.kind(), ErrorKind::kConfig);
    EXPECT_NE(std::string(e.what()).find("sceen"), std::string::npos) << e.what();
  }
  try {
    drivers::open_camera("sim", "left", {{"rig", "/nonexistent/rig.yaml"}});
    ADD_FAILURE() << "opened a camera of a rig file that does not exist";
  } catch (const drivers::DeviceError& e) {
    EXPECT_EQ(e.kind(), ErrorKind::kConfig);
    EXPECT_NE(std::string(e.what()).find("/nonexistent/rig.yaml"), std::string::npos) << e.what();
  }
  auto camera = drivers::open_camera("sim", "left", scene_options());
  drivers::CameraConfig config = camera_config();
  config.roi = {0, 0, 2048, 2048};
  try {
    camera->configure(config);
    ADD_FAILURE() << "accepted an ROI larger than the sensor";
  } catch (const drivers::DeviceError& e) {
    EXPECT_EQ(e.kind(), ErrorKind::kConfig);
    EXPECT_NE(std::string(e.what()).find("1280x1024"), std::string::npos) << e.what();
  }
  // Mono16: the same scene on a 16-bit scale.
  config = camera_config();
  config.pixel_format = drivers::PixelFormat::kMono16;
  camera->configure(config);
  camera->start();
  camera->software_trigger();
  const drivers::Frame frame = camera->grab(kGrabTimeout);
  EXPECT_EQ(frame.image.type(), CV_16UC1);
  EXPECT_NEAR(cv::mean(frame.image)[0] / 257.0,
              cv::mean(sim(*camera).view().ambient)[0] * 1000 * 0.0255, 0.2);
}

TEST_F(SimBackend, SimLaserMirrorsItsStateIntoTheStateFile) {
  const std::string path = ::testing::TempDir() + "/sim-laser-" + std::to_string(getpid());
  {
    auto laser = drivers::open_laser("sim:station=file-test,state_file=" + path);
    EXPECT_EQ(read_laser_state_file(path), LaserState::kOff);
    laser->on();
    EXPECT_EQ(read_laser_state_file(path), LaserState::kOn);
    laser->off();
    EXPECT_EQ(read_laser_state_file(path), LaserState::kOff);
    laser->on();
    // The process-wide safety (signals, exit) clears the light and the file too.
    drivers::switch_off_all_lasers();
    EXPECT_EQ(read_laser_state_file(path), LaserState::kOff);
    EXPECT_EQ(dynamic_cast<SimLaser&>(*laser).light()->state(), LaserState::kOff);
    laser->on();
  }
  EXPECT_EQ(read_laser_state_file(path), LaserState::kOff);  // Off once the laser is gone.
  EXPECT_EQ(read_laser_state_file(path + ".missing"), LaserState::kOff);
  unlink(path.c_str());
  try {
    drivers::open_laser("sim:colour=red");
    ADD_FAILURE() << "accepted an unknown laser option";
  } catch (const drivers::DeviceError& e) {
    EXPECT_EQ(e.kind(), ErrorKind::kConfig);
  }
}

TEST(SpecklePool, ViewZeroIsTheStaticPartsViewAndTheViewsShareTheAmbient) {
  SimSceneSpec spec;
  spec.seed = 7;
  spec.speckle_pool = kPool;
  const SimRig rig = default_rig();
  // The clean view as station-sim render makes it, and as the sim camera showed it before pools.
  const RenderedScene reference =
      render_clean(CameraRays(rig.left.camera), rig.left.sensor,
                   CylinderScene(default_cylinder_scene()), derive_seed(7, "speckle/left"));
  ViewCache cache;
  double cpu0 = cpu_seconds();
  const auto pool = cache.get(spec, "left");
  const double pool_cpu_s = cpu_seconds() - cpu0;
  // Another part of the same geometry: the cached unspeckled render, speckled afresh.
  SimSceneSpec next = spec;
  next.seed = 8;
  cpu0 = cpu_seconds();
  const auto next_pool = cache.get(next, "left");
  const double speckle_cpu_s = cpu_seconds() - cpu0;
  std::printf(
      "[  FIGURES ] pool of %d views, one camera: %.2f s of CPU rendered, %.2f s from a cached "
      "render\n",
      kPool, pool_cpu_s, speckle_cpu_s);
  EXPECT_EQ(next_pool->views[0].ambient.data, pool->views[0].ambient.data);
  EXPECT_GT(cv::norm(next_pool->views[0].laser, pool->views[0].laser, cv::NORM_INF), 1.0);
  ASSERT_EQ(pool->views.size(), static_cast<std::size_t>(kPool));
  EXPECT_EQ(cv::norm(pool->views[0].laser, reference.laser, cv::NORM_INF), 0.0);
  EXPECT_EQ(cv::norm(pool->views[0].ambient, reference.ambient, cv::NORM_INF), 0.0);
  const auto single = render_view(spec, "left");
  EXPECT_EQ(cv::norm(single->laser, reference.laser, cv::NORM_INF), 0.0);
  EXPECT_EQ(cv::norm(single->ambient, reference.ambient, cv::NORM_INF), 0.0);
  for (int k = 1; k < kPool; ++k) {
    EXPECT_EQ(pool->views[k].ambient.data, pool->views[0].ambient.data) << "view " << k;
    EXPECT_GT(cv::norm(pool->views[k].laser, pool->views[0].laser, cv::NORM_INF), 1.0)
        << "view " << k << " has the speckle of view 0";
  }
  EXPECT_EQ(&pool->view(kPool + 3), &pool->views[3]);

  // Cached by pool size: the same pool again; a pool of one is made from the cached render.
  EXPECT_EQ(cache.get(spec, "left"), pool);
  spec.speckle_pool = 1;
  const auto one = cache.get(spec, "left");
  ASSERT_EQ(one->views.size(), 1u);
  EXPECT_NE(one, pool);
  EXPECT_EQ(cv::norm(one->views[0].laser, reference.laser, cv::NORM_INF), 0.0);
  EXPECT_EQ(one->views[0].ambient.data, pool->views[0].ambient.data);
  // The target has no laser, hence one view whatever the pool.
  RenderedScene no_laser = reference;
  no_laser.laser = cv::Mat();
  spec.speckle_pool = kPool;
  EXPECT_EQ(speckle_views(no_laser, spec, "left")->views.size(), 1u);

  spec.speckle_pool = 0;
  EXPECT_THROW(speckle_views(reference, spec, "left"), SimError);
  register_backend();
  for (const char* bad : {"0", "65", "eight"}) {
    try {
      drivers::open_camera("sim", "left", {{"speckle_pool", bad}});
      ADD_FAILURE() << "accepted speckle_pool=" << bad;
    } catch (const drivers::DeviceError& e) {
      EXPECT_EQ(e.kind(), ErrorKind::kConfig);
      EXPECT_NE(std::string(e.what()).find("speckle_pool"), std::string::npos) << e.what();
    }
  }
}

TEST_F(SimBackend, LaserOnFramesCycleThroughThePoolsSpeckle) {
  drivers::BackendOptions options = scene_options();
  options["speckle_pool"] = std::to_string(kPool);
  options["station"] = "pool";
  open_with(options, options);
  auto laser = drivers::open_laser("sim:station=pool");
  drivers::StereoCapture stereo(*left_, *right_, stereo_config());
  std::vector<drivers::MeasurementFrames> cycles;
  for (int i = 0; i < 2 * kPool; ++i) {
    cycles.push_back(drivers::capture_measurement(stereo, *laser));
  }
  EXPECT_EQ(sim(*left_).laser_exposures(), 2u * kPool);
  EXPECT_EQ(sim(*right_).laser_exposures(), 2u * kPool);

  for (int c = 0; c < 2; ++c) {
    SimCameraDevice& camera = sim(c == 0 ? *left_ : *right_);
    const std::string name = c == 0 ? "left" : "right";
    // What the stripe adds before speckle: the residual lit - dark - layer is speckle and noise.
    const auto unspeckled = render_unspeckled(camera.options().scene, name);
    const cv::Mat layer = as_double(mean_dn(unspeckled->laser, camera.view().sensor));
    const cv::Mat bright = layer > kSpeckleBrightDn;
    std::vector<std::vector<double>> residual;
    for (const auto& f : cycles) {
      const cv::Mat lit = as_double(c == 0 ? f.lit.left.image : f.lit.right.image);
      const cv::Mat dark = as_double(c == 0 ? f.dark.left.image : f.dark.right.image);
      residual.push_back(masked_values(lit - dark - layer, bright));
    }
    double other_max = 0.0, same_min = 1.0;
    for (int j = 0; j < kPool; ++j) {
      for (int k = j + 1; k < kPool; ++k) {
        other_max = std::max(other_max, std::abs(correlation(residual[j], residual[k])));
      }
      same_min = std::min(same_min, correlation(residual[j], residual[j + kPool]));
    }
    std::printf(
        "[  FIGURES ] %s, pool of %d: %d bright stripe pixels; speckle residual correlation "
        "between views at most %.3f, frames k and k+%d at least %.3f\n",
        name.c_str(), kPool, cv::countNonZero(bright), other_max, kPool, same_min);
    EXPECT_GT(cv::countNonZero(bright), 300);
    EXPECT_LT(other_max, kOtherViewMaxCorrelation);
    EXPECT_GT(same_min, kSameViewMinCorrelation);
  }
}

TEST_F(SimBackend, ProfilesFromAPoolAverageTheSpeckleDown) {
  const SimRig rig = default_rig();
  const double diameter_mm = default_cylinder_scene().part.diameter_mm;
  measure::Pipeline pipeline(measure::trials::rendered_options(measure::FitModel::kCircleAxis));
  const int pools[2] = {1, kPool};
  std::vector<double> err[2], unc[2];
  const auto t0 = Clock::now();
  const double cpu0 = cpu_seconds();
  for (int part = 0; part < kParts; ++part) {
    for (int p = 0; p < 2; ++p) {
      // Each part is a seed of its own: its own speckle, as another part on the line.
      const drivers::BackendOptions options = {{"scene", "cylinder"},
                                               {"seed", std::to_string(100 + part)},
                                               {"speckle_pool", std::to_string(pools[p])},
                                               {"station", "profiles"}};
      open_with(options, options);
      auto laser = drivers::open_laser("sim:station=profiles");
      drivers::StereoCapture stereo(*left_, *right_, stereo_config());
      // Each profile with its own dark pair: a dark pair shared by all would add the same
      // noise to each, which does not average down.
      std::vector<measure::StereoFrames> frames;
      for (int i = 0; i < kProfiles; ++i) {
        const drivers::MeasurementFrames f = drivers::capture_measurement(stereo, *laser);
        frames.push_back(
            {f.lit.left.image, f.lit.right.image, f.dark.left.image, f.dark.right.image});
      }
      const measure::Result r =
          pipeline.measure_profiles(rig.left.camera, rig.right.camera, frames);
      ASSERT_TRUE(r.valid()) << "part " << part << ", pool " << pools[p] << ": " << r.reason;
      EXPECT_EQ(r.n_profiles, kProfiles);
      err[p].push_back(r.diameter_mm - diameter_mm);
      unc[p].push_back(r.uncertainty_mm);
    }
  }
  const measure::trials::Stats st[2] = {measure::trials::summarise(err[0], unc[0]),
                                        measure::trials::summarise(err[1], unc[1])};
  for (int p = 0; p < 2; ++p) {
    std::printf(
        "[  FIGURES ] %d profiles from a pool of %d, %d parts: circle-axis mean error %+.4f mm, "
        "sigma %.4f mm, reported %.4f mm\n",
        kProfiles, pools[p], st[p].n, st[p].mean, st[p].sigma, st[p].reported);
  }
  const double ratio = st[1].sigma / st[0].sigma;
  std::printf(
      "[  FIGURES ] sigma ratio pool %d / pool 1: %.2f (limit %.2f); reported / sigma %.2f and "
      "%.2f; %.1f s, %.1f s of CPU\n",
      kPool, ratio, kPoolScatterRatioLimit, st[0].ratio(), st[1].ratio(), ms_since(t0) / 1000.0,
      cpu_seconds() - cpu0);
  ASSERT_EQ(st[0].n, kParts);
  ASSERT_EQ(st[1].n, kParts);
  EXPECT_LE(ratio, kPoolScatterRatioLimit);
  // With fresh speckle in each profile the fit's reported uncertainty is honest again; a static
  // part's profiles look independent to the fit and are not, so it reports too little.
  EXPECT_NEAR(st[1].ratio(), 1.0, kPoolReportedTolerance);
}

TEST_F(SimBackend, ShowSceneShowsTheTargetUntilThePartComesBack) {
  drivers::BackendOptions options = scene_options();
  options["station"] = "calib";
  open_with(options, options);
  auto laser = drivers::open_laser("sim:station=calib");
  drivers::StereoCapture stereo(*left_, *right_, stereo_config());
  EXPECT_EQ(shown_scene("calib"), SceneKind::kCylinder);

  auto t0 = Clock::now();
  const double cpu0 = cpu_seconds();
  show_scene("calib", SceneKind::kTarget);
  const double first_ms = ms_since(t0);
  const double first_cpu_s = cpu_seconds() - cpu0;
  EXPECT_EQ(shown_scene("calib"), SceneKind::kTarget);
  EXPECT_EQ(shown_scene("calib-other"), SceneKind::kCylinder);
  EXPECT_EQ(sim(*left_).shown_scene(), SceneKind::kTarget);

  // The laser stays off, as stationctl calibrate captures the target.
  const drivers::StereoPair pair = stereo.capture();
  const calib::Target target = calib::paper_target(calib::TargetFeature::kDots);
  SimSceneSpec target_spec;
  target_spec.scene = SceneKind::kTarget;
  std::shared_ptr<const RenderedScene> reference[2];
  for (int c = 0; c < 2; ++c) {
    const std::string name = c == 0 ? "left" : "right";
    reference[c] = render_view(target_spec, name);
    const cv::Mat noise_free =
        as_double(expose(*reference[c], 0, {.noise_scale = 0.0, .laser_on = false}));
    const cv::Mat& image = c == 0 ? pair.left.image : pair.right.image;
    cv::Scalar mean, sd;
    cv::meanStdDev(as_double(image) - noise_free, mean, sd);
    const double model = model_noise_std(*reference[c], false);
    const calib::DetectionResult detection = calib::detect_target(image, target);
    std::printf(
        "[  FIGURES ] %s target frame - noise-free target view: mean %+.4f DN, std %.3f DN "
        "(model %.3f DN); %zu points detected\n",
        name.c_str(), mean[0], sd[0], model, detection.points.size());
    EXPECT_LT(std::abs(mean[0]), kNoiseMeanMaxDn);
    EXPECT_NEAR(sd[0], model, kNoiseStdTolerance * model);
    EXPECT_EQ(detection.points.size(), kTargetPoints);
  }

  // Another station still shows the part.
  drivers::BackendOptions other_options = scene_options();
  other_options["station"] = "calib-other";
  auto other = drivers::open_camera("sim", "left", other_options);
  other->configure(camera_config());
  other->start();
  other->software_trigger();
  {
    const cv::Mat frame = as_double(other->grab(kGrabTimeout).image);
    const cv::Mat part =
        as_double(expose(sim(*other).view(), 0, {.noise_scale = 0.0, .laser_on = false}));
    EXPECT_LT(std::abs(cv::mean(frame - part)[0]), kNoiseMeanMaxDn);
  }

  // A camera opened while the station shows the target shows it at once, in its ROI and format.
  auto late = drivers::open_camera("sim", "right", options);
  drivers::CameraConfig config = camera_config();
  config.roi = {320, 256, 640, 512};
  config.pixel_format = drivers::PixelFormat::kMono16;
  late->configure(config);
  EXPECT_EQ(sim(*late).shown_scene(), SceneKind::kTarget);
  late->start();
  late->software_trigger();
  {
    const drivers::Frame frame = late->grab(kGrabTimeout);
    ASSERT_EQ(frame.image.size(), cv::Size(640, 512));
    ASSERT_EQ(frame.image.type(), CV_16UC1);
    SensorModel sensor16 = reference[1]->sensor;
    sensor16.bit_depth = 16;
    sensor16.read_noise_dn = reference[1]->sensor.read_noise_dn * 65535.0 / 255.0;
    const cv::Mat radiance = reference[1]->ambient(cv::Rect(320, 256, 640, 512));
    const cv::Mat noise_free = as_double(expose_radiance(radiance, sensor16, 0, 0.0));
    cv::Scalar mean, sd;
    cv::meanStdDev(as_double(frame.image) - noise_free, mean, sd);
    const double g = sensor16.dn_per_electron();
    const double model = std::sqrt(g * cv::mean(mean_dn(radiance, sensor16))[0] +
                                   sensor16.read_noise_dn * sensor16.read_noise_dn + 1.0 / 12.0);
    std::printf(
        "[  FIGURES ] camera opened on the target, 640x512 Mono16: frame - noise-free mean "
        "%+.2f DN, std %.1f DN (model %.1f DN)\n",
        mean[0], sd[0], model);
    EXPECT_LT(std::abs(mean[0]), 257.0 * kNoiseMeanMaxDn);
    EXPECT_NEAR(sd[0], model, kNoiseStdTolerance * model);
  }
  late.reset();

  // The part again: the stripe is back, the dark frames show the part's background.
  t0 = Clock::now();
  show_scene("calib", SceneKind::kCylinder);
  const double back_ms = ms_since(t0);
  EXPECT_EQ(shown_scene("calib"), SceneKind::kCylinder);
  const drivers::MeasurementFrames frames = drivers::capture_measurement(stereo, *laser);
  for (int c = 0; c < 2; ++c) {
    const RenderedScene& view = sim(c == 0 ? *left_ : *right_).view();
    const cv::Mat laser_dn = as_double(mean_dn(view.laser, view.sensor));
    const cv::Mat stripe = laser_dn > kStripeMinDn;
    const cv::Mat lit = as_double(c == 0 ? frames.lit.left.image : frames.lit.right.image);
    const cv::Mat dark = as_double(c == 0 ? frames.dark.left.image : frames.dark.right.image);
    const double expected = masked_mean(laser_dn, stripe);
    EXPECT_NEAR(masked_mean(lit - dark, stripe), expected, kStripeTolerance * expected);
    const cv::Mat part = as_double(expose(view, 0, {.noise_scale = 0.0, .laser_on = false}));
    EXPECT_LT(std::abs(cv::mean(dark - part)[0]), kNoiseMeanMaxDn);
  }

  // The target again: kept from the first time, so nothing is rendered.
  const auto target_views = sim(*left_).views(SceneKind::kTarget);
  t0 = Clock::now();
  show_scene("calib", SceneKind::kTarget);
  const double again_ms = ms_since(t0);
  EXPECT_EQ(sim(*left_).views(SceneKind::kTarget), target_views);
  show_scene("calib", SceneKind::kCylinder);
  std::printf(
      "[  FIGURES ] show_scene: target first %.0f ms (both cameras render it, %.2f s of CPU), "
      "part again %.1f ms, target again %.1f ms\n",
      first_ms, first_cpu_s, back_ms, again_ms);
}

}  // namespace
}  // namespace station::sim

// Frames without a stripe (noise, a lamp, blank, saturated) end in bounded time: no polyline, or
// the error of the cap they passed.
//
// Scenario: 1280 x 1024 frames, the station's cameras' size: uniform noise over the whole 8-bit
// and 16-bit range, Gaussian noise (40 +- 10 DN), a lamp (a smooth blob peaking at 250 DN, 200 px
// sigma), blank and saturated frames; each without a laser-off frame (one image given as both
// cameras), by Steger and by the column method, with the default options. Limits: each extraction
// under 20 s of the process's CPU time (not wall time, which a loaded host stretches; OpenCV's
// worker threads are in the process's time too). Normal figures, for scale: a rendered cylinder
// frame takes 1 to 5 ms once the buffers exist and gives about 330 candidates and 3 to 5 linked
// polylines; these frames take 0.05 to 0.5 s (the filtering of a frame lit all over) on 2 busy
// cores. Before the caps, uniform noise ran for 178 s and a 16-bit frame for 241 s.
#include <time.h>

#include <chrono>
#include <cmath>
#include <cstdio>
#include <functional>
#include <string>

#include <gmock/gmock.h>
#include <gtest/gtest.h>
#include <opencv2/core.hpp>

#include "measure/error.h"
#include "measure/pipeline.h"
#include "measure/stripe.h"
#include "measure/stripe_columns.h"
#include "measure/stripe_steger.h"
#include "sim/render.h"
#include "sim/rig_file.h"
#include "sim/scene_cylinder.h"
#include "sim/seed.h"
#include "tests/measure/rendered_trials.h"

namespace station::measure {
namespace {

using ::testing::HasSubstr;

constexpr double kMaxSeconds = 20.0;
const cv::Size kSize(1280, 1024);

cv::Mat uniform_noise(int type, std::uint64_t seed) {
  cv::Mat m(kSize, type);
  cv::RNG rng(seed);
  rng.fill(m, cv::RNG::UNIFORM, 0, type == CV_8U ? 256 : 65536);
  return m;
}

cv::Mat gaussian_noise() {
  cv::Mat m(kSize, CV_8U);
  cv::RNG rng(3);
  rng.fill(m, cv::RNG::NORMAL, 40, 10);
  return m;
}

cv::Mat lamp() {
  cv::Mat f(kSize, CV_32F);
  for (int y = 0; y < kSize.height; ++y) {
    for (int x = 0; x < kSize.width; ++x) {
      const double d2 = (x - 640.0) * (x - 640.0) + (y - 512.0) * (y - 512.0);
      f.at<float>(y, x) = static_cast<float>(250.0 * std::exp(-d2 / (2.0 * 200.0 * 200.0)));
    }
  }
  cv::Mat noise(kSize, CV_32F);
  cv::RNG(4).fill(noise, cv::RNG::NORMAL, 0.0, 2.0);
  cv::Mat out;
  cv::Mat(f + noise).convertTo(out, CV_8U);
  return out;
}

// CPU time of all of this process's threads: the work done, whatever else the host runs.
double cpu_seconds() {
  timespec t{};
  clock_gettime(CLOCK_PROCESS_CPUTIME_ID, &t);
  return static_cast<double>(t.tv_sec) + 1e-9 * static_cast<double>(t.tv_nsec);
}

struct Outcome {
  double seconds = 0.0;      // wall time, a figure
  double cpu_seconds = 0.0;  // what the limit is on
  int polylines = 0;
  std::string error;  // empty: no cap was passed
};

template <typename Extractor>
Outcome run(const cv::Mat& image, const StripeOptions& options) {
  Extractor extractor(options);
  Polylines lines;
  Outcome o;
  const auto start = std::chrono::steady_clock::now();
  const double cpu_start = cpu_seconds();
  try {
    extractor.extract(image, cv::Mat(), &lines);
  } catch (const MeasureError& e) {
    o.error = e.what();
  }
  o.cpu_seconds = cpu_seconds() - cpu_start;
  o.seconds = std::chrono::duration<double>(std::chrono::steady_clock::now() - start).count();
  o.polylines = lines.size();
  const StripeStats& s = extractor.stats();
  std::printf("  %-7s %6.3f s (CPU %.3f s), %d candidates, %d linked, %d polylines%s%s\n",
              to_string(options.method).data(), o.seconds, o.cpu_seconds, s.candidates,
              s.linked_polylines, o.polylines, o.error.empty() ? "" : "; ", o.error.c_str());
  return o;
}

// Either nothing that looks like a stripe, or the error of a cap, naming it; in bounded time.
void expect_bounded(const char* what, const cv::Mat& image, StripeMethod method) {
  StripeOptions options;
  options.method = method;
  std::printf("%s\n", what);
  const Outcome o = method == StripeMethod::kSteger ? run<StegerExtractor>(image, options)
                                                    : run<ColumnExtractor>(image, options);
  EXPECT_LT(o.cpu_seconds, kMaxSeconds) << what;
  if (o.error.empty()) {
    EXPECT_EQ(o.polylines, 0) << what;
  } else {
    EXPECT_EQ(o.polylines, 0) << what << ": a partial result beside the error";
    EXPECT_THAT(o.error, ::testing::AnyOf(HasSubstr("more than max_candidates"),
                                          HasSubstr("more than max_linked_polylines"),
                                          HasSubstr("more than max_join_candidates")))
        << what;
    EXPECT_THAT(o.error, HasSubstr("check the laser-off frame")) << what;
  }
}

class Bounds : public ::testing::TestWithParam<StripeMethod> {};

TEST_P(Bounds, UniformNoise8Bit) {
  expect_bounded("uniform 8-bit noise", uniform_noise(CV_8U, 1), GetParam());
}

TEST_P(Bounds, UniformNoise16Bit) {
  expect_bounded("uniform 16-bit noise", uniform_noise(CV_16U, 2), GetParam());
}

TEST_P(Bounds, GaussianNoise) { expect_bounded("Gaussian noise", gaussian_noise(), GetParam()); }

TEST_P(Bounds, Lamp) { expect_bounded("lamp", lamp(), GetParam()); }

TEST_P(Bounds, Blank) {
  expect_bounded("blank", cv::Mat::zeros(kSize, CV_8U), GetParam());
  expect_bounded("blank 16-bit", cv::Mat::zeros(kSize, CV_16U), GetParam());
}

TEST_P(Bounds, Saturated) {
  expect_bounded("saturated", cv::Mat(kSize, CV_8U, cv::Scalar(255)), GetParam());
  expect_bounded("saturated 16-bit", cv::Mat(kSize, CV_16U, cv::Scalar(65535)), GetParam());
}

INSTANTIATE_TEST_SUITE_P(Methods, Bounds,
                         ::testing::Values(StripeMethod::kSteger, StripeMethod::kColumns),
                         [](const auto& info) { return std::string(to_string(info.param)); });

// Noise and an 8-bit frame scaled to 16 bits through the whole pipeline: an invalid result with
// the cap's reason, in bounded time, and the same pipeline measures a real pair afterwards.
TEST(Bounds, ThePipelineTurnsACapIntoAnInvalidResult) {
  const sim::SimRig rig = sim::default_rig();
  Pipeline pipeline(trials::rendered_options(FitModel::kEllipse));
  const cv::Mat noise = uniform_noise(CV_8U, 5);
  const auto start = std::chrono::steady_clock::now();
  const double cpu_start = cpu_seconds();
  const Result r = pipeline.measure_pair(rig.left.camera, rig.right.camera, noise, noise);
  const double cpu = cpu_seconds() - cpu_start;
  const double seconds =
      std::chrono::duration<double>(std::chrono::steady_clock::now() - start).count();
  std::printf("noise as both cameras: %.3f s (CPU %.3f s), %s\n", seconds, cpu, r.reason.c_str());
  EXPECT_FALSE(r.valid());
  EXPECT_THAT(r.reason, HasSubstr("max_candidates"));
  EXPECT_LT(cpu, kMaxSeconds);

  const sim::CylinderScene scene(sim::default_cylinder_scene());
  cv::Mat on[2], off[2];
  const sim::SimCamera* cams[2] = {&rig.left, &rig.right};
  for (int k = 0; k < 2; ++k) {
    const sim::RenderedScene clean =
        sim::render_clean(sim::CameraRays(cams[k]->camera), cams[k]->sensor, scene, 11 + k);
    sim::ExposeOptions o;
    on[k] = sim::expose(clean, 21 + k, o);
    o.laser_on = false;
    off[k] = sim::expose(clean, 31 + k, o);
  }
  const Result good =
      pipeline.measure_pair(rig.left.camera, rig.right.camera, on[0], on[1], off[0], off[1]);
  EXPECT_TRUE(good.valid()) << good.reason;
}

// Each cap names itself, its value and what to do, on a frame with a real stripe.
TEST(Caps, EachCapNamesItselfAndItsValue) {
  const sim::SimRig rig = sim::default_rig();
  const sim::CylinderScene scene(sim::default_cylinder_scene());
  const sim::RenderedScene clean =
      sim::render_clean(sim::CameraRays(rig.left.camera), rig.left.sensor, scene, 12);
  sim::ExposeOptions o;
  const cv::Mat on = sim::expose(clean, 22, o);
  o.laser_on = false;
  const cv::Mat off = sim::expose(clean, 32, o);

  StripeOptions defaults;
  StegerExtractor normal(defaults);
  Polylines lines;
  normal.extract(on, off, &lines);
  const StripeStats s = normal.stats();
  std::printf("normal frame: %d candidates, %d linked polylines, %d joined, %d points\n",
              s.candidates, s.linked_polylines, s.joined, s.points);
  // The defaults' margins, as stripe_options.h states them.
  EXPECT_LT(s.candidates * 60, defaults.max_candidates);
  EXPECT_LT(s.linked_polylines * 100, defaults.max_linked_polylines);
  ASSERT_GE(s.linked_polylines, 2);

  auto error_of = [&](const std::function<void(StripeOptions&)>& set) {
    StripeOptions capped;
    set(capped);
    StegerExtractor e(capped);
    Polylines out;
    try {
      e.extract(on, off, &out);
    } catch (const MeasureError& err) {
      EXPECT_EQ(out.size(), 0);
      return std::string(err.what());
    }
    return std::string("no error");
  };
  EXPECT_THAT(error_of([](StripeOptions& c) { c.max_candidates = 100; }),
              HasSubstr("more than max_candidates 100:"));
  EXPECT_THAT(error_of([](StripeOptions& c) { c.max_linked_polylines = 1; }),
              HasSubstr("more than max_linked_polylines 1 "));
  for (auto set : {+[](StripeOptions& c) { c.max_candidates = 0; },
                   +[](StripeOptions& c) { c.max_linked_polylines = 0; },
                   +[](StripeOptions& c) { c.max_join_candidates = -1; },
                   +[](StripeOptions& c) { c.max_gap_px = 1000.0; }}) {
    StripeOptions bad;
    set(bad);
    EXPECT_THROW(validate(bad), MeasureError);
  }
}

// A stripe broken into pieces is joined across its gaps (the grid search of PolylineCleaner::join),
// and max_join_candidates stops a frame with more pairs of ends than it allows.
TEST(Caps, GapsAreJoinedAndTheJoinCapIsChecked) {
  const sim::SimRig rig = sim::default_rig();
  const sim::CylinderScene scene(sim::default_cylinder_scene());
  const sim::RenderedScene clean =
      sim::render_clean(sim::CameraRays(rig.left.camera), rig.left.sensor, scene, 13);
  sim::ExposeOptions o;
  cv::Mat on = sim::expose(clean, 23, o);
  o.laser_on = false;
  const cv::Mat off = sim::expose(clean, 33, o);
  StripeOptions options;
  StegerExtractor steger(options);
  Polylines whole;
  steger.extract(on, off, &whole);
  ASSERT_EQ(whole.size(), 1);
  const int n = static_cast<int>(whole[0].size());
  ASSERT_GT(n, 200);
  // Three gaps of about 5 px (the laser-off frame within 2 px of a stripe point).
  for (const int i : {n / 4, n / 2, 3 * n / 4}) {
    const cv::Point c(static_cast<int>(std::lround(whole[0][i].x)),
                      static_cast<int>(std::lround(whole[0][i].y)));
    const cv::Rect box = cv::Rect(c.x - 2, c.y - 2, 5, 5) & cv::Rect(0, 0, on.cols, on.rows);
    off(box).copyTo(on(box));
  }
  Polylines joined;
  steger.extract(on, off, &joined);
  const StripeStats s = steger.stats();
  std::printf("3 gaps: %d linked polylines, %d joined, %d points (whole: %d)\n", s.linked_polylines,
              s.joined, s.points, n);
  EXPECT_GE(s.joined, 3);
  ASSERT_EQ(joined.size(), 1);
  EXPECT_GT(joined.total_points(), n - 30);

  options.max_join_candidates = 2;
  try {
    Polylines out;
    StegerExtractor(options).extract(on, off, &out);
    ADD_FAILURE() << "3 gaps passed max_join_candidates 2";
  } catch (const MeasureError& e) {
    EXPECT_THAT(e.what(), HasSubstr("more than max_join_candidates 2 "));
  }
}

}  // namespace
}  // namespace station::measure

// Measurement speed: one measurement from four 1280 x 1024 frames, and its stages apart.
#include <malloc.h>

#include <algorithm>
#include <chrono>
#include <cmath>
#include <limits>
#include <numbers>
#include <random>
#include <string>
#include <utility>
#include <vector>

#include <benchmark/benchmark.h>
#include <Eigen/Geometry>
#include <opencv2/core.hpp>
#include <opencv2/imgproc.hpp>

#include "calib/paper_rig.h"
#include "calib/refine.h"
#include "calib/target.h"
#include "measure/cylinder_section.h"
#include "measure/fit.h"
#include "measure/pairing.h"
#include "measure/pipeline.h"
#include "measure/stripe_columns.h"
#include "measure/stripe_steger.h"
#include "measure/triangulate_pairs.h"

namespace {

using namespace station;
using namespace station::measure;

// The scene of tests/measure/test_pipeline.cpp: the paper rig, a 101.417 mm cylinder along world
// Y, a laser plane tilted 10 degrees, 140 degrees of lit arc; 8-bit frames with a 3 px stripe of
// 180 DN over a structured ambient and 2 DN of noise.
struct Scene {
  calib::StereoRig rig = calib::paper_rig();
  Cylinder cylinder{{60.0, 0.0, 55.0}, Eigen::Vector3d::UnitY(), 0.5 * 101.417};
  cv::Mat left, right, left_off, right_off;

  Scene() {
    Plane laser;
    laser.point = {60.0, 140.0, 55.0};
    laser.normal = Eigen::AngleAxisd(10.0 * std::numbers::pi / 180.0, Eigen::Vector3d::UnitZ()) *
                   Eigen::Vector3d::UnitY();
    const SectionEllipse section = *cylinder_plane_section(cylinder, laser);
    const Eigen::Vector3d cameras = 0.5 * (rig.left.pose.center() + rig.right.pose.center());
    const double tc = section.parameter_facing(cameras - section.centre);
    const double half = 70.0 * std::numbers::pi / 180.0;
    cv::Mat ambient(1024, 1280, CV_64F);
    for (int y = 0; y < ambient.rows; ++y) {
      for (int x = 0; x < ambient.cols; ++x) {
        ambient.at<double>(y, x) = 35.0 + 15.0 * std::sin(x / 37.0) * std::cos(y / 53.0);
      }
    }
    int seed = 1;
    for (const auto* cam : {&rig.left, &rig.right}) {
      std::vector<Eigen::Vector2d> line;
      for (int i = 0; i <= 3000; ++i) {
        line.push_back(cam->project(section.point(tc - half + 2.0 * half * i / 3000)).value());
      }
      cv::Mat light = ambient.clone();
      paint(light, line);
      (cam == &rig.left ? left : right) = quantise(light, seed++);
      (cam == &rig.left ? left_off : right_off) = quantise(ambient, seed++);
    }
  }

  static void paint(cv::Mat& light, const std::vector<Eigen::Vector2d>& line) {
    constexpr int kMargin = 8;
    for (size_t i = 1; i < line.size(); ++i) {
      const Eigen::Vector2d a = line[i - 1], d = line[i] - line[i - 1];
      const int x0 = static_cast<int>(std::min(a.x(), line[i].x())) - kMargin;
      const int y0 = static_cast<int>(std::min(a.y(), line[i].y())) - kMargin;
      const int x1 = static_cast<int>(std::max(a.x(), line[i].x())) + kMargin;
      const int y1 = static_cast<int>(std::max(a.y(), line[i].y())) + kMargin;
      for (int y = y0; y <= y1; ++y) {
        for (int x = x0; x <= x1; ++x) {
          const Eigen::Vector2d p(x, y);
          const double t = std::clamp((p - a).dot(d) / d.squaredNorm(), 0.0, 1.0);
          const double dist = (p - a - t * d).norm();
          // 1/e^2 width 3 px; max over segments, i.e. the distance to the polyline.
          double& v = light.at<double>(y, x);
          v = std::max(v, 35.0 + 180.0 * std::exp(-2.0 * dist * dist / 2.25));
        }
      }
    }
  }

  static cv::Mat quantise(const cv::Mat& light, int seed) {
    std::mt19937_64 rng(seed);
    std::normal_distribution<double> n(0.0, 2.0);
    cv::Mat out(light.size(), CV_8U);
    for (int y = 0; y < light.rows; ++y) {
      for (int x = 0; x < light.cols; ++x) {
        out.at<unsigned char>(y, x) =
            cv::saturate_cast<unsigned char>(std::lround(light.at<double>(y, x) + n(rng)));
      }
    }
    return out;
  }
};

const Scene& scene() {
  static const Scene s;
  return s;
}

StripeMethod method_of(int64_t i) { return i == 0 ? StripeMethod::kSteger : StripeMethod::kRows; }
// The i-th model of the table (measure/fit_models.h).
FitModel model_of(int64_t i) { return fit_models()[static_cast<size_t>(i)].model; }

// `threads`: PipelineOptions::stripe_threads (2: the right camera's stripes on the pipeline's
// worker thread while the calling thread extracts the left).
PipelineOptions options(int64_t method, int64_t model, int64_t threads = 1) {
  PipelineOptions o;
  o.stripe.method = method_of(method);
  o.model = model_of(model);
  o.fit.axis_direction = scene().cylinder.direction;
  o.stripe_threads = static_cast<int>(threads);
  return o;
}

std::string threads_label(int64_t threads) {
  return ", " + std::to_string(threads) + (threads == 1 ? " stripe thread" : " stripe threads");
}

// The whole measurement: four frames in, a result out. Counters: the stages' mean times (ms);
// stripes_ms is the stripe stage's wall time (StageTimings::stripe_ms), cameras_ms the sum of the
// two cameras' extraction times (with two threads they overlap: cameras_ms / stripes_ms is near 2
// on an idle machine, near 1 when another process holds the second core), total_ms the
// pipeline's own total.
void BM_MeasurePair(benchmark::State& state) {
  const Scene& s = scene();
  Pipeline pipeline(options(state.range(0), state.range(1), state.range(2)));
  StageTimings sum;
  Result r;
  for (auto _ : state) {
    r = pipeline.measure_pair(s.rig.left, s.rig.right, s.left, s.right, s.left_off, s.right_off);
    benchmark::DoNotOptimize(r);
    sum.stripe_ms += r.timings.stripe_ms;
    sum.stripe_left_ms += r.timings.stripe_left_ms + r.timings.stripe_right_ms;
    sum.pairing_ms += r.timings.pairing_ms;
    sum.triangulation_ms += r.timings.triangulation_ms;
    sum.fit_ms += r.timings.fit_ms;
    sum.total_ms += r.timings.total_ms;
  }
  const double n = static_cast<double>(state.iterations());
  state.counters["stripes_ms"] = sum.stripe_ms / n;
  state.counters["cameras_ms"] = sum.stripe_left_ms / n;
  state.counters["pairing_ms"] = sum.pairing_ms / n;
  state.counters["triang_ms"] = sum.triangulation_ms / n;
  state.counters["fit_ms"] = sum.fit_ms / n;
  state.counters["total_ms"] = sum.total_ms / n;
  state.counters["points"] = r.n_points;
  state.SetLabel(std::string(to_string(method_of(state.range(0)))) + " " + r.model +
                 threads_label(state.range(2)) + (r.valid() ? "" : " INVALID: " + r.reason));
}
BENCHMARK(BM_MeasurePair)
    ->ArgNames({"stripe", "model", "threads"})
    ->Args({0, 0, 1})
    ->Args({0, 0, 2})
    ->Args({0, 1, 1})
    ->Args({0, 1, 2})
    ->Args({0, 2, 1})
    ->Args({0, 2, 2})
    ->Args({1, 0, 1})
    ->Args({1, 1, 1})
    ->Unit(benchmark::kMillisecond)
    ->Repetitions(5)
    ->ReportAggregatesOnly(true);

// BM_MeasurePair with both cameras' calibration covariances, so that the budget holds their
// shares (measure/calibration_share.h: up to 2 x 2 x 16 extra fits of kCalibrationSharePairs
// pairs). The covariances are those of a calibration on the paper target's 120 points with 0.1 px
// RMS of noise; fit_ms holds the extra time, calib_ms the shares' part of it (total minus the same
// pipeline's total without covariances, measured alongside).
void BM_MeasurePairWithCovariance(benchmark::State& state) {
  const Scene& s = scene();
  PipelineOptions o = options(0, state.range(0), 1);
  std::mt19937_64 rng(5);
  std::normal_distribution<double> noise(0.0, 0.1 / std::sqrt(2.0));
  for (const calib::Camera* cam : {&s.rig.left, &s.rig.right}) {
    const calib::Point3List world = calib::paper_target().points();
    calib::Point2List px;
    for (const auto& X : world)
      px.push_back(*cam->project(X) + Eigen::Vector2d(noise(rng), noise(rng)));
    calib::RefineOptions refine;
    refine.model = cam->model;
    refine.terms = calib::default_terms(cam->model);
    const calib::CameraCalibration c = calib::refine_camera(*cam, world, px, refine);
    (cam == &s.rig.left ? o.left_covariance : o.right_covariance) = c.covariance;
  }
  Pipeline pipeline(o);
  Pipeline plain(options(0, state.range(0), 1));
  double total = 0.0, fit = 0.0, plain_total = 0.0;
  Result r;
  for (auto _ : state) {
    r = pipeline.measure_pair(s.rig.left, s.rig.right, s.left, s.right, s.left_off, s.right_off);
    benchmark::DoNotOptimize(r);
    total += r.timings.total_ms;
    fit += r.timings.fit_ms;
    state.PauseTiming();
    plain_total +=
        plain.measure_pair(s.rig.left, s.rig.right, s.left, s.right, s.left_off, s.right_off)
            .timings.total_ms;
    state.ResumeTiming();
  }
  const double n = static_cast<double>(state.iterations());
  state.counters["fit_ms"] = fit / n;
  state.counters["total_ms"] = total / n;
  state.counters["calib_ms"] = (total - plain_total) / n;
  double left = 0.0, right = 0.0;
  for (const auto& c : r.uncertainty_budget) {
    if (c.name == kLeftCameraComponent) left = c.mm;
    if (c.name == kRightCameraComponent) right = c.mm;
  }
  state.counters["left_um"] = 1000.0 * left;
  state.counters["right_um"] = 1000.0 * right;
  state.SetLabel(r.model + (r.valid() ? "" : " INVALID: " + r.reason));
}
BENCHMARK(BM_MeasurePairWithCovariance)
    ->ArgNames({"model"})
    ->Arg(0)
    ->Arg(1)
    ->Arg(2)
    ->Unit(benchmark::kMillisecond)
    ->Repetitions(3)
    ->ReportAggregatesOnly(true);

// The stripe stage alone: both images, laser-off frames subtracted.
void BM_Stripes(benchmark::State& state) {
  const Scene& s = scene();
  StripeOptions o;
  o.method = method_of(state.range(0));
  StegerExtractor steger(o.method == StripeMethod::kSteger ? o : StripeOptions{});
  StripeOptions rows = o;
  rows.method = StripeMethod::kRows;
  ColumnExtractor columns(rows);
  Polylines left, right;
  for (auto _ : state) {
    if (o.method == StripeMethod::kSteger) {
      steger.extract(s.left, s.left_off, &left);
      steger.extract(s.right, s.right_off, &right);
    } else {
      columns.extract(s.left, s.left_off, &left);
      columns.extract(s.right, s.right_off, &right);
    }
    benchmark::DoNotOptimize(left);
  }
  state.counters["points"] = left.total_points() + right.total_points();
  state.SetLabel(std::string(to_string(o.method)));
}
BENCHMARK(BM_Stripes)->Arg(0)->Arg(1)->Unit(benchmark::kMicrosecond);

// Pairing and triangulation of the Steger stripes.
void BM_PairAndTriangulate(benchmark::State& state) {
  const Scene& s = scene();
  StegerExtractor steger{StripeOptions{}};
  Polylines left, right;
  steger.extract(s.left, s.left_off, &left);
  steger.extract(s.right, s.right_off, &right);
  StereoPairer pairer(s.rig.left, s.rig.right, PairingOptions{});
  std::vector<StripePair> pairs;
  std::vector<Eigen::Vector3d> points;
  TriangulationOptions t;
  t.method = state.range(0) == 0 ? calib::TriangulationMethod::kOptimal
                                 : calib::TriangulationMethod::kLinear;
  for (auto _ : state) {
    pairer.pair(left, right, &pairs);
    triangulate_pairs(s.rig.left, s.rig.right, pairs, t, &points);
    benchmark::DoNotOptimize(points);
  }
  state.counters["points"] = static_cast<double>(points.size());
  state.SetLabel(state.range(0) == 0 ? "optimal" : "linear");
}
BENCHMARK(BM_PairAndTriangulate)->Arg(0)->Arg(1)->Unit(benchmark::kMicrosecond);

// The fit stage alone, on the points of the Steger pipeline; 3: the ellipse with its noise-bias
// correction (FitOptions::ellipse_noise_bias_correction).
void BM_Fit(benchmark::State& state) {
  const Scene& s = scene();
  Pipeline pipeline(options(0, 1));
  pipeline.measure_pair(s.rig.left, s.rig.right, s.left, s.right, s.left_off, s.right_off);
  const std::vector<calib::Point3List> profiles = {pipeline.points()};
  FitOptions o;
  o.axis_direction = s.cylinder.direction;
  const bool corrected = state.range(0) == 3;
  o.ellipse_noise_bias_correction = corrected;
  const FitModel model = corrected ? FitModel::kEllipse : model_of(state.range(0));
  FitResult r;
  for (auto _ : state) {
    r = fit_profiles(model, profiles, o);
    benchmark::DoNotOptimize(r);
  }
  state.counters["points"] = r.n_points;
  state.counters["iterations"] = r.iterations;
  state.SetLabel(std::string(to_string(model)) + (corrected ? " noise-bias corrected" : ""));
}
BENCHMARK(BM_Fit)->Arg(0)->Arg(1)->Arg(2)->Arg(3)->Unit(benchmark::kMicrosecond);

// Several profiles of one part fitted together (circle-axis), as stationd measures with
// measure.profiles = N, the stripe stage on `threads` threads: the time per part and, in the
// counters, per part and per profile (ms). The same four frames stand for every profile: the time
// does not depend on the speckle.
void BM_MeasureProfiles(benchmark::State& state) {
  const Scene& s = scene();
  const auto n = static_cast<size_t>(state.range(0));
  const std::vector<StereoFrames> frames(n, StereoFrames{s.left, s.right, s.left_off, s.right_off});
  Pipeline pipeline(options(0, 1, state.range(1)));
  Result r;
  double total_ms = 0.0;
  for (auto _ : state) {
    const auto t0 = std::chrono::steady_clock::now();
    r = pipeline.measure_profiles(s.rig.left, s.rig.right, frames);
    total_ms +=
        std::chrono::duration<double, std::milli>(std::chrono::steady_clock::now() - t0).count();
    benchmark::DoNotOptimize(r);
  }
  const double part_ms = total_ms / static_cast<double>(state.iterations());
  state.counters["part_ms"] = part_ms;
  state.counters["profile_ms"] = part_ms / static_cast<double>(n);
  state.counters["points"] = r.n_points;
  state.SetLabel(r.model + threads_label(state.range(1)) +
                 (r.valid() ? "" : " INVALID: " + r.reason));
}
BENCHMARK(BM_MeasureProfiles)
    ->ArgNames({"profiles", "threads"})
    ->Args({1, 1})
    ->Args({1, 2})
    ->Args({12, 1})
    ->Args({12, 2})
    ->Unit(benchmark::kMillisecond);

// The reference for the stripe stage: a plain OpenCV stripe extraction on the same four frames,
// which does less than ours (no sub-pixel ridge model, no linking, no cleaning): the laser-off
// frame subtracted (saturating), an 8-bit Gaussian blur of the stripe's scale, and across the
// stripe the brightest pixel refined by a parabola through its neighbours (in each image row: this
// scene's stripe runs down the image, as BM_Stripes/1's row method assumes). On one thread, as
// the stripe stage runs. Read the ratio of BM_Stripes/0 to this from one run.
void BM_OpenCvStripeReference(benchmark::State& state) {
  const Scene& s = scene();
  const int threads = cv::getNumThreads();
  cv::setNumThreads(1);
  cv::Mat diff, blurred;
  std::vector<double> peaks;
  int found = 0;
  for (auto _ : state) {
    found = 0;
    for (const auto& [image, off] : {std::pair{&s.left, &s.left_off}, {&s.right, &s.right_off}}) {
      cv::subtract(*image, *off, diff);  // saturates at 0 for 8-bit frames
      cv::GaussianBlur(diff, blurred, cv::Size(0, 0), 1.0);
      peaks.assign(blurred.rows, std::numeric_limits<double>::quiet_NaN());
      for (int y = 0; y < blurred.rows; ++y) {
        const unsigned char* row = blurred.ptr<unsigned char>(y);
        cv::Point at;
        cv::minMaxLoc(blurred.row(y), nullptr, nullptr, nullptr, &at);  // vectorised in OpenCV
        const int x = at.x;
        if (row[x] < 20 || x == 0 || x + 1 >= blurred.cols) continue;
        const double a = row[x - 1], b = row[x], c = row[x + 1];
        const double den = a - 2.0 * b + c;
        peaks[y] = x + (den < 0.0 ? 0.5 * (a - c) / den : 0.0);
        ++found;
      }
      benchmark::DoNotOptimize(peaks.data());
    }
  }
  cv::setNumThreads(threads);
  state.counters["points"] = found;
}
BENCHMARK(BM_OpenCvStripeReference)->Unit(benchmark::kMicrosecond);

// A station's start: a new pipeline (with `threads` stripe threads), prepare() for the frame
// size, then measurements. Counters: the first measurement's time and the tenth's (ms), their
// ratio, and the heap in use after the 20th minus after the 10th (bytes, glibc's mallinfo2, all
// arenas, the worker thread's too): buffers are sized once, so it stays at 0.
void BM_FirstAndTenthMeasurement(benchmark::State& state) {
  const Scene& s = scene();
  using Clock = std::chrono::steady_clock;
  double first_ms = 0.0, tenth_ms = 0.0, growth = 0.0;
  for (auto _ : state) {
    Pipeline pipeline(options(0, 0, state.range(0)));
    pipeline.prepare(s.left.size(), s.left.type());
    std::size_t heap_at_10 = 0;
    for (int i = 1; i <= 20; ++i) {
      const auto t0 = Clock::now();
      const Result r =
          pipeline.measure_pair(s.rig.left, s.rig.right, s.left, s.right, s.left_off, s.right_off);
      const double ms = std::chrono::duration<double, std::milli>(Clock::now() - t0).count();
      benchmark::DoNotOptimize(r);
      if (i == 1) first_ms += ms;
      if (i == 10) {
        tenth_ms += ms;
        heap_at_10 = ::mallinfo2().uordblks;
      }
      if (i == 20) growth += static_cast<double>(::mallinfo2().uordblks) - heap_at_10;
    }
  }
  const double n = static_cast<double>(state.iterations());
  state.counters["first_ms"] = first_ms / n;
  state.counters["tenth_ms"] = tenth_ms / n;
  state.counters["first_per_tenth"] = first_ms / tenth_ms;
  state.counters["heap_growth_B"] = growth / n;
  state.SetLabel(threads_label(state.range(0)).substr(2));
}
BENCHMARK(BM_FirstAndTenthMeasurement)
    ->ArgName("threads")
    ->Arg(1)
    ->Arg(2)
    ->Unit(benchmark::kMillisecond)
    ->Iterations(5);

}  // namespace

BENCHMARK_MAIN();

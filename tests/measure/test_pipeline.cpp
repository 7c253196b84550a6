// The whole chain on analytic images of the paper rig: stripes painted along the projected section.
#include <malloc.h>

#include <cerrno>
#include <cmath>
#include <numbers>
#include <random>
#include <vector>

#include <gtest/gtest.h>
#include <Eigen/Geometry>
#include <nlohmann/json.hpp>
#include <opencv2/core.hpp>

#include "calib/paper_rig.h"
#include "measure/cylinder_section.h"
#include "measure/error.h"
#include "measure/pipeline.h"

// Live heap bytes, counted by interposing the C allocator in this test binary: every
// allocation, OpenCV's and Ceres' included, goes through these, and malloc_usable_size gives the
// size glibc really holds. (mallinfo2 would also count chunks parked in glibc's per-thread cache,
// which come and go without any leak.) Not under AddressSanitizer, which owns malloc itself.
#if !defined(__SANITIZE_ADDRESS__)
#define STATION_COUNT_HEAP 1
#include <atomic>
extern "C" {
void* __libc_malloc(size_t);
void* __libc_calloc(size_t, size_t);
void* __libc_realloc(void*, size_t);
void* __libc_memalign(size_t, size_t);
void __libc_free(void*);
}
namespace {
std::atomic<long long> g_live_bytes{0};
void* counted(void* p) {
  if (p) g_live_bytes += static_cast<long long>(malloc_usable_size(p));
  return p;
}
}  // namespace
extern "C" {
void* malloc(size_t n) { return counted(__libc_malloc(n)); }
void* calloc(size_t n, size_t m) { return counted(__libc_calloc(n, m)); }
void* memalign(size_t a, size_t n) { return counted(__libc_memalign(a, n)); }
void* aligned_alloc(size_t a, size_t n) { return counted(__libc_memalign(a, n)); }
void* valloc(size_t n) { return counted(__libc_memalign(4096, n)); }
int posix_memalign(void** out, size_t a, size_t n) {
  void* p = __libc_memalign(a, n);
  if (!p) return ENOMEM;
  *out = counted(p);
  return 0;
}
void free(void* p) {
  if (p) g_live_bytes -= static_cast<long long>(malloc_usable_size(p));
  __libc_free(p);
}
void* realloc(void* p, size_t n) {
  const long long before = p ? static_cast<long long>(malloc_usable_size(p)) : 0;
  void* q = __libc_realloc(p, n);
  if (q) {
    g_live_bytes += static_cast<long long>(malloc_usable_size(q)) - before;
  } else if (n == 0) {
    g_live_bytes -= before;
  }
  return q;
}
}
#endif

namespace station::measure {
namespace {

// Scene: the paper rig (calib/paper_rig.h), a cylinder of diameter 101.417 mm lying along world Y
// 55 mm above the floor, a laser plane normal to the baseline tilted `tilt` degrees, 140 degrees of
// lit arc facing the cameras. Images: 1280 x 1024, 8 bit, a Gaussian stripe of 1/e^2 width 3 px and
// 180 DN over a structured ambient of 20 to 80 DN, 2 DN of noise in every frame.
constexpr double kDiameterMm = 101.417;
constexpr double kArcDeg = 140.0;
constexpr double kWidthPx = 3.0;
constexpr double kPeakDn = 180.0;
constexpr double kNoiseDn = 2.0;
// Limits. The stripe noise (~0.01 px) becomes ~0.01 mm per point; the fits then scatter by about
// 0.03 mm (ellipse) and 0.006 mm (circle-axis), see test_fit.
constexpr double kEllipseToleranceMm = 0.1;
constexpr double kCircleAxisToleranceMm = 0.02;

struct Scene {
  calib::StereoRig rig = calib::paper_rig();
  Cylinder cylinder{{60.0, 0.0, 55.0}, Eigen::Vector3d::UnitY(), 0.5 * kDiameterMm};
  Plane laser;
  SectionEllipse section;
  double t_centre = 0.0;

  explicit Scene(double tilt_deg = 10.0) {
    laser.point = {60.0, 140.0, 55.0};
    laser.normal =
        Eigen::AngleAxisd(tilt_deg * std::numbers::pi / 180.0, Eigen::Vector3d::UnitZ()) *
        Eigen::Vector3d::UnitY();
    section = *cylinder_plane_section(cylinder, laser);
    const Eigen::Vector3d cameras = 0.5 * (rig.left.pose.center() + rig.right.pose.center());
    t_centre = section.parameter_facing(cameras - section.centre);
  }

  std::vector<Eigen::Vector3d> arc(double arc_deg = kArcDeg, int n = 3000) const {
    std::vector<Eigen::Vector3d> out;
    const double half = 0.5 * arc_deg * std::numbers::pi / 180.0;
    for (int i = 0; i <= n; ++i) out.push_back(section.point(t_centre - half + 2.0 * half * i / n));
    return out;
  }
};

double segment_distance(const Eigen::Vector2d& p, const Eigen::Vector2d& a,
                        const Eigen::Vector2d& b) {
  const Eigen::Vector2d d = b - a;
  const double t = std::clamp((p - a).dot(d) / std::max(d.squaredNorm(), 1e-300), 0.0, 1.0);
  return (p - a - t * d).norm();
}

// Ambient light: smooth structure plus a brighter band (an out-of-focus fixture).
cv::Mat ambient(cv::Size size) {
  cv::Mat a(size, CV_64F);
  for (int y = 0; y < size.height; ++y) {
    for (int x = 0; x < size.width; ++x) {
      a.at<double>(y, x) = 35.0 + 15.0 * std::sin(x / 37.0) * std::cos(y / 53.0) + 0.01 * x +
                           30.0 * std::exp(-std::pow((y - 800.0) / 40.0, 2));
    }
  }
  return a;
}

// Adds the stripe: peak * exp(-2 d^2 / w0^2) over each pixel (4 x 4 samples), d the distance to
// the projected polyline.
void paint(cv::Mat& light, const std::vector<Eigen::Vector2d>& line) {
  const double w0 = 0.5 * kWidthPx;
  const int margin = 9;
  cv::Mat dist(light.rows * 4, light.cols * 4, CV_32F, cv::Scalar(1e9f));
  cv::Mat touched(light.size(), CV_8U, cv::Scalar(0));
  for (size_t i = 1; i < line.size(); ++i) {
    const Eigen::Vector2d& a = line[i - 1];
    const Eigen::Vector2d& b = line[i];
    const int x0 = std::max(0, static_cast<int>(std::min(a.x(), b.x())) - margin);
    const int x1 = std::min(light.cols - 1, static_cast<int>(std::max(a.x(), b.x())) + margin);
    const int y0 = std::max(0, static_cast<int>(std::min(a.y(), b.y())) - margin);
    const int y1 = std::min(light.rows - 1, static_cast<int>(std::max(a.y(), b.y())) + margin);
    for (int y = y0; y <= y1; ++y) {
      for (int x = x0; x <= x1; ++x) {
        touched.at<unsigned char>(y, x) = 1;
        for (int s = 0; s < 16; ++s) {
          const Eigen::Vector2d p(x - 0.375 + 0.25 * (s % 4), y - 0.375 + 0.25 * (s / 4));
          float& d = dist.at<float>(4 * y + s / 4, 4 * x + s % 4);
          d = std::min(d, static_cast<float>(segment_distance(p, a, b)));
        }
      }
    }
  }
  for (int y = 0; y < light.rows; ++y) {
    for (int x = 0; x < light.cols; ++x) {
      if (!touched.at<unsigned char>(y, x)) continue;
      double sum = 0.0;
      for (int s = 0; s < 16; ++s) {
        const double d = dist.at<float>(4 * y + s / 4, 4 * x + s % 4);
        sum += std::exp(-2.0 * d * d / (w0 * w0));
      }
      light.at<double>(y, x) += kPeakDn * sum / 16.0;
    }
  }
}

cv::Mat quantise(const cv::Mat& light, std::uint64_t seed) {
  std::mt19937_64 rng(seed);
  std::normal_distribution<double> n(0.0, kNoiseDn);
  cv::Mat out(light.size(), CV_8U);
  for (int y = 0; y < light.rows; ++y) {
    for (int x = 0; x < light.cols; ++x) {
      out.at<unsigned char>(y, x) =
          cv::saturate_cast<unsigned char>(std::lround(light.at<double>(y, x) + n(rng)));
    }
  }
  return out;
}

struct Frames {
  cv::Mat left, right, left_off, right_off;
};

Frames render(const Scene& s, double arc_deg = kArcDeg, std::uint64_t seed = 1,
              bool stripe_left = true, bool stripe_right = true) {
  const cv::Mat amb = ambient({1280, 1024});
  Frames f;
  int k = 0;
  for (const auto* cam : {&s.rig.left, &s.rig.right}) {
    std::vector<Eigen::Vector2d> line;
    for (const auto& X : s.arc(arc_deg)) line.push_back(cam->project(X).value());
    cv::Mat light = amb.clone();
    const bool on = cam == &s.rig.left ? stripe_left : stripe_right;
    if (on) paint(light, line);
    (k == 0 ? f.left : f.right) = quantise(light, seed * 10 + k);
    (k == 0 ? f.left_off : f.right_off) = quantise(amb, seed * 10 + k + 5);
    ++k;
  }
  return f;
}

const Frames& frames_10deg() {
  static const Frames f = render(Scene(10.0));
  return f;
}

PipelineOptions circle_axis_options(const Scene& s) {
  PipelineOptions o;
  o.model = FitModel::kCircleAxis;
  o.fit.axis_direction = s.cylinder.direction;
  // The painter draws the profile around the curve itself, as no lens would (paint()): there is
  // no lens blur for Steger's curvature correction to take out.
  o.stripe.psf_sigma_px = 0.0;
  return o;
}

TEST(Pipeline, MeasuresTheDiameterWithEveryModelAndStripeMethod) {
  const Scene s(10.0);
  const Frames& f = frames_10deg();
  for (StripeMethod method : {StripeMethod::kSteger, StripeMethod::kRows}) {
    for (FitModel model : {FitModel::kEllipse, FitModel::kCircleAxis, FitModel::kCylinder}) {
      PipelineOptions o = circle_axis_options(s);
      o.model = model;
      o.stripe.method = method;
      Pipeline p(o);
      const Result r =
          p.measure_pair(s.rig.left, s.rig.right, f.left, f.right, f.left_off, f.right_off);
      ASSERT_TRUE(r.valid()) << r.reason;
      const double tolerance =
          model == FitModel::kCircleAxis ? kCircleAxisToleranceMm : kEllipseToleranceMm;
      std::printf(
          "%-7s %-11s: diameter %.4f mm (error %+.4f, uncertainty %.4f), major %.3f, "
          "%d points, rms %.4f mm, arc %.1f deg, %.2f ms\n",
          std::string(to_string(method)).c_str(), r.model.c_str(), r.diameter_mm,
          r.diameter_mm - kDiameterMm, r.uncertainty_mm, r.major_axis_mm, r.n_points, r.rms_fit_mm,
          r.arc_deg, r.timings.total_ms);
      EXPECT_NEAR(r.diameter_mm, kDiameterMm, tolerance);
      EXPECT_NEAR(r.diameter_mm, kDiameterMm, 4.0 * r.uncertainty_mm + 0.002);
      EXPECT_NEAR(r.major_axis_mm, kDiameterMm / std::cos(10.0 * std::numbers::pi / 180.0),
                  model == FitModel::kCircleAxis ? 0.05 : 0.3);
      // 140 degrees less the 2 px trimmed off each stripe end (about a degree each).
      EXPECT_NEAR(r.arc_deg, kArcDeg - 2.0, 1.5);
      EXPECT_GT(r.n_points, 250);
      EXPECT_LT(r.rms_fit_mm, 0.03);
      EXPECT_EQ(r.decision, Decision::kPass);  // no tolerance configured
      EXPECT_TRUE(r.reason.empty());
    }
  }
}

TEST(Pipeline, DecisionAgainstNominalAndTolerance) {
  const Scene s(10.0);
  const Frames& f = frames_10deg();
  struct Case {
    double nominal, tolerance;
    Decision want;
  };
  for (const Case& c : {Case{101.40, 0.05, Decision::kPass}, Case{101.60, 0.05, Decision::kFailLow},
                        Case{101.20, 0.05, Decision::kFailHigh}}) {
    PipelineOptions o = circle_axis_options(s);
    o.tolerance = {c.nominal, c.tolerance};
    const Result r =
        measure_pair(s.rig.left, s.rig.right, f.left, f.right, f.left_off, f.right_off, o);
    EXPECT_EQ(r.decision, c.want) << c.nominal;
    EXPECT_EQ(r.nominal_mm, c.nominal);
    EXPECT_EQ(r.tolerance_mm, c.tolerance);
  }
}

TEST(Pipeline, InvalidWithAReasonAndNoNumber) {
  const Scene s(10.0);
  const Frames& f = frames_10deg();
  Pipeline p(circle_axis_options(s));
  auto expect_invalid = [](const Result& r, const std::string& words) {
    EXPECT_EQ(r.decision, Decision::kInvalid);
    EXPECT_TRUE(std::isnan(r.diameter_mm));
    EXPECT_TRUE(std::isnan(r.uncertainty_mm));
    EXPECT_NE(r.reason.find(words), std::string::npos) << r.reason;
  };
  // Laser off in both images.
  expect_invalid(
      p.measure_pair(s.rig.left, s.rig.right, f.left_off, f.right_off, f.left_off, f.right_off),
      "no laser stripe found in either image");
  // A stripe in the left image only.
  expect_invalid(
      p.measure_pair(s.rig.left, s.rig.right, f.left, f.right_off, f.left_off, f.right_off),
      "left image only");
  // An image that does not match its calibration.
  calib::Camera small = s.rig.left;
  small.image_size = {640, 512};
  expect_invalid(p.measure_pair(small, s.rig.right, f.left, f.right, f.left_off, f.right_off),
                 "calibration is for 640x512");
  // A laser-off frame of another size.
  expect_invalid(p.measure_pair(s.rig.left, s.rig.right, f.left, f.right,
                                f.left_off(cv::Rect(0, 0, 100, 100)), f.right_off),
                 "laser-off frame");
  // A 12-degree lit arc: too little of the part.
  const Frames narrow = render(s, 12.0, 3);
  const Result r = p.measure_pair(s.rig.left, s.rig.right, narrow.left, narrow.right,
                                  narrow.left_off, narrow.right_off);
  EXPECT_EQ(r.decision, Decision::kInvalid);
  EXPECT_TRUE(r.reason.find("degenerate arc") != std::string::npos ||
              r.reason.find("too few") != std::string::npos)
      << r.reason;
  EXPECT_TRUE(std::isnan(r.diameter_mm));
  // Options that cannot work are errors at construction.
  PipelineOptions bad;
  bad.model = FitModel::kCircleAxis;
  EXPECT_THROW(Pipeline{bad}, MeasureError);
}

TEST(Pipeline, ResultCarriesIdsTimingsAndJson) {
  const Scene s(10.0);
  const Frames& f = frames_10deg();
  Pipeline p(circle_axis_options(s));
  const Result a =
      p.measure_pair(s.rig.left, s.rig.right, f.left, f.right, f.left_off, f.right_off);
  const Result b =
      p.measure_pair(s.rig.left, s.rig.right, f.left, f.right, f.left_off, f.right_off);
  EXPECT_EQ(a.measurement_id, 1u);
  EXPECT_EQ(b.measurement_id, 2u);
  EXPECT_EQ(a.diameter_mm, b.diameter_mm);  // same frames, same numbers
  const StageTimings& t = b.timings;
  EXPECT_GT(t.stripe_left_ms, 0.0);
  EXPECT_GT(t.fit_ms, 0.0);
  EXPECT_LE(t.stripe_left_ms + t.stripe_right_ms + t.pairing_ms + t.triangulation_ms + t.fit_ms,
            t.total_ms);
  EXPECT_GE(b.completed_at, b.captured_at);
  EXPECT_GT(p.pairs().size(), 250u);
  EXPECT_EQ(p.points().size(), static_cast<size_t>(b.n_points));
  const nlohmann::json j = b;
  EXPECT_EQ(j.at("model"), "circle-axis");
  EXPECT_EQ(j.at("decision"), "pass");
  EXPECT_NEAR(j.at("diameter_mm").get<double>(), b.diameter_mm, 1e-12);
}

// prepare() only allocates ahead of time: the first measurement after it gives exactly what an
// unprepared pipeline gives. Its speed is a benchmark figure (printed here, asserted nowhere: tests
// do not fail on a timing).
TEST(Pipeline, PrepareChangesNothingButWhenTheBuffersAreMade) {
  const Scene s(10.0);
  const Frames& f = frames_10deg();
  Pipeline prepared(circle_axis_options(s));
  prepared.prepare(f.left.size(), f.left.type());
  Pipeline plain(circle_axis_options(s));
  const Result a =
      prepared.measure_pair(s.rig.left, s.rig.right, f.left, f.right, f.left_off, f.right_off);
  const Result b =
      plain.measure_pair(s.rig.left, s.rig.right, f.left, f.right, f.left_off, f.right_off);
  ASSERT_TRUE(a.valid());
  EXPECT_EQ(a.diameter_mm, b.diameter_mm);
  EXPECT_EQ(a.uncertainty_mm, b.uncertainty_mm);
  EXPECT_EQ(a.n_points, b.n_points);
  std::printf("first measurement: prepared %.2f ms, unprepared %.2f ms\n", a.timings.total_ms,
              b.timings.total_ms);
}

TEST(Pipeline, RepeatedMeasurementsDoNotGrowTheHeap) {
#if !defined(STATION_COUNT_HEAP)
  GTEST_SKIP() << "the heap is counted by interposing malloc, which AddressSanitizer owns";
#else
  const Scene s(10.0);
  const Frames& f = frames_10deg();
  for (StripeMethod method : {StripeMethod::kSteger, StripeMethod::kRows}) {
    for (FitModel model : {FitModel::kEllipse, FitModel::kCircleAxis, FitModel::kCylinder}) {
      PipelineOptions o = circle_axis_options(s);
      o.model = model;
      o.stripe.method = method;
      Pipeline p(o);
      // The first measurement sizes the buffers.
      p.measure_pair(s.rig.left, s.rig.right, f.left, f.right, f.left_off, f.right_off);
      const long long before = g_live_bytes;
      for (int i = 0; i < 20; ++i) {
        const Result r =
            p.measure_pair(s.rig.left, s.rig.right, f.left, f.right, f.left_off, f.right_off);
        ASSERT_TRUE(r.valid());
        if (getenv("HEAPDBG")) std::printf("  %d: %+lld\n", i, g_live_bytes - before);
      }
      const long long after = g_live_bytes;
      std::printf("%s %s: live heap %lld bytes after the first measurement, %+lld after 20 more\n",
                  std::string(to_string(method)).c_str(), std::string(to_string(model)).c_str(),
                  before, after - before);
      EXPECT_EQ(after, before);
    }
  }
  // Several profiles (the same frames three times): the per-profile buffers are sized by the
  // first call and reused.
  for (FitModel model : {FitModel::kCircleAxis, FitModel::kCylinder}) {
    PipelineOptions o = circle_axis_options(s);
    o.model = model;
    Pipeline p(o);
    const StereoFrames one{f.left, f.right, f.left_off, f.right_off};
    const std::vector<StereoFrames> three(3, one);
    p.measure_profiles(s.rig.left, s.rig.right, three);
    const long long before = g_live_bytes;
    for (int i = 0; i < 10; ++i) {
      const Result r = p.measure_profiles(s.rig.left, s.rig.right, three);
      ASSERT_TRUE(r.valid()) << r.reason;
      EXPECT_EQ(r.n_profiles, 3);
    }
    const long long after = g_live_bytes;
    std::printf("3 profiles, %s: live heap %+lld bytes after 10 more\n",
                std::string(to_string(model)).c_str(), after - before);
    EXPECT_EQ(after, before);
  }
#endif
}

}  // namespace
}  // namespace station::measure

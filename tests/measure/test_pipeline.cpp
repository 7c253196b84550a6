// The whole chain on analytic images of the paper rig: stripes painted along the projected section.
#include <malloc.h>

#include <algorithm>
#include <bit>
#include <cerrno>
#include <cmath>
#include <cstdint>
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
// GCC says so with __SANITIZE_ADDRESS__, Clang 14 only through __has_feature.
#if defined(__has_feature)
#if __has_feature(address_sanitizer)
#define STATION_ASAN 1
#endif
#endif
#if !defined(__SANITIZE_ADDRESS__) && !defined(STATION_ASAN)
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

// Bit for bit, so that a NaN equals a NaN and nothing differs even in the last place.
bool same_bits(double a, double b) {
  return std::bit_cast<std::uint64_t>(a) == std::bit_cast<std::uint64_t>(b);
}

void expect_same(const StripeStats& a, const StripeStats& b, const std::string& what) {
  EXPECT_EQ(a.candidates, b.candidates) << what;
  EXPECT_EQ(a.linked_polylines, b.linked_polylines) << what;
  EXPECT_EQ(a.joined, b.joined) << what;
  EXPECT_EQ(a.rejected_smooth, b.rejected_smooth) << what;
  EXPECT_EQ(a.dropped_polylines, b.dropped_polylines) << what;
  EXPECT_EQ(a.dropped_points, b.dropped_points) << what;
  EXPECT_EQ(a.trimmed, b.trimmed) << what;
  EXPECT_EQ(a.points, b.points) << what;
  EXPECT_EQ(a.bit_depth, b.bit_depth) << what;
}

void expect_same(const Polylines& a, const Polylines& b, const std::string& what) {
  ASSERT_EQ(a.size(), b.size()) << what;
  for (int i = 0; i < a.size(); ++i) {
    ASSERT_EQ(a[i].size(), b[i].size()) << what << " polyline " << i;
    for (size_t j = 0; j < a[i].size(); ++j) {
      const StripePoint &p = a[i][j], &q = b[i][j];
      ASSERT_TRUE(same_bits(p.x, q.x) && same_bits(p.y, q.y) && same_bits(p.strength, q.strength) &&
                  same_bits(p.width, q.width))
          << what << " polyline " << i << " point " << j;
    }
  }
}

// The results of `one` and `two` (the same options but stripe_threads) for the same frames, and
// everything the pipelines keep of the measurement: identical, not close.
void expect_same(const Result& ra, const Result& rb, const Pipeline& one, const Pipeline& two) {
  EXPECT_TRUE(same_bits(ra.diameter_mm, rb.diameter_mm)) << ra.diameter_mm << " " << rb.diameter_mm;
  EXPECT_TRUE(same_bits(ra.uncertainty_mm, rb.uncertainty_mm));
  EXPECT_TRUE(same_bits(ra.major_axis_mm, rb.major_axis_mm));
  EXPECT_TRUE(same_bits(ra.rms_fit_mm, rb.rms_fit_mm));
  EXPECT_TRUE(same_bits(ra.arc_deg, rb.arc_deg));
  EXPECT_EQ(ra.n_points, rb.n_points);
  EXPECT_EQ(ra.n_profiles, rb.n_profiles);
  EXPECT_EQ(ra.decision, rb.decision);
  EXPECT_EQ(ra.reason, rb.reason);
  EXPECT_EQ(ra.model, rb.model);
  EXPECT_EQ(ra.measurement_id, rb.measurement_id);
  const GateFigures &ga = one.gates(), &gb = two.gates();
  for (const auto& [x, y] : {std::pair{ga.mm_per_px, gb.mm_per_px},
                             {ga.scatter_mm, gb.scatter_mm},
                             {ga.rms_mm, gb.rms_mm},
                             {ga.rms_limit_mm, gb.rms_limit_mm},
                             {ga.plane_rms_mm, gb.plane_rms_mm},
                             {ga.plane_limit_mm, gb.plane_limit_mm},
                             {ga.rejected_fraction, gb.rejected_fraction}}) {
    EXPECT_TRUE(same_bits(x, y)) << x << " " << y;
  }
  ASSERT_EQ(one.profiles(), two.profiles());
  for (int i = 0; i < one.profiles(); ++i) {
    const std::string at = "profile " + std::to_string(i);
    expect_same(one.left_stripes(i), two.left_stripes(i), at + " left");
    expect_same(one.right_stripes(i), two.right_stripes(i), at + " right");
    const PipelineStats &sa = one.stats(i), &sb = two.stats(i);
    expect_same(sa.left_stripe, sb.left_stripe, at + " left");
    expect_same(sa.right_stripe, sb.right_stripe, at + " right");
    EXPECT_EQ(sa.pairing.left_points, sb.pairing.left_points) << at;
    EXPECT_EQ(sa.pairing.pairs, sb.pairing.pairs) << at;
    EXPECT_EQ(sa.pairing.no_crossing, sb.pairing.no_crossing) << at;
    EXPECT_EQ(sa.pairing.ambiguous, sb.pairing.ambiguous) << at;
    EXPECT_EQ(sa.pairing.segment_tests, sb.pairing.segment_tests) << at;
    EXPECT_EQ(sa.triangulation.points, sb.triangulation.points) << at;
    EXPECT_EQ(sa.triangulation.rejected, sb.triangulation.rejected) << at;
    EXPECT_TRUE(
        same_bits(sa.triangulation.rms_reprojection_px, sb.triangulation.rms_reprojection_px))
        << at;
    EXPECT_TRUE(same_bits(sa.mm_per_px, sb.mm_per_px)) << at;
    EXPECT_TRUE(same_bits(sa.plane_rms_mm, sb.plane_rms_mm)) << at;
    const auto &pa = one.pairs(i), &pb = two.pairs(i);
    ASSERT_EQ(pa.size(), pb.size()) << at;
    for (size_t j = 0; j < pa.size(); ++j) {
      ASSERT_TRUE(pa[j].left_px == pb[j].left_px && pa[j].right_px == pb[j].right_px)
          << at << " pair " << j;
    }
    const auto &xa = one.points(i), &xb = two.points(i);
    ASSERT_EQ(xa.size(), xb.size()) << at;
    for (size_t j = 0; j < xa.size(); ++j) {
      ASSERT_TRUE(same_bits(xa[j].x(), xb[j].x()) && same_bits(xa[j].y(), xb[j].y()) &&
                  same_bits(xa[j].z(), xb[j].z()))
          << at << " point " << j;
    }
  }
}

// Uniform noise over the whole frame: line candidates everywhere, past the cap.
cv::Mat noise_frame(cv::Size size, int seed) {
  cv::Mat out(size, CV_8U);
  cv::RNG rng(seed);
  rng.fill(out, cv::RNG::UNIFORM, 0, 256);
  return out;
}

// stripe_threads = 2 extracts the right camera on the Pipeline's worker thread: the same numbers
// as on one thread, over a run of measurements with every way the right (or left) camera can fail
// on the worker, each followed by measurements that must still work and still agree.
TEST(Pipeline, TwoStripeThreadsGiveWhatOneGives) {
  const Scene s(10.0);
  const Frames& a = frames_10deg();
  const Frames b = render(s, kArcDeg, 2);
  Frames noisy_right = a;  // a cap on the worker
  noisy_right.right = noise_frame(a.right.size(), 7);
  Frames float64_right = a;  // a frame type no extractor reads
  a.right.convertTo(float64_right.right, CV_64F);
  a.right_off.convertTo(float64_right.right_off, CV_64F);
  Frames float64_left = a;  // the left camera fails on the calling thread, the right one works
  a.left.convertTo(float64_left.left, CV_64F);
  a.left_off.convertTo(float64_left.left_off, CV_64F);
  Frames both_bad = float64_left;  // on one thread the left camera's error is the one reported
  both_bad.right = float64_right.right;
  both_bad.right_off = float64_right.right_off;
  Frames small_off_right = a;  // a laser-off frame of another size
  small_off_right.right_off = a.right_off(cv::Rect(0, 0, 100, 100));

  struct Case {
    StripeMethod method;
    FitModel model;
  };
  for (const Case& c : {Case{StripeMethod::kSteger, FitModel::kEllipse},
                        Case{StripeMethod::kSteger, FitModel::kCircleAxis},
                        Case{StripeMethod::kSteger, FitModel::kCylinder},
                        Case{StripeMethod::kRows, FitModel::kCircleAxis}}) {
    SCOPED_TRACE(std::string(to_string(c.method)) + " " + std::string(to_string(c.model)));
    PipelineOptions o = circle_axis_options(s);
    o.stripe.method = c.method;
    o.model = c.model;
    Pipeline one(o);
    o.stripe_threads = 2;
    Pipeline two(o);
    auto both = [&](const Frames& f) {
      const Result ra =
          one.measure_pair(s.rig.left, s.rig.right, f.left, f.right, f.left_off, f.right_off);
      const Result rb =
          two.measure_pair(s.rig.left, s.rig.right, f.left, f.right, f.left_off, f.right_off);
      expect_same(ra, rb, one, two);
      return rb;
    };
    const Result first = both(a);
    ASSERT_TRUE(first.valid()) << first.reason;
    EXPECT_TRUE(both(b).valid());
    const Result capped = both(noisy_right);
    EXPECT_FALSE(capped.valid());
    if (c.method == StripeMethod::kSteger) {
      EXPECT_EQ(capped.reason.rfind("right image: stripe: ", 0), 0u) << capped.reason;
      EXPECT_NE(capped.reason.find("max_candidates"), std::string::npos) << capped.reason;
    }
    EXPECT_EQ(both(a).diameter_mm, first.diameter_mm);
    const Result typed = both(float64_right);
    EXPECT_EQ(typed.reason.rfind("right image: stripe extraction: the image must have", 0), 0u)
        << typed.reason;
    EXPECT_EQ(both(float64_left).reason.rfind("left image: ", 0), 0u);
    EXPECT_EQ(both(both_bad).reason.rfind("left image: ", 0), 0u);
    EXPECT_EQ(
        both(small_off_right).reason.rfind("right image: stripe extraction: the laser-off", 0), 0u);
    EXPECT_TRUE(both(b).valid());
    const Result last = both(a);
    EXPECT_EQ(last.diameter_mm, first.diameter_mm);
    EXPECT_EQ(last.n_points, first.n_points);
  }

  // Several profiles: the worker extracts each pair's right frame in turn.
  PipelineOptions o = circle_axis_options(s);
  Pipeline one(o);
  o.stripe_threads = 2;
  Pipeline two(o);
  auto to_stereo = [](const Frames& f) {
    return StereoFrames{f.left, f.right, f.left_off, f.right_off};
  };
  const std::vector<StereoFrames> good = {to_stereo(a), to_stereo(b), to_stereo(a)};
  const std::vector<StereoFrames> bad = {to_stereo(a), to_stereo(float64_right), to_stereo(b)};
  for (const auto* frames : {&good, &bad, &good}) {
    const Result ra = one.measure_profiles(s.rig.left, s.rig.right, *frames);
    const Result rb = two.measure_profiles(s.rig.left, s.rig.right, *frames);
    expect_same(ra, rb, one, two);
    if (frames == &good) {
      EXPECT_TRUE(rb.valid()) << rb.reason;
      EXPECT_EQ(rb.n_profiles, 3);
    } else {
      EXPECT_EQ(rb.reason.rfind("profile 2 of 3: right image: ", 0), 0u) << rb.reason;
    }
  }
}

// stripe_ms is the stage's wall time: on two threads it spans both cameras' times, which then
// overlap (their sum may pass it); on one thread it spans their sum.
TEST(Pipeline, StripeTimeIsTheStagesWallTime) {
  const Scene s(10.0);
  const Frames& f = frames_10deg();
  for (int threads : {1, 2}) {
    PipelineOptions o = circle_axis_options(s);
    o.stripe_threads = threads;
    Pipeline p(o);
    const Result r =
        p.measure_pair(s.rig.left, s.rig.right, f.left, f.right, f.left_off, f.right_off);
    ASSERT_TRUE(r.valid()) << r.reason;
    const StageTimings& t = r.timings;
    EXPECT_GT(t.stripe_left_ms, 0.0) << threads;
    EXPECT_GT(t.stripe_right_ms, 0.0) << threads;
    if (threads == 1) {
      EXPECT_GE(t.stripe_ms, t.stripe_left_ms + t.stripe_right_ms);
    } else {
      EXPECT_GE(t.stripe_ms, std::max(t.stripe_left_ms, t.stripe_right_ms));
    }
    EXPECT_LE(t.stripe_ms + t.pairing_ms + t.triangulation_ms + t.fit_ms, t.total_ms) << threads;
  }
}

TEST(Pipeline, StripeThreadsIsOneOrTwo) {
  for (int threads : {0, 3, -1}) {
    PipelineOptions o;
    o.stripe_threads = threads;
    try {
      Pipeline p(o);
      ADD_FAILURE() << "stripe_threads " << threads << " accepted";
    } catch (const MeasureError& e) {
      EXPECT_NE(std::string(e.what()).find("stripe_threads " + std::to_string(threads)),
                std::string::npos)
          << e.what();
    }
  }
}

// PipelineOptions::travel_direction moves each profile's points back along the travel by its
// StereoFrames::travel_mm (into the part's frame); a direction that is no direction is an option
// error, a travel that is no number an invalid result naming the profile.
TEST(Pipeline, ProfilesAreMovedBackAlongTheTravel) {
  const Scene s(10.0);
  const Frames& f = frames_10deg();
  PipelineOptions o = circle_axis_options(s);
  Pipeline still(o);
  o.travel_direction = Eigen::Vector3d(0, 2, 0);  // any length
  Pipeline moving(o);
  const StereoFrames a{f.left, f.right, f.left_off, f.right_off, 0.0};
  const StereoFrames b{f.left, f.right, f.left_off, f.right_off, 3.5};
  const std::vector<StereoFrames> frames = {a, b};
  const Result rs = still.measure_profiles(s.rig.left, s.rig.right, frames);
  const Result rm = moving.measure_profiles(s.rig.left, s.rig.right, frames);
  ASSERT_TRUE(rs.valid()) << rs.reason;
  ASSERT_TRUE(rm.valid()) << rm.reason;
  for (int i = 0; i < 2; ++i) {
    ASSERT_EQ(moving.points(i).size(), still.points(i).size());
    ASSERT_FALSE(still.points(i).empty());
    for (size_t k = 0; k < still.points(i).size(); ++k) {
      const Eigen::Vector3d shift = moving.points(i)[k] - still.points(i)[k];
      EXPECT_NEAR(shift.y(), -frames[i].travel_mm, 1e-12);
      EXPECT_EQ(shift.x(), 0.0);
      EXPECT_EQ(shift.z(), 0.0);
    }
  }
  // Circle-axis projects along the axis: the travel along it changes nothing but rounding.
  EXPECT_NEAR(rm.diameter_mm, rs.diameter_mm, 1e-9);

  const std::vector<StereoFrames> bad = {
      a, {f.left, f.right, f.left_off, f.right_off, std::numeric_limits<double>::quiet_NaN()}};
  const Result r = moving.measure_profiles(s.rig.left, s.rig.right, bad);
  EXPECT_FALSE(r.valid());
  EXPECT_EQ(r.reason.rfind("profile 2 of 2: its travel_mm is not a finite number", 0), 0u)
      << r.reason;

  for (const Eigen::Vector3d& d :
       {Eigen::Vector3d(0, 0, 0),
        Eigen::Vector3d(0, std::numeric_limits<double>::quiet_NaN(), 0)}) {
    PipelineOptions w = o;
    w.travel_direction = d;
    try {
      Pipeline p(w);
      ADD_FAILURE() << "travel_direction " << d.transpose() << " accepted";
    } catch (const MeasureError& e) {
      EXPECT_NE(std::string(e.what()).find("travel_direction"), std::string::npos) << e.what();
    }
  }
}

// With the calibrated laser plane (PipelineOptions::laser_plane) a profile that one camera does
// not see is measured from the other camera's rays through the plane: valid, cameras_used 1, the
// diameter within the stereo tolerance of the truth (the painted stripe lies exactly in the
// plane), the uncertainty larger by the plane's share; without the plane it stays invalid, and a
// plane moved off the sheet moves the diameter. Stereo profiles do not use the plane. The paper
// rig's right camera sees this sheet (tilted 10 degrees towards the left camera) within 5 degrees
// of edge-on, every ray of its stripe: its crossings are refused, by name, not guessed.
TEST(Pipeline, OneCameraIsEnoughWithTheLaserPlane) {
  const Scene s(10.0);
  const Frames& both = frames_10deg();
  const Frames left_only = render(s, kArcDeg, 1, true, false);
  const Frames right_only = render(s, kArcDeg, 1, false, true);
  PipelineOptions o = circle_axis_options(s);
  Pipeline stereo_only(o);
  calib::LaserPlane sheet;
  sheet.point = s.laser.point;
  sheet.normal = s.laser.normal;
  sheet.sigma_offset_mm = 0.01;
  sheet.sigma_tilt_deg = Eigen::Vector2d(0.005, 0.01);
  o.laser_plane = sheet;
  o.one_camera = true;
  Pipeline with_plane(o);
  PipelineOptions gate_only = o;  // the plane for the outlier gate, one camera not allowed
  gate_only.one_camera = false;
  Pipeline plane_not_for_one_camera(gate_only);
  auto measure = [&](Pipeline& p, const Frames& f) {
    return p.measure_pair(s.rig.left, s.rig.right, f.left, f.right, f.left_off, f.right_off);
  };
  const Result stereo = measure(with_plane, both);
  ASSERT_TRUE(stereo.valid()) << stereo.reason;
  EXPECT_EQ(stereo.cameras_used, 2);
  const Result plain = measure(stereo_only, both);
  EXPECT_EQ(stereo.diameter_mm, plain.diameter_mm);
  EXPECT_EQ(stereo.uncertainty_mm, plain.uncertainty_mm);
  for (const Frames* f : {&left_only, &right_only}) {
    const char* seen = f == &left_only ? "left" : "right";
    SCOPED_TRACE(seen);
    const Result refused = measure(stereo_only, *f);
    EXPECT_FALSE(refused.valid());
    EXPECT_NE(refused.reason.find(std::string("found in the ") + seen + " image only"),
              std::string::npos)
        << refused.reason;
    const Result not_allowed = measure(plane_not_for_one_camera, *f);
    EXPECT_FALSE(not_allowed.valid());
    EXPECT_EQ(not_allowed.reason, refused.reason);
    const Result r = measure(with_plane, *f);
    if (f == &right_only) {
      EXPECT_FALSE(r.valid());
      EXPECT_NE(r.reason.find("rays within 5 degrees of the sheet"), std::string::npos) << r.reason;
      continue;
    }
    ASSERT_TRUE(r.valid()) << r.reason;
    EXPECT_EQ(r.cameras_used, 1);
    EXPECT_NEAR(r.diameter_mm, kDiameterMm, kCircleAxisToleranceMm);
    EXPECT_GT(r.uncertainty_mm, 0.0);
    std::printf("%s camera only: D %.4f mm (error %+.4f) +- %.4f mm; stereo %.4f +- %.4f mm\n",
                seen, r.diameter_mm, r.diameter_mm - kDiameterMm, r.uncertainty_mm,
                stereo.diameter_mm, stereo.uncertainty_mm);
    EXPECT_EQ(nlohmann::json(r).at("cameras_used"), 1);
    // The plane's share: a plane known 10 times less well gives a larger uncertainty.
    PipelineOptions loose = o;
    loose.laser_plane->sigma_offset_mm = 0.1;
    loose.laser_plane->sigma_tilt_deg = Eigen::Vector2d(0.05, 0.1);
    Pipeline loose_plane(loose);
    const Result rl = measure(loose_plane, *f);
    ASSERT_TRUE(rl.valid()) << rl.reason;
    EXPECT_EQ(rl.diameter_mm, r.diameter_mm);
    EXPECT_GT(rl.uncertainty_mm, 1.5 * r.uncertainty_mm);
    // A plane 2 mm off the sheet: the rays cross it elsewhere, and the diameter moves.
    PipelineOptions off = o;
    off.laser_plane->point += 2.0 * s.laser.normal;
    Pipeline off_plane(off);
    const Result ro = measure(off_plane, *f);
    ASSERT_TRUE(ro.valid()) << ro.reason;
    EXPECT_GT(std::abs(ro.diameter_mm - r.diameter_mm), 10 * kCircleAxisToleranceMm);
  }
  // Several profiles, one of them seen by one camera: the result is degraded.
  const std::vector<StereoFrames> mixed = {
      {both.left, both.right, both.left_off, both.right_off},
      {left_only.left, left_only.right, left_only.left_off, left_only.right_off}};
  const Result rm = with_plane.measure_profiles(s.rig.left, s.rig.right, mixed);
  ASSERT_TRUE(rm.valid()) << rm.reason;
  EXPECT_EQ(rm.cameras_used, 1);
  EXPECT_NEAR(rm.diameter_mm, kDiameterMm, kCircleAxisToleranceMm);
  // With the travel too: the one-camera profile's points stay moved along it after its plane
  // share is taken (which makes them again from the stripe), as the stereo profile's do.
  PipelineOptions travel = o;
  travel.travel_direction = Eigen::Vector3d::UnitY();
  Pipeline moving(travel);
  std::vector<StereoFrames> moved = mixed;
  moved[0].travel_mm = 1.5;
  moved[1].travel_mm = 3.5;
  const Result rt = moving.measure_profiles(s.rig.left, s.rig.right, moved);
  ASSERT_TRUE(rt.valid()) << rt.reason;
  EXPECT_EQ(rt.cameras_used, 1);
  EXPECT_NEAR(rt.diameter_mm, rm.diameter_mm, 1e-9);  // circle-axis: along its axis
  for (int i = 0; i < 2; ++i) {
    ASSERT_EQ(moving.points(i).size(), with_plane.points(i).size()) << i;
    for (size_t k = 0; k < moving.points(i).size(); ++k) {
      EXPECT_NEAR((moving.points(i)[k] - with_plane.points(i)[k]).y(), -moved[i].travel_mm, 1e-9)
          << "profile " << i << ", point " << k;
    }
  }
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
  // With two threads the worker's extractor and its thread's allocations count too.
  for (int threads : {1, 2}) {
    for (StripeMethod method : {StripeMethod::kSteger, StripeMethod::kRows}) {
      for (FitModel model : {FitModel::kEllipse, FitModel::kCircleAxis, FitModel::kCylinder}) {
        // The default weights, and the expected ones with the points' sigmas beside them.
        for (FitWeights weights : {FitWeights::kResiduals, FitWeights::kExpected}) {
          PipelineOptions o = circle_axis_options(s);
          o.model = model;
          o.stripe.method = method;
          o.stripe_threads = threads;
          o.fit.weights = weights;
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
          std::printf(
              "%s %s, %d stripe thread(s): live heap %lld bytes after the first measurement, %+lld "
              "after 20 more\n",
              std::string(to_string(method)).c_str(), std::string(to_string(model)).c_str(),
              threads, before, after - before);
          EXPECT_EQ(after, before);
        }
      }
    }
  }
  // Several profiles (the same frames three times): the per-profile buffers are sized by the
  // first call and reused.
  for (int threads : {1, 2}) {
    for (FitModel model : {FitModel::kCircleAxis, FitModel::kCylinder}) {
      PipelineOptions o = circle_axis_options(s);
      o.model = model;
      o.stripe_threads = threads;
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
      std::printf("3 profiles, %s, %d stripe thread(s): live heap %+lld bytes after 10 more\n",
                  std::string(to_string(model)).c_str(), threads, after - before);
      EXPECT_EQ(after, before);
    }
  }
#endif
}

// The laser-plane options (sheet_outliers, tilt_bias) are checked by name; the tilt-bias
// correction needs the sheet's width and the laser's position only when it is enabled.
TEST(Pipeline, SheetOptionsAreValidatedByName) {
  const auto refused = [](const PipelineOptions& o, const std::string& field) {
    try {
      Pipeline p(o);
      ADD_FAILURE() << field << " accepted";
    } catch (const MeasureError& e) {
      EXPECT_NE(std::string(e.what()).find(field), std::string::npos) << e.what();
    }
  };
  PipelineOptions o;
  o.sheet_outliers.max_off_fraction = 0.0;
  refused(o, "sheet_outliers option max_off_fraction");
  o = PipelineOptions{};
  o.sheet_outliers.max_distance_factor = -1.0;
  refused(o, "sheet_outliers option max_distance_factor");
  o = PipelineOptions{};
  o.sheet_outliers.min_distance_mm = std::nan("");
  refused(o, "sheet_outliers option min_distance_mm");
  o = PipelineOptions{};
  o.tilt_bias.enabled = true;
  refused(o, "tilt_bias option sheet_width_mm");
  o.tilt_bias.sheet_width_mm = 0.3;
  refused(o, "tilt_bias option laser_source");
  o.tilt_bias.laser_source = Eigen::Vector3d(290, 120, 520);
  EXPECT_NO_THROW(Pipeline{o});
  o.tilt_bias.enabled = false;
  o.tilt_bias.sheet_width_mm = 0.0;
  EXPECT_NO_THROW(Pipeline{o});  // off: nothing needed
}

}  // namespace
}  // namespace station::measure

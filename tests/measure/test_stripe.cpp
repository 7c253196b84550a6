// Stripe centres on analytic images: straight, curved and saturated stripes, specks, ROI, ambient.
#include <algorithm>
#include <cmath>
#include <functional>
#include <numbers>
#include <random>
#include <vector>

#include <gtest/gtest.h>
#include <Eigen/Dense>
#include <opencv2/core.hpp>
#include <opencv2/imgproc.hpp>

#include "measure/error.h"
#include "measure/stripe.h"
#include "measure/stripe_cleaning.h"
#include "measure/stripe_columns.h"
#include "measure/stripe_curvature.h"
#include "measure/stripe_local_fit.h"
#include "measure/stripe_steger.h"

namespace station::measure {
namespace {

// The scenario of every test unless it says otherwise: a Gaussian stripe of 1/e^2 full width
// 3 px, 200 DN at its peak over a 20 DN floor, 2 DN of Gaussian noise, quantised to 8 bits.
constexpr double kWidthPx = 3.0;
constexpr double kPeakDn = 180.0;  // over the floor
constexpr double kFloorDn = 20.0;
constexpr double kNoiseDn = 2.0;
// Centre accuracy required at that noise: RMS distance to the analytic centreline.
constexpr double kMaxRmsPx = 0.05;

struct P2 {
  double x, y;
};

double segment_distance(const P2& p, const P2& a, const P2& b) {
  const double dx = b.x - a.x, dy = b.y - a.y;
  const double l2 = dx * dx + dy * dy;
  double t = l2 > 0 ? ((p.x - a.x) * dx + (p.y - a.y) * dy) / l2 : 0.0;
  t = std::clamp(t, 0.0, 1.0);
  return std::hypot(p.x - a.x - t * dx, p.y - a.y - t * dy);
}

double polyline_distance(const P2& p, const std::vector<P2>& line) {
  double best = 1e300;
  for (size_t i = 1; i < line.size(); ++i)
    best = std::min(best, segment_distance(p, line[i - 1], line[i]));
  return best;
}

// Paints peak * exp(-2 d^2 / w0^2) (w0 = half the 1/e^2 width, d the distance to the polyline)
// onto `light`, integrated over each pixel with 4 x 4 samples.
void paint_stripe(cv::Mat& light, const std::vector<P2>& line, double peak, double width_px) {
  const double w0 = 0.5 * width_px;
  const int margin = static_cast<int>(std::ceil(2.5 * width_px)) + 1;
  cv::Mat dist(light.rows * 4, light.cols * 4, CV_64F, cv::Scalar(1e9));
  for (size_t i = 1; i < line.size(); ++i) {
    const P2& a = line[i - 1];
    const P2& b = line[i];
    const int x0 = std::max(0, static_cast<int>(std::floor(std::min(a.x, b.x))) - margin);
    const int x1 =
        std::min(light.cols - 1, static_cast<int>(std::ceil(std::max(a.x, b.x))) + margin);
    const int y0 = std::max(0, static_cast<int>(std::floor(std::min(a.y, b.y))) - margin);
    const int y1 =
        std::min(light.rows - 1, static_cast<int>(std::ceil(std::max(a.y, b.y))) + margin);
    for (int y = y0; y <= y1; ++y) {
      for (int x = x0; x <= x1; ++x) {
        for (int sy = 0; sy < 4; ++sy) {
          for (int sx = 0; sx < 4; ++sx) {
            const P2 p{x - 0.375 + 0.25 * sx, y - 0.375 + 0.25 * sy};
            double& d = dist.at<double>(4 * y + sy, 4 * x + sx);
            d = std::min(d, segment_distance(p, a, b));
          }
        }
      }
    }
  }
  for (int y = 0; y < light.rows; ++y) {
    for (int x = 0; x < light.cols; ++x) {
      double sum = 0.0;
      for (int s = 0; s < 16; ++s) {
        const double d = dist.at<double>(4 * y + s / 4, 4 * x + s % 4);
        sum += std::exp(-2.0 * d * d / (w0 * w0));
      }
      light.at<double>(y, x) += peak * sum / 16.0;
    }
  }
}

// Floor + light + noise, rounded and clipped to 8 bits.
cv::Mat quantise(const cv::Mat& light, double noise_dn, std::uint64_t seed) {
  std::mt19937_64 rng(seed);
  std::normal_distribution<double> n(0.0, noise_dn);
  cv::Mat out(light.size(), CV_8U);
  for (int y = 0; y < light.rows; ++y) {
    for (int x = 0; x < light.cols; ++x) {
      out.at<unsigned char>(y, x) =
          cv::saturate_cast<unsigned char>(std::lround(light.at<double>(y, x) + n(rng)));
    }
  }
  return out;
}

cv::Mat floor_image(cv::Size size) { return cv::Mat(size, CV_64F, cv::Scalar(kFloorDn)); }

std::vector<P2> straight_line(P2 centre, double angle_deg, double length) {
  const double a = angle_deg * std::numbers::pi / 180.0;
  const P2 d{std::cos(a) * 0.5 * length, std::sin(a) * 0.5 * length};
  return {{centre.x - d.x, centre.y - d.y}, {centre.x + d.x, centre.y + d.y}};
}

// Dense samples of an arc of the ellipse centre c, semi-axes (a, b), rotated by phi.
std::vector<P2> ellipse_arc(P2 c, double a, double b, double phi_deg, double t0_deg,
                            double t1_deg) {
  std::vector<P2> out;
  const double phi = phi_deg * std::numbers::pi / 180.0;
  const int n = 4000;
  for (int i = 0; i <= n; ++i) {
    const double t = (t0_deg + (t1_deg - t0_deg) * i / n) * std::numbers::pi / 180.0;
    const double u = a * std::cos(t), v = b * std::sin(t);
    out.push_back(
        {c.x + std::cos(phi) * u - std::sin(phi) * v, c.y + std::sin(phi) * u + std::cos(phi) * v});
  }
  return out;
}

bool near_end(const StripePoint& p, const std::vector<P2>& truth, double margin = 4.0) {
  return std::hypot(p.x - truth.front().x, p.y - truth.front().y) < margin ||
         std::hypot(p.x - truth.back().x, p.y - truth.back().y) < margin;
}

struct Accuracy {
  double rms_px = 0.0;
  double max_px = 0.0;
  int points = 0;  // compared (away from the ends)
  int polylines = 0;
};

// RMS distance of the extracted points to the true centreline, leaving out points within
// `end_margin` px of the centreline's ends (the stripe's rounded caps).
Accuracy accuracy(const Polylines& lines, const std::vector<P2>& truth, double end_margin = 4.0) {
  Accuracy acc;
  acc.polylines = lines.size();
  double sum = 0.0;
  for (const auto& p : lines.all_points()) {
    const P2 q{p.x, p.y};
    if (near_end(p, truth, end_margin)) continue;
    const double d = polyline_distance(q, truth);
    sum += d * d;
    acc.max_px = std::max(acc.max_px, d);
    ++acc.points;
  }
  acc.rms_px = acc.points > 0 ? std::sqrt(sum / acc.points) : 1e9;
  return acc;
}

Polylines extract(const cv::Mat& image, const StripeOptions& o, const cv::Mat& off = cv::Mat()) {
  if (o.method == StripeMethod::kSteger) return extract_stripes_steger(image, off, o);
  return extract_stripes_columns(image, off, o);
}

StripeOptions options_for(StripeMethod m) {
  StripeOptions o;
  o.method = m;
  o.width_px = kWidthPx;
  // The painter draws the profile around the curve itself, as no lens would: nothing to take out.
  o.psf_sigma_px = 0.0;
  return o;
}

const cv::Size kSize(400, 300);

std::string method_name(const ::testing::TestParamInfo<StripeMethod>& info) {
  return std::string(to_string(info.param));
}

std::string method_angle_name(
    const ::testing::TestParamInfo<std::tuple<StripeMethod, double>>& info) {
  const double angle = std::get<1>(info.param);
  return std::string(to_string(std::get<0>(info.param))) + "_" + (angle < 0 ? "minus" : "") +
         std::to_string(static_cast<int>(std::lround(std::abs(angle)))) + "deg";
}

// Pixel locking: the noise-free bias of the centre as a function of the stripe's sub-pixel
// position. Limit: 0.003 px at every phase, for every method.
constexpr double kMaxPhaseBiasPx = 0.003;

class PixelLocking : public ::testing::TestWithParam<StripeMethod> {};

TEST_P(PixelLocking, NoiseFreeBiasOverSubPixelPhases) {
  const StripeMethod method = GetParam();
  double worst = 0.0;
  for (int i = 0; i <= 10; ++i) {
    const double phase = 0.05 * i;
    // A horizontal stripe (vertical for kRows) at row 50 + phase, pixel-integrated, no floor.
    cv::Mat light(100, 100, CV_64F, cv::Scalar(0.0));
    const bool vertical = method == StripeMethod::kRows;
    const std::vector<P2> line =
        vertical ? std::vector<P2>{{50.0 + phase, -10.0}, {50.0 + phase, 110.0}}
                 : std::vector<P2>{{-10.0, 50.0 + phase}, {110.0, 50.0 + phase}};
    paint_stripe(light, line, kPeakDn, kWidthPx);
    cv::Mat img;
    light.convertTo(img, CV_32F);
    StripeOptions o = options_for(method);
    const Polylines lines = extract(img, o);
    ASSERT_EQ(lines.size(), 1) << "phase " << phase;
    double mean = 0.0;
    for (const auto& p : lines.all_points()) mean += (vertical ? p.x : p.y) - 50.0 - phase;
    mean /= lines.total_points();
    EXPECT_LT(std::abs(mean), kMaxPhaseBiasPx) << "phase " << phase;
    worst = std::max(worst, std::abs(mean));
  }
  std::printf("%s: worst noise-free bias over sub-pixel phases %.5f px\n",
              std::string(to_string(method)).c_str(), worst);
}

INSTANTIATE_TEST_SUITE_P(All, PixelLocking,
                         ::testing::Values(StripeMethod::kSteger, StripeMethod::kColumns,
                                           StripeMethod::kRows),
                         method_name);

// The pixel-phase ripple of Steger's centres on a stripe that leans from the pixel columns: an
// exact straight Gaussian line (sigma 0.9 px, 1/e^2 width 3.6 px, peak 180, no noise, float
// pixels) at leans 0 to 45 degrees and 7 sub-pixel placements each; the centres' offsets across
// the line are fitted with the first harmonic of the line's phase on the pixel grid in each row.
// Without the exact last Newton step (Lanczos-interpolated derivatives only) the harmonic was
// 0.0013 px at 0 degrees and 0.0049 to 0.0071 px from 17 to 45; with it 0.00045 px at 0 degrees
// (what the pixel sampling of a 0.9 px line leaves, shrinking as the line leans) and 0.00015 px
// or less from 17 degrees on. Limits: kMaxRipplePx at every lean, kMaxLeaningRipplePx from
// kLeaningDeg.
constexpr double kMaxRipplePx = 0.001;
constexpr double kMaxLeaningRipplePx = 0.0003;
constexpr double kLeaningDeg = 17.0;

// The pixel integral of peak * exp(-d^2 / (2 sigma^2)), d the signed distance to the line
// through c with unit normal (nx, ny), nx >= 0.5: exact across x (erf), 64 samples along y.
cv::Mat exact_line_image(cv::Size size, P2 c, double nx, double ny, double sigma, double peak) {
  cv::Mat img(size, CV_32F, cv::Scalar(0.0f));
  const double k = 1.0 / (sigma * std::numbers::sqrt2);
  constexpr int kRowSamples = 64;
  for (int y = 0; y < size.height; ++y) {
    for (int x = 0; x < size.width; ++x) {
      const double d_centre = (x - c.x) * nx + (y - c.y) * ny;
      if (std::abs(d_centre) > 7.0 * sigma + 1.5) continue;
      double sum = 0.0;
      for (int s = 0; s < kRowSamples; ++s) {
        const double yy = y - 0.5 + (s + 0.5) / kRowSamples;
        const double a = (x - 0.5 - c.x) * nx + (yy - c.y) * ny;  // d at the pixel's left edge
        sum += (std::erf((a + nx) * k) - std::erf(a * k)) / (2.0 * k * nx);
      }
      // The integral across x of exp(-d^2 / (2 sigma^2)) is sqrt(pi) / (2 k nx) times the
      // difference of the erfs.
      img.at<float>(y, x) =
          static_cast<float>(peak * std::sqrt(std::numbers::pi) * sum / kRowSamples);
    }
  }
  return img;
}

TEST(LeaningStripe, StegerCentresDoNotRippleWithThePixelPhase) {
  const double sigma = 0.9;
  StripeOptions o = options_for(StripeMethod::kSteger);
  o.width_px = 4.0 * sigma;
  for (double lean : {0.0, 5.0, 10.0, 17.0, 25.0, 30.0, 35.0, 45.0}) {
    const double a = lean * std::numbers::pi / 180.0;
    const double nx = std::cos(a), ny = -std::sin(a);  // the line runs along (sin a, cos a)
    double c1 = 0.0, s1 = 0.0, sum2 = 0.0;
    int n = 0;
    for (double phase : {0.0, 0.13, 0.29, 0.41, 0.57, 0.71, 0.88}) {
      const P2 c{80.0 + phase, 80.0};
      const cv::Mat img = exact_line_image(cv::Size(160, 160), c, nx, ny, sigma, kPeakDn);
      const Polylines lines = extract(img, o);
      for (const auto& q : lines.all_points()) {
        if (std::abs(q.y - c.y) > 50.0) continue;  // away from the image's border
        const double e = (q.x - c.x) * nx + (q.y - c.y) * ny;
        const double line_x = c.x + (q.y - c.y) * std::tan(a);
        const double w = 2.0 * std::numbers::pi * (line_x - std::floor(line_x));
        c1 += e * std::cos(w);
        s1 += e * std::sin(w);
        sum2 += e * e;
        ++n;
      }
    }
    ASSERT_GT(n, 7 * 90) << lean;
    const double ripple = 2.0 * std::hypot(c1, s1) / n;
    std::printf("steger, line leaning %4.1f deg: pixel-phase ripple %.5f px, RMS offset %.5f px\n",
                lean, ripple, std::sqrt(sum2 / n));
    EXPECT_LT(ripple, kMaxRipplePx) << lean;
    if (lean >= kLeaningDeg) {
      EXPECT_LT(ripple, kMaxLeaningRipplePx) << lean;
    }
  }
}

class StraightStripe : public ::testing::TestWithParam<std::tuple<StripeMethod, double>> {};

TEST_P(StraightStripe, CentreWithinLimit) {
  const auto [method, angle] = GetParam();
  const auto truth = straight_line({200.3, 150.6}, angle, 220.0);
  cv::Mat light = floor_image(kSize);
  paint_stripe(light, truth, kPeakDn, kWidthPx);
  double worst = 0.0;
  for (std::uint64_t seed = 1; seed <= 3; ++seed) {
    const Polylines lines = extract(quantise(light, kNoiseDn, seed), options_for(method));
    const Accuracy acc = accuracy(lines, truth);
    EXPECT_EQ(acc.polylines, 1) << "seed " << seed;
    EXPECT_GT(acc.points, 150) << "seed " << seed;
    EXPECT_LT(acc.rms_px, kMaxRmsPx) << "seed " << seed;
    worst = std::max(worst, acc.rms_px);
    // Width and peak estimates (pixel integration widens the profile a little).
    for (const auto& p : lines.all_points()) {
      if (near_end(p, truth, 6.0)) continue;
      EXPECT_NEAR(p.width, kWidthPx, 1.2);
      EXPECT_NEAR(p.strength, kPeakDn, 40.0);
    }
  }
  RecordProperty("worst_rms_px", std::to_string(worst));
  std::printf("%s %5.1f deg: worst centre RMS %.4f px\n", std::string(to_string(method)).c_str(),
              angle, worst);
}

INSTANTIATE_TEST_SUITE_P(Steger, StraightStripe,
                         ::testing::Combine(::testing::Values(StripeMethod::kSteger),
                                            ::testing::Values(0.0, 10.0, 30.0, 45.0, 60.0, 80.0,
                                                              90.0, 135.0)),
                         method_angle_name);
INSTANTIATE_TEST_SUITE_P(Columns, StraightStripe,
                         ::testing::Combine(::testing::Values(StripeMethod::kColumns),
                                            ::testing::Values(0.0, 10.0, -25.0)),
                         method_angle_name);
INSTANTIATE_TEST_SUITE_P(Rows, StraightStripe,
                         ::testing::Combine(::testing::Values(StripeMethod::kRows),
                                            ::testing::Values(90.0, 80.0, 65.0)),
                         method_angle_name);

TEST(CurvedStripe, EllipseArcCentreWithinLimit) {
  // An arc of an ellipse with semi-axes 170 x 100 px: the radius of curvature goes down to 59 px.
  const auto truth = ellipse_arc({200.0, 150.0}, 170.0, 100.0, 12.0, 200.0, 330.0);
  cv::Mat light = floor_image(kSize);
  paint_stripe(light, truth, kPeakDn, kWidthPx);
  const cv::Mat img = quantise(light, kNoiseDn, 7);
  const Accuracy acc = accuracy(extract(img, options_for(StripeMethod::kSteger)), truth);
  EXPECT_EQ(acc.polylines, 1);
  EXPECT_GT(acc.points, 250);
  EXPECT_LT(acc.rms_px, kMaxRmsPx);
  std::printf("steger ellipse arc: centre RMS %.4f px, max %.4f px, %d points\n", acc.rms_px,
              acc.max_px, acc.points);
}

TEST(CurvedStripe, RingsAreCentredWithoutTheSmoothingBias) {
  // Gaussian smoothing pulls a curved ridge towards its centre by (sigma^2 + psf^2 + 1/6) / (2 R):
  // 0.012 px at R = 50 px for sigma = 1 and no lens blur. After the correction the noise-free mean
  // radial error must stay under 0.002 px from R = 30 px up, for the automatic sigma and a wider
  // one, and for a ring blurred by a lens (a narrower painted ring, then a 2D Gaussian of 0.56 px,
  // so that the stripe is as wide as the others): the lens's pull is taken out too.
  for (double sigma : {0.0, 1.5, -1.0}) {
    const bool lens = sigma < 0.0;
    const double psf = lens ? 0.56 : 0.0;
    const double painted_width =
        lens ? 4.0 * std::sqrt(0.25 * 0.25 * kWidthPx * kWidthPx - psf * psf) : kWidthPx;
    for (double radius : {30.0, 60.0, 150.0}) {
      const int size = static_cast<int>(2 * radius + 40);
      const P2 c{size / 2.0 + 0.31, size / 2.0 + 0.17};
      std::vector<P2> ring;
      for (int i = 0; i <= 2000; ++i) {
        const double t = 2.0 * std::numbers::pi * i / 2000;
        ring.push_back({c.x + radius * std::cos(t), c.y + radius * std::sin(t)});
      }
      cv::Mat light(size, size, CV_64F, cv::Scalar(0.0));
      paint_stripe(light, ring, kPeakDn, painted_width);
      if (lens) cv::GaussianBlur(light, light, cv::Size(7, 7), psf, psf, cv::BORDER_REPLICATE);
      cv::Mat img;
      light.convertTo(img, CV_32F);
      StripeOptions o = options_for(StripeMethod::kSteger);
      o.sigma_px = std::max(sigma, 0.0);
      o.psf_sigma_px = psf;
      const Polylines lines = extract(img, o);
      ASSERT_GE(lines.size(), 1);
      double mean = 0.0;
      for (const auto& p : lines.all_points()) mean += std::hypot(p.x - c.x, p.y - c.y) - radius;
      mean /= lines.total_points();
      std::printf("ring R %.0f, sigma %s, lens %.2f px: mean radial error %+.4f px\n", radius,
                  sigma > 0.0 ? "1.5" : "auto", psf, mean);
      EXPECT_LT(std::abs(mean), 0.002) << "sigma " << sigma << " R " << radius;
    }
  }
}

TEST(CurvedStripe, FlatArcWithColumns) {
  // A flat arc (slope within 30 degrees of the rows) suits the column method.
  const auto truth = ellipse_arc({200.0, 40.0}, 180.0, 200.0, 0.0, 60.0, 120.0);
  cv::Mat light = floor_image(kSize);
  paint_stripe(light, truth, kPeakDn, kWidthPx);
  const Accuracy acc =
      accuracy(extract(quantise(light, kNoiseDn, 8), options_for(StripeMethod::kColumns)), truth);
  EXPECT_EQ(acc.polylines, 1);
  EXPECT_GT(acc.points, 150);
  EXPECT_LT(acc.rms_px, kMaxRmsPx);
  std::printf("columns flat arc: centre RMS %.4f px\n", acc.rms_px);
}

class SaturatedStripe : public ::testing::TestWithParam<StripeMethod> {};

TEST_P(SaturatedStripe, CentredWithoutBias) {
  // Peak 3.5 times the 8-bit range: a clipped plateau about 2.5 px wide.
  const StripeMethod method = GetParam();
  const double angle =
      method == StripeMethod::kRows ? 75.0 : (method == StripeMethod::kColumns ? 12.0 : 33.0);
  const auto truth = straight_line({200.4, 150.2}, angle, 220.0);
  cv::Mat light = floor_image(kSize);
  paint_stripe(light, truth, 900.0, kWidthPx);
  const cv::Mat img = quantise(light, kNoiseDn, 11);
  int saturated = 0;
  for (int y = 0; y < img.rows; ++y) {
    for (int x = 0; x < img.cols; ++x) saturated += img.at<unsigned char>(y, x) == 255;
  }
  ASSERT_GT(saturated, 300);  // the scenario really is saturated
  const Polylines lines = extract(img, options_for(method));
  const Accuracy acc = accuracy(lines, truth);
  EXPECT_EQ(acc.polylines, 1);
  EXPECT_GT(acc.points, 150);
  EXPECT_LT(acc.rms_px, kMaxRmsPx);
  // No bias: the mean signed offset across the line is far below the limit.
  const double a = angle * std::numbers::pi / 180.0;
  double mean = 0.0;
  for (const auto& p : lines.all_points()) {
    mean += -(p.x - 200.4) * std::sin(a) + (p.y - 150.2) * std::cos(a);
  }
  mean /= lines.total_points();
  EXPECT_LT(std::abs(mean), 0.02);
  std::printf("%s saturated: centre RMS %.4f px, mean offset %.4f px\n",
              std::string(to_string(method)).c_str(), acc.rms_px, mean);
}

INSTANTIATE_TEST_SUITE_P(All, SaturatedStripe,
                         ::testing::Values(StripeMethod::kSteger, StripeMethod::kColumns,
                                           StripeMethod::kRows),
                         method_name);

TEST(Rejection, SpecksAndAShortReflectionAreDropped) {
  const auto truth = ellipse_arc({200.0, 150.0}, 160.0, 110.0, 0.0, 200.0, 320.0);
  cv::Mat light = floor_image(kSize);
  paint_stripe(light, truth, kPeakDn, kWidthPx);
  // A short spurious reflection (15 px) and 25 bright specks of 1 to 3 px.
  const auto reflection = straight_line({120.0, 230.0}, 20.0, 15.0);
  paint_stripe(light, reflection, 150.0, kWidthPx);
  std::mt19937_64 rng(3);
  std::uniform_real_distribution<double> ux(10, 390), uy(10, 290), ur(0.5, 1.5);
  std::vector<P2> specks;
  while (specks.size() < 25) {
    const P2 s{ux(rng), uy(rng)};
    if (polyline_distance(s, truth) < 12.0) continue;
    specks.push_back(s);
    const double r = ur(rng);
    for (int y = static_cast<int>(s.y) - 3; y <= static_cast<int>(s.y) + 3; ++y) {
      for (int x = static_cast<int>(s.x) - 3; x <= static_cast<int>(s.x) + 3; ++x) {
        const double d2 = (x - s.x) * (x - s.x) + (y - s.y) * (y - s.y);
        light.at<double>(y, x) += 220.0 * std::exp(-d2 / (r * r));
      }
    }
  }
  const cv::Mat img = quantise(light, kNoiseDn, 5);
  for (StripeMethod m : {StripeMethod::kSteger}) {
    const Polylines lines = extract(img, options_for(m));
    const Accuracy acc = accuracy(lines, truth);
    EXPECT_EQ(acc.polylines, 1);
    EXPECT_LT(acc.rms_px, kMaxRmsPx);
    for (const auto& p : lines.all_points()) {
      if (near_end(p, truth)) continue;
      EXPECT_LT(polyline_distance({p.x, p.y}, truth), 0.5) << p.x << ", " << p.y;
    }
  }
}

TEST(Rejection, ColumnOutliersFromASpeckAreRejected) {
  // A speck brighter than the stripe in a few columns takes those columns' peaks; the smooth-fit
  // check and the linking must keep it out.
  const auto truth = straight_line({200.0, 150.0}, 5.0, 300.0);
  cv::Mat light = floor_image(kSize);
  paint_stripe(light, truth, kPeakDn, kWidthPx);
  for (int y = 100; y < 104; ++y) {
    for (int x = 150; x < 153; ++x) light.at<double>(y, x) += 230.0;
  }
  const Polylines lines =
      extract(quantise(light, kNoiseDn, 9), options_for(StripeMethod::kColumns));
  const Accuracy acc = accuracy(lines, truth);
  EXPECT_LE(acc.polylines, 2);
  EXPECT_LT(acc.max_px, 0.3);
  EXPECT_LT(acc.rms_px, kMaxRmsPx);
}

TEST(Roi, OnlyTheRoiIsSearchedAndRead) {
  const auto inside = straight_line({100.0, 150.0}, 80.0, 200.0);
  const auto outside = straight_line({300.0, 150.0}, 80.0, 200.0);
  cv::Mat light = floor_image(kSize);
  paint_stripe(light, inside, kPeakDn, kWidthPx);
  cv::Mat with_outside = light.clone();
  paint_stripe(with_outside, outside, kPeakDn, kWidthPx);
  // A bright block right outside the ROI: reading it would change the centres near the border.
  with_outside(cv::Rect(200, 0, 40, 300)) += 200.0;
  for (StripeMethod m : {StripeMethod::kSteger, StripeMethod::kRows}) {
    StripeOptions o = options_for(m);
    o.roi = cv::Rect(20, 30, 180, 240);
    const Polylines a = extract(quantise(light, kNoiseDn, 4), o);
    const Polylines b = extract(quantise(with_outside, kNoiseDn, 4), o);
    ASSERT_EQ(a.size(), 1);
    ASSERT_EQ(a.total_points(), b.total_points());
    for (int i = 0; i < a.total_points(); ++i) {
      const auto& p = a.all_points()[i];
      EXPECT_TRUE(o.roi.contains(
          cv::Point(static_cast<int>(std::lround(p.x)), static_cast<int>(std::lround(p.y)))));
      EXPECT_EQ(p.x, b.all_points()[i].x);
      EXPECT_EQ(p.y, b.all_points()[i].y);
    }
    EXPECT_LT(accuracy(a, inside).rms_px, kMaxRmsPx);
  }
}

TEST(Roi, OutsideTheImageIsAnError) {
  StripeOptions o = options_for(StripeMethod::kSteger);
  o.roi = cv::Rect(1000, 1000, 50, 50);
  const cv::Mat img(100, 100, CV_8U, cv::Scalar(0));
  EXPECT_THROW(extract(img, o), MeasureError);
}

TEST(Background, SubtractionRemovesAStructuredAmbient) {
  // Ambient light with structure on the scale of the stripe's curvature, a lamp's glare and a
  // specular highlight (a thin bright line, in both frames) crossing the stripe; the laser-off
  // frame carries its own noise.
  cv::Mat ambient(kSize, CV_64F);
  for (int y = 0; y < kSize.height; ++y) {
    for (int x = 0; x < kSize.width; ++x) {
      const double lamp =
          120.0 * std::exp(-((x - 300.0) * (x - 300.0) + (y - 80.0) * (y - 80.0)) / 800.0);
      ambient.at<double>(y, x) =
          30.0 + 25.0 * std::sin(x / 9.0) * std::cos(y / 13.0) + 0.1 * x + lamp;
    }
  }
  paint_stripe(ambient, straight_line({200.0, 60.0}, 100.0, 180.0), 140.0, 2.5);
  const auto truth = ellipse_arc({200.0, 150.0}, 160.0, 110.0, 0.0, 200.0, 320.0);
  cv::Mat light = ambient.clone();
  paint_stripe(light, truth, kPeakDn, kWidthPx);
  const cv::Mat on = quantise(light, kNoiseDn, 21);
  const cv::Mat off = quantise(ambient, kNoiseDn, 22);

  cv::Mat diff;
  subtract_background(on, off, &diff);
  ASSERT_EQ(diff.type(), CV_32F);
  for (int y = 0; y < on.rows; y += 7) {
    for (int x = 0; x < on.cols; x += 5) {
      const double want = std::max(0, on.at<unsigned char>(y, x) - off.at<unsigned char>(y, x));
      EXPECT_EQ(diff.at<float>(y, x), want);
    }
  }
  const Polylines with = extract(on, options_for(StripeMethod::kSteger), off);
  const Accuracy acc = accuracy(with, truth);
  EXPECT_EQ(acc.polylines, 1);
  EXPECT_GT(acc.points, 250);
  EXPECT_LT(acc.rms_px, kMaxRmsPx);
  // Without the laser-off frame the highlight comes through as a stripe.
  const Polylines without = extract(on, options_for(StripeMethod::kSteger));
  int stray = 0;
  for (const auto& p : without.all_points()) stray += polyline_distance({p.x, p.y}, truth) > 2.0;
  EXPECT_GT(stray, 0);
  std::printf("ambient: centre RMS with the laser-off frame %.4f px; %d stray points without\n",
              acc.rms_px, stray);
}

TEST(Background, MismatchedFramesAreAnError) {
  const cv::Mat on(100, 100, CV_8U, cv::Scalar(0));
  const cv::Mat off(90, 100, CV_8U, cv::Scalar(0));
  EXPECT_THROW(extract(on, options_for(StripeMethod::kSteger), off), MeasureError);
  const cv::Mat colour(100, 100, CV_8UC3, cv::Scalar(0, 0, 0));
  EXPECT_THROW(extract(colour, options_for(StripeMethod::kRows)), MeasureError);
}

TEST(Extractor, ReuseGivesTheSameResultAndNoStalePoints) {
  const auto truth = straight_line({200.0, 150.0}, 70.0, 200.0);
  cv::Mat light = floor_image(kSize);
  paint_stripe(light, truth, kPeakDn, kWidthPx);
  const cv::Mat a = quantise(light, kNoiseDn, 1);
  const cv::Mat empty = quantise(floor_image(kSize), kNoiseDn, 2);
  StegerExtractor extractor(options_for(StripeMethod::kSteger));
  Polylines first, again, none;
  extractor.extract(a, cv::Mat(), &first);
  extractor.extract(empty, cv::Mat(), &none);
  EXPECT_EQ(none.size(), 0);
  extractor.extract(a, cv::Mat(), &again);
  ASSERT_EQ(first.total_points(), again.total_points());
  for (int i = 0; i < first.total_points(); ++i) {
    EXPECT_EQ(first.all_points()[i].x, again.all_points()[i].x);
  }
}

// A stripe-like polyline: an arc of radius `radius` px sampled every `step` px, with Gaussian
// noise of `noise` px and, every `outlier_every` points (0: never), a point pushed 2 px off it;
// `round` puts every point on the pixel grid (exact ties between windows).
Polylines noisy_arc(int n, double radius, double step, double noise, int outlier_every, int seed,
                    bool round = false) {
  std::mt19937 rng(seed);
  std::normal_distribution<double> g(0.0, noise);
  Polylines lines;
  lines.begin_polyline();
  for (int i = 0; i < n; ++i) {
    const double t = i * step / radius;
    double x = 300.0 + radius * std::sin(t) + g(rng);
    double y = 200.0 + radius * (1.0 - std::cos(t)) + g(rng);
    if (outlier_every > 0 && i % outlier_every == outlier_every / 2) y += 2.0;
    if (round) x = std::round(x), y = std::round(y);
    lines.push_back({x, y, 100.0, 3.0});
  }
  return lines;
}

// The curvature fits as Eigen computes them: the quadratic of fit_local_quadratic, then the cubic
// through the same points by Eigen's LDLT, taken if its rcond is above 1e-12.
bool eigen_slope_and_curvature(std::span<const StripePoint> line, int i, int half,
                               LocalQuadratic* q) {
  if (!fit_local_quadratic(line, i, half, true, q)) return false;
  const int lo = std::max(0, i - half);
  const int hi = std::min(static_cast<int>(line.size()) - 1, i + half);
  if (hi - lo + 1 < 6) return true;
  Eigen::Matrix4d m = Eigen::Matrix4d::Zero();
  Eigen::Vector4d r = Eigen::Vector4d::Zero();
  for (int j = lo; j <= hi; ++j) {
    const double dx = line[j].x - line[i].x, dy = line[j].y - line[i].y;
    const double s = dx * q->ux + dy * q->uy, a = -dx * q->uy + dy * q->ux;
    const Eigen::Vector4d f(1.0, s, s * s, s * s * s);
    m += f * f.transpose();
    r += f * a;
  }
  const Eigen::LDLT<Eigen::Matrix4d> ldlt(m);
  if (ldlt.info() != Eigen::Success || !(ldlt.rcond() > 1e-12)) return true;
  const Eigen::Vector4d c = ldlt.solve(r);
  if (c.allFinite()) q->c1 = c(1), q->c2 = c(2);
  return true;
}

TEST(StripeLocalFit, OneFactorisationSolvesTheQuadraticAndTheCubicAsEigen) {
  const Polylines lines = noisy_arc(40, 80.0, 1.0, 0.05, 0, 3);
  for (int i : {0, 3, 20, 39}) {
    WindowSums w;
    ASSERT_TRUE(window_sums(lines[0], i, 6, 3, true, &w));
    Eigen::Matrix4d h;
    for (int p = 0; p < 4; ++p) {
      for (int q = 0; q < 4; ++q) h(p, q) = w.m[p + q];
    }
    const Eigen::Vector4d r(w.r[0], w.r[1], w.r[2], w.r[3]);
    HankelLdlt f;
    f.factor(w.m, 4);
    EXPECT_TRUE(f.quadratic_clearly_regular(w.m));
    double c[4];
    f.solve(w.r, 4, c);
    const Eigen::LDLT<Eigen::Matrix4d> ldlt(h);
    const Eigen::Vector4d e = ldlt.solve(r);
    for (int k = 0; k < 4; ++k) EXPECT_NEAR(c[k], e(k), 1e-9 * (1.0 + std::abs(e(k)))) << i;
    f.solve(w.r, 3, c);
    Eigen::Vector3d e3;
    ASSERT_TRUE(solve_spd3(h.topLeftCorner<3, 3>(), r.head<3>(), &e3));
    for (int k = 0; k < 3; ++k) EXPECT_NEAR(c[k], e3(k), 1e-9 * (1.0 + std::abs(e3(k)))) << i;
    // The bound is below the exact reciprocal condition number and Eigen's estimate, and close.
    const double exact = 1.0 / (h.cwiseAbs().colwise().sum().maxCoeff() *
                                h.inverse().cwiseAbs().colwise().sum().maxCoeff());
    const double bound = f.rcond_lower_bound(w.m);
    EXPECT_LE(bound, exact * (1.0 + 1e-9)) << i;
    EXPECT_LE(bound, ldlt.rcond() * (1.0 + 1e-9)) << i;
    EXPECT_GT(bound, 0.1 * exact) << i;
  }
}

TEST(StripeLocalFit, WindowSumsLeaveThePointOutOfTheCountOnly) {
  const Polylines lines = noisy_arc(20, 50.0, 1.0, 0.05, 0, 4);
  WindowSums with, without;
  ASSERT_TRUE(window_sums(lines[0], 9, 6, 3, true, &with));
  ASSERT_TRUE(window_sums(lines[0], 9, 6, 3, false, &without));
  EXPECT_EQ(with.m[0], 13.0);
  EXPECT_EQ(without.m[0], 12.0);
  for (int p = 1; p < 7; ++p) EXPECT_EQ(with.m[p], without.m[p]);
  for (int p = 0; p < 4; ++p) EXPECT_EQ(with.r[p], without.r[p]);
}

TEST(StripeLocalFit, PointsAtTwoPlacesAreNotClearlyRegular) {
  Polylines flat;
  for (int k = 0; k < 7; ++k) flat.push_back({k < 3 ? 0.0 : 1.0, 0.0, 100.0, 3.0});
  WindowSums w;
  ASSERT_TRUE(window_sums(flat[0], 3, 3, 3, true, &w));
  HankelLdlt f;
  f.factor(w.m, 4);
  EXPECT_FALSE(f.quadratic_clearly_regular(w.m));
  EXPECT_LT(f.rcond_lower_bound(w.m), 1e-12);
}

// A ring's points move out by v kappa / 2 = v / (2 R), the cubic giving the curvature at the ends.
TEST(StripeCurvature, ArcPointsMoveOutByHalfTheVarianceOverTheRadius) {
  const double radius = 40.0, v = 2.0;
  Polylines lines = noisy_arc(60, radius, 1.0, 0.0, 0, 1);
  CurvatureCorrection correction;
  correction.correct(v, 6, &lines);
  for (const auto& p : lines.all_points()) {
    EXPECT_NEAR(std::hypot(p.x - 300.0, p.y - 200.0 - radius), radius + v / (2.0 * radius), 2e-4);
  }
}

// Tight rings (R = 6 to 20 px, 1 px apart), where a cubic in the chord frame overstates the
// curvature (the circle's s^4 / (8 R^3) leaks into it: the shift errs by 0.039 px at R = 6 and
// 0.0009 px at R = 20, v = 1.66): every point with a full window moves out by v / (2 R). On an
// ellipse (semi-axes 80 and 30 px, R from 11 to 213 px), whose curvature changes along the
// window, every full window's shift is closer to v kappa / 2 than the cubic's where kappa > 0.01,
// and equal to it below (the refinement is not made there).
TEST(StripeCurvature, TightRingsAreFollowedExactly) {
  const double v = 1.66;
  const int half = 6;
  CurvatureCorrection correction;
  for (double radius : {6.0, 8.0, 10.0, 15.0, 20.0}) {
    Polylines lines = noisy_arc(25, radius, 1.0, 0.0, 0, 1);
    correction.correct(v, half, &lines);
    const auto line = lines[0];
    for (int i = half; i + half < static_cast<int>(line.size()); ++i) {
      EXPECT_NEAR(std::hypot(line[i].x - 300.0, line[i].y - 200.0 - radius),
                  radius + v / (2.0 * radius), 1e-6)
          << radius << " point " << i;
    }
  }
  const double a = 80.0, b = 30.0;
  Polylines ellipse;
  ellipse.begin_polyline();
  std::vector<double> kappa;
  for (double t = 0.0; t < 1.5;) {
    ellipse.push_back({300.0 + a * std::cos(t), 200.0 + b * std::sin(t), 100.0, 3.0});
    const double speed = std::hypot(a * std::sin(t), b * std::cos(t));
    kappa.push_back(a * b / (speed * speed * speed));
    t += 1.0 / speed;  // about 1 px apart
  }
  Polylines corrected;
  corrected.assign(ellipse);
  correction.correct(v, half, &corrected);
  const auto in = ellipse[0];
  int tight = 0, wide = 0;
  for (int i = half; i + half < static_cast<int>(in.size()); ++i) {
    const double shift = std::hypot(corrected[0][i].x - in[i].x, corrected[0][i].y - in[i].y);
    const double want = 0.5 * v * kappa[i];
    LocalQuadratic q;
    ASSERT_TRUE(eigen_slope_and_curvature(in, i, half, &q));
    const double slope2 = 1.0 + q.c1 * q.c1;
    const double cubic = 0.5 * v * 2.0 * std::abs(q.c2) / (slope2 * std::sqrt(slope2));
    if (kappa[i] > 0.0105) {
      EXPECT_LT(std::abs(shift - want), std::abs(cubic - want)) << i << " kappa " << kappa[i];
      ++tight;
    } else if (kappa[i] < 0.0095) {
      EXPECT_NEAR(shift, cubic, 1e-9) << i << " kappa " << kappa[i];
      ++wide;
    }
  }
  EXPECT_GE(tight, 20);
  EXPECT_GE(wide, 20);
}

// The shifts equal those of the Eigen fits to rounding, on noisy stripes, windows of every size
// and polylines whose windows are degenerate (repeated points), which take Eigen's fits, with
// refine_on_circle after them as the correction makes it.
TEST(StripeCurvature, ShiftsAreThoseOfTheEigenFits) {
  std::vector<Polylines> cases;
  for (int seed = 0; seed < 4; ++seed)
    cases.push_back(noisy_arc(80, 30.0 + 40 * seed, 1.2, 0.05, 0, seed));
  cases.push_back(noisy_arc(5, 50.0, 1.0, 0.05, 0, 9));
  Polylines repeated;
  for (int k = 0; k < 30; ++k)
    repeated.push_back({100.0 + (k / 4), 50.0 + 0.1 * (k / 4), 90.0, 3.0});
  cases.push_back(repeated);
  const double v = 1.5;
  CurvatureCorrection correction;
  for (int half : {2, 3, 6, 9}) {
    for (const Polylines& in : cases) {
      Polylines out;
      out.assign(in);
      correction.correct(v, half, &out);
      const auto line = in[0];
      for (int i = 0; i < static_cast<int>(line.size()); ++i) {
        double ex = line[i].x, ey = line[i].y;
        LocalQuadratic q;
        if (eigen_slope_and_curvature(line, i, half, &q)) {
          refine_on_circle(line, i, half, &q);
          const double slope2 = 1.0 + q.c1 * q.c1;
          const double shift = -0.5 * v * 2.0 * q.c2 / (slope2 * std::sqrt(slope2));
          const double nu = -q.c1 / std::sqrt(slope2), nv = 1.0 / std::sqrt(slope2);
          ex += shift * (nu * q.ux - nv * q.uy);
          ey += shift * (nu * q.uy + nv * q.ux);
        }
        EXPECT_NEAR(out[0][i].x, ex, 1e-9) << "half " << half << " point " << i;
        EXPECT_NEAR(out[0][i].y, ey, 1e-9) << "half " << half << " point " << i;
      }
    }
  }
}

// The rough-point rejection as one pass of fit_local_quadratic per point and iteration.
int eigen_reject_rough(int k, double limit, Polylines* lines) {
  int total = 0;
  for (int iteration = 0; iteration < 4; ++iteration) {
    const auto line = (*lines)[0];
    const int n = static_cast<int>(line.size());
    std::vector<double> residual(n, 0.0);
    for (int i = 0; i < n && n >= 5; ++i) {
      LocalQuadratic q;
      if (fit_local_quadratic(line, i, k, false, &q)) residual[i] = std::abs(q.c0);
    }
    std::vector<char> keep(n, 1);
    int removed = 0;
    for (int i = 0; i < n; ++i) {
      if (residual[i] <= limit) continue;
      bool worst = true;
      for (int j = std::max(0, i - k); j <= std::min(n - 1, i + k) && worst; ++j) {
        if (residual[j] > residual[i] || (residual[j] == residual[i] && j < i)) worst = false;
      }
      if (worst) keep[i] = 0, ++removed;
    }
    if (removed == 0) break;
    total += removed;
    Polylines next;
    next.begin_polyline();
    for (int i = 0; i < n; ++i) {
      if (keep[i]) next.push_back(line[i]);
    }
    lines->assign(next);
  }
  return total;
}

// Outliers in one neighbourhood go in turns, over the iterations, and the points and the count
// are those of the per-point fits, also where windows on the pixel grid tie exactly.
TEST(StripeCleaning, RoughPointsAreThoseOfThePerPointFits) {
  StripeOptions o;
  o.max_gap_px = 0.0;
  o.trim_ends_px = 0.0;
  o.min_length_px = 0.0;
  int rejected_in_all = 0;
  for (int seed = 0; seed < 12; ++seed) {
    for (double limit : {0.5, 0.05}) {
      const bool round = seed % 3 == 2;
      const Polylines in = noisy_arc(120, 60.0, 1.0, round ? 0.0 : 0.05, 3 + seed % 5, seed, round);
      Polylines expected;
      expected.assign(in);
      o.max_smooth_residual_px = limit;
      const int expected_rejected = eigen_reject_rough(o.smooth_half_window, limit, &expected);
      Polylines out;
      out.assign(in);
      StripeStats stats;
      PolylineCleaner cleaner;
      cleaner.clean(o, &out, &stats);
      EXPECT_EQ(stats.rejected_smooth, expected_rejected) << seed;
      ASSERT_EQ(out.total_points(), expected.total_points()) << seed;
      for (int i = 0; i < out.total_points(); ++i) {
        EXPECT_EQ(out.all_points()[i].x, expected.all_points()[i].x) << seed;
        EXPECT_EQ(out.all_points()[i].y, expected.all_points()[i].y) << seed;
      }
      rejected_in_all += expected_rejected;
    }
  }
  EXPECT_GT(rejected_in_all, 100);
}

}  // namespace
}  // namespace station::measure

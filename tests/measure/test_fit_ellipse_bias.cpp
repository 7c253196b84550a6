// The free ellipse's noise bias on synthetic arcs: the paper's 2b against the corrected minor axis
// (FitOptions::ellipse_noise_bias_correction, measure/fit_ellipse.cpp), over many noise draws.
//
// Scenario: sections like the rendered scenarios' (tests/measure/test_rendered_scenarios.cpp):
// D 20, 101.417 and 150 mm cut square (a circle), and D 101.417 mm cut at 4, 10 and 30 degrees (an
// ellipse of major axis D / cos(tilt)); 300 points on a 138-degree arc (57 in one short-arc row);
// in-plane Gaussian noise, white or correlated along the stripe as laser speckle makes it (a
// moving average), scaled so that the free ellipse's diameter scatters by 0.19 to 0.24 mm.
//
// Limits: the corrected diameter's |mean error| <= kBiasLimitMm (0.01 mm) over kPairs antithetic
// pairs of draws (each draw's noise and the same noise negated: the pair's mean keeps only the even
// part of the fit's response, which is where a bias is, so that the mean is known some 3 times
// better than from as many independent draws), with 3 standard errors of that mean (from the
// pairs' means) under the row's limit, so that the paper's bias, -0.08 mm at these circles,
// cannot pass by chance; rows named GAP have looser limits with the reason. The paper's 2b is
// printed beside it and asserted to be biased low at the circles, and the correction may not add
// more than kSigmaGrowthLimit to the scatter (over the single draws).
#include <cmath>
#include <cstdio>
#include <numbers>
#include <random>
#include <vector>

#include <gtest/gtest.h>
#include <Eigen/Geometry>

#include "measure/cylinder_section.h"
#include "measure/fit.h"
#include "measure/fit_ellipse.h"
#include "tests/measure/rendered_trials.h"

namespace station::measure {
namespace {

constexpr double kArcDeg = 138.0;
constexpr int kPairs = 2000;
// The goal: |mean error| of the corrected diameter.
constexpr double kBiasLimitMm = 0.01;
// The paper's 2b is biased low by more than this on the circles (measured -0.078 to -0.081 mm).
constexpr double kPaperBiasAtLeastMm = 0.05;
// GAP: where the noise is correlated along the stripe, the fit's covariance (with its correlation
// time) is some 15% low, and the correction is short by as much: -0.018 mm left at a circle with
// the noise correlated over 3 points (the rendered trials' reported/seen is 0.7 to 1.2).
constexpr double kCorrelatedLimitMm = 0.03;
// GAP: between a circle and a clear ellipse (|v| of 0.5 to 2 of its sigmas: 3 to 6 degrees of
// tilt at D 101 here) no estimator of the eccentricity's length is unbiased; the corrected
// diameter errs high there by up to 0.4 sigma of the eccentricity (+0.018 mm at 4 degrees, where
// the paper's errs -0.005 mm).
constexpr double kTransitionLimitMm = 0.05;
constexpr double kSigmaGrowthLimit = 1.2;
// GAP: on a short, noisy arc (57 points, 1.1 mm of scatter at D 20 mm) the mean semi-axis m is
// itself biased high, which no correction here takes out: the corrected diameter errs +0.17 mm
// (the paper's 2b -0.39 mm). The second-order expansion of the fit that would correct it does
// not hold at that scatter (measure/fit_ellipse.cpp, debiased_axes).
constexpr double kShortArcLimitMm = 0.25;

const double kDeg = std::numbers::pi / 180.0;

struct Case {
  const char* name;
  double diameter_mm;
  double tilt_deg;
  double noise_mm;         // per point, its standard deviation
  int correlation_points;  // the moving average's length: 1 for white noise
  int points;
  double limit_mm;  // on the corrected diameter's |mean error|
};

// Points of the section on the arc, with noise in the section's plane, correlated along it: from
// `white`, 2 (points + correlation_points) standard normal values, times `sign`.
calib::Point3List noisy_arc(const SectionEllipse& s, double noise_mm, int correlation_points,
                            int points, const std::vector<double>& white, double sign) {
  // A sum of k white values has variance k: scaled back to noise_mm.
  const double scale = sign * noise_mm / std::sqrt(static_cast<double>(correlation_points));
  const Eigen::Vector3d normal = s.major_direction.cross(s.minor_direction).normalized();
  calib::Point3List out;
  for (int i = 0; i < points; ++i) {
    double n1 = 0, n2 = 0;
    for (int k = 0; k < correlation_points; ++k)
      n1 += white[2 * (i + k)], n2 += white[2 * (i + k) + 1];
    const double t = (90.0 + kArcDeg * (i / (points - 1.0) - 0.5)) * kDeg;
    const Eigen::Vector3d along = normal.cross(s.point(t) - s.centre).normalized();
    const Eigen::Vector3d out_dir = along.cross(normal);
    out.push_back(s.point(t) + scale * (n1 * out_dir + n2 * along));
  }
  return out;
}

class EllipseNoiseBias : public ::testing::TestWithParam<Case> {};

TEST_P(EllipseNoiseBias, CorrectedMinorAxisIsUnbiased) {
  const Case c = GetParam();
  Cylinder cyl;
  cyl.point = {70.0, 120.0, 70.0};
  cyl.direction = Eigen::Vector3d::UnitY();
  cyl.radius_mm = 0.5 * c.diameter_mm;
  Plane plane;
  plane.point = cyl.point;
  plane.normal = Eigen::AngleAxisd(c.tilt_deg * kDeg, Eigen::Vector3d::UnitZ()) * cyl.direction;
  const SectionEllipse s = *cylinder_plane_section(cyl, plane);
  const FitOptions paper;  // the default
  FitOptions corrected;
  corrected.ellipse_noise_bias_correction = true;
  std::mt19937_64 rng(20261224);
  std::normal_distribution<double> g(0.0, 1.0);
  std::vector<double> white(2 * (c.points + c.correlation_points));
  std::vector<double> paper_err, corrected_err, major_err, paper_unc, corrected_unc, pair_err;
  int invalid = 0;
  for (int pair = 0; pair < kPairs; ++pair) {
    for (double& w : white) w = g(rng);
    double pair_sum = 0.0;
    int pair_valid = 0;
    for (const double sign : {1.0, -1.0}) {
      const calib::Point3List pts =
          noisy_arc(s, c.noise_mm, c.correlation_points, c.points, white, sign);
      const FitResult rp = fit_ellipse(pts, paper);
      const FitResult rc = fit_ellipse(pts, corrected);
      if (!rp.valid || !rc.valid) {
        ++invalid;
        continue;
      }
      paper_err.push_back(rp.diameter_mm - c.diameter_mm);
      paper_unc.push_back(rp.uncertainty_mm);
      corrected_err.push_back(rc.diameter_mm - c.diameter_mm);
      corrected_unc.push_back(rc.uncertainty_mm);
      major_err.push_back(rc.major_axis_mm - 2.0 * s.semi_major_mm);
      pair_sum += corrected_err.back();
      ++pair_valid;
    }
    if (pair_valid == 2) pair_err.push_back(0.5 * pair_sum);
  }
  const trials::Stats fp = trials::summarise(paper_err, paper_unc);
  const trials::Stats fc = trials::summarise(corrected_err, corrected_unc);
  const trials::Stats fm = trials::summarise(major_err, major_err);
  const trials::Stats pairs = trials::summarise(pair_err, pair_err);
  // The mean's standard error from the pairs' means (the two draws of a pair are not independent).
  const double se = pairs.sigma / std::sqrt(pairs.n);
  std::printf(
      "[ figures  ] %s: paper 2b mean error %+.4f mm, corrected %+.4f mm (standard error %.4f "
      "over %d antithetic pairs; %.4f for as many independent draws), sigma %.3f / %.3f mm, "
      "reported %.3f / %.3f mm; corrected major axis %+.4f mm; %d of %d valid\n",
      c.name, fp.mean, fc.mean, se, pairs.n, fc.sigma / std::sqrt(fc.n), fp.sigma, fc.sigma,
      fp.reported, fc.reported, fm.mean, fc.n, 2 * kPairs);
  EXPECT_EQ(invalid, 0);
  EXPECT_LE(3.0 * se, c.limit_mm) << "too few trials to test the limit";
  EXPECT_LE(std::abs(fc.mean), c.limit_mm);
  if (c.tilt_deg == 0.0) {
    EXPECT_LE(fp.mean, -kPaperBiasAtLeastMm);
  }
  // The correction moves the mean and adds a little scatter (the eccentricity's length is
  // estimated, not taken as it is): 11% at a circle, 13% at 4 degrees, none from 10 degrees.
  EXPECT_LE(fc.sigma, kSigmaGrowthLimit * fp.sigma);
}

INSTANTIATE_TEST_SUITE_P(
    Sections, EllipseNoiseBias,
    ::testing::Values(Case{"D20", 20.0, 0.0, 0.05, 1, 300, kBiasLimitMm},
                      Case{"D20_57points", 20.0, 0.0, 0.15, 1, 57, kShortArcLimitMm},
                      Case{"D101", 101.417, 0.0, 0.05, 1, 300, kBiasLimitMm},
                      Case{"D150", 150.0, 0.0, 0.05, 1, 300, kBiasLimitMm},
                      Case{"D101_correlated", 101.417, 0.0, 0.03, 3, 300, kCorrelatedLimitMm},
                      Case{"D101_tilt4", 101.417, 4.0, 0.04, 1, 300, kTransitionLimitMm},
                      Case{"D101_tilt10", 101.417, 10.0, 0.04, 1, 300, kBiasLimitMm},
                      Case{"D101_tilt30", 101.417, 30.0, 0.04, 1, 300, kBiasLimitMm}),
    [](const auto& info) { return std::string(info.param.name); });

}  // namespace
}  // namespace station::measure

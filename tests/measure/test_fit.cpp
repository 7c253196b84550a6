// Section fits on synthetic 3D arcs: exactness, uncertainty against scatter, degenerate inputs.
#include <cmath>
#include <cstdio>
#include <numbers>
#include <random>
#include <string>
#include <vector>

#include <gtest/gtest.h>
#include <Eigen/Geometry>

#include "measure/cylinder_section.h"
#include "measure/error.h"
#include "measure/fit.h"
#include "measure/fit_circle_axis.h"
#include "measure/fit_cylinder.h"
#include "measure/fit_ellipse.h"
#include "measure/robust_least_squares.h"

namespace station::measure {
namespace {

// Scenario (docs/measurement.md, "Fits"): the paper's cylinder, diameter 101.417 mm, cut by a laser
// plane tilted 0 to 30 degrees from the axis normal; 300 points on a 140-degree lit arc; 3D
// Gaussian noise of 0.01 mm per coordinate.
constexpr double kDiameterMm = 101.417;
constexpr double kArcDeg = 140.0;
constexpr int kPoints = 300;
constexpr double kNoiseMm = 0.01;
// Limits.
constexpr double kNoiseFreeMm = 1e-6;       // diameter and major axis without noise
constexpr double kUncertaintyRatio = 0.30;  // |reported / scatter - 1| over the seeds
constexpr int kSeeds = 60;

const double kDeg = std::numbers::pi / 180.0;

struct Section {
  Cylinder cylinder;
  Plane plane;
  SectionEllipse ellipse;
};

// An axis in a general direction (not along a world axis), and a laser plane whose normal leans
// from it by `tilt_deg`.
Section make_section(double tilt_deg, double offset_along_axis_mm = 0.0) {
  Section s;
  s.cylinder.direction = Eigen::Vector3d(0.2, 0.95, -0.1).normalized();
  s.cylinder.point = {60.0, 10.0, 55.0};
  s.cylinder.radius_mm = 0.5 * kDiameterMm;
  const Eigen::Vector3d lean_axis =
      s.cylinder.direction.cross(Eigen::Vector3d::UnitZ()).normalized();
  s.plane.normal = Eigen::AngleAxisd(tilt_deg * kDeg, lean_axis) * s.cylinder.direction;
  s.plane.point = s.cylinder.point + (120.0 + offset_along_axis_mm) * s.cylinder.direction;
  s.ellipse = *cylinder_plane_section(s.cylinder, s.plane);
  return s;
}

calib::Point3List arc_points(const Section& s, double noise_mm, std::uint64_t seed,
                             double arc_deg = kArcDeg, int n = kPoints, double centre_deg = 30.0) {
  std::mt19937_64 rng(seed);
  std::normal_distribution<double> g(0.0, 1.0);
  calib::Point3List out;
  for (int i = 0; i < n; ++i) {
    const double t = (centre_deg + arc_deg * (i / (n - 1.0) - 0.5)) * kDeg;
    out.push_back(s.ellipse.point(t) + noise_mm * Eigen::Vector3d(g(rng), g(rng), g(rng)));
  }
  return out;
}

FitOptions options_with_axis(const Section& s) {
  FitOptions o;
  o.axis_direction = s.cylinder.direction;
  return o;
}

TEST(Direct, HalirFlusserIsExactOnAnEllipse) {
  std::vector<Eigen::Vector2d> pts;
  for (int i = 0; i < 50; ++i) {
    const double t = (10.0 + 2.5 * i) * kDeg;
    const double u = 80.0 * std::cos(t), v = 45.0 * std::sin(t);
    pts.emplace_back(300.0 + std::cos(0.4) * u - std::sin(0.4) * v,
                     -20.0 + std::sin(0.4) * u + std::cos(0.4) * v);
  }
  const auto e = fit_ellipse_direct(pts);
  ASSERT_TRUE(e.has_value());
  EXPECT_NEAR(e->centre.x(), 300.0, 1e-8);
  EXPECT_NEAR(e->centre.y(), -20.0, 1e-8);
  EXPECT_NEAR(e->a, 80.0, 1e-8);
  EXPECT_NEAR(e->b, 45.0, 1e-8);
  EXPECT_NEAR(std::remainder(e->angle - 0.4, std::numbers::pi), 0.0, 1e-10);
  const auto c = fit_circle_kasa(std::vector<Eigen::Vector2d>{{1, 0}, {0, 1}, {-1, 0}, {0, -1.0}});
  ASSERT_TRUE(c.has_value());
  EXPECT_NEAR(c->radius, 1.0, 1e-12);
}

TEST(Direct, FootParameterIsTheNearestPoint) {
  const double a = 60.0, b = 50.0;
  for (double t : {0.1, 1.0, 2.0, 3.0, -1.3}) {
    for (double off : {-0.5, 0.0, 0.7}) {
      // A point `off` along the normal from parameter t.
      const Eigen::Vector2d n = Eigen::Vector2d(b * std::cos(t), a * std::sin(t)).normalized();
      const Eigen::Vector2d p = Eigen::Vector2d(a * std::cos(t), b * std::sin(t)) + off * n;
      EXPECT_NEAR(
          std::remainder(ellipse_foot_parameter(p.x(), p.y(), a, b) - t, 2 * std::numbers::pi), 0.0,
          1e-12);
    }
  }
}

TEST(Direct, FootFromANearbyFootMatchesTheFullSearch) {
  // A fit's next evaluation starts each foot at the previous one (measure/fit_ellipse.cpp): from a
  // start up to 1e-2 rad off it must land where the full search does, to rounding; further off it
  // may decline (false), never return another point.
  std::mt19937_64 rng(5);
  std::uniform_real_distribution<double> u(0.0, 1.0);
  int declined_near = 0;
  for (int i = 0; i < 20000; ++i) {
    const double a = 50.0, b = a * (0.6 + 0.4 * u(rng));
    const double t = 2.0 * std::numbers::pi * u(rng);
    const double off = (u(rng) - 0.5) * (i % 2 == 0 ? 0.2 : 4.0);
    const Eigen::Vector2d n = Eigen::Vector2d(b * std::cos(t), a * std::sin(t)).normalized();
    const Eigen::Vector2d p = Eigen::Vector2d(a * std::cos(t), b * std::sin(t)) + off * n;
    double c0, s0;
    ellipse_foot_point(p.x(), p.y(), a, b, &c0, &s0);
    const double miss = std::pow(10.0, -1.0 - (i % 4) * 2.0) * (u(rng) - 0.5);  // 0.05 .. 5e-8
    double c = std::cos(t + miss), s = std::sin(t + miss);
    if (!ellipse_foot_point_near(p.x(), p.y(), a, b, &c, &s)) {
      if (std::abs(miss) < 1e-3) ++declined_near;
      continue;
    }
    EXPECT_NEAR(std::atan2(s * c0 - c * s0, c * c0 + s * s0), 0.0, 4e-15)
        << a << " " << b << " " << t;
    EXPECT_NEAR(c * c + s * s, 1.0, 1e-15);
  }
  EXPECT_EQ(declined_near, 0);
}

class NoiseFree : public ::testing::TestWithParam<double> {};

TEST_P(NoiseFree, EllipseAndCircleAxisAreExact) {
  const double tilt = GetParam();
  const Section s = make_section(tilt);
  const auto pts = arc_points(s, 0.0, 1);
  const double major = kDiameterMm / std::cos(tilt * kDeg);
  const FitResult e = fit_ellipse(pts, FitOptions{});
  ASSERT_TRUE(e.valid) << e.reason;
  EXPECT_NEAR(e.diameter_mm, kDiameterMm, kNoiseFreeMm);
  EXPECT_NEAR(e.major_axis_mm, major, kNoiseFreeMm);
  EXPECT_NEAR(e.arc_deg, kArcDeg, 1e-6);
  EXPECT_LT(e.rms_mm, kNoiseFreeMm);
  EXPECT_LT(e.uncertainty_mm, kNoiseFreeMm);
  EXPECT_EQ(e.n_points, kPoints);
  EXPECT_LT((e.centre - s.ellipse.centre).norm(), 1e-6);

  const FitResult c = fit_circle_axis(pts, s.cylinder.direction, FitOptions{});
  ASSERT_TRUE(c.valid) << c.reason;
  EXPECT_NEAR(c.diameter_mm, kDiameterMm, kNoiseFreeMm);
  EXPECT_NEAR(c.major_axis_mm, major, kNoiseFreeMm);  // laser plane fitted to the points
  EXPECT_NEAR(c.arc_deg, kArcDeg, 1e-6);
  EXPECT_LT(c.uncertainty_mm, kNoiseFreeMm);
  EXPECT_LT((c.centre - s.ellipse.centre).norm(), 1e-6);
  if (tilt > 0.0) {
    // The ellipse's shape gives the axis up to the mirror image about the plane normal.
    const double angle =
        std::acos(std::min(1.0, std::abs(e.axis_direction.dot(s.cylinder.direction))));
    const Eigen::Vector3d mirrored =
        2.0 * e.plane_normal.dot(s.cylinder.direction) * e.plane_normal - s.cylinder.direction;
    const double mirror = std::acos(std::min(1.0, std::abs(e.axis_direction.dot(mirrored))));
    EXPECT_LT(std::min(angle, mirror), 1e-6);
  }
}

std::string tilt_name(const ::testing::TestParamInfo<double>& info) {
  return "tilt" + std::to_string(static_cast<int>(info.param)) + "deg";
}

INSTANTIATE_TEST_SUITE_P(Tilts, NoiseFree, ::testing::Values(0.0, 5.0, 10.0, 20.0, 30.0),
                         tilt_name);

struct Scatter {
  double mean = 0.0, sd = 0.0, reported = 0.0;
};

template <typename Fit>
Scatter scatter(const Section& s, Fit fit) {
  std::vector<double> d;
  double reported = 0.0;
  for (int seed = 1; seed <= kSeeds; ++seed) {
    const FitResult r = fit(arc_points(s, kNoiseMm, 1000 + seed));
    EXPECT_TRUE(r.valid) << r.reason;
    d.push_back(r.diameter_mm);
    reported += r.uncertainty_mm;
  }
  Scatter out;
  for (double x : d) out.mean += x;
  out.mean /= d.size();
  for (double x : d) out.sd += (x - out.mean) * (x - out.mean);
  out.sd = std::sqrt(out.sd / (d.size() - 1));
  out.reported = reported / d.size();
  return out;
}

class Noisy : public ::testing::TestWithParam<double> {};

TEST_P(Noisy, UncertaintyMatchesTheScatterAndCircleAxisIsTighter) {
  const double tilt = GetParam();
  const Section s = make_section(tilt);
  const Scatter e = scatter(s, [](const calib::Point3List& p) { return fit_ellipse(p, {}); });
  const Scatter c = scatter(
      s, [&](const calib::Point3List& p) { return fit_circle_axis(p, s.cylinder.direction, {}); });
  std::printf(
      "tilt %4.1f deg: ellipse  sd %.4f mm, reported %.4f mm, bias %+.4f mm\n"
      "               circle-axis sd %.4f mm, reported %.4f mm, bias %+.4f mm (%d seeds)\n",
      tilt, e.sd, e.reported, e.mean - kDiameterMm, c.sd, c.reported, c.mean - kDiameterMm, kSeeds);
  EXPECT_NEAR(c.reported / c.sd, 1.0, kUncertaintyRatio);
  EXPECT_NEAR(e.reported / e.sd, 1.0, kUncertaintyRatio);
  // Both unbiased within 4 standard errors of the mean.
  EXPECT_LT(std::abs(c.mean - kDiameterMm), 4.0 * c.sd / std::sqrt(kSeeds));
  EXPECT_LT(std::abs(e.mean - kDiameterMm), 4.0 * e.sd / std::sqrt(kSeeds));
  // Much tighter: at least 4 times on a 140-degree arc.
  EXPECT_LT(4.0 * c.sd, e.sd);
}

INSTANTIATE_TEST_SUITE_P(Tilts, Noisy, ::testing::Values(5.0, 15.0, 30.0), tilt_name);

// The free ellipse's noise-bias correction on one noisy section (its bias over many draws is
// tests/measure/test_fit_ellipse_bias.cpp's, most of which runs in the main tree only): at a
// circle it raises the minor axis and lowers the major one (the noise folds into the
// eccentricity, whose length the correction shortens), by 0.024 mm on these points, at least 0.01
// asserted (its mean over draws at this noise is 0.08 mm); the same points give the same
// diameter; the uncertainty stays the fit's; a clear ellipse (30 degrees) is left within 0.02 mm
// (measured 0.0004 mm).
TEST(EllipseNoiseBias, RaisesTheMinorAxisAtACircleRepeatsAndLeavesAClearEllipse) {
  FitOptions corrected;
  corrected.ellipse_noise_bias_correction = true;
  const FitOptions paper;
  const Section circle = make_section(0.0);
  const calib::Point3List pts = arc_points(circle, 0.05, 11);
  const FitResult p = fit_ellipse(pts, paper);
  const FitResult c = fit_ellipse(pts, corrected);
  ASSERT_TRUE(p.valid) << p.reason;
  ASSERT_TRUE(c.valid) << c.reason;
  EXPECT_GT(c.diameter_mm, p.diameter_mm + 0.01);
  EXPECT_LT(c.diameter_mm, p.diameter_mm + 0.3);
  EXPECT_LT(c.major_axis_mm, p.major_axis_mm);
  EXPECT_EQ(fit_ellipse(pts, corrected).diameter_mm, c.diameter_mm);
  EXPECT_EQ(c.uncertainty_mm, p.uncertainty_mm);  // the fit's, of 2b
  const Section tilted = make_section(30.0);
  const calib::Point3List tilted_pts = arc_points(tilted, 0.05, 12);
  const FitResult pt = fit_ellipse(tilted_pts, paper);
  const FitResult ct = fit_ellipse(tilted_pts, corrected);
  ASSERT_TRUE(ct.valid) << ct.reason;
  std::printf(
      "[ figures  ] circle: 2b %+.4f, corrected %+.4f mm; 30 degrees: 2b %+.4f, corrected %+.4f "
      "mm (errors)\n",
      p.diameter_mm - kDiameterMm, c.diameter_mm - kDiameterMm, pt.diameter_mm - kDiameterMm,
      ct.diameter_mm - kDiameterMm);
  EXPECT_NEAR(ct.diameter_mm, pt.diameter_mm, 0.02);
  EXPECT_NEAR(ct.major_axis_mm, pt.major_axis_mm, 0.02);
}

// Points of unequal precision, their sigmas known (FitWeights::kExpected): the section tilted 15
// degrees, 300 points on the 140-degree arc, 3D Gaussian noise whose sigma grows from 0.005 mm in
// the arc's middle to 0.04 mm at its ends (a camera that sees the ends at a grazing angle), for
// circle-axis, ellipse and cylinder (two profiles 60 mm apart), kWeightSeeds seeds each. Limits:
// weighted by the expected sigmas, unbiased within 4 standard errors and the reported uncertainty
// within 30% of the scatter; and tighter than unweighted (kNone) by at least 1.10 times (the ratio
// of two scatters over 60 seeds moved by some 13% between two draws of the noise: 1.146 for the
// cylinder when Clang and GCC drew a point's three components in a different order, 1.25 with
// GCC's). Measured over 150 seeds, the same with either compiler (sd, reported / sd): circle-axis
// 0.0100 mm, 1.06 (residual weights 0.0106, 0.92; unweighted 0.0131, 0.69); ellipse 0.0571, 0.95
// (0.0591, 0.80; 0.0706, 0.68); cylinder 0.0071, 1.07 (0.0077, 0.84; 0.0088, 0.74).
constexpr int kWeightSeeds = 150;

calib::Point3List uneven_points(const Section& s, std::uint64_t seed, std::vector<double>* sigmas) {
  std::mt19937_64 rng(seed);
  std::normal_distribution<double> g(0.0, 1.0);
  calib::Point3List out;
  sigmas->clear();
  for (int i = 0; i < kPoints; ++i) {
    const double u = i / (kPoints - 1.0) - 0.5;  // -0.5 .. 0.5 along the arc
    const double sigma = 0.005 + 0.035 * (2.0 * u) * (2.0 * u);
    const double t = (30.0 + kArcDeg * u) * kDeg;
    // Drawn in order: a constructor's arguments are evaluated in an order the compiler chooses.
    const double nx = g(rng), ny = g(rng), nz = g(rng);
    out.push_back(s.ellipse.point(t) + sigma * Eigen::Vector3d(nx, ny, nz));
    sigmas->push_back(sigma);
  }
  return out;
}

TEST(ExpectedWeights, UnbiasedTighterAndTheirUncertaintyMatchesTheScatter) {
  const Section a = make_section(15.0, -30.0);
  const Section b = make_section(15.0, 30.0);
  for (const FitModel model : {FitModel::kCircleAxis, FitModel::kEllipse, FitModel::kCylinder}) {
    Scatter by_weights[3];
    const FitWeights kinds[3] = {FitWeights::kExpected, FitWeights::kResiduals, FitWeights::kNone};
    for (int k = 0; k < 3; ++k) {
      std::vector<double> d;
      double reported = 0.0;
      for (int seed = 1; seed <= kWeightSeeds; ++seed) {
        std::vector<std::vector<double>> sigmas(2);
        std::vector<calib::Point3List> profiles{uneven_points(a, 7000 + seed, &sigmas[0])};
        if (model == FitModel::kCylinder) {
          profiles.push_back(uneven_points(b, 8000 + seed, &sigmas[1]));
        } else {
          sigmas.resize(1);
        }
        FitOptions o;
        if (model == FitModel::kCircleAxis) o.axis_direction = a.cylinder.direction;
        o.weights = kinds[k];
        o.point_sigmas_mm = sigmas;
        const FitResult r = fit_profiles(model, profiles, o);
        EXPECT_TRUE(r.valid) << r.reason;
        d.push_back(r.diameter_mm);
        reported += r.uncertainty_mm;
      }
      Scatter& out = by_weights[k];
      for (double x : d) out.mean += x / d.size();
      for (double x : d) out.sd += (x - out.mean) * (x - out.mean) / (d.size() - 1);
      out.sd = std::sqrt(out.sd);
      out.reported = reported / d.size();
    }
    const Scatter& w = by_weights[0];
    std::printf(
        "%-11s expected weights: sd %.4f mm, reported %.4f mm (ratio %.2f), bias %+.4f mm; "
        "residual weights sd %.4f (ratio %.2f); unweighted sd %.4f (ratio %.2f)\n",
        std::string(to_string(model)).c_str(), w.sd, w.reported, w.reported / w.sd,
        w.mean - kDiameterMm, by_weights[1].sd, by_weights[1].reported / by_weights[1].sd,
        by_weights[2].sd, by_weights[2].reported / by_weights[2].sd);
    EXPECT_LT(std::abs(w.mean - kDiameterMm), 4.0 * w.sd / std::sqrt(kWeightSeeds))
        << to_string(model);
    EXPECT_NEAR(w.reported / w.sd, 1.0, kUncertaintyRatio) << to_string(model);
    EXPECT_LT(1.10 * w.sd, by_weights[2].sd) << to_string(model);
  }
}

// Sigmas that match the points only in total (two profiles' vectors swapped) are not the points'
// own: the fit must not pair one profile's points with the other's sigmas, and weights them as
// it does without sigmas (from its residuals), while the right vectors change the fit.
TEST(ExpectedWeights, SigmasThatMatchOnlyInTotalAreNotUsed) {
  const Section a = make_section(15.0, -30.0);
  const Section b = make_section(15.0, 30.0);
  std::vector<std::vector<double>> sigmas(2);
  std::vector<calib::Point3List> profiles{uneven_points(a, 7101, &sigmas[0]),
                                          uneven_points(b, 8101, &sigmas[1])};
  // Unequal profiles: the first loses its last third.
  const size_t keep = 2 * profiles[0].size() / 3;
  profiles[0].resize(keep);
  sigmas[0].resize(keep);
  const std::vector<std::vector<double>> swapped = {sigmas[1], sigmas[0]};
  ASSERT_EQ(swapped[0].size() + swapped[1].size(), profiles[0].size() + profiles[1].size());
  ASSERT_NE(swapped[0].size(), profiles[0].size());
  for (const FitModel model : {FitModel::kCircleAxis, FitModel::kCylinder}) {
    FitOptions o;
    if (model == FitModel::kCircleAxis) o.axis_direction = a.cylinder.direction;
    o.weights = FitWeights::kResiduals;
    const FitResult residual = fit_profiles(model, profiles, o);
    o.weights = FitWeights::kExpected;
    o.point_sigmas_mm = swapped;
    const FitResult mismatched = fit_profiles(model, profiles, o);
    o.point_sigmas_mm = sigmas;
    const FitResult own = fit_profiles(model, profiles, o);
    ASSERT_TRUE(residual.valid && mismatched.valid && own.valid) << to_string(model);
    std::printf("%-11s residual weights %.6f mm, swapped sigmas %.6f, own sigmas %.6f\n",
                std::string(to_string(model)).c_str(), residual.diameter_mm, mismatched.diameter_mm,
                own.diameter_mm);
    EXPECT_EQ(mismatched.diameter_mm, residual.diameter_mm) << to_string(model);
    EXPECT_EQ(mismatched.uncertainty_mm, residual.uncertainty_mm) << to_string(model);
    EXPECT_NE(own.diameter_mm, residual.diameter_mm) << to_string(model);
  }
}

TEST(Cylinder, RecoversAxisAndRadiusFromTwoProfiles) {
  // Two laser planes 60 mm apart along the part, both tilted 20 degrees.
  const Section a = make_section(20.0, -30.0);
  const Section b = make_section(20.0, 30.0);
  for (double noise : {0.0, kNoiseMm}) {
    const std::vector<calib::Point3List> profiles = {arc_points(a, noise, 3),
                                                     arc_points(b, noise, 4)};
    const FitResult r = fit_cylinder(profiles, FitOptions{});
    ASSERT_TRUE(r.valid) << r.reason;
    const double angle_deg =
        std::acos(std::min(1.0, std::abs(r.axis_direction.dot(a.cylinder.direction)))) / kDeg;
    // The axis point lies on the true axis.
    const Eigen::Vector3d w = r.centre - a.cylinder.point;
    const double off_axis = (w - w.dot(a.cylinder.direction) * a.cylinder.direction).norm();
    std::printf(
        "cylinder, noise %.3f mm: diameter %+.2e mm (uncertainty %.4f mm), axis %.4f deg, "
        "%.4f mm off\n",
        noise, r.diameter_mm - kDiameterMm, r.uncertainty_mm, angle_deg, off_axis);
    if (noise == 0.0) {
      EXPECT_NEAR(r.diameter_mm, kDiameterMm, kNoiseFreeMm);
      EXPECT_LT(angle_deg, 1e-6);
      EXPECT_LT(off_axis, 1e-6);
      EXPECT_NEAR(r.major_axis_mm, kDiameterMm / std::cos(20.0 * kDeg), kNoiseFreeMm);
    } else {
      EXPECT_NEAR(r.diameter_mm, kDiameterMm, 4.0 * r.uncertainty_mm);
      EXPECT_LT(r.uncertainty_mm, 0.02);
      EXPECT_LT(angle_deg, 0.05);
      EXPECT_LT(off_axis, 0.1);
    }
    EXPECT_EQ(r.n_points, 2 * kPoints);
  }
}

TEST(Cylinder, OneTiltedProfileAndAStartGuess) {
  const Section s = make_section(25.0);
  const std::vector<calib::Point3List> one = {arc_points(s, 0.0, 1)};
  const FitResult free = fit_cylinder(one, FitOptions{});
  ASSERT_TRUE(free.valid) << free.reason;
  EXPECT_NEAR(free.diameter_mm, kDiameterMm, kNoiseFreeMm);
  // A guess 5 degrees off converges to the true axis.
  FitOptions o;
  o.axis_direction = Eigen::AngleAxisd(5.0 * kDeg, Eigen::Vector3d::UnitZ()) * s.cylinder.direction;
  const FitResult guided = fit_cylinder(one, o);
  ASSERT_TRUE(guided.valid) << guided.reason;
  EXPECT_NEAR(guided.diameter_mm, kDiameterMm, kNoiseFreeMm);
  EXPECT_LT(std::acos(std::min(1.0, std::abs(guided.axis_direction.dot(s.cylinder.direction)))),
            1e-6);
}

TEST(Robust, OutliersAreDownWeighted) {
  // 5% of the points pushed 0.5 to 2 mm off the surface (spatter, a reflection's mismatch).
  const Section s = make_section(10.0);
  auto pts = arc_points(s, kNoiseMm, 9);
  std::mt19937_64 rng(2);
  std::uniform_real_distribution<double> off(0.5, 2.0);
  for (int i = 7; i < kPoints; i += 20)
    pts[i] += off(rng) * (pts[i] - s.ellipse.centre).normalized();
  for (auto loss : {calib::LossKind::kHuber, calib::LossKind::kCauchy}) {
    FitOptions o = options_with_axis(s);
    o.loss = loss;
    const FitResult r = fit_circle_axis(pts, s.cylinder.direction, o);
    ASSERT_TRUE(r.valid) << r.reason;
    EXPECT_NEAR(r.diameter_mm, kDiameterMm, 0.01);
    EXPECT_GE(r.n_outliers, 15);
    const FitResult e = fit_ellipse(pts, o);
    ASSERT_TRUE(e.valid) << e.reason;
    EXPECT_NEAR(e.diameter_mm, kDiameterMm, 0.1);
  }
  FitOptions plain = options_with_axis(s);
  plain.loss = calib::LossKind::kNone;
  const FitResult r = fit_circle_axis(pts, s.cylinder.direction, plain);
  FitOptions huber = options_with_axis(s);
  const FitResult h = fit_circle_axis(pts, s.cylinder.direction, huber);
  EXPECT_LT(std::abs(h.diameter_mm - kDiameterMm), std::abs(r.diameter_mm - kDiameterMm));
}

// A line y = p0 x + p1 through points with outliers, for the robust solver alone.
class LineResiduals final : public detail::ResidualModel {
 public:
  explicit LineResiduals(std::vector<Eigen::Vector2d> pts) : pts_(pts) {}
  int residual_count() const override { return static_cast<int>(pts_.size()); }
  int parameter_count() const override { return 2; }
  bool evaluate(const double* p, double* r, double* jacobian) override {
    const size_t n = pts_.size();
    for (size_t i = 0; i < n; ++i) {
      r[i] = p[0] * pts_[i].x() + p[1] - pts_[i].y();
      if (jacobian != nullptr) {
        jacobian[i] = pts_[i].x();  // column-major
        jacobian[n + i] = 1.0;
      }
    }
    return true;
  }

 private:
  std::vector<Eigen::Vector2d> pts_;
};

std::vector<Eigen::Vector2d> line_with_outliers() {
  std::mt19937_64 rng(3);
  std::normal_distribution<double> noise(0.0, 0.05);
  std::vector<Eigen::Vector2d> pts;
  for (int i = 0; i < 40; ++i) {
    const double x = 0.25 * i;
    pts.emplace_back(x, 0.5 * x + 1.0 + noise(rng) + (i % 10 == 3 ? 4.0 : 0.0));
  }
  return pts;
}

TEST(RobustSolver, ReachesTheMinimumOfTheRobustCost) {
  LineResiduals model(line_with_outliers());
  const ceres::HuberLoss huber(0.1);
  const ceres::CauchyLoss cauchy(0.1);
  for (const ceres::LossFunction* loss : {static_cast<const ceres::LossFunction*>(nullptr),
                                          static_cast<const ceres::LossFunction*>(&huber),
                                          static_cast<const ceres::LossFunction*>(&cauchy)}) {
    double p[2] = {0.0, 0.0};
    const detail::RobustSummary summary = detail::solve_robust(&model, loss, 100, p);
    ASSERT_TRUE(summary.usable) << summary.message;
    const auto cost = [&](double p0, double p1) {
      const double q[2] = {p0, p1};
      std::vector<double> r(40);
      model.evaluate(q, r.data(), nullptr);
      double sum = 0.0;
      for (double ri : r) {
        double rho[3] = {ri * ri, 1.0, 0.0};
        if (loss != nullptr) loss->Evaluate(ri * ri, rho);
        sum += rho[0];
      }
      return 0.5 * sum;
    };
    EXPECT_NEAR(summary.cost, cost(p[0], p[1]), 1e-12);
    constexpr double h = 1e-6;
    EXPECT_LT(std::abs(cost(p[0] + h, p[1]) - cost(p[0] - h, p[1])) / (2 * h), 1e-6);
    EXPECT_LT(std::abs(cost(p[0], p[1] + h) - cost(p[0], p[1] - h)) / (2 * h), 1e-6);
    if (loss == nullptr) {
      // Least squares: the four outliers of +4 pull the line up by about 0.4.
      EXPECT_GT(p[1], 1.2);
    } else {
      // The robust losses ignore them: the true line to the noise.
      EXPECT_NEAR(p[0], 0.5, 0.01);
      EXPECT_NEAR(p[1], 1.0, 0.05);
    }
  }
}

TEST(RobustSolver, ARoundOutOfIterationsHasNotConverged) {
  // The robust loss makes the line's fit nonlinear: one step does not reach the minimum.
  LineResiduals model(line_with_outliers());
  const ceres::HuberLoss huber(0.1);
  double p[2] = {0.0, 0.0};
  const detail::RobustSummary one = detail::solve_robust(&model, &huber, 1, p);
  ASSERT_TRUE(one.usable) << one.message;
  EXPECT_FALSE(one.converged);
  EXPECT_EQ(one.iterations, 2);  // the start and the one step
  double q[2] = {0.0, 0.0};
  const detail::RobustSummary enough = detail::solve_robust(&model, &huber, 100, q);
  EXPECT_TRUE(enough.converged);
  EXPECT_GT(enough.iterations, 2);
  EXPECT_LT(enough.iterations, 100);
}

TEST(Degenerate, InvalidWithAReason) {
  const Section s = make_section(10.0);
  const FitOptions o = options_with_axis(s);
  auto expect_invalid = [](const FitResult& r, const std::string& words) {
    EXPECT_FALSE(r.valid);
    EXPECT_NE(r.reason.find(words), std::string::npos) << r.reason;
  };
  // Too few points.
  const auto few = arc_points(s, kNoiseMm, 1, kArcDeg, 20);
  expect_invalid(fit_ellipse(few, o), "too few points");
  expect_invalid(fit_circle_axis(few, s.cylinder.direction, o), "too few points");
  expect_invalid(fit_cylinder(std::vector<calib::Point3List>{few}, o), "too few points");
  // A 10-degree arc.
  const auto short_arc = arc_points(s, kNoiseMm, 1, 10.0, 100);
  expect_invalid(fit_ellipse(short_arc, o), "degenerate arc");
  expect_invalid(fit_circle_axis(short_arc, s.cylinder.direction, o), "degenerate arc");
  // Collinear points (a flat part), with and without noise.
  for (double noise : {0.0, kNoiseMm}) {
    calib::Point3List line;
    std::mt19937_64 rng(1);
    std::normal_distribution<double> g(0.0, noise);
    for (int i = 0; i < 100; ++i) {
      line.push_back(Eigen::Vector3d(i * 0.5, 2.0 * i * 0.5, 3.0) +
                     Eigen::Vector3d(g(rng), g(rng), g(rng)));
    }
    const FitResult e = fit_ellipse(line, o);
    EXPECT_FALSE(e.valid);
    EXPECT_TRUE(e.reason.find("collinear") != std::string::npos ||
                e.reason.find("degenerate arc") != std::string::npos)
        << e.reason;
    const FitResult c = fit_circle_axis(line, Eigen::Vector3d::UnitZ(), o);
    EXPECT_FALSE(c.valid);
    EXPECT_TRUE(c.reason.find("collinear") != std::string::npos ||
                c.reason.find("degenerate arc") != std::string::npos)
        << c.reason;
  }
  // A NaN point.
  auto bad = arc_points(s, 0.0, 1);
  bad[5].x() = std::nan("");
  expect_invalid(fit_ellipse(bad, o), "not finite");
  // Never a number that looks valid.
  const FitResult r = fit_ellipse(few, o);
  EXPECT_TRUE(std::isnan(r.diameter_mm));
}

TEST(ByName, DispatchesAndRejectsUnknownNames) {
  const Section s = make_section(15.0);
  const std::vector<calib::Point3List> one = {arc_points(s, 0.0, 1)};
  FitOptions o;
  EXPECT_NEAR(fit_by_name("ellipse", one, o).diameter_mm, kDiameterMm, kNoiseFreeMm);
  EXPECT_NEAR(fit_by_name("cylinder", one, o).diameter_mm, kDiameterMm, kNoiseFreeMm);
  // circle-axis without an axis: invalid with the fix in the reason.
  const FitResult no_axis = fit_by_name("circle-axis", one, o);
  EXPECT_FALSE(no_axis.valid);
  EXPECT_NE(no_axis.reason.find("axis direction"), std::string::npos);
  o.axis_direction = s.cylinder.direction;
  EXPECT_NEAR(fit_by_name("circle-axis", one, o).diameter_mm, kDiameterMm, kNoiseFreeMm);
  EXPECT_EQ(fit_by_name("circle-axis", one, o).model, FitModel::kCircleAxis);
  EXPECT_THROW(fit_by_name("circle", one, o), MeasureError);
  // The ellipse fits one profile only.
  const std::vector<calib::Point3List> two = {one[0], one[0]};
  EXPECT_FALSE(fit_by_name("ellipse", two, o).valid);
  // Bad options are errors.
  FitOptions bad;
  bad.min_points = 2;
  EXPECT_THROW(fit_ellipse(one[0], bad), MeasureError);
  EXPECT_EQ(to_string(FitModel::kCircleAxis), "circle-axis");
  EXPECT_EQ(parse_fit_model("cylinder"), FitModel::kCylinder);
}

}  // namespace
}  // namespace station::measure

// The laser plane estimator on synthetic sheets: accuracy against the truth over many noise draws,
// its standard deviations against the Monte-Carlo scatter, robustness and the refusals.
#include "calib/laser_plane.h"

#include <algorithm>
#include <cmath>
#include <cstdio>
#include <random>
#include <string>
#include <vector>

#include <gmock/gmock.h>
#include <gtest/gtest.h>
#include <Eigen/Geometry>

#include "calib/error.h"

namespace station::calib {
namespace {

using ::testing::HasSubstr;

// The scenario: the sheet of station-sim's default laser, tilted by a few degrees, crossing the
// paper target's two plates (z = 0 and x = 0) along two lines that meet at the fold, 200 points
// on each; every point displaced by isotropic Gaussian noise of 0.02 mm per coordinate (the
// triangulated stripe's scatter on the paper rig, 0.05 px at about 0.3 mm/px, rounded up).
constexpr int kPointsPerLine = 200;
constexpr double kNoiseMm = 0.02;
constexpr int kDraws = 1000;
// Limits. Both tilts inside 3 sigma: 99.46% of draws for a Gaussian; at least 98.5% asserted. The
// predicted standard deviations (the mean over the draws) within 20% of the scatter of the draws.
constexpr double kMinInside3Sigma = 0.985;
constexpr double kSigmaAgreement = 0.20;
constexpr double kDegPerRad = 180.0 / M_PI;

const std::string kInput = "left_on.png right_on.png";

struct Sheet {
  Eigen::Vector3d point;
  Eigen::Vector3d normal;
};

Sheet TrueSheet() {
  // y = 120 rolled by 4 degrees about the laser's central ray and pitched by 2 about x.
  const Eigen::Vector3d normal =
      (Eigen::AngleAxisd(4.0 / kDegPerRad, Eigen::Vector3d(-0.44, 0, -0.9).normalized()) *
       Eigen::AngleAxisd(2.0 / kDegPerRad, Eigen::Vector3d::UnitX()) * Eigen::Vector3d::UnitY())
          .normalized();
  return {Eigen::Vector3d(70.0, 120.0, 70.0), normal};
}

// Where the sheet meets a plate: from the point of the fold (x = z = 0) along the plate's axis.
std::vector<Eigen::Vector3d> CleanStripe(const Sheet& s, bool both_plates = true) {
  const Eigen::Vector3d fold_dir = Eigen::Vector3d::UnitY();
  const double y0 = s.normal.dot(s.point) / s.normal.dot(fold_dir);  // the fold's crossing
  const Eigen::Vector3d corner = y0 * fold_dir;
  // On z = 0 the line's direction is normal x e_z; on x = 0 it is normal x e_x.
  Eigen::Vector3d floor_dir = s.normal.cross(Eigen::Vector3d::UnitZ()).normalized();
  if (floor_dir.x() < 0) floor_dir = -floor_dir;
  Eigen::Vector3d wall_dir = s.normal.cross(Eigen::Vector3d::UnitX()).normalized();
  if (wall_dir.z() < 0) wall_dir = -wall_dir;
  std::vector<Eigen::Vector3d> points;
  for (int i = 0; i < kPointsPerLine; ++i) {
    const double t = 140.0 * (i + 0.5) / kPointsPerLine;
    points.push_back(corner + t * floor_dir);
    if (both_plates) points.push_back(corner + (150.0 / 140.0) * t * wall_dir);
  }
  return points;
}

std::vector<Eigen::Vector3d> Noisy(const std::vector<Eigen::Vector3d>& clean, double sigma,
                                   std::mt19937_64& rng) {
  std::normal_distribution<double> noise(0.0, sigma);
  std::vector<Eigen::Vector3d> out;
  for (const auto& p : clean)
    out.push_back(p + Eigen::Vector3d(noise(rng), noise(rng), noise(rng)));
  return out;
}

double StdDev(const std::vector<double>& v) {
  double mean = 0.0;
  for (double x : v) mean += x;
  mean /= v.size();
  double ss = 0.0;
  for (double x : v) ss += (x - mean) * (x - mean);
  return std::sqrt(ss / (v.size() - 1));
}

std::string ErrorOf(const std::vector<Eigen::Vector3d>& points, const LaserPlaneOptions& o) {
  try {
    estimate_laser_plane(points, o, kInput, "target images");
  } catch (const CalibError& e) {
    return e.what();
  }
  ADD_FAILURE() << "no CalibError";
  return {};
}

TEST(LaserPlane, NoiseFreePointsGiveTheSheetExactly) {
  const Sheet truth = TrueSheet();
  const LaserPlaneEstimate e = estimate_laser_plane(CleanStripe(truth), {}, kInput, "cylinder");
  EXPECT_NEAR(std::abs(e.plane.normal.dot(truth.normal)), 1.0, 1e-14);
  EXPECT_NEAR(truth.normal.dot(e.plane.point - truth.point), 0.0, 1e-10);
  EXPECT_LT(e.plane.rms_mm, 1e-10);
  EXPECT_EQ(e.plane.points, 2 * kPointsPerLine);
  EXPECT_EQ(e.dropped, 0);
  EXPECT_EQ(e.plane.source, "cylinder");
  // The largest component is positive: y here.
  EXPECT_GT(e.plane.normal.y(), 0.99);
  EXPECT_NEAR(e.plane.normal.norm(), 1.0, 1e-15);
  EXPECT_NEAR(angle_to_plane_deg(e.plane, e.plane.normal), 90.0, 1e-9);
  EXPECT_NEAR(angle_to_plane_deg(e.plane, e.long_axis), 0.0, 1e-6);
}

TEST(LaserPlane, NormalWithin3SigmaAndSigmasMatchTheScatterOverManyDraws) {
  const Sheet truth = TrueSheet();
  const std::vector<Eigen::Vector3d> clean = CleanStripe(truth);
  // The directions the tilts refer to, from the noise-free points.
  const LaserPlaneEstimate reference = estimate_laser_plane(clean, {}, kInput, "target images");
  std::mt19937_64 rng(20261224);
  std::vector<double> tilt_long, tilt_short, offset;
  double sum_long = 0.0, sum_short = 0.0, sum_offset = 0.0;
  int inside = 0;
  for (int d = 0; d < kDraws; ++d) {
    const LaserPlaneEstimate e =
        estimate_laser_plane(Noisy(clean, kNoiseMm, rng), {}, kInput, "target images");
    Eigen::Vector3d n = e.plane.normal;
    if (n.dot(truth.normal) < 0) n = -n;
    const double a = kDegPerRad * std::asin(n.dot(reference.long_axis));
    const double b = kDegPerRad * std::asin(n.dot(reference.short_axis));
    const double o = truth.normal.dot(e.plane.point - truth.point);
    tilt_long.push_back(a);
    tilt_short.push_back(b);
    offset.push_back(o);
    sum_long += e.plane.sigma_tilt_deg[0];
    sum_short += e.plane.sigma_tilt_deg[1];
    sum_offset += e.plane.sigma_offset_mm;
    if (std::abs(a) <= 3 * e.plane.sigma_tilt_deg[0] &&
        std::abs(b) <= 3 * e.plane.sigma_tilt_deg[1])
      ++inside;
  }
  const double predicted_long = sum_long / kDraws, predicted_short = sum_short / kDraws;
  const double predicted_offset = sum_offset / kDraws;
  const double scatter_long = StdDev(tilt_long), scatter_short = StdDev(tilt_short);
  const double scatter_offset = StdDev(offset);
  std::printf(
      "laser plane, %d draws of %d points, noise %.3f mm: inside 3 sigma %.1f%%; tilt along "
      "%.5f deg predicted / %.5f scatter, across %.5f / %.5f; offset %.6f / %.6f mm\n",
      kDraws, 2 * kPointsPerLine, kNoiseMm, 100.0 * inside / kDraws, predicted_long, scatter_long,
      predicted_short, scatter_short, predicted_offset, scatter_offset);
  EXPECT_GE(static_cast<double>(inside) / kDraws, kMinInside3Sigma);
  EXPECT_NEAR(predicted_long / scatter_long, 1.0, kSigmaAgreement);
  EXPECT_NEAR(predicted_short / scatter_short, 1.0, kSigmaAgreement);
  EXPECT_NEAR(predicted_offset / scatter_offset, 1.0, kSigmaAgreement);
  // The tilts are what a triangulated sheet can give: well under a hundredth of a degree.
  EXPECT_LT(predicted_short, 0.01);
  EXPECT_LE(predicted_long, predicted_short);
}

TEST(LaserPlane, StrayPointsAreDroppedAndDoNotTiltThePlane) {
  const Sheet truth = TrueSheet();
  std::mt19937_64 rng(7);
  std::vector<Eigen::Vector3d> points = Noisy(CleanStripe(truth), kNoiseMm, rng);
  // 5% of the points off the sheet by 1 to 5 mm (a reflection, a mismatched pair).
  std::uniform_real_distribution<double> off(1.0, 5.0);
  const int stray = static_cast<int>(points.size()) / 20;
  for (int i = 0; i < stray; ++i) points[i * 20 + 3] += off(rng) * truth.normal;
  const LaserPlaneEstimate e = estimate_laser_plane(points, {}, kInput, "target images");
  EXPECT_GE(e.dropped, stray);
  EXPECT_LE(e.dropped, stray + 4);  // 3.5 sigma drops about 0.05% of good points
  const double tilt_deg =
      kDegPerRad * std::acos(std::min(1.0, std::abs(e.plane.normal.dot(truth.normal))));
  EXPECT_LT(tilt_deg, 3.0 * e.plane.sigma_tilt_deg[1] * std::sqrt(2.0));
  EXPECT_LT(e.plane.rms_mm, 1.3 * kNoiseMm * 1.0);  // distances along the normal: sigma 0.02
}

TEST(LaserPlane, TooFewPointsAreRefused) {
  std::vector<Eigen::Vector3d> points = CleanStripe(TrueSheet());
  points.resize(12);
  const std::string m = ErrorOf(points, {});
  EXPECT_THAT(m, HasSubstr(kInput));
  EXPECT_THAT(m, HasSubstr("12 stripe points were triangulated, fewer than the 20 a plane needs"));
  EXPECT_THAT(m, HasSubstr("check that the laser was on"));
}

TEST(LaserPlane, AStripeOnOnePlateOnlyIsRefused) {
  std::mt19937_64 rng(11);
  const std::vector<Eigen::Vector3d> line =
      Noisy(CleanStripe(TrueSheet(), /*both_plates=*/false), kNoiseMm, rng);
  const std::string m = ErrorOf(line, {});
  EXPECT_THAT(m, HasSubstr(kInput));
  EXPECT_THAT(m, HasSubstr("lie along one line"));
  EXPECT_THAT(m, HasSubstr("crosses both of its plates"));
  // All at one spot.
  const std::vector<Eigen::Vector3d> spot(50, Eigen::Vector3d(1, 2, 3));
  EXPECT_THAT(ErrorOf(spot, {}), HasSubstr("lie at one spot"));
}

TEST(LaserPlane, AnRmsFarAboveTheStripeNoiseIsRefused) {
  std::mt19937_64 rng(13);
  const std::vector<Eigen::Vector3d> points = Noisy(CleanStripe(TrueSheet()), 0.5, rng);
  LaserPlaneOptions o;
  o.max_rms_mm = 0.1;
  const std::string m = ErrorOf(points, o);
  EXPECT_THAT(m, HasSubstr(kInput));
  EXPECT_THAT(m, HasSubstr("RMS off their plane, more than the 0.1 mm"));
  // The same points pass without the limit, and a noise within it passes with it.
  EXPECT_NO_THROW(estimate_laser_plane(points, {}, kInput, "target images"));
  EXPECT_NO_THROW(estimate_laser_plane(Noisy(CleanStripe(TrueSheet()), kNoiseMm, rng), o, kInput,
                                       "target images"));
}

TEST(LaserPlane, NonFinitePointsAreRefused) {
  std::vector<Eigen::Vector3d> points = CleanStripe(TrueSheet());
  points[5].x() = NAN;
  EXPECT_THAT(ErrorOf(points, {}), HasSubstr("point 5 is not finite"));
}

}  // namespace
}  // namespace station::calib

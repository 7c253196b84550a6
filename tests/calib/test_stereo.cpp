// Stereo rig geometry, epipolar residuals and triangulation on the paper's rig.
#include <cmath>
#include <random>

#include <gtest/gtest.h>
#include <Eigen/Dense>

#include "calib/stereo.h"
#include "calib/triangulate.h"
#include "tests/calib/synthetic.h"

namespace station::calib {
namespace {

TEST(Rig, PaperGeometryMatchesTheNotes) {
  // The seed paper's published poses (sec. 4.1) imply a baseline of about 211 mm and optical axes
  // converging at about 21 degrees.
  const StereoRig rig = paper_rig();
  const RigGeometry g = rig_geometry(rig.left, rig.right);
  EXPECT_NEAR(g.baseline_mm, 211.0, 2.0);
  EXPECT_NEAR(g.convergence_deg, 21.0, 1.5);
  EXPECT_NEAR(g.R.determinant(), 1.0, 1e-12);
  // The right camera centre seen from the left camera is at -R^T t.
  const Eigen::Vector3d c = rig.left.pose.to_camera(rig.right.pose.center());
  EXPECT_LT((c - (-g.R.transpose() * g.t)).norm(), 1e-9);
}

TEST(Rig, EpipolarResidualIsZeroForTrueMatchesAndGrowsWithAMismatch) {
  const StereoRig rig = paper_rig();
  const Point3List world = paper_target().points();
  const Point2List l = testing::project_all(rig.left, world);
  Point2List r = testing::project_all(rig.right, world);
  EXPECT_LT(epipolar_rms_px(rig.left, rig.right, l, r), 1e-9);
  // Shift every right point by 1 px perpendicular-ish: the residual is of that order.
  for (auto& p : r) p.y() += 1.0;
  const double e = epipolar_rms_px(rig.left, rig.right, l, r);
  EXPECT_GT(e, 0.3);
  EXPECT_LT(e, 1.5);
}

TEST(Stereo, CalibrationRecoversTheRig) {
  const StereoRig rig = paper_rig();
  const Point3List world = paper_target().points();
  RefineOptions o;
  o.model = DistortionModel::kPaper;
  const StereoCalibration s =
      calibrate_stereo(world, testing::project_all(rig.left, world),
                       testing::project_all(rig.right, world), {1280, 1024}, {1280, 1024}, o);
  const RigGeometry g = rig_geometry(rig.left, rig.right);
  EXPECT_NEAR(s.geometry.baseline_mm, g.baseline_mm, 1e-6);
  EXPECT_LT((s.geometry.R - g.R).cwiseAbs().maxCoeff(), 1e-9);
  EXPECT_LT(s.epipolar_rms_px, 1e-6);
  EXPECT_EQ(s.left.camera.name, "left");
  EXPECT_EQ(s.right.camera.name, "right");
}

TEST(Triangulate, NoiseFreeBothMethodsAreExact) {
  const StereoRig rig = paper_rig();
  for (const auto& X : paper_target().points()) {
    const Eigen::Vector2d l = rig.left.project(X).value();
    const Eigen::Vector2d r = rig.right.project(X).value();
    for (auto m : {TriangulationMethod::kLinear, TriangulationMethod::kOptimal}) {
      const Triangulated t = triangulate(rig.left, rig.right, l, r, m);
      ASSERT_TRUE(t.valid);
      EXPECT_LT((t.point - X).norm(), 1e-6);
      EXPECT_LT(t.error_left_px, 1e-6);
      EXPECT_LT(t.error_right_px, 1e-6);
    }
  }
}

TEST(Triangulate, OptimalHasTheSmallerReprojectionErrorAndIsMoreAccurate) {
  // 0.1 px RMS noise in both images, points 600 mm away with a 211 mm baseline: about 1.3 mm of
  // depth per pixel of disparity, so a 3D error of about 0.09 mm RMS.
  constexpr double kNoisePx = 0.1 / 1.41421356;
  const StereoRig rig = paper_rig();
  const Point3List world = paper_target().points();
  std::mt19937_64 rng(5);
  std::normal_distribution<double> n(0.0, kNoisePx);
  double reproj_lin = 0, reproj_opt = 0, err_lin = 0, err_opt = 0;
  int count = 0;
  for (int trial = 0; trial < 20; ++trial) {
    for (const auto& X : world) {
      const Eigen::Vector2d l = rig.left.project(X).value() + Eigen::Vector2d(n(rng), n(rng));
      const Eigen::Vector2d r = rig.right.project(X).value() + Eigen::Vector2d(n(rng), n(rng));
      const Triangulated a = triangulate_linear(rig.left, rig.right, l, r);
      const Triangulated b = triangulate_optimal(rig.left, rig.right, l, r);
      ASSERT_TRUE(a.valid && b.valid);
      reproj_lin += a.error_left_px * a.error_left_px + a.error_right_px * a.error_right_px;
      reproj_opt += b.error_left_px * b.error_left_px + b.error_right_px * b.error_right_px;
      EXPECT_LE(b.error_left_px * b.error_left_px + b.error_right_px * b.error_right_px,
                a.error_left_px * a.error_left_px + a.error_right_px * a.error_right_px + 1e-12);
      err_lin += (a.point - X).squaredNorm();
      err_opt += (b.point - X).squaredNorm();
      ++count;
    }
  }
  EXPECT_LT(reproj_opt, reproj_lin);
  EXPECT_LE(err_opt, err_lin * 1.02);
  EXPECT_LT(std::sqrt(err_opt / count), 0.12);  // mm RMS
  std::printf("3D RMS error: linear %.4f mm, optimal %.4f mm\n", std::sqrt(err_lin / count),
              std::sqrt(err_opt / count));
}

// The optimal point is the minimum of the summed squared reprojection error for every model: its
// gradient (by central differences, independent of the solver's Jet derivatives) vanishes.
TEST(Triangulate, OptimalIsTheReprojectionMinimumForEveryModel) {
  const StereoRig paper = paper_rig();
  StereoRig none = paper;
  none.left.model = none.right.model = DistortionModel::kNone;
  StereoRig brown = paper;
  brown.left.model = brown.right.model = DistortionModel::kBrown;
  brown.left.dist = {-0.21, 0.09, 0.0012, -0.0008, -0.015};
  brown.right.dist = {-0.18, 0.05, -0.0009, 0.0011, 0.01};
  const Point3List world = paper_target().points();
  std::mt19937_64 rng(11);
  std::normal_distribution<double> n(0.0, 0.3);
  for (const StereoRig* rig : std::initializer_list<const StereoRig*>{&paper, &none, &brown}) {
    for (size_t i = 0; i < world.size(); i += 7) {
      const Eigen::Vector2d l =
          rig->left.project(world[i]).value() + Eigen::Vector2d(n(rng), n(rng));
      const Eigen::Vector2d r =
          rig->right.project(world[i]).value() + Eigen::Vector2d(n(rng), n(rng));
      const Triangulated t = triangulate_optimal(rig->left, rig->right, l, r);
      ASSERT_TRUE(t.valid);
      const auto cost = [&](const Eigen::Vector3d& X) {
        return (rig->left.project(X).value() - l).squaredNorm() +
               (rig->right.project(X).value() - r).squaredNorm();
      };
      EXPECT_NEAR(cost(t.point),
                  t.error_left_px * t.error_left_px + t.error_right_px * t.error_right_px, 1e-12);
      // The cost's curvature is ~20 px^2/mm^2: a gradient under 1e-5 px^2/mm puts the point
      // within 1e-6 mm of the minimum.
      constexpr double h = 1e-4;
      for (int k = 0; k < 3; ++k) {
        const Eigen::Vector3d e = h * Eigen::Vector3d::Unit(k);
        EXPECT_LT(std::abs(cost(t.point + e) - cost(t.point - e)) / (2 * h), 1e-5)
            << to_string(rig->left.model) << " point " << i << " axis " << k;
      }
    }
  }
}

TEST(Triangulate, DegenerateInputIsInvalidNotANumber) {
  const StereoRig rig = paper_rig();
  // Same camera twice: parallel rays.
  const Eigen::Vector2d p(640, 512);
  EXPECT_FALSE(triangulate(rig.left, rig.left, p, p).valid);
  EXPECT_FALSE(triangulate(rig.left, rig.right, {std::nan(""), 1.0}, p).valid);
  EXPECT_FALSE(triangulate_linear(rig.left, rig.right, p, {INFINITY, 3.0}).valid);
}

TEST(Triangulate, ParseMethod) {
  EXPECT_EQ(parse_triangulation_method("linear"), TriangulationMethod::kLinear);
  EXPECT_EQ(parse_triangulation_method("optimal"), TriangulationMethod::kOptimal);
  EXPECT_FALSE(parse_triangulation_method("midpoint").has_value());
}

}  // namespace
}  // namespace station::calib

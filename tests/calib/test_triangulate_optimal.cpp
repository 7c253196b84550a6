// The reprojection-optimal triangulation against the camera model it minimises over: its point is
// the minimum of the summed squared reprojection error (to 5e-11 |X|, under 1e-8 mm), and its
// reported errors are the camera model's own (calib/triangulate.cpp starts the paper model's
// inversion at the observed pixel and stops on a predicted error; camera_to_pixel is the
// reference).
#include <cmath>
#include <random>

#include <gtest/gtest.h>
#include <Eigen/Dense>

#include "calib/paper_rig.h"
#include "calib/triangulate.h"

namespace station::calib {
namespace {

struct Observation {
  Eigen::Vector3d truth;
  Eigen::Vector2d left, right;
};

// Points over the paper rig's common view, observed with pixel noise of sigma_px.
std::vector<Observation> observations(double sigma_px, unsigned seed) {
  const StereoRig rig = paper_rig();
  std::mt19937_64 rng(seed);
  std::uniform_real_distribution<double> u(-1.0, 1.0);
  std::normal_distribution<double> noise(0.0, sigma_px);
  std::vector<Observation> out;
  while (out.size() < 300) {
    const Eigen::Vector3d X(60.0 + 80.0 * u(rng), 120.0 + 60.0 * u(rng), 55.0 + 60.0 * u(rng));
    const auto l = rig.left.project(X);
    const auto r = rig.right.project(X);
    if (!l || !r) continue;
    out.push_back({X, *l + Eigen::Vector2d(noise(rng), noise(rng)),
                   *r + Eigen::Vector2d(noise(rng), noise(rng))});
  }
  return out;
}

// The four reprojection residuals of X by the cameras' own projection (camera_to_pixel).
Eigen::Vector4d residuals(const StereoRig& rig, const Observation& o, const Eigen::Vector3d& X) {
  Eigen::Vector4d r;
  r.head<2>() = rig.left.project(X).value() - o.left;
  r.tail<2>() = rig.right.project(X).value() - o.right;
  return r;
}

TEST(TriangulateOptimal, IsTheMinimumOfTheReprojectionError) {
  const StereoRig rig = paper_rig();
  for (double sigma : {0.05, 0.3, 1.0}) {
    for (const Observation& o : observations(sigma, 11)) {
      const Triangulated t = triangulate_optimal(rig.left, rig.right, o.left, o.right);
      ASSERT_TRUE(t.valid);
      // One Gauss-Newton step from the point, with the Jacobian by central differences: a point
      // off the minimum by d takes a step of about d (the residuals are nearly linear over it).
      constexpr double h = 1e-4;  // mm
      Eigen::Matrix<double, 4, 3> J;
      for (int k = 0; k < 3; ++k) {
        const Eigen::Vector3d e = h * Eigen::Vector3d::Unit(k);
        J.col(k) = (residuals(rig, o, t.point + e) - residuals(rig, o, t.point - e)) / (2.0 * h);
      }
      const Eigen::Vector3d step =
          (J.transpose() * J).ldlt().solve(J.transpose() * residuals(rig, o, t.point));
      // The solver stops within about 1e-11 |X| of the minimum (a few 1e-9 mm here): its last
      // step is predicted from the ratio of the two before, which holds to a small factor.
      EXPECT_LT(step.norm(), 5e-11 * t.point.norm())
          << "sigma " << sigma << " px, truth " << o.truth.transpose();
    }
  }
}

TEST(TriangulateOptimal, ReportsTheCameraModelsReprojectionErrors) {
  const StereoRig rig = paper_rig();
  for (const Observation& o : observations(0.5, 12)) {
    const Triangulated t = triangulate_optimal(rig.left, rig.right, o.left, o.right);
    ASSERT_TRUE(t.valid);
    const Eigen::Vector4d r = residuals(rig, o, t.point);
    EXPECT_NEAR(t.error_left_px, r.head<2>().norm(), 1e-9);
    EXPECT_NEAR(t.error_right_px, r.tail<2>().norm(), 1e-9);
  }
}

TEST(TriangulateOptimal, NoiseFreeIsExact) {
  const StereoRig rig = paper_rig();
  for (const Observation& o : observations(0.0, 13)) {
    const Triangulated t = triangulate_optimal(rig.left, rig.right, o.left, o.right);
    ASSERT_TRUE(t.valid);
    EXPECT_LT((t.point - o.truth).norm(), 1e-9);
    EXPECT_LT(t.error_left_px, 1e-9);
    EXPECT_LT(t.error_right_px, 1e-9);
  }
}

}  // namespace
}  // namespace station::calib

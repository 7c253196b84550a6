// The ray cache: interpolated rays land where the camera model says, for every distortion model.
#include <algorithm>
#include <cstdio>
#include <random>

#include <gtest/gtest.h>

#include "sim/camera_rays.h"
#include "sim/rig_file.h"

namespace station::sim {
namespace {

// Limit: a ray interpolated between corner rays, projected back through calib::Camera::project,
// lands within 1e-4 px of the image point it was made for (the bilinear blend's error is about
// 1e-6 px; float rounding in tests of 1e-4 would hide nothing the renderer needs).
constexpr double kReprojectionLimitPx = 1e-4;

double worst_reprojection(const calib::Camera& camera, int samples) {
  const CameraRays rays(camera);
  std::mt19937_64 rng(3);
  std::uniform_real_distribution<double> u(-0.5, camera.image_size.width - 0.5);
  std::uniform_real_distribution<double> v(-0.5, camera.image_size.height - 0.5);
  double worst = 0.0;
  for (int k = 0; k < samples; ++k) {
    const Eigen::Vector2d p(u(rng), v(rng));
    Eigen::Vector3d dir;
    EXPECT_TRUE(rays.direction(p.x(), p.y(), &dir));
    const auto back = camera.project(rays.center() + 500.0 * dir);
    EXPECT_TRUE(back.has_value());
    if (back) worst = std::max(worst, (*back - p).norm());
  }
  return worst;
}

TEST(CameraRays, InterpolatedRaysReprojectExactly) {
  const SimRig rig = default_rig();
  const double paper = worst_reprojection(rig.left.camera, 20000);
  calib::Camera brown = rig.left.camera;
  brown.model = calib::DistortionModel::kBrown;
  brown.dist = {-0.25, 0.1, 1e-3, -5e-4, 0.0};
  const double b = worst_reprojection(brown, 20000);
  calib::Camera none = rig.right.camera;
  none.model = calib::DistortionModel::kNone;
  const double n = worst_reprojection(none, 20000);
  std::printf(
      "worst reprojection of interpolated rays: paper %.2e px, brown %.2e px, none "
      "%.2e px\n",
      paper, b, n);
  EXPECT_LT(paper, kReprojectionLimitPx);
  EXPECT_LT(b, kReprojectionLimitPx);
  EXPECT_LT(n, kReprojectionLimitPx);
}

TEST(CameraRays, CornersAndOutside) {
  const SimRig rig = default_rig();
  const CameraRays rays(rig.left.camera);
  EXPECT_EQ(rays.width(), 1280);
  EXPECT_EQ(rays.height(), 1024);
  for (int j = 0; j <= rays.height(); j += 64) {
    for (int i = 0; i <= rays.width(); i += 64) EXPECT_TRUE(rays.valid(i, j));
  }
  Eigen::Vector3d dir;
  EXPECT_TRUE(rays.direction(-0.5, -0.5, &dir));
  EXPECT_TRUE(rays.direction(1279.5, 1023.5, &dir));
  EXPECT_FALSE(rays.direction(-0.6, 10.0, &dir));
  EXPECT_FALSE(rays.direction(10.0, 1023.6, &dir));
  EXPECT_LT((rays.center() - rig.left.camera.pose.center()).norm(), 1e-12);
}

}  // namespace
}  // namespace station::sim

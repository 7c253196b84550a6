// Synthetic calibration data from the paper's rig and target, for the calib tests.
#pragma once

#include <random>
#include <vector>

#include <gtest/gtest.h>

#include "calib/camera.h"
#include "calib/dlt.h"
#include "calib/paper_rig.h"
#include "calib/target.h"

namespace station::calib::testing {

// Projects every target point; fails the test if one does not project.
inline Point2List project_all(const Camera& cam, const Point3List& world) {
  Point2List out;
  for (const auto& X : world) {
    const auto p = cam.project(X);
    EXPECT_TRUE(p.has_value());
    out.push_back(p.value_or(Eigen::Vector2d::Zero()));
  }
  return out;
}

inline Point2List add_noise(const Point2List& pts, double sigma_px, std::mt19937_64& rng) {
  std::normal_distribution<double> n(0.0, sigma_px);
  Point2List out = pts;
  for (auto& p : out) p += Eigen::Vector2d(n(rng), n(rng));
  return out;
}

// The paper rig with a brown lens instead of the paper model (moderate barrel distortion).
inline Camera brown_camera() {
  Camera c = paper_rig().left;
  c.model = DistortionModel::kBrown;
  c.dist = {-0.12, 0.08, 0.0005, -0.0003, 0.0};
  return c;
}

}  // namespace station::calib::testing

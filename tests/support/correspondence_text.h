// Correspondence CSV text for tests of `stationctl calibrate --points`: the pixels of true points
// through true cameras, with seeded Gaussian noise.
#pragma once

#include <cstdio>
#include <random>
#include <sstream>
#include <string>
#include <vector>

#include <gtest/gtest.h>
#include <Eigen/Core>

#include "calib/camera.h"
#include "calib/dlt.h"

namespace station::test_support {

// A double with every digit ("%.17g"), as a CSV field.
inline std::string number(double v) {
  char buffer[64];
  std::snprintf(buffer, sizeof buffer, "%.17g", v);
  return buffer;
}

// X,Y,Z,u,v (one camera) or X,Y,Z,uL,vL,uR,vR: the coordinates are `labelled` (the user's names
// for the points), the pixels those of `truth` through `cameras`, plus noise of sigma_px.
inline std::string correspondence_csv(const std::vector<const calib::Camera*>& cameras,
                                      const calib::Point3List& truth,
                                      const calib::Point3List& labelled, double sigma_px = 0.0,
                                      unsigned seed = 1) {
  std::mt19937_64 rng(seed);
  std::normal_distribution<double> noise(0.0, sigma_px > 0.0 ? sigma_px : 1.0);
  std::ostringstream s;
  s << (cameras.size() == 1 ? "X,Y,Z,u,v\n" : "X,Y,Z,uL,vL,uR,vR\n");
  for (size_t i = 0; i < truth.size(); ++i) {
    const Eigen::Vector3d& X = labelled[i];
    s << number(X.x()) << "," << number(X.y()) << "," << number(X.z());
    for (const calib::Camera* cam : cameras) {
      const auto p = cam->project(truth[i]);
      EXPECT_TRUE(p.has_value());
      Eigen::Vector2d px = p.value_or(Eigen::Vector2d::Zero());
      if (sigma_px > 0.0) px += Eigen::Vector2d(noise(rng), noise(rng));
      s << "," << number(px.x()) << "," << number(px.y());
    }
    s << "\n";
  }
  return s.str();
}

}  // namespace station::test_support

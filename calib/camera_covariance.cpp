// A camera's parameters as one 16-vector: names, steps and the standard deviations.
#include "calib/camera_covariance.h"

#include <algorithm>
#include <cmath>

#include <ceres/rotation.h>

#include "calib/refine.h"

namespace station::calib {

const std::array<std::string_view, kCameraParameterCount>& camera_parameter_names() {
  static const std::array<std::string_view, kCameraParameterCount> names = {
      "fx",    "fy",    "skew", "cx", "cy", "dist0", "dist1", "dist2",
      "dist3", "dist4", "r0",   "r1", "r2", "t0",    "t1",    "t2"};
  return names;
}

Camera perturbed(const Camera& camera, const CameraStep& step) {
  Camera c = camera;
  c.intrinsics.fx += step[kCovFx];
  c.intrinsics.fy += step[kCovFy];
  c.intrinsics.skew += step[kCovSkew];
  c.intrinsics.cx += step[kCovCx];
  c.intrinsics.cy += step[kCovCy];
  for (int i = 0; i < 5; ++i) c.dist[i] += step[kCovDistortion + i];
  // The same angle-axis as the refinement's (calib/refine.cpp), so that the steps mean the same.
  Eigen::Vector3d r;
  ceres::RotationMatrixToAngleAxis(ceres::ColumnMajorAdapter3x3(camera.pose.R.data()), r.data());
  r += step.segment<3>(kCovRotation);
  ceres::AngleAxisToRotationMatrix(r.data(), ceres::ColumnMajorAdapter3x3(c.pose.R.data()));
  c.pose.t += step.segment<3>(kCovT);
  return c;
}

ParameterStd std_from_covariance(const CameraCovariance& covariance) {
  const auto sd = [&](int i) { return std::sqrt(std::max(covariance(i, i), 0.0)); };
  ParameterStd s;
  s.fx = sd(kCovFx);
  s.fy = sd(kCovFy);
  s.skew = sd(kCovSkew);
  s.cx = sd(kCovCx);
  s.cy = sd(kCovCy);
  for (int i = 0; i < 5; ++i) s.dist[i] = sd(kCovDistortion + i);
  for (int i = 0; i < 3; ++i) s.rotation[i] = sd(kCovRotation + i);
  for (int i = 0; i < 3; ++i) s.t[i] = sd(kCovT + i);
  return s;
}

}  // namespace station::calib

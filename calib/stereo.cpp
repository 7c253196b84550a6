// Stereo rig geometry and calibration.
#include "calib/stereo.h"

#include <cmath>
#include <limits>
#include <numbers>
#include <sstream>
#include <string>

#include <Eigen/Geometry>

#include "calib/error.h"

namespace station::calib {

namespace {

Eigen::Matrix3d skew_matrix(const Eigen::Vector3d& v) {
  Eigen::Matrix3d m;
  m << 0, -v.z(), v.y(), v.z(), 0, -v.x(), -v.y(), v.x(), 0;
  return m;
}

double line_distance(const Eigen::Vector3d& line, const Eigen::Vector2d& p) {
  return std::abs(line.dot(p.homogeneous())) / line.head<2>().norm();
}

}  // namespace

RigGeometry rig_geometry(const Camera& left, const Camera& right) {
  RigGeometry g;
  g.R = right.pose.R * left.pose.R.transpose();
  g.t = right.pose.t - g.R * left.pose.t;
  g.baseline_mm = g.t.norm();
  const Eigen::Vector3d zl = left.pose.R.row(2).transpose();
  const Eigen::Vector3d zr = right.pose.R.row(2).transpose();
  g.convergence_deg = std::acos(std::clamp(zl.dot(zr), -1.0, 1.0)) * 180.0 / std::numbers::pi;
  return g;
}

Eigen::Matrix3d fundamental_matrix(const Camera& left, const Camera& right) {
  const RigGeometry g = rig_geometry(left, right);
  const Eigen::Matrix3d E = skew_matrix(g.t) * g.R;
  return right.intrinsics.matrix().inverse().transpose() * E * left.intrinsics.matrix().inverse();
}

double epipolar_rms_px(const Camera& left, const Camera& right, const Point2List& left_px,
                       const Point2List& right_px) {
  const Eigen::Matrix3d F = fundamental_matrix(left, right);
  double sum = 0.0;
  int count = 0;
  for (size_t i = 0; i < left_px.size() && i < right_px.size(); ++i) {
    const auto l = left.undistort_pixel(left_px[i]);
    const auto r = right.undistort_pixel(right_px[i]);
    if (!l || !r) continue;
    const double dr = line_distance(F * l->homogeneous(), *r);
    const double dl = line_distance(F.transpose() * r->homogeneous(), *l);
    sum += dr * dr + dl * dl;
    count += 2;
  }
  return count > 0 ? std::sqrt(sum / count) : std::nan("");
}

StereoCalibration calibrate_stereo(const Point3List& world, const Point2List& left_px,
                                   const Point2List& right_px, ImageSize left_size,
                                   ImageSize right_size, const RefineOptions& options) {
  StereoCalibration s;
  s.left = calibrate_camera_blaming(world, left_px, left_size, options, "left");
  s.right = calibrate_camera_blaming(world, right_px, right_size, options, "right");
  s.geometry = rig_geometry(s.left.camera, s.right.camera);
  s.epipolar_rms_px = epipolar_rms_px(s.left.camera, s.right.camera, left_px, right_px);
  return s;
}

}  // namespace station::calib

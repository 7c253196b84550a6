// Camera model evaluation in double precision.
#include "calib/camera.h"

namespace station::calib {

Eigen::Matrix3d Intrinsics::matrix() const {
  Eigen::Matrix3d K;
  K << fx, skew, cx, 0.0, fy, cy, 0.0, 0.0, 1.0;
  return K;
}

Intrinsics Intrinsics::from_matrix(const Eigen::Matrix3d& K) {
  return Intrinsics{K(0, 0), K(1, 1), K(0, 1), K(0, 2), K(1, 2)};
}

std::optional<Eigen::Vector2d> Camera::project(const Eigen::Vector3d& Xw) const {
  const Eigen::Vector3d pc = pose.to_camera(Xw);
  const auto intr = intrinsics.as_array();
  Eigen::Vector2d uv;
  if (!camera_to_pixel(model, intr.data(), dist.data(), pc.data(), &uv.x(), &uv.y())) {
    return std::nullopt;
  }
  return uv;
}

std::optional<Eigen::Vector2d> Camera::undistort(const Eigen::Vector2d& pixel) const {
  const auto intr = intrinsics.as_array();
  Eigen::Vector2d xy;
  if (!pixel_to_normalized(model, intr.data(), dist.data(), pixel.x(), pixel.y(), &xy.x(),
                           &xy.y())) {
    return std::nullopt;
  }
  return xy;
}

std::optional<Eigen::Vector2d> Camera::undistort_pixel(const Eigen::Vector2d& pixel) const {
  const auto xy = undistort(pixel);
  if (!xy) return std::nullopt;
  return Eigen::Vector2d(intrinsics.fx * xy->x() + intrinsics.skew * xy->y() + intrinsics.cx,
                         intrinsics.fy * xy->y() + intrinsics.cy);
}

Eigen::Matrix<double, 3, 4> Camera::projection_matrix() const {
  Eigen::Matrix<double, 3, 4> Rt;
  Rt << pose.R, pose.t;
  return intrinsics.matrix() * Rt;
}

}  // namespace station::calib

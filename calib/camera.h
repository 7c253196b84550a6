// A calibrated camera: pinhole intrinsics with skew, a distortion model and its world pose.
#pragma once

#include <array>
#include <optional>
#include <string>

#include <Eigen/Core>

#include "calib/distortion.h"

namespace station::calib {

// K = [[fx, skew, cx], [0, fy, cy], [0, 0, 1]] (paper sec. 2.1).
struct Intrinsics {
  double fx = 1.0;
  double fy = 1.0;
  double skew = 0.0;
  double cx = 0.0;
  double cy = 0.0;

  Eigen::Matrix3d matrix() const;
  static Intrinsics from_matrix(const Eigen::Matrix3d& K);
  std::array<double, kIntrinsicCount> as_array() const { return {fx, fy, skew, cx, cy}; }
};

// World-to-camera rigid transform: Xc = R Xw + t (mm).
struct Pose {
  Eigen::Matrix3d R = Eigen::Matrix3d::Identity();
  Eigen::Vector3d t = Eigen::Vector3d::Zero();

  // The camera centre in world coordinates, -R^T t.
  Eigen::Vector3d center() const { return -R.transpose() * t; }
  Eigen::Vector3d to_camera(const Eigen::Vector3d& Xw) const { return R * Xw + t; }
};

struct ImageSize {
  int width = 0;
  int height = 0;
  bool empty() const { return width <= 0 || height <= 0; }
};

struct Camera {
  std::string name = "camera";
  ImageSize image_size;
  Intrinsics intrinsics;
  DistortionModel model = DistortionModel::kNone;
  DistortionCoeffs dist{};  // the first distortion_size(model) entries are used
  Pose pose;

  // World point (mm) to distorted pixel, like cv::projectPoints. nullopt for a point behind the
  // camera or outside the region where the distortion model is invertible.
  std::optional<Eigen::Vector2d> project(const Eigen::Vector3d& Xw) const;
  // Distorted pixel to the ideal normalised ray (x, y, 1) in camera coordinates, like
  // cv::undistortPoints without R and P. nullopt if the inversion does not converge.
  std::optional<Eigen::Vector2d> undistort(const Eigen::Vector2d& pixel) const;
  // Distorted pixel to the ideal (distortion-free) pixel K (x, y, 1).
  std::optional<Eigen::Vector2d> undistort_pixel(const Eigen::Vector2d& pixel) const;
  // The 3x4 projection matrix K [R | t] of the ideal pinhole.
  Eigen::Matrix<double, 3, 4> projection_matrix() const;
};

}  // namespace station::calib

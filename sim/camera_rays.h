// The rays of a camera's image, computed once through the camera model and reused by every render.
#pragma once

#include <cstdint>
#include <vector>

#include <Eigen/Core>

#include "calib/camera.h"

namespace station::sim {

// Pixel convention (OpenCV's): pixel (x, y) is centred on image point (x, y) and covers
// [x - 0.5, x + 0.5] x [y - 0.5, y + 0.5]. The rays through the pixel corners (x - 0.5, y - 0.5),
// x in [0, width], y in [0, height], come from calib::Camera::undistort, so every distortion model
// is rendered exactly; a ray inside a pixel is the bilinear blend of its four corner rays. The
// blend's error is an eighth of the pixel squared times the second derivative of the distortion:
// about 1e-6 px for the paper rig (tests/sim/test_camera_rays.cpp measures it).
class CameraRays {
 public:
  explicit CameraRays(const calib::Camera& camera);

  const calib::Camera& camera() const { return camera_; }
  // The camera centre, world frame (mm): the origin of every ray.
  const Eigen::Vector3d& center() const { return center_; }
  int width() const { return width_; }
  int height() const { return height_; }

  // World direction (not unit: its camera-frame z is 1) of the ray through corner (i, j), and
  // whether the camera model could be inverted there.
  const Eigen::Vector3d& corner(int i, int j) const { return corners_[index(i, j)]; }
  bool valid(int i, int j) const { return valid_[index(i, j)] != 0; }
  // Whether every corner is valid (the usual case: renderers then need not ask corner by corner).
  bool all_valid() const { return all_valid_; }

  // Direction of the ray through image point (u, v) inside the image; false outside it or where
  // a neighbouring corner is invalid.
  bool direction(double u, double v, Eigen::Vector3d* dir) const;

 private:
  int index(int i, int j) const { return j * (width_ + 1) + i; }

  calib::Camera camera_;
  Eigen::Vector3d center_;
  int width_ = 0;
  int height_ = 0;
  std::vector<Eigen::Vector3d> corners_;
  std::vector<std::uint8_t> valid_;
  bool all_valid_ = false;
};

}  // namespace station::sim

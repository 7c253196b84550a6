// Corner ray lattice of a camera.
#include "sim/camera_rays.h"

#include <algorithm>
#include <cassert>
#include <cmath>

namespace station::sim {

CameraRays::CameraRays(const calib::Camera& camera)
    : camera_(camera),
      center_(camera.pose.center()),
      width_(camera.image_size.width),
      height_(camera.image_size.height) {
  assert(!camera.image_size.empty());
  const size_t n = static_cast<size_t>(width_ + 1) * static_cast<size_t>(height_ + 1);
  corners_.assign(n, Eigen::Vector3d::Zero());
  valid_.assign(n, 0);
  const Eigen::Matrix3d Rt = camera.pose.R.transpose();
  for (int j = 0; j <= height_; ++j) {
    for (int i = 0; i <= width_; ++i) {
      const auto xy = camera.undistort(Eigen::Vector2d(i - 0.5, j - 0.5));
      if (!xy) continue;
      corners_[index(i, j)] = Rt * Eigen::Vector3d(xy->x(), xy->y(), 1.0);
      valid_[index(i, j)] = 1;
    }
  }
  all_valid_ = std::all_of(valid_.begin(), valid_.end(), [](std::uint8_t v) { return v != 0; });
}

bool CameraRays::direction(double u, double v, Eigen::Vector3d* dir) const {
  const double x = u + 0.5;
  const double y = v + 0.5;
  if (!(x >= 0.0 && y >= 0.0 && x <= width_ && y <= height_)) return false;
  const int i = std::min(static_cast<int>(x), width_ - 1);
  const int j = std::min(static_cast<int>(y), height_ - 1);
  if (!valid(i, j) || !valid(i + 1, j) || !valid(i, j + 1) || !valid(i + 1, j + 1)) return false;
  const double a = x - i;
  const double b = y - j;
  *dir = (1 - b) * ((1 - a) * corner(i, j) + a * corner(i + 1, j)) +
         b * ((1 - a) * corner(i, j + 1) + a * corner(i + 1, j + 1));
  return true;
}

}  // namespace station::sim

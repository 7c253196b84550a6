// Planes in 3D and a robust least-squares plane through points (SVD with reweighting).
#pragma once

#include <span>

#include <Eigen/Core>

namespace station::measure {

struct Plane {
  Eigen::Vector3d point = Eigen::Vector3d::Zero();
  Eigen::Vector3d normal = Eigen::Vector3d::UnitZ();  // unit

  double signed_distance(const Eigen::Vector3d& x) const { return normal.dot(x - point); }
  // Two unit vectors that complete the normal to a right-handed orthonormal frame.
  void basis(Eigen::Vector3d* e1, Eigen::Vector3d* e2) const;
};

struct PlaneFit {
  Plane plane;
  double rms_mm = 0.0;  // weighted RMS distance of the points to the plane
  // Spread of the points along the plane's two in-plane principal directions and along the
  // normal (standard deviations, mm, largest first): a tiny second value means collinear points.
  Eigen::Vector3d spread_mm = Eigen::Vector3d::Zero();
  bool valid = false;  // false for fewer than 3 points or collinear points
};

// Total least squares plane (the smallest principal direction of the centred scatter), then
// iteratively reweighted with Huber weights at 2 robust sigmas (1.4826 MAD of the distances), so
// that a few stray points do not tilt it: calib::fit_plane_huber, the laser plane's fit too.
PlaneFit fit_plane_robust(std::span<const Eigen::Vector3d> points, int iterations = 5);

}  // namespace station::measure

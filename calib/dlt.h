// Direct linear transform: the 3x4 projection matrix from 3D-2D correspondences (paper sec. 2.3).
#pragma once

#include <vector>

#include <Eigen/Core>

namespace station::calib {

using Point3List = std::vector<Eigen::Vector3d>;
using Point2List = std::vector<Eigen::Vector2d>;
using ProjectionMatrix = Eigen::Matrix<double, 3, 4>;

enum class DltMethod {
  kPaper,       // m12 = 1 and linear least squares on the raw coordinates, as printed
  kNormalized,  // Hartley normalisation, SVD with |m| = 1 (the default)
};

// Relative tolerance of the degeneracy checks: the point cloud is coplanar (collinear) when its
// third (second) singular value, after centring, is below this fraction of the first.
inline constexpr double kDegeneracyTolerance = 1e-6;

// Checks correspondences for what makes any calibration meaningless and throws CalibError
// naming the problem: sizes differ, fewer than 6 points, non-finite values, duplicate 3D points,
// coplanar or collinear 3D points. `what` names the input in the messages ("left camera", ...).
void validate_correspondences(const Point3List& world, const Point2List& image,
                              const char* what = "points");

// Estimates P with image ~ P [X 1]. Validates first (see validate_correspondences).
// The paper method throws if the m12 = 1 system is singular (world origin near the camera's
// principal plane); the normalised method has no such case.
ProjectionMatrix estimate_projection_dlt(const Point3List& world, const Point2List& image,
                                         DltMethod method = DltMethod::kNormalized);

}  // namespace station::calib

// Two-view triangulation: the paper's linear 4x3 least squares (sec. 3) and the
// reprojection-optimal point.
#pragma once

#include <optional>
#include <string_view>

#include <Eigen/Core>

#include "calib/camera.h"

namespace station::calib {

enum class TriangulationMethod { kLinear, kOptimal };
std::optional<TriangulationMethod> parse_triangulation_method(std::string_view name);

struct Triangulated {
  Eigen::Vector3d point = Eigen::Vector3d::Zero();  // world, mm
  double error_left_px = 0.0;                       // reprojection error in each image
  double error_right_px = 0.0;
  bool valid = false;  // false: undistortion failed, rays parallel, or point behind a camera
};

// Undistorts both pixels, then solves the 4 equations of the two ideal projections for X by
// least squares (paper sec. 3).
Triangulated triangulate_linear(const Camera& left, const Camera& right,
                                const Eigen::Vector2d& left_px, const Eigen::Vector2d& right_px);

// Starts from the linear point and minimises the summed squared reprojection error in both
// distorted images over X (ceres::TinySolver, the Jacobian by ceres::Jet through the model).
Triangulated triangulate_optimal(const Camera& left, const Camera& right,
                                 const Eigen::Vector2d& left_px, const Eigen::Vector2d& right_px);

Triangulated triangulate(const Camera& left, const Camera& right, const Eigen::Vector2d& left_px,
                         const Eigen::Vector2d& right_px,
                         TriangulationMethod method = TriangulationMethod::kOptimal);

}  // namespace station::calib

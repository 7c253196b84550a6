// Calibration target model: planes carrying grids of dots or corners, in target coordinates (mm).
#pragma once

#include <string>
#include <vector>

#include <Eigen/Core>

namespace station::calib {

enum class TargetFeature { kDots, kCorners };

struct TargetPlane {
  std::string name;
  Eigen::Vector3d origin = Eigen::Vector3d::Zero();
  Eigen::Vector3d axis_u = Eigen::Vector3d::UnitX();  // along the grid's columns, unit
  Eigen::Vector3d axis_v = Eigen::Vector3d::UnitY();  // along the grid's rows, unit
  int rows = 0;
  int columns = 0;
  double pitch_mm = 0.0;
  Eigen::Vector2d first_offset_mm = Eigen::Vector2d::Zero();  // (u, v) of point (0, 0)
};

struct Target {
  std::string id;
  TargetFeature feature = TargetFeature::kDots;
  double dot_diameter_mm = 0.0;  // for dots
  std::vector<TargetPlane> planes;

  // Sum of rows x columns over the planes, computed without overflow; INT_MAX if larger (only
  // for a target that validate_target would refuse).
  int point_count() const;
  // All points, plane by plane, row-major within a plane; the index is the point id.
  std::vector<Eigen::Vector3d> points() const;
};

// A point of a plane's grid in target coordinates.
Eigen::Vector3d grid_point(const TargetPlane& plane, int row, int column);

// The paper's target (sec. 4.1): two perpendicular planes meeting along the Y axis, a floor
// (z = 0) and a wall (x = 0), each with 6 x 10 points at a 20 mm pitch: 120 points in all.
Target paper_target(TargetFeature feature = TargetFeature::kDots);

}  // namespace station::calib

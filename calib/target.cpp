// Target geometry.
#include "calib/target.h"

#include <algorithm>
#include <cstdint>
#include <limits>

namespace station::calib {

int Target::point_count() const {
  // In 64 bits: rows * columns of an unchecked grid can pass 2^31 (100000 x 100000 would wrap to
  // 1410065408). A target that validate_target accepts has at most kMaxTargetPoints.
  std::int64_t n = 0;
  for (const auto& p : planes) {
    if (p.rows > 0 && p.columns > 0) n += std::int64_t{p.rows} * p.columns;
  }
  return static_cast<int>(std::min<std::int64_t>(n, std::numeric_limits<int>::max()));
}

Eigen::Vector3d grid_point(const TargetPlane& plane, int row, int column) {
  const double u = plane.first_offset_mm.x() + column * plane.pitch_mm;
  const double v = plane.first_offset_mm.y() + row * plane.pitch_mm;
  return plane.origin + u * plane.axis_u + v * plane.axis_v;
}

std::vector<Eigen::Vector3d> Target::points() const {
  std::vector<Eigen::Vector3d> out;
  out.reserve(point_count());
  for (const auto& plane : planes) {
    for (int r = 0; r < plane.rows; ++r) {
      for (int c = 0; c < plane.columns; ++c) out.push_back(grid_point(plane, r, c));
    }
  }
  return out;
}

Target paper_target(TargetFeature feature) {
  Target t;
  t.id = feature == TargetFeature::kDots ? "paper-two-plane-dots" : "paper-two-plane-corners";
  t.feature = feature;
  t.dot_diameter_mm = feature == TargetFeature::kDots ? 8.0 : 0.0;
  TargetPlane floor;
  floor.name = "floor";
  floor.axis_u = Eigen::Vector3d::UnitY();
  floor.axis_v = Eigen::Vector3d::UnitX();
  floor.rows = 6;
  floor.columns = 10;
  floor.pitch_mm = 20.0;
  floor.first_offset_mm = {30.0, 20.0};
  TargetPlane wall = floor;
  wall.name = "wall";
  wall.axis_v = Eigen::Vector3d::UnitZ();
  // With identical grids the two planes are swapped by a 180-degree rotation about the bisector of
  // the fold, and no fit to one image can tell which plane is which. Rows starting 10 mm further
  // from the fold on the wall than on the floor break that symmetry (see calib/target_detect.h).
  wall.first_offset_mm = {30.0, 30.0};
  t.planes = {floor, wall};
  return t;
}

}  // namespace station::calib

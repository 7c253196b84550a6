// A cylinder cut by a plane: the section ellipse, the curve the laser draws on the part.
#pragma once

#include <optional>

#include <Eigen/Core>

#include "measure/plane.h"

namespace station::measure {

struct Cylinder {
  Eigen::Vector3d point = Eigen::Vector3d::Zero();       // on the axis, mm
  Eigen::Vector3d direction = Eigen::Vector3d::UnitZ();  // of the axis, unit
  double radius_mm = 0.0;
};

// The plane meets the cylinder in an ellipse centred where it meets the axis; its minor semi-axis
// is the radius and its major semi-axis radius / cos(alpha), alpha the angle between the plane's
// normal and the axis (the seed paper's sec. 4.2: the minor axis is the diameter).
struct SectionEllipse {
  Eigen::Vector3d centre = Eigen::Vector3d::Zero();
  Eigen::Vector3d major_direction = Eigen::Vector3d::UnitX();  // unit, in the plane
  Eigen::Vector3d minor_direction =
      Eigen::Vector3d::UnitY();  // unit, in the plane, normal to the axis
  double semi_major_mm = 0.0;
  double semi_minor_mm = 0.0;
  // Unit radial direction (normal to the axis) of parameter 0: the parameter t of the ellipse is
  // the angle around the axis, measured from it towards minor_direction.
  Eigen::Vector3d radial0 = Eigen::Vector3d::UnitX();

  Eigen::Vector3d point(double t) const;
  // Outward unit normal of the cylinder at parameter t.
  Eigen::Vector3d radial(double t) const;
  // The parameter whose outward normal points most towards `direction`.
  double parameter_facing(const Eigen::Vector3d& direction) const;
};

// nullopt when the plane is (nearly) parallel to the axis and the section is no ellipse.
std::optional<SectionEllipse> cylinder_plane_section(const Cylinder& cylinder, const Plane& plane);

}  // namespace station::measure

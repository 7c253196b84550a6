// The ellipse in which a plane cuts a cylinder.
#include "measure/cylinder_section.h"

#include <cmath>

#include <Eigen/Geometry>

namespace station::measure {

Eigen::Vector3d SectionEllipse::point(double t) const {
  return centre + semi_major_mm * std::cos(t) * major_direction +
         semi_minor_mm * std::sin(t) * minor_direction;
}

Eigen::Vector3d SectionEllipse::radial(double t) const {
  return std::cos(t) * radial0 + std::sin(t) * minor_direction;
}

double SectionEllipse::parameter_facing(const Eigen::Vector3d& direction) const {
  return std::atan2(direction.dot(minor_direction), direction.dot(radial0));
}

std::optional<SectionEllipse> cylinder_plane_section(const Cylinder& cylinder, const Plane& plane) {
  const Eigen::Vector3d d = cylinder.direction.normalized();
  const Eigen::Vector3d n = plane.normal.normalized();
  const double cos_alpha = d.dot(n);
  if (std::abs(cos_alpha) < 1e-6) return std::nullopt;
  SectionEllipse e;
  e.centre = cylinder.point + d * n.dot(plane.point - cylinder.point) / cos_alpha;
  // The minor direction is in the plane and normal to the axis; for a plane normal to the axis
  // any such direction will do.
  Eigen::Vector3d minor = n.cross(d);
  if (minor.norm() < 1e-12) {
    Plane p{e.centre, n};
    Eigen::Vector3d e2;
    p.basis(&minor, &e2);
  }
  e.minor_direction = minor.normalized();
  e.major_direction = e.minor_direction.cross(n).normalized();
  e.semi_minor_mm = cylinder.radius_mm;
  e.semi_major_mm = cylinder.radius_mm / std::abs(cos_alpha);
  const Eigen::Vector3d along = e.major_direction - e.major_direction.dot(d) * d;
  e.radial0 = along.normalized();
  return e;
}

}  // namespace station::measure

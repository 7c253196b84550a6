// Stereo points seen at a grazing angle, dropped (measure/grazing_gate.h).
#include "measure/grazing_gate.h"

#include <algorithm>
#include <cmath>
#include <limits>
#include <numbers>

#include "measure/error.h"
#include "measure/keep_points.h"

namespace station::measure {

void validate(const GrazingGateOptions& o) {
  if (!(o.max_view_angle_deg > 0.0 && o.max_view_angle_deg <= 90.0)) {
    throw MeasureError(
        "grazing option max_view_angle_deg must be in (0, 90] degrees (90: off; 75 drops the "
        "points a camera sees within 15 degrees of edge-on)");
  }
}

namespace {

// view_angle_deg, the cameras' centres given.
double view_angle(const PartCylinder& part, const Eigen::Vector3d (&centres)[2],
                  const Eigen::Vector3d& point) {
  const auto s = on_surface(part, point);
  if (!s) return std::numeric_limits<double>::quiet_NaN();
  double worst = 0.0;
  for (const Eigen::Vector3d& centre : centres) {
    const Eigen::Vector3d to_camera = (centre - s->x).normalized();
    worst = std::max(worst, std::acos(std::clamp(to_camera.dot(s->n), -1.0, 1.0)));
  }
  return worst * 180.0 / std::numbers::pi;
}

}  // namespace

double view_angle_deg(const PartCylinder& part, const calib::Camera& left,
                      const calib::Camera& right, const Eigen::Vector3d& point) {
  const Eigen::Vector3d centres[2] = {left.pose.center(), right.pose.center()};
  return view_angle(part, centres, point);
}

GrazingGateStats drop_grazing(const GrazingGateOptions& options, const PartCylinder& part,
                              const calib::Camera& left, const calib::Camera& right,
                              const Eigen::Vector3d& to_world, calib::Point3List* points,
                              std::vector<int>* parallel_ints, std::vector<double>* parallel) {
  GrazingGateStats s;
  const Eigen::Vector3d centres[2] = {left.pose.center(), right.pose.center()};
  const auto keep = [&](size_t k) {
    const double angle = view_angle(part, centres, (*points)[k] + to_world);
    if (std::isfinite(angle) && !(s.max_view_angle_deg >= angle)) s.max_view_angle_deg = angle;
    // A point on the axis (NaN) is no surface point either way: the fit judges it.
    return !(angle > options.max_view_angle_deg);
  };
  s.dropped = static_cast<int>(keep_points(points, keep, parallel_ints, parallel));
  return s;
}

}  // namespace station::measure

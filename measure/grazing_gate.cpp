// Stereo points seen at a grazing angle, dropped (measure/grazing_gate.h).
#include "measure/grazing_gate.h"

#include <algorithm>
#include <cmath>
#include <numbers>

#include "measure/error.h"

namespace station::measure {

void validate(const GrazingGateOptions& o) {
  if (!(o.max_view_angle_deg > 0.0 && o.max_view_angle_deg <= 90.0)) {
    throw MeasureError(
        "grazing option max_view_angle_deg must be in (0, 90] degrees (90: off; 75 drops the "
        "points a camera sees within 15 degrees of edge-on)");
  }
}

double view_angle_deg(const PartCylinder& part, const calib::Camera& left,
                      const calib::Camera& right, const Eigen::Vector3d& point) {
  const auto s = on_surface(part, point);
  if (!s) return std::numeric_limits<double>::quiet_NaN();
  double worst = 0.0;
  for (const calib::Camera* camera : {&left, &right}) {
    const Eigen::Vector3d to_camera = (camera->pose.center() - s->x).normalized();
    worst = std::max(worst, std::acos(std::clamp(to_camera.dot(s->n), -1.0, 1.0)));
  }
  return worst * 180.0 / std::numbers::pi;
}

GrazingGateStats drop_grazing(const GrazingGateOptions& options, const PartCylinder& part,
                              const calib::Camera& left, const calib::Camera& right,
                              const Eigen::Vector3d& to_world, calib::Point3List* points,
                              std::vector<int>* parallel_ints, std::vector<double>* parallel) {
  GrazingGateStats s;
  if (parallel_ints != nullptr && parallel_ints->size() != points->size()) parallel_ints = nullptr;
  if (parallel != nullptr && parallel->size() != points->size()) parallel = nullptr;
  size_t kept = 0;
  for (size_t k = 0; k < points->size(); ++k) {
    const double angle = view_angle_deg(part, left, right, (*points)[k] + to_world);
    if (std::isfinite(angle) && !(s.max_view_angle_deg >= angle)) s.max_view_angle_deg = angle;
    // A point on the axis (NaN) is no surface point either way: the fit judges it.
    if (angle > options.max_view_angle_deg) continue;
    (*points)[kept] = (*points)[k];
    if (parallel_ints != nullptr) (*parallel_ints)[kept] = (*parallel_ints)[k];
    if (parallel != nullptr) (*parallel)[kept] = (*parallel)[k];
    ++kept;
  }
  s.dropped = static_cast<int>(points->size() - kept);
  points->resize(kept);
  if (parallel_ints != nullptr) parallel_ints->resize(kept);
  if (parallel != nullptr) parallel->resize(kept);
  return s;
}

}  // namespace station::measure

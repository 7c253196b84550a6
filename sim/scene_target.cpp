// Ray casting of the target's plates.
#include "sim/scene_target.h"

#include <algorithm>
#include <cmath>
#include <utility>

#include <Eigen/Geometry>

#include "calib/target_file.h"

namespace station::sim {

PlateExtent plate_extent(const calib::Target& target, const calib::TargetPlane& plane) {
  const double p = plane.pitch_mm;
  const double margin = target.feature == calib::TargetFeature::kDots ? p : 1.5 * p;
  PlateExtent e;
  // Down to the plane's origin at least: the paper target's planes meet along their origins.
  e.u_min = std::min(0.0, plane.first_offset_mm.x() - margin);
  e.u_max = plane.first_offset_mm.x() + (plane.columns - 1) * p + margin;
  e.v_min = std::min(0.0, plane.first_offset_mm.y() - margin);
  e.v_max = plane.first_offset_mm.y() + (plane.rows - 1) * p + margin;
  return e;
}

TargetScene::TargetScene(calib::Target target, TargetLook look)
    : target_(std::move(target)), look_(look) {
  calib::validate_target(target_, "target scene");
  for (const auto& plane : target_.planes) {
    plates_.push_back(
        {plane, plane.axis_u.cross(plane.axis_v).normalized(), plate_extent(target_, plane)});
  }
}

std::uint32_t TargetScene::classify(const Plate& plate, double u, double v) const {
  const calib::TargetPlane& pl = plate.plane;
  const double gu = (u - pl.first_offset_mm.x()) / pl.pitch_mm;  // grid column coordinate
  const double gv = (v - pl.first_offset_mm.y()) / pl.pitch_mm;  // grid row coordinate
  if (target_.feature == calib::TargetFeature::kDots) {
    const double c = std::round(gu);
    const double r = std::round(gv);
    if (c < 0 || r < 0 || c >= pl.columns || r >= pl.rows) return kTargetWhite;
    const double du = (gu - c) * pl.pitch_mm;
    const double dv = (gv - r) * pl.pitch_mm;
    const double radius = 0.5 * target_.dot_diameter_mm;
    return du * du + dv * dv < radius * radius ? kTargetBlack : kTargetWhite;
  }
  // Square (c, r) has grid point (r, c) as its lower-left corner (calib/target_file.h).
  const double c = std::floor(gu);
  const double r = std::floor(gv);
  if (c < -1 || r < -1 || c > pl.columns - 1 || r > pl.rows - 1) return kTargetWhite;
  const long parity = static_cast<long>(c + r) & 1L;
  return parity == 0 ? kTargetBlack : kTargetWhite;
}

RaySample TargetScene::trace(const Ray& ray, double /*psf_sigma_px*/) const {
  const Eigen::Vector3d& origin = ray.origin;
  const Eigen::Vector3d& direction = ray.direction;
  RaySample s;
  const Plate* best = nullptr;
  double best_u = 0, best_v = 0;
  for (const Plate& plate : plates_) {
    const double denom = direction.dot(plate.normal);
    if (std::abs(denom) < 1e-300) continue;
    const double t = (plate.plane.origin - origin).dot(plate.normal) / denom;
    if (!(t > 0.0) || t >= s.t) continue;
    const Eigen::Vector3d rel = origin + t * direction - plate.plane.origin;
    const double u = rel.dot(plate.plane.axis_u);
    const double v = rel.dot(plate.plane.axis_v);
    const PlateExtent& e = plate.extent;
    if (u < e.u_min || u > e.u_max || v < e.v_min || v > e.v_max) continue;
    s.t = t;
    best = &plate;
    best_u = u;
    best_v = v;
  }
  if (best == nullptr) {
    s.region = kTargetBackground;
    s.ambient = static_cast<float>(look_.background_e_per_us);
    return s;
  }
  s.region = classify(*best, best_u, best_v);
  s.ambient =
      static_cast<float>(s.region == kTargetBlack ? look_.black_e_per_us : look_.white_e_per_us);
  return s;
}

}  // namespace station::sim

// Ray casting of the cylindrical part and its laser stripe.
#include "sim/scene_cylinder.h"

#include <cmath>
#include <limits>
#include <numbers>

#include <Eigen/Geometry>

namespace station::sim {

namespace {

// exp(x) is 0 in double below about -745.13 (half the smallest subnormal); a margin on that.
constexpr double kExpUnderflow = -746.0;

}  // namespace

CylinderSceneParams default_cylinder_scene(double diameter_mm, double laser_tilt_deg) {
  CylinderSceneParams p;
  p.part.diameter_mm = diameter_mm;
  return tilt_laser(p, laser_tilt_deg);
}

CylinderSceneParams tilt_laser(const CylinderSceneParams& scene, double tilt_deg) {
  CylinderSceneParams out = scene;
  const Eigen::Vector3d n = scene.laser.normal.normalized();
  Eigen::Vector3d ray = scene.part.axis_point - scene.laser.source;
  ray -= ray.dot(n) * n;
  const Eigen::AngleAxisd roll(tilt_deg * std::numbers::pi / 180.0, ray.normalized());
  out.laser.normal = (roll * n).normalized();
  out.laser_tilt_deg = scene.laser_tilt_deg + tilt_deg;
  return out;
}

CylinderScene::CylinderScene(const CylinderSceneParams& params)
    : params_(params),
      axis_(params.part.axis_direction.normalized()),
      radius_(0.5 * params.part.diameter_mm),
      half_length_(0.5 * params.part.length_mm),
      half_width_(0.5 * params.laser.width_mm) {
  params_.part.axis_direction = axis_;
  params_.laser.normal.normalize();
}

float CylinderScene::laser_at(const Ray& ray, double t, const Eigen::Vector3d& n,
                              double psf_sigma_px, float* offset) const {
  const LaserSheet& L = params_.laser;
  const Eigen::Vector3d X = ray.origin + t * ray.direction;
  // Irradiance of a surface point with unit normal `normal`, 0 where the sheet does not reach.
  const auto amplitude_at = [&](const Eigen::Vector3d& P, const Eigen::Vector3d& normal) {
    const Eigen::Vector3d to_source = L.source - P;
    const double dist = to_source.norm();
    const double cos_incidence = normal.dot(to_source) / dist;
    return cos_incidence > 0.0 ? L.peak_e_per_us * cos_incidence * L.reference_distance_mm / dist
                               : 0.0;
  };
  const double amplitude = amplitude_at(X, n);
  if (!(amplitude > 0.0)) {
    *offset = std::numeric_limits<float>::infinity();
    return 0.0f;
  }
  const double d = (X - L.source).dot(L.normal);  // mm from the central plane
  // Image gradient of d: a ray differential moves the hit point within the tangent plane by
  // t (dr - r (n . dr) / (n . r)) (Igehy 1999, sec. 3.1).
  const double rn = ray.direction.dot(n);
  const auto moved = [&](const Eigen::Vector3d& dr) {
    return L.normal.dot(t * (dr - ray.direction * (n.dot(dr) / rn)));
  };
  const double grad = rn != 0.0 ? std::hypot(moved(ray.ddir_du), moved(ray.ddir_dv)) : 0.0;
  if (!(grad > 0.0) || !std::isfinite(grad)) {
    // No footprint: the sharp sheet.
    const double off = d / half_width_;
    *offset = static_cast<float>(off);
    return static_cast<float>(amplitude * std::exp(-2.0 * off * off));
  }
  const double sigma_line = 0.5 * half_width_ / grad;  // px; the 1/e^2 half-width is 2 sigma
  const double sigma = std::sqrt(sigma_line * sigma_line + psf_sigma_px * psf_sigma_px);
  const double x = d / grad;  // px from the stripe's centre, across it
  *offset = static_cast<float>(x / (2.0 * sigma));
  // Far from the sheet the Gaussian below is exactly 0 in double (exp underflows below -745.2),
  // whatever the weight: skip the weight's work. Most hits on the part are that far.
  const double exponent = -0.5 * x * x / (sigma * sigma);
  if (exponent < kExpUnderflow) return 0.0f;
  // The light lies within the sheet; the blur spreads it over sigma. A blurred sample at x from
  // the centre gathers the sheet's light from around x sigma_line^2 / sigma^2 (the product of
  // the two Gaussians), so the irradiance is taken there, not at the sample: taken at the sample,
  // its slope across the stripe (the surface turning under a sheet that crosses the part's
  // generators obliquely) would be spread by the blur too, and move the stripe's centre.
  double weight = amplitude;
  const Eigen::Vector3d along = L.normal - n * n.dot(L.normal);  // d's gradient on the surface
  if (psf_sigma_px > 0.0 && along.squaredNorm() > 1e-12) {
    const double keep = sigma_line * sigma_line / (sigma * sigma);
    const Eigen::Vector3d P = X - (1.0 - keep) * d * along / along.squaredNorm();
    Eigen::Vector3d normal = n;
    if (std::abs(n.dot(axis_)) < 0.5) {  // the side: radial; an end cap keeps its normal
      Eigen::Vector3d r = P - params_.part.axis_point;
      r -= r.dot(axis_) * axis_;
      if (r.squaredNorm() > 0.0) normal = r.normalized();
    }
    weight = amplitude_at(P, normal);
  }
  return static_cast<float>(weight * sigma_line / sigma * std::exp(exponent));
}

RaySample CylinderScene::trace(const Ray& ray, double psf_sigma_px) const {
  const Eigen::Vector3d& origin = ray.origin;
  const Eigen::Vector3d& direction = ray.direction;
  RaySample s;
  const Eigen::Vector3d oa = origin - params_.part.axis_point;
  const double da = direction.dot(axis_);
  const double oaa = oa.dot(axis_);
  const Eigen::Vector3d dp = direction - da * axis_;  // components across the axis
  const Eigen::Vector3d op = oa - oaa * axis_;
  Eigen::Vector3d normal = Eigen::Vector3d::Zero();
  // Side: |op + t dp| = r, the nearer root (the far one is the inside of the back wall).
  const double a2 = dp.squaredNorm();
  if (a2 > 0.0) {
    const double b = op.dot(dp);
    const double disc = b * b - a2 * (op.squaredNorm() - radius_ * radius_);
    if (disc >= 0.0) {
      const double t = (-b - std::sqrt(disc)) / a2;
      if (t > 0.0 && std::abs(oaa + t * da) <= half_length_) {
        s.t = t;
        s.region = kCylinderSurface;
        normal = (op + t * dp) / radius_;
      }
    }
  }
  // End caps.
  if (da != 0.0) {
    for (const double side : {-1.0, 1.0}) {
      const double t = (side * half_length_ - oaa) / da;
      if (!(t > 0.0) || t >= s.t) continue;
      if ((op + t * dp).squaredNorm() > radius_ * radius_) continue;
      s.t = t;
      s.region = kCylinderCap;
      normal = side * axis_;
    }
  }
  if (s.region == kCylinderBackground) {
    s.ambient = static_cast<float>(params_.look.background_e_per_us);
    return s;
  }
  s.ambient = static_cast<float>(s.region == kCylinderSurface ? params_.look.surface_e_per_us
                                                              : params_.look.cap_e_per_us);
  s.laser = laser_at(ray, s.t, normal, psf_sigma_px, &s.laser_offset);
  return s;
}

}  // namespace station::sim

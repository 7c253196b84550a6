// The laser's shading shift of the stripe centre, predicted and taken off (measure/tilt_bias.h).
#include "measure/tilt_bias.h"

#include <algorithm>
#include <cmath>
#include <string>
#include <vector>

#include <Eigen/Dense>

#include "measure/error.h"

namespace station::measure {

namespace {

// ln of the irradiance (n . l) / |source - x| (sim/scene_cylinder.h's LaserSheet, up to its
// constant factor) at the surface point nearest q; nullopt where the source does not light it.
std::optional<double> log_irradiance(const PartCylinder& c, const Eigen::Vector3d& source,
                                     const Eigen::Vector3d& q) {
  const auto s = on_surface(c, q);
  if (!s) return std::nullopt;
  const Eigen::Vector3d to_source = source - s->x;
  const double dist = to_source.norm();
  const double cos_incidence = s->n.dot(to_source) / dist;
  if (!(cos_incidence > 0.0)) return std::nullopt;
  return std::log(cos_incidence) - std::log(dist);
}

// The 2 x 3 Jacobian of the camera's projection (distortion included) at x, by central
// differences over 1 um.
std::optional<Eigen::Matrix<double, 2, 3>> projection_jacobian(const calib::Camera& camera,
                                                               const Eigen::Vector3d& x) {
  constexpr double h = 1e-3;
  Eigen::Matrix<double, 2, 3> J;
  for (int k = 0; k < 3; ++k) {
    const Eigen::Vector3d step = h * Eigen::Vector3d::Unit(k);
    const auto plus = camera.project(x + step);
    const auto minus = camera.project(x - step);
    if (!plus || !minus) return std::nullopt;
    J.col(k) = (*plus - *minus) / (2.0 * h);
  }
  return J;
}

}  // namespace

std::optional<SurfacePoint> on_surface(const PartCylinder& c, const Eigen::Vector3d& q) {
  const Eigen::Vector3d r = q - c.axis_point;
  const double along = r.dot(c.axis_direction);
  const Eigen::Vector3d radial = r - along * c.axis_direction;
  const double norm = radial.norm();
  if (!(norm > 0.0)) return std::nullopt;
  const Eigen::Vector3d n = radial / norm;
  return SurfacePoint{c.axis_point + along * c.axis_direction + c.radius_mm * n, n};
}

void validate(const TiltBiasOptions& o) {
  if (!o.enabled) return;
  if (!(o.sheet_width_mm > 0.0 && std::isfinite(o.sheet_width_mm))) {
    throw MeasureError(
        "tilt_bias option sheet_width_mm must be a positive number of mm (the laser sheet's 1/e^2 "
        "full width at the part, from the laser's data sheet) when the correction is enabled");
  }
  if (!(o.blur_variance_px2 >= 0.0 && std::isfinite(o.blur_variance_px2))) {
    throw MeasureError(
        "tilt_bias option blur_variance_px2 must be 0 (taken from the stripe options) or a "
        "positive variance in px^2 (the detector's smoothing, the lens blur and the pixel boxes)");
  }
  if (!o.laser_source || !o.laser_source->allFinite()) {
    throw MeasureError(
        "tilt_bias option laser_source must be set (the laser's exit window, world mm) when the "
        "correction is enabled");
  }
}

std::optional<PartCylinder> part_cylinder(const FitResult& fit) {
  if (!fit.valid || !fit.centre.allFinite() || !fit.axis_direction.allFinite() ||
      !(fit.diameter_mm > 0.0)) {
    return std::nullopt;
  }
  return PartCylinder{fit.centre, fit.axis_direction.normalized(), 0.5 * fit.diameter_mm};
}

namespace {

// The surface frame at the point and the shading's slopes there.
struct Footprint {
  SurfacePoint x0;
  Eigen::Vector3d ex, ey;        // across the stripe (d's gradient on the surface), along it
  double g = 0.0;                // |d's gradient on the surface|
  double sx2 = 0.0;              // the sheet's variance across the stripe on the surface, mm^2
  double slope[2] = {0.0, 0.0};  // d ln I / dx, d ln I / dy, 1/mm
};

std::optional<Footprint> footprint(const calib::LaserPlane& plane, const TiltBiasOptions& options,
                                   const PartCylinder& part, const Eigen::Vector3d& point) {
  const auto x0 = on_surface(part, point);
  if (!x0 || !options.laser_source) return std::nullopt;
  Footprint f{*x0, {}, {}};
  const Eigen::Vector3d& n = x0->n;
  const Eigen::Vector3d N = plane.normal.normalized();
  // d's gradient on the surface; a sheet nearly tangent to the surface has no stripe to speak of.
  const Eigen::Vector3d grad = N - n * n.dot(N);
  const double g = grad.norm();
  if (!(g > 1e-3)) return std::nullopt;
  f.g = g;
  f.ex = grad / g;
  f.ey = n.cross(f.ex);
  // The slopes of ln I over the footprint, by central differences over 10 um (the stripe is a
  // few tenths of a mm wide; the irradiance varies over the part's radius).
  constexpr double h = 0.01;
  const Eigen::Vector3d& source = *options.laser_source;
  for (int k = 0; k < 2; ++k) {
    const Eigen::Vector3d& e = k == 0 ? f.ex : f.ey;
    const auto plus = log_irradiance(part, source, x0->x + h * e);
    const auto minus = log_irradiance(part, source, x0->x - h * e);
    if (!plus || !minus) return std::nullopt;
    f.slope[k] = (*plus - *minus) / (2.0 * h);
  }
  const double s = 0.25 * options.sheet_width_mm;  // the 1/e^2 half-width is 2 sigma
  f.sx2 = (s / g) * (s / g);
  return f;
}

// One camera's shift and the projection's Jacobian at the footprint.
struct CameraShift {
  StripeShift shift;
  Eigen::Matrix<double, 2, 3> J;
};

// The camera's ray through a pixel: its centre and the direction in world coordinates.
std::optional<Eigen::Vector3d> ray_direction(const calib::Camera& camera,
                                             const Eigen::Vector2d& pixel) {
  const auto xy = camera.undistort(pixel);
  if (!xy) return std::nullopt;
  return camera.pose.R.transpose() * Eigen::Vector3d(xy->x(), xy->y(), 1.0);
}

// The nearest point where the line origin + s direction (s > 0) meets the cylinder's side, and
// its outward normal; nullopt where it misses.
std::optional<SurfacePoint> hit_cylinder(const PartCylinder& c, const Eigen::Vector3d& origin,
                                         const Eigen::Vector3d& direction) {
  const Eigen::Vector3d& a = c.axis_direction;
  Eigen::Vector3d o = origin - c.axis_point;
  o -= o.dot(a) * a;
  const Eigen::Vector3d d = direction - direction.dot(a) * a;
  const double A = d.squaredNorm(), B = o.dot(d), C = o.squaredNorm() - c.radius_mm * c.radius_mm;
  const double disc = B * B - A * C;
  if (!(A > 0.0) || !(disc >= 0.0)) return std::nullopt;
  const double s = (-B - std::sqrt(disc)) / A;
  if (!(s > 0.0)) return std::nullopt;
  const Eigen::Vector3d r = o + s * d;
  return SurfacePoint{origin + s * direction, r / r.norm()};
}

// TiltBiasModel::kProfile: where Steger's centre of the stripe's cross-section along `across`
// (unit, px) lies from the image of the sheet's centre near the footprint, px along `across`.
// The light of the surface point seen through each pixel u0 + t across is the renderer's
// (sim/scene_cylinder.h, LaserSheet): exp(-d^2 / (2 s^2)) (n . l) / |source - X|, 0 where the ray
// misses the part or the source does not light it. Smoothed by a Gaussian of variance v, the
// profile's derivative at t0 is proportional to G(t0) = sum f(t) (t - t0) exp(-(t - t0)^2 / 2v),
// and the centre is its zero next to 0 (Newton's method; G' < 0 at a peak).
std::optional<double> profile_shift_px(const calib::LaserPlane& plane, const TiltBiasOptions& o,
                                       const PartCylinder& part, const Footprint& f,
                                       const calib::Camera& camera, const Eigen::Vector2d& across,
                                       double mm_per_px) {
  const Eigen::Vector3d N = plane.normal.normalized();
  const auto distance = [&](const Eigen::Vector3d& x) { return N.dot(x - plane.point); };
  // The sheet's centre on the surface next to the footprint.
  Eigen::Vector3d centre = f.x0.x;
  for (int k = 0; k < 3; ++k) {
    const auto s = on_surface(part, centre - (distance(centre) / f.g) * f.ex);
    if (!s) return std::nullopt;
    centre = s->x;
  }
  const auto u0 = camera.project(centre);
  if (!u0) return std::nullopt;
  const double v = o.blur_variance_px2;
  const double s = 0.25 * o.sheet_width_mm;              // the sheet's sigma, mm
  const double width_px = std::sqrt(f.sx2) / mm_per_px;  // its image's sigma across the ridge
  const double half = std::min(4.0 * std::sqrt(v) + 4.0 * width_px + 1.0, 40.0);
  const double step = std::clamp(0.25 * width_px, 0.005, 0.05);
  const int n = static_cast<int>(std::ceil(half / step));
  // The rays along the line, quadratic in t through three undistorted ones (the distortion
  // changes over tens of pixels, the line is a few pixels long).
  const auto r_minus = ray_direction(camera, *u0 - half * across);
  const auto r_zero = ray_direction(camera, *u0);
  const auto r_plus = ray_direction(camera, *u0 + half * across);
  if (!r_minus || !r_zero || !r_plus) return std::nullopt;
  const Eigen::Vector3d c1 = (*r_plus - *r_minus) / (2.0 * half);
  const Eigen::Vector3d c2 = (*r_plus - 2.0 * *r_zero + *r_minus) / (2.0 * half * half);
  const Eigen::Vector3d origin = camera.pose.center();
  const Eigen::Vector3d& source = *o.laser_source;
  std::vector<double> t(2 * n + 1), light(2 * n + 1, 0.0);
  for (int i = -n; i <= n; ++i) {
    const double ti = i * step;
    t[i + n] = ti;
    const auto hit = hit_cylinder(part, origin, *r_zero + ti * c1 + ti * ti * c2);
    if (!hit) continue;
    const Eigen::Vector3d to_source = source - hit->x;
    const double dist = to_source.norm();
    const double cos_incidence = hit->n.dot(to_source) / dist;
    if (!(cos_incidence > 0.0)) continue;
    const double d = distance(hit->x);
    light[i + n] = std::exp(-0.5 * d * d / (s * s)) * cos_incidence / dist;
  }
  double t0 = 0.0;
  for (int iteration = 0; iteration < 30; ++iteration) {
    double G = 0.0, dG = 0.0;
    for (size_t i = 0; i < t.size(); ++i) {
      const double x = t[i] - t0;
      const double w = light[i] * std::exp(-0.5 * x * x / v);
      G += w * x;
      dG += w * (x * x / v - 1.0);
    }
    if (!(dG < 0.0)) return std::nullopt;  // no peak
    const double move = -G / dG;
    t0 += std::clamp(move, -0.5, 0.5);
    if (!(std::abs(t0) < half - 3.0 * std::sqrt(v))) return std::nullopt;
    if (std::abs(move) < 1e-7) return t0;
  }
  return std::nullopt;
}

std::optional<CameraShift> camera_shift(const calib::LaserPlane& plane,
                                        const TiltBiasOptions& options, const PartCylinder& part,
                                        const Footprint& f, const calib::Camera& camera) {
  const auto J = projection_jacobian(camera, f.x0.x);
  if (!J) return std::nullopt;
  Eigen::Matrix<double, 3, 2> tangent;
  tangent << f.ex, f.ey;
  const Eigen::Matrix2d A = *J * tangent;
  if (!(std::abs(A.determinant()) > 1e-12)) return std::nullopt;  // seen edge-on
  const Eigen::Matrix2d M = (A.transpose() * A).inverse();
  const double x_k = f.sx2 * (f.slope[0] + f.slope[1] * M(0, 1) / M(0, 0));
  const Eigen::Vector2d across = A.inverse().transpose() * Eigen::Vector2d::UnitX();
  const double scale = across.norm();  // sqrt(M_xx): mm of x per px across the ridge
  if (options.model == TiltBiasModel::kFirstOrder || !(options.blur_variance_px2 > 0.0)) {
    return CameraShift{{across / scale, x_k / scale}, *J};
  }
  const auto shift = profile_shift_px(plane, options, part, f, camera, across / scale, scale);
  if (!shift) return std::nullopt;
  return CameraShift{{across / scale, *shift}, *J};
}

}  // namespace

std::optional<StripeShift> predicted_stripe_shift(const calib::LaserPlane& plane,
                                                  const TiltBiasOptions& options,
                                                  const PartCylinder& part,
                                                  const calib::Camera& camera,
                                                  const Eigen::Vector3d& point) {
  const auto f = footprint(plane, options, part, point);
  if (!f) return std::nullopt;
  const auto c = camera_shift(plane, options, part, *f, camera);
  if (!c) return std::nullopt;
  return c->shift;
}

std::optional<Eigen::Vector3d> predicted_sheet_offset(
    const calib::LaserPlane& plane, const TiltBiasOptions& options, const PartCylinder& part,
    const calib::Camera& left, const calib::Camera& right, const Eigen::Vector3d& point) {
  const auto f = footprint(plane, options, part, point);
  if (!f) return std::nullopt;
  Eigen::Matrix<double, 3, 2> moves;  // the two directions the stereo point may be moved in
  moves << f->x0.n, f->ex;
  Eigen::Matrix2d rows;
  Eigen::Vector2d shifts_px;
  for (int k = 0; k < 2; ++k) {
    const auto c = camera_shift(plane, options, part, *f, k == 0 ? left : right);
    if (!c) return std::nullopt;
    rows.row(k) = c->shift.across_px.transpose() * c->J * moves;
    shifts_px(k) = c->shift.shift_px;
  }
  const Eigen::FullPivLU<Eigen::Matrix2d> lu(rows);
  if (!lu.isInvertible()) return std::nullopt;
  const Eigen::Vector2d coefficients = lu.solve(shifts_px);
  return moves * coefficients;
}

TiltBiasStats correct_tilt_bias(const calib::LaserPlane& plane, const TiltBiasOptions& options,
                                const PartCylinder& part, const calib::Camera& left,
                                const calib::Camera& right, const Eigen::Vector3d& to_world,
                                calib::Point3List* points) {
  TiltBiasStats stats;
  for (Eigen::Vector3d& p : *points) {
    const auto offset = predicted_sheet_offset(plane, options, part, left, right, p + to_world);
    if (!offset) continue;
    p -= *offset;
    const double shift = offset->norm();
    ++stats.corrected;
    stats.max_shift_mm = std::max(stats.max_shift_mm, shift);
    stats.mean_shift_mm += shift;
  }
  if (stats.corrected > 0) stats.mean_shift_mm /= stats.corrected;
  return stats;
}

}  // namespace station::measure

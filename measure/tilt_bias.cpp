// The laser's shading shift of the stripe centre, predicted and taken off (measure/tilt_bias.h).
#include "measure/tilt_bias.h"

#include <cmath>
#include <string>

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

std::optional<CameraShift> camera_shift(const Footprint& f, const calib::Camera& camera) {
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
  return CameraShift{{across / scale, x_k / scale}, *J};
}

}  // namespace

std::optional<StripeShift> predicted_stripe_shift(const calib::LaserPlane& plane,
                                                  const TiltBiasOptions& options,
                                                  const PartCylinder& part,
                                                  const calib::Camera& camera,
                                                  const Eigen::Vector3d& point) {
  const auto f = footprint(plane, options, part, point);
  if (!f) return std::nullopt;
  const auto c = camera_shift(*f, camera);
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
    const auto c = camera_shift(*f, k == 0 ? left : right);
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

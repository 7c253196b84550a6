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

// The two factors of the irradiance (n . l) / |source - x| (sim/scene_cylinder.h's LaserSheet, up
// to its constant factor) at the surface point s: the cosine of incidence and the distance;
// nullopt where the source does not light it.
struct Incidence {
  double cos_incidence, distance;
};
std::optional<Incidence> incidence(const Eigen::Vector3d& source, const SurfacePoint& s) {
  const Eigen::Vector3d to_source = source - s.x;
  const double dist = to_source.norm();
  const double cos_incidence = s.n.dot(to_source) / dist;
  if (!(cos_incidence > 0.0)) return std::nullopt;
  return Incidence{cos_incidence, dist};
}

// ln of that irradiance at the surface point nearest q.
std::optional<double> log_irradiance(const PartCylinder& c, const Eigen::Vector3d& source,
                                     const Eigen::Vector3d& q) {
  const auto s = on_surface(c, q);
  if (!s) return std::nullopt;
  const auto i = incidence(source, *s);
  if (!i) return std::nullopt;
  return std::log(i->cos_incidence) - std::log(i->distance);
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

// Gauss-Hermite quadrature for the weight exp(-x^2 / 2) (probabilists'), the weights summing to 1
// (Golub & Welsch, Math. Comp. 23, 1969: the nodes are the eigenvalues of the Jacobi matrix of the
// recurrence He_{k+1} = x He_k - k He_{k-1}, the weights the squared first components of its
// eigenvectors). One node is the point 0.
struct Quadrature {
  std::vector<double> x, w;
};

Quadrature gauss_hermite(int n) {
  Eigen::MatrixXd jacobi = Eigen::MatrixXd::Zero(n, n);
  for (int k = 1; k < n; ++k) jacobi(k, k - 1) = jacobi(k - 1, k) = std::sqrt(double(k));
  const Eigen::SelfAdjointEigenSolver<Eigen::MatrixXd> eigen(jacobi);
  Quadrature q;
  for (int k = 0; k < n; ++k) {
    q.x.push_back(eigen.eigenvalues()(k));
    q.w.push_back(eigen.eigenvectors()(0, k) * eigen.eigenvectors()(0, k));
  }
  return q;
}

// The sheet's centre on the surface next to x: the point of the cylinder where d = 0, reached
// along the surface's direction across the stripe.
std::optional<Eigen::Vector3d> sheet_centre(const calib::LaserPlane& plane,
                                            const PartCylinder& part, const Footprint& f,
                                            Eigen::Vector3d x) {
  const Eigen::Vector3d N = plane.normal.normalized();
  for (int k = 0; k < 3; ++k) {
    const auto s = on_surface(part, x - (N.dot(x - plane.point) / f.g) * f.ex);
    if (!s) return std::nullopt;
    x = s->x;
  }
  return x;
}

// TiltBiasModel::kProfile: where Steger's centre of the stripe lies from the image of the sheet's
// centre near the footprint, px along `across` (unit, the ridge's image normal).
//
// The light of the surface point seen through pixel u is the renderer's (sim/scene_cylinder.h,
// LaserSheet): f(u) = exp(-d^2 / (2 s^2)) (n . l) / |source - X|, 0 where the ray misses the part
// or the source does not light it. Smoothed by a Gaussian of variance v (the detector's filter,
// the lens, the pixel), the derivative across the ridge at u0 + t0 across is proportional to
//   G(t0) = sum over w, t of f(t, w) (t - t0) exp(-((t - t0)^2 + w^2) / 2v),
// t across the ridge and w along it (Gauss-Hermite nodes in w, o.profile_nodes of them; one node
// is the one-dimensional section through u0). The centre is G's zero next to 0 (Newton's
// method; G' < 0 at a peak). With more than one node the two-dimensional blur also pulls the
// centre towards the stripe's centre of curvature by v kappa / 2, which the detector takes off
// again (measure/stripe_curvature.h) with the curvature it sees; so is it here, with the
// curvature of the image of the sheet's centre line.
std::optional<double> profile_shift_px(const calib::LaserPlane& plane, const TiltBiasOptions& o,
                                       const PartCylinder& part, const Footprint& f,
                                       const calib::Camera& camera, const Eigen::Vector2d& across,
                                       double mm_per_px) {
  const Eigen::Vector3d N = plane.normal.normalized();
  const auto centre = sheet_centre(plane, part, f, f.x0.x);
  if (!centre) return std::nullopt;
  const auto u0 = camera.project(*centre);
  if (!u0) return std::nullopt;
  const double v = o.blur_variance_px2;
  const double sigma = std::sqrt(v);
  const double s = 0.25 * o.sheet_width_mm;              // the sheet's sigma, mm
  const double width_px = std::sqrt(f.sx2) / mm_per_px;  // its image's sigma across the ridge
  const double half = std::min(4.0 * sigma + 4.0 * width_px + 2.0, 40.0);
  const double step = std::clamp(0.25 * width_px, 0.005, 0.05);
  const int n = static_cast<int>(std::ceil(half / step));
  const Eigen::Vector2d along(-across.y(), across.x());
  const int nodes = std::max(o.profile_nodes, 1);
  static thread_local Quadrature quadrature;
  if (static_cast<int>(quadrature.x.size()) != nodes) quadrature = gauss_hermite(nodes);
  double reach = 0.0;  // px along the ridge
  for (double x : quadrature.x) reach = std::max(reach, sigma * std::abs(x));
  // The rays over the patch, quadratic in (t, w) through nine undistorted ones (the distortion
  // changes over tens of pixels, the patch is a few pixels wide).
  const double W = std::max(reach, 1.0);
  Eigen::Vector3d r[3][3];
  for (int i = 0; i < 3; ++i) {
    for (int j = 0; j < 3; ++j) {
      const auto d = ray_direction(camera, *u0 + (i - 1) * half * across + (j - 1) * W * along);
      if (!d) return std::nullopt;
      r[i][j] = *d;
    }
  }
  const Eigen::Vector3d ct = (r[2][1] - r[0][1]) / (2.0 * half);
  const Eigen::Vector3d ctt = (r[2][1] - 2.0 * r[1][1] + r[0][1]) / (2.0 * half * half);
  const Eigen::Vector3d cw = (r[1][2] - r[1][0]) / (2.0 * W);
  const Eigen::Vector3d cww = (r[1][2] - 2.0 * r[1][1] + r[1][0]) / (2.0 * W * W);
  const Eigen::Vector3d ctw = (r[2][2] - r[2][0] - r[0][2] + r[0][0]) / (4.0 * half * W);
  const Eigen::Vector3d origin = camera.pose.center();
  const Eigen::Vector3d& source = *o.laser_source;
  const int m = 2 * n + 1;
  std::vector<double> t(m), light(static_cast<size_t>(nodes) * m, 0.0);
  for (int i = 0; i < m; ++i) t[i] = (i - n) * step;
  for (int k = 0; k < nodes; ++k) {
    const double w = sigma * quadrature.x[k];
    for (int i = 0; i < m; ++i) {
      const double ti = t[i];
      const Eigen::Vector3d ray =
          r[1][1] + ti * ct + ti * ti * ctt + w * cw + w * w * cww + ti * w * ctw;
      const auto hit = hit_cylinder(part, origin, ray);
      if (!hit) continue;
      const auto lit = incidence(source, *hit);
      if (!lit) continue;
      const double d = N.dot(hit->x - plane.point);
      light[static_cast<size_t>(k) * m + i] =
          quadrature.w[k] * std::exp(-0.5 * d * d / (s * s)) * lit->cos_incidence / lit->distance;
    }
  }
  double t0 = 0.0;
  bool converged = false;
  for (int iteration = 0; iteration < 30 && !converged; ++iteration) {
    double G = 0.0, dG = 0.0;
    for (int i = 0; i < m; ++i) {
      const double x = t[i] - t0;
      const double g = std::exp(-0.5 * x * x / v);
      for (int k = 0; k < nodes; ++k) {
        const double wl = light[static_cast<size_t>(k) * m + i] * g;
        G += wl * x;
        dG += wl * (x * x / v - 1.0);
      }
    }
    if (!(dG < 0.0)) return std::nullopt;  // no peak
    const double move = -G / dG;
    t0 += std::clamp(move, -0.5, 0.5);
    if (!(std::abs(t0) < half - 3.0 * sigma)) return std::nullopt;
    converged = std::abs(move) < 1e-7;
  }
  if (!converged) return std::nullopt;
  if (nodes == 1) return t0;
  // The detector's curvature correction: the image of the sheet's centre line through u0, by
  // second differences of its points +-h along the stripe on the surface.
  const double h = 2.0 * mm_per_px;  // about 2 px of the stripe's image where it is not pressed
  const auto c_minus = sheet_centre(plane, part, f, *centre - h * f.ey);
  const auto c_plus = sheet_centre(plane, part, f, *centre + h * f.ey);
  if (!c_minus || !c_plus) return std::nullopt;
  const auto p_minus = camera.project(*c_minus);
  const auto p_plus = camera.project(*c_plus);
  if (!p_minus || !p_plus) return std::nullopt;
  const double chord2 = 0.25 * (*p_plus - *p_minus).squaredNorm();
  if (!(chord2 > 0.0)) return std::nullopt;
  const double kappa_across = (*p_plus + *p_minus - 2.0 * *u0).dot(across) / chord2;
  return t0 - 0.5 * v * kappa_across;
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

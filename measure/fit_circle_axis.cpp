// Circle fit across a known axis: Kasa start, Ceres geometric refinement.
#include "measure/fit_circle_axis.h"

#include <algorithm>
#include <cmath>
#include <vector>

#include <ceres/ceres.h>
#include <Eigen/Dense>

#include "calib/normalize.h"
#include "measure/fit_detail.h"
#include "measure/plane.h"

namespace station::measure {

namespace {

// Geometric distance of a plane point to the circle (cx, cy, r), times the point's weight (read
// through the pointer at every evaluation, so that reweighting needs no new problem).
struct CircleDistance {
  CircleDistance(const Eigen::Vector2d& p, const double* weight)
      : x_(p.x()), y_(p.y()), w_(weight) {}

  template <typename T>
  bool operator()(const T* c, T* residual) const {
    using std::sqrt;
    const T dx = T(x_) - c[0];
    const T dy = T(y_) - c[1];
    residual[0] = (sqrt(dx * dx + dy * dy) - c[2]) * *w_;
    return true;
  }

  static ceres::CostFunction* Create(const Eigen::Vector2d& p, const double* weight) {
    return new ceres::AutoDiffCostFunction<CircleDistance, 1, 3>(new CircleDistance(p, weight));
  }

  double x_, y_;
  const double* w_;
};

// Residuals with the weights (all 1 for the plain distances).
std::vector<double> circle_residuals(std::span<const Eigen::Vector2d> pts, const double* c,
                                     std::span<const double> weights) {
  std::vector<double> r(pts.size());
  for (size_t i = 0; i < pts.size(); ++i) CircleDistance{pts[i], &weights[i]}(c, &r[i]);
  return r;
}

// The plain distances to the circle c; with several profiles, each profile's to its own circle
// (Kasa, falling back on c), which leaves its offset from the common circle out. `unit` holds
// pts.size() ones (the weights of plain distances).
std::vector<double> profile_residuals(std::span<const Eigen::Vector2d> pts, const double* c,
                                      std::span<const double> unit,
                                      std::span<const int> profile_sizes) {
  std::vector<double> r = circle_residuals(pts, c, unit);
  size_t total = 0;
  for (int size : profile_sizes) total += static_cast<size_t>(std::max(size, 0));
  if (profile_sizes.size() < 2 || total != pts.size()) return r;
  size_t first = 0;
  for (int size : profile_sizes) {
    const auto part = pts.subspan(first, static_cast<size_t>(size));
    if (const auto own = fit_circle_kasa(part)) {
      const double oc[3] = {own->centre.x(), own->centre.y(), own->radius};
      const auto own_r = circle_residuals(part, oc, unit.subspan(first, part.size()));
      std::copy(own_r.begin(), own_r.end(), r.begin() + static_cast<long>(first));
    }
    first += part.size();
  }
  return r;
}

// The points' angles around the centre c, radians.
std::vector<double> circle_angles(std::span<const Eigen::Vector2d> pts, const double* c) {
  std::vector<double> angles(pts.size());
  for (size_t i = 0; i < pts.size(); ++i) {
    angles[i] = std::atan2(pts[i].y() - c[1], pts[i].x() - c[0]);
  }
  return angles;
}

double circle_arc_deg(std::span<const Eigen::Vector2d> pts, const double* c) {
  std::vector<double> angles = circle_angles(pts, c);
  return detail::arc_span_deg(&angles);
}

// Sectors of the several-profile weights (detail::sector_weights).
constexpr double kWeightSectorDeg = 2.0;

}  // namespace

std::optional<Circle2d> fit_circle_kasa(std::span<const Eigen::Vector2d> points) {
  if (points.size() < 3) return std::nullopt;
  // Centred and scaled so that the RMS distance from the centroid is 1.
  const auto norm = calib::normalization<2>(points, calib::Spread::kRms, 1.0);
  if (!norm.spread) return std::nullopt;
  Eigen::Matrix3d AtA = Eigen::Matrix3d::Zero();
  Eigen::Vector3d Atb = Eigen::Vector3d::Zero();
  for (const auto& p : points) {
    const Eigen::Vector2d q = norm.apply(p);
    const Eigen::Vector3d a(q.x(), q.y(), 1.0);
    AtA += a * a.transpose();
    Atb -= a * q.squaredNorm();
  }
  const Eigen::FullPivLU<Eigen::Matrix3d> lu(AtA);
  if (!lu.isInvertible() || lu.rcond() < 1e-14) return std::nullopt;
  const Eigen::Vector3d def = lu.solve(Atb);
  const Eigen::Vector2d centre(-0.5 * def(0), -0.5 * def(1));
  const double r2 = centre.squaredNorm() - def(2);
  if (!(r2 > 0.0) || !std::isfinite(r2)) return std::nullopt;
  return Circle2d{norm.unapply(centre), std::sqrt(r2) / norm.scale};
}

FitResult fit_circle_axis(std::span<const Eigen::Vector3d> points,
                          const Eigen::Vector3d& axis_direction, const FitOptions& options,
                          std::span<const int> profile_sizes) {
  validate(options);
  const FitModel model = FitModel::kCircleAxis;
  const int n = static_cast<int>(points.size());
  if (auto why = detail::check_points(points, options); !why.empty()) {
    return detail::invalid_result(model, why, n);
  }
  if (!(axis_direction.allFinite() && axis_direction.norm() > 1e-12)) {
    return detail::invalid_result(model, "the axis direction is zero or not finite", n);
  }
  const Eigen::Vector3d d = axis_direction.normalized();
  Eigen::Vector3d centroid = Eigen::Vector3d::Zero();
  for (const auto& p : points) centroid += p;
  centroid /= n;
  const Plane across{centroid, d};
  Eigen::Vector3d e1, e2;
  across.basis(&e1, &e2);
  std::vector<Eigen::Vector2d> pts;
  detail::to_plane(points, centroid, e1, e2, &pts);
  const auto start = fit_circle_kasa(pts);
  if (!start) {
    return detail::invalid_result(model, "points are collinear across the axis: no circle fits", n);
  }
  double c[3] = {start->centre.x(), start->centre.y(), start->radius};

  FitResult result;
  result.model = model;
  std::vector<double> weights(pts.size(), 1.0);
  const std::vector<double> unit(pts.size(), 1.0);
  std::vector<double> residuals = circle_residuals(pts, c, weights);
  double scale = detail::loss_scale(options, detail::robust_sigma(residuals));
  double cost = 0.0;
  Eigen::MatrixXd cov;
  bool cov_ok = false;
  detail::SharedLoss loss(options.loss, scale);
  ceres::Problem problem(detail::problem_options());
  for (size_t i = 0; i < pts.size(); ++i) {
    problem.AddResidualBlock(CircleDistance::Create(pts[i], &weights[i]), loss.get(), c);
  }
  problem.SetParameterLowerBound(c, 2, 1e-9);
  // Two rounds: the loss scale from the start's residuals, then from the first fit's; the second
  // is skipped when the scale has settled (within 25%), as it then changes nothing that matters,
  // unless the first fit's residuals set weights (FitOptions::weight_half_window).
  for (int round = 0; round < 2; ++round) {
    if (round == 1) loss.set_scale(scale);
    ceres::Solver::Summary summary;
    ceres::Solve(detail::solver_options(options), &problem, &summary);
    if (!summary.IsSolutionUsable()) {
      return detail::invalid_result(model, "the circle fit failed: " + summary.message, n);
    }
    result.iterations += static_cast<int>(summary.iterations.size());
    result.converged = result.converged && summary.termination_type != ceres::NO_CONVERGENCE;
    cost = summary.final_cost;
    bool reweighted = false;
    if (round == 0) {
      if (profile_sizes.size() >= 2 && options.weight_half_window > 0) {
        reweighted = detail::sector_weights(circle_angles(pts, c),
                                            profile_residuals(pts, c, unit, profile_sizes),
                                            kWeightSectorDeg, options.outlier_sigmas, &weights);
      } else {
        reweighted =
            detail::local_weights(circle_residuals(pts, c, unit), options.weight_half_window,
                                  options.outlier_sigmas, &weights);
      }
    }
    residuals = circle_residuals(pts, c, weights);
    const double next = detail::loss_scale(options, detail::robust_sigma(residuals));
    const bool last = round == 1 || (!reweighted && std::abs(next - scale) <= 0.25 * scale);
    scale = next;
    if (!last) continue;
    if (circle_arc_deg(pts, c) >= options.min_arc_deg) {
      cov_ok = detail::block_covariance(&problem, c, 3, false, &cov);
    }
    break;
  }
  // Sigma and correlation time from the weighted residuals, which the covariance is of; the RMS
  // reported is of the plain distances, in mm.
  detail::finish_statistics(residuals, cost, 3, options, &result);
  result.rms_mm = detail::rms(circle_residuals(pts, c, unit));

  result.arc_deg = circle_arc_deg(pts, c);
  result.diameter_mm = 2.0 * c[2];
  result.uncertainty_mm =
      cov_ok ? detail::diameter_uncertainty(cov(2, 2), result, options) : std::nan("");
  const Eigen::Vector3d axis_point = centroid + c[0] * e1 + c[1] * e2;
  result.axis_direction = d;
  result.centre = axis_point;

  // The section in the laser plane: its normal as configured, else fitted to the points.
  std::optional<Eigen::Vector3d> normal = options.laser_plane_normal;
  if (!normal) {
    const PlaneFit plane = fit_plane_robust(points);
    if (plane.valid && plane.spread_mm(1) >= 5.0 * plane.spread_mm(2)) normal = plane.plane.normal;
  }
  detail::set_laser_section(axis_point, d, c[2], normal, centroid, &result);
  detail::judge_fit(options, "circle", "axis", cov_ok,
                    "the circle fit's covariance could not be computed (degenerate points)",
                    &result);
  return result;
}

FitResult fit_circle_axis_profiles(std::span<const calib::Point3List> profiles,
                                   const FitOptions& options) {
  if (!options.axis_direction) {
    return detail::invalid_result(FitModel::kCircleAxis, "the axis direction is not given", 0);
  }
  if (profiles.size() == 1) return fit_circle_axis(profiles[0], *options.axis_direction, options);
  calib::Point3List all;
  std::vector<int> sizes;
  for (const auto& p : profiles) {
    all.insert(all.end(), p.begin(), p.end());
    sizes.push_back(static_cast<int>(p.size()));
  }
  return fit_circle_axis(all, *options.axis_direction, options, sizes);
}

}  // namespace station::measure

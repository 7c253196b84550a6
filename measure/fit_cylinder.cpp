// Cylinder fit: minimal axis parametrisation, several starts, ceres::TinySolver, covariance.
#include "measure/fit_cylinder.h"

#include <algorithm>
#include <cmath>
#include <vector>

#include <ceres/jet.h>
#include <ceres/rotation.h>
#include <Eigen/Dense>
#include <Eigen/Geometry>

#include "measure/fit_circle_axis.h"
#include "measure/fit_detail.h"
#include "measure/fit_ellipse.h"
#include "measure/plane.h"
#include "measure/robust_least_squares.h"

namespace station::measure {

namespace {

// Distances |(x - p) x d| - r of the points x (given in the chart's frame) to the cylinder of the
// chart parameters q = (alpha, beta, px, py, r): d = Rot(alpha, beta, 0) z and p = Rot(alpha,
// beta, 0) (px, py, 0). The axis and its derivatives come once per evaluation from Ceres' Jets;
// each point's row is the chain rule through them: with w = x - p, c = w x d and c^ = c / |c|,
// d|c| = -(d x c^) . dp + (c^ x w) . dd. The radius enters as |r|, so that a step through zero
// stays a cylinder (the solver has no bounds).
class CylinderResiduals final : public detail::ResidualModel {
 public:
  explicit CylinderResiduals(std::span<const Eigen::Vector3d> local) : local_(local) {}

  // Each residual (and its Jacobian row) times its weight; empty: all 1.
  void set_weights(std::span<const double> weights) { weights_ = weights; }

  int residual_count() const override { return static_cast<int>(local_.size()); }
  int parameter_count() const override { return 5; }

  bool evaluate(const double* q, double* r, double* jacobian) override {
    using Jet = ceres::Jet<double, 5>;
    const Jet tilt[3] = {Jet(q[0], 0), Jet(q[1], 1), Jet(0.0)};
    const Jet z[3] = {Jet(0.0), Jet(0.0), Jet(1.0)};
    const Jet shift[3] = {Jet(q[2], 2), Jet(q[3], 3), Jet(0.0)};
    Jet dj[3], pj[3];
    ceres::AngleAxisRotatePoint(tilt, z, dj);
    ceres::AngleAxisRotatePoint(tilt, shift, pj);
    const Eigen::Vector3d d(dj[0].a, dj[1].a, dj[2].a);
    const Eigen::Vector3d p(pj[0].a, pj[1].a, pj[2].a);
    Eigen::Matrix<double, 3, 5> dd, dp;  // d(d)/dq, d(p)/dq
    for (int k = 0; k < 3; ++k) {
      dd.row(k) = dj[k].v.transpose();
      dp.row(k) = pj[k].v.transpose();
    }
    const double radius = std::abs(q[4]);
    const double sign = q[4] < 0.0 ? -1.0 : 1.0;
    const size_t n = local_.size();
    for (size_t i = 0; i < n; ++i) {
      const Eigen::Vector3d w = local_[i] - p;
      const Eigen::Vector3d c = w.cross(d);
      const double norm = c.norm();
      const double weight = weights_.empty() ? 1.0 : weights_[i];
      r[i] = (norm - radius) * weight;
      if (jacobian == nullptr) continue;
      const Eigen::Vector3d u = c / norm;
      const Eigen::Matrix<double, 1, 5> row =
          weight * (-d.cross(u).transpose() * dp + u.cross(w).transpose() * dd);
      for (int k = 0; k < 4; ++k) jacobian[k * n + i] = row(k);  // column-major
      jacobian[4 * n + i] = -sign * weight;
    }
    return true;
  }

 private:
  std::span<const Eigen::Vector3d> local_;
  std::span<const double> weights_;
};

struct Chart {
  Eigen::Matrix3d R0;  // columns: e1, e2, start direction
  Eigen::Vector3d c0;
};

struct Solution {
  bool ok = false;
  std::string message;
  Chart chart;
  double q[5] = {0, 0, 0, 0, 0};
  double cost = 0.0;
  double ssr = 0.0;  // unweighted, to compare starts
  int iterations = 0;
  bool converged = true;
  std::vector<double> residuals;  // weighted, as the covariance's
  Eigen::MatrixXd cov;
  bool cov_ok = false;
};

std::vector<double> cylinder_residuals(std::span<const Eigen::Vector3d> local, const double* q,
                                       std::span<const double> weights = {}) {
  std::vector<double> r(local.size());
  CylinderResiduals model(local);
  model.set_weights(weights);
  model.evaluate(q, r.data(), nullptr);
  return r;
}

// Angles (radians) of the (chart-frame) points around the chart's axis.
std::vector<double> cylinder_angles(std::span<const Eigen::Vector3d> local, const double* q) {
  const Eigen::Matrix3d R =
      Eigen::AngleAxisd(std::hypot(q[0], q[1]), std::hypot(q[0], q[1]) > 0.0
                                                    ? Eigen::Vector3d(q[0], q[1], 0.0).normalized()
                                                    : Eigen::Vector3d::UnitX())
          .toRotationMatrix();
  const Eigen::Vector3d p = R * Eigen::Vector3d(q[2], q[3], 0.0);
  std::vector<double> angles(local.size());
  for (size_t i = 0; i < local.size(); ++i) {
    // In the frame of the tilted axis: the angle of the point around its z.
    const Eigen::Vector3d w = R.transpose() * (local[i] - p);
    angles[i] = std::atan2(w.y(), w.x());
  }
  return angles;
}

// Angular extent of the (chart-frame) points around the chart's axis.
double cylinder_arc_deg(std::span<const Eigen::Vector3d> local, const double* q) {
  std::vector<double> angles = cylinder_angles(local, q);
  return detail::arc_span_deg(&angles);
}

// Sectors of the several-profile residual weights (detail::sector_weights), as circle-axis's.
constexpr double kWeightSectorDeg = 2.0;

// Axis and radius of a chart's parameters, in world coordinates.
void axis_of(const Chart& chart, const double* q, Eigen::Vector3d* point, Eigen::Vector3d* dir) {
  const double tilt[3] = {q[0], q[1], 0.0};
  const double z[3] = {0.0, 0.0, 1.0};
  const double shift[3] = {q[2], q[3], 0.0};
  double d[3], p[3];
  ceres::AngleAxisRotatePoint(tilt, z, d);
  ceres::AngleAxisRotatePoint(tilt, shift, p);
  *dir = (chart.R0 * Eigen::Vector3d(d[0], d[1], d[2])).normalized();
  *point = chart.c0 + chart.R0 * Eigen::Vector3d(p[0], p[1], p[2]);
}

Solution solve_from(std::span<const Eigen::Vector3d> points, const Eigen::Vector3d& centroid,
                    const Eigen::Vector3d& direction, const std::optional<Eigen::Vector3d>& point,
                    std::span<const double> expected, int profiles, const FitOptions& options) {
  Solution s;
  // The weights: the expected ones from the start, or (FitWeights::kResiduals) the first fit's
  // residuals', as circle-axis's: pooled in sectors around the axis for several profiles, in a
  // window along the stripe for one.
  std::vector<double> own;
  std::span<const double> weights = expected;
  const Eigen::Vector3d d = direction.normalized();
  const Plane across{centroid, d};
  Eigen::Vector3d e1, e2;
  across.basis(&e1, &e2);
  std::vector<Eigen::Vector2d> pts;
  detail::to_plane(points, centroid, e1, e2, &pts);
  const auto circle = fit_circle_kasa(pts);
  if (!circle) {
    s.message = "no circle across the start axis";
    return s;
  }
  s.chart.R0.col(0) = e1;
  s.chart.R0.col(1) = e2;
  s.chart.R0.col(2) = d;
  s.chart.c0 = centroid + circle->centre.x() * e1 + circle->centre.y() * e2;
  if (point) s.chart.c0 = *point - (*point - centroid).dot(d) * d;
  s.q[4] = circle->radius;
  std::vector<Eigen::Vector3d> local(points.size());
  for (size_t i = 0; i < points.size(); ++i) {
    local[i] = s.chart.R0.transpose() * (points[i] - s.chart.c0);
  }
  std::vector<double> residuals = cylinder_residuals(local, s.q, weights);
  double scale = detail::loss_scale(options, detail::robust_sigma(residuals));
  detail::SharedLoss loss(options.loss, scale);
  CylinderResiduals model(local);
  model.set_weights(weights);
  // Two rounds: the loss scale from the start's residuals, then from the first fit's; the second
  // is skipped when the scale has settled (within 25%), as it then changes nothing that matters,
  // unless the first fit's residuals set weights.
  for (int round = 0; round < 2; ++round) {
    if (round == 1) loss.set_scale(scale);
    const detail::RobustSummary summary =
        detail::solve_robust(&model, loss.get(), options.max_iterations, s.q);
    if (!summary.usable) {
      s.message = "the cylinder fit failed: " + summary.message;
      return s;
    }
    s.q[4] = std::abs(s.q[4]);  // the cylinder of |r| (CylinderResiduals)
    s.iterations += summary.iterations;
    s.converged = s.converged && summary.converged;
    s.cost = summary.cost;
    bool reweighted = false;
    if (round == 0 && detail::residual_weighting(options, !expected.empty())) {
      const std::vector<double> plain = cylinder_residuals(local, s.q);
      reweighted = profiles >= 2
                       ? options.weight_half_window > 0 &&
                             detail::sector_weights(cylinder_angles(local, s.q), plain,
                                                    kWeightSectorDeg, options.outlier_sigmas, &own)
                       : detail::local_weights(plain, options.weight_half_window,
                                               options.outlier_sigmas, &own);
      if (reweighted) {
        weights = own;
        model.set_weights(weights);
      }
    }
    residuals = cylinder_residuals(local, s.q, weights);
    const double next = detail::loss_scale(options, detail::robust_sigma(residuals));
    const bool last = round == 1 || (!reweighted && std::abs(next - scale) <= 0.25 * scale);
    scale = next;
    if (!last) continue;
    if (cylinder_arc_deg(local, s.q) >= options.min_arc_deg) {
      s.cov_ok = detail::robust_covariance(&model, loss.get(), s.q, false, &s.cov);
    }
    break;
  }
  s.residuals = residuals;
  s.ssr = 0.0;
  for (double r : cylinder_residuals(local, s.q)) s.ssr += r * r;
  s.ok = true;
  return s;
}

}  // namespace

FitResult fit_cylinder(std::span<const calib::Point3List> profiles, const FitOptions& options) {
  validate(options);
  const FitModel model = FitModel::kCylinder;
  calib::Point3List all;
  std::vector<int> sizes;  // each profile's points, for the expected weights
  int largest = -1;
  for (size_t k = 0; k < profiles.size(); ++k) {
    all.insert(all.end(), profiles[k].begin(), profiles[k].end());
    sizes.push_back(static_cast<int>(profiles[k].size()));
    if (largest < 0 || profiles[k].size() > profiles[largest].size()) largest = static_cast<int>(k);
  }
  const int n = static_cast<int>(all.size());
  if (auto why = detail::check_points(all, options); !why.empty()) {
    return detail::invalid_result(model, why, n);
  }
  Eigen::Vector3d centroid = Eigen::Vector3d::Zero();
  for (const auto& p : all) centroid += p;
  centroid /= n;

  // Starting directions.
  std::vector<Eigen::Vector3d> starts;
  if (options.axis_direction) {
    starts.push_back(options.axis_direction->normalized());
  } else {
    FitOptions ellipse_options = options;
    ellipse_options.min_arc_deg = 0.0;
    // Each profile's ellipse with its own points' sigmas.
    const auto ellipse_of = [&](size_t k) {
      if (options.point_sigmas_mm.size() == profiles.size()) {
        ellipse_options.point_sigmas_mm = options.point_sigmas_mm.subspan(k, 1);
      }
      return fit_ellipse(profiles[k], ellipse_options);
    };
    const FitResult e = ellipse_of(static_cast<size_t>(largest));
    if (e.section) {
      const double lean =
          std::acos(std::clamp(e.section->semi_minor_mm / e.section->semi_major_mm, 0.0, 1.0));
      const Eigen::Vector3d n_plane = e.plane_normal;
      const Eigen::Vector3d m = e.section->major_direction;
      starts.push_back(n_plane);
      starts.push_back(std::cos(lean) * n_plane + std::sin(lean) * m);
      starts.push_back(std::cos(lean) * n_plane - std::sin(lean) * m);
    } else {
      const PlaneFit plane = fit_plane_robust(profiles[largest]);
      if (plane.valid) starts.push_back(plane.plane.normal);
    }
    if (profiles.size() >= 2) {
      const FitResult first = ellipse_of(0);
      const FitResult last = ellipse_of(profiles.size() - 1);
      if (first.section && last.section) {
        const Eigen::Vector3d dc = last.section->centre - first.section->centre;
        if (dc.norm() > 1.0) starts.push_back(dc.normalized());
      }
    }
  }
  if (starts.empty()) {
    return detail::invalid_result(model, "points are collinear: no start for the cylinder's axis",
                                  n);
  }

  // Expected weights (FitOptions::weights), or residual weights in each start's fit.
  std::vector<double> weights;
  detail::expected_weights(options, sizes, &weights);
  Solution best;
  std::string last_message;
  for (const auto& d : starts) {
    Solution s = solve_from(all, centroid, d, options.axis_point, weights,
                            static_cast<int>(profiles.size()), options);
    if (!s.ok) {
      last_message = s.message;
      continue;
    }
    if (!best.ok || s.ssr < best.ssr) best = std::move(s);
  }
  if (!best.ok) return detail::invalid_result(model, last_message, n);

  FitResult result;
  result.model = model;
  result.iterations = best.iterations;
  result.converged = best.converged;
  // Sigma and correlation time from the weighted residuals, which the covariance is of; the RMS
  // reported is of the plain distances, in mm.
  detail::finish_statistics(best.residuals, best.cost, 5, options, &result);
  result.rms_mm = std::sqrt(best.ssr / n);
  Eigen::Vector3d axis_point, axis;
  axis_of(best.chart, best.q, &axis_point, &axis);
  // The point of the axis nearest the points' centroid.
  axis_point += (centroid - axis_point).dot(axis) * axis;
  const double r = best.q[4];
  result.diameter_mm = 2.0 * r;
  result.uncertainty_mm =
      best.cov_ok ? detail::diameter_uncertainty(best.cov(4, 4), result, options) : std::nan("");
  result.axis_direction = axis;
  result.centre = axis_point;

  const Plane across{axis_point, axis};
  Eigen::Vector3d f1, f2;
  across.basis(&f1, &f2);
  std::vector<double> angles(all.size());
  for (size_t i = 0; i < all.size(); ++i) {
    const Eigen::Vector3d w = all[i] - axis_point;
    angles[i] = std::atan2(w.dot(f2), w.dot(f1));
  }
  result.arc_deg = detail::arc_span_deg(&angles);

  std::optional<Eigen::Vector3d> normal = options.laser_plane_normal;
  Eigen::Vector3d plane_point = centroid;
  const PlaneFit plane = fit_plane_robust(profiles[largest]);
  if (plane.valid) plane_point = plane.plane.point;
  if (!normal && plane.valid && plane.spread_mm(1) >= 5.0 * plane.spread_mm(2)) {
    normal = plane.plane.normal;
  }
  detail::set_laser_section(axis_point, axis, r, normal, plane_point, &result);
  detail::judge_fit(options, "cylinder", "axis", best.cov_ok,
                    "the cylinder fit's covariance could not be computed: the profiles do not "
                    "determine the axis (a single profile normal to the axis); use circle-axis or "
                    "more profiles",
                    &result);
  return result;
}

}  // namespace station::measure

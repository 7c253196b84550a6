// Circle fit across a known axis: Kasa start, robust geometric refinement (ceres::TinySolver).
#include "measure/fit_circle_axis.h"

#include <algorithm>
#include <cmath>
#include <vector>

#include <Eigen/Dense>

#include "calib/normalize.h"
#include "measure/fit_detail.h"
#include "measure/plane.h"
#include "measure/robust_least_squares.h"

namespace station::measure {

namespace {

// Geometric distances |p - c| - r of the plane points to the circle (cx, cy, r), each times its
// weight, and their Jacobian. The radius enters as |r|, so that a step through zero stays a
// circle (the solver has no bounds).
class CircleResiduals final : public detail::ResidualModel {
 public:
  explicit CircleResiduals(std::span<const Eigen::Vector2d> pts) : pts_(pts) {}

  // Each residual (and its Jacobian row) times its weight; empty: all 1.
  void set_weights(std::span<const double> weights) { weights_ = weights; }

  int residual_count() const override { return static_cast<int>(pts_.size()); }
  int parameter_count() const override { return 3; }

  bool evaluate(const double* c, double* r, double* jacobian) override {
    const double radius = std::abs(c[2]);
    const double sign = c[2] < 0.0 ? -1.0 : 1.0;
    const size_t n = pts_.size();
    for (size_t i = 0; i < n; ++i) {
      const double dx = pts_[i].x() - c[0];
      const double dy = pts_[i].y() - c[1];
      const double d = std::sqrt(dx * dx + dy * dy);
      const double w = weights_.empty() ? 1.0 : weights_[i];
      r[i] = (d - radius) * w;
      if (jacobian == nullptr) continue;
      jacobian[i] = -w * dx / d;  // column-major
      jacobian[n + i] = -w * dy / d;
      jacobian[2 * n + i] = -w * sign;
    }
    return true;
  }

 private:
  std::span<const Eigen::Vector2d> pts_;
  std::span<const double> weights_;
};

// Residuals with the weights (none: the plain distances).
void circle_residuals(std::span<const Eigen::Vector2d> pts, const double* c,
                      std::span<const double> weights, std::vector<double>* r) {
  r->resize(pts.size());
  CircleResiduals model(pts);
  model.set_weights(weights);
  model.evaluate(c, r->data(), nullptr);
}

// The plain distances to the circle c; with several profiles, each profile's to its own circle
// (Kasa, falling back on c), which leaves its offset from the common circle out.
void profile_residuals(std::span<const Eigen::Vector2d> pts, const double* c,
                       std::span<const int> profile_sizes, std::vector<double>* r) {
  circle_residuals(pts, c, {}, r);
  size_t total = 0;
  for (int size : profile_sizes) total += static_cast<size_t>(std::max(size, 0));
  if (profile_sizes.size() < 2 || total != pts.size()) return;
  size_t first = 0;
  for (int size : profile_sizes) {
    const auto part = pts.subspan(first, static_cast<size_t>(size));
    if (const auto own = fit_circle_kasa(part)) {
      const double oc[3] = {own->centre.x(), own->centre.y(), own->radius};
      CircleResiduals(part).evaluate(oc, r->data() + first, nullptr);
    }
    first += part.size();
  }
}

// The points' angles around the centre c, radians.
void circle_angles(std::span<const Eigen::Vector2d> pts, const double* c,
                   std::vector<double>* angles) {
  angles->resize(pts.size());
  for (size_t i = 0; i < pts.size(); ++i) {
    (*angles)[i] = std::atan2(pts[i].y() - c[1], pts[i].x() - c[0]);
  }
}

// The buffers of a fit, kept between fits (one set per thread) so that a fit allocates nothing
// once they have grown to its size.
struct Workspace {
  std::vector<Eigen::Vector2d> pts;
  std::vector<double> residuals, weights, plain, angles;
  Eigen::MatrixXd cov;
};

Workspace& workspace() {
  thread_local Workspace w;
  return w;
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
  Workspace& ws = workspace();
  std::vector<Eigen::Vector2d>& pts = ws.pts;
  detail::to_plane(points, centroid, e1, e2, &pts);
  const auto start = fit_circle_kasa(pts);
  if (!start) {
    return detail::invalid_result(model, "points are collinear across the axis: no circle fits", n);
  }
  double c[3] = {start->centre.x(), start->centre.y(), start->radius};

  FitResult result;
  result.model = model;
  CircleResiduals residual_model(pts);
  std::vector<double>& residuals = ws.residuals;
  std::vector<double>& weights = ws.weights;
  std::vector<double>& plain = ws.plain;
  // Expected weights (FitOptions::weights) from the start; residual weights after the first fit.
  // The profiles' sizes for the expected weights: one profile of all the points unless the sizes
  // given add up to them.
  const int whole[] = {n};
  int given = 0;
  for (int size : profile_sizes) given += size;
  const std::span<const int> sizes =
      given == n && !profile_sizes.empty() ? profile_sizes : std::span<const int>(whole);
  const bool expected = detail::expected_weights(options, sizes, &weights);
  if (expected) residual_model.set_weights(weights);
  circle_residuals(pts, c, weights, &residuals);
  double scale = detail::loss_scale(options, detail::robust_sigma(residuals));
  double cost = 0.0;
  Eigen::MatrixXd& cov = ws.cov;
  bool cov_ok = false;
  detail::SharedLoss loss(options.loss, scale);
  // Two rounds: the loss scale from the start's residuals, then from the first fit's; the second
  // is skipped when the scale has settled (within 25%), as it then changes nothing that matters,
  // unless the first fit's residuals set weights (FitWeights::kResiduals).
  for (int round = 0; round < 2; ++round) {
    if (round == 1) loss.set_scale(scale);
    const detail::RobustSummary summary = detail::solve_robust(
        &residual_model, loss.get(), options.max_iterations, c, detail::kSectionStepTolerance);
    if (!summary.usable) {
      return detail::invalid_result(model, "the circle fit failed: " + summary.message, n);
    }
    c[2] = std::abs(c[2]);  // the circle of |r| (CircleResiduals)
    result.iterations += summary.iterations;
    result.converged = result.converged && summary.converged;
    cost = summary.cost;
    bool reweighted = false;
    if (round == 0 && detail::residual_weighting(options, expected)) {
      if (profile_sizes.size() >= 2 && options.weight_half_window > 0) {
        circle_angles(pts, c, &ws.angles);
        profile_residuals(pts, c, profile_sizes, &plain);
        reweighted = detail::sector_weights(ws.angles, plain, kWeightSectorDeg,
                                            options.outlier_sigmas, &weights);
      } else {
        circle_residuals(pts, c, {}, &plain);
        reweighted = detail::local_weights(plain, options.weight_half_window,
                                           options.outlier_sigmas, &weights);
      }
      residual_model.set_weights(weights);
    }
    circle_residuals(pts, c, weights, &residuals);
    const double next = detail::loss_scale(options, detail::robust_sigma(residuals));
    const bool last = round == 1 || (!reweighted && std::abs(next - scale) <= 0.25 * scale);
    scale = next;
    if (!last) continue;
    circle_angles(pts, c, &ws.angles);
    if (detail::arc_span_deg(&ws.angles) >= options.min_arc_deg) {
      cov_ok = detail::robust_covariance(&residual_model, loss.get(), c, false, &cov);
    }
    break;
  }
  // Sigma and correlation time from the weighted residuals, which the covariance is of; the RMS
  // reported is of the plain distances, in mm.
  detail::finish_statistics(residuals, cost, 3, options, &result);
  circle_residuals(pts, c, {}, &plain);
  result.rms_mm = detail::rms(plain);

  circle_angles(pts, c, &ws.angles);
  result.arc_deg = detail::arc_span_deg(&ws.angles);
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

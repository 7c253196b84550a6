// Ellipse fit of a planar profile: Halir-Flusser start, robust orthogonal-distance refinement.
#include "measure/fit_ellipse.h"

#include <algorithm>
#include <cmath>
#include <numbers>
#include <sstream>
#include <vector>

#include <Eigen/Dense>

#include "calib/normalize.h"
#include "measure/fit_circle_axis.h"
#include "measure/fit_detail.h"
#include "measure/plane.h"
#include "measure/robust_least_squares.h"

namespace station::measure {

namespace {

// Signed orthogonal distances of the plane points to the ellipse (cx, cy, a, b, angle), positive
// outside. Each nearest point's parameter is found in double precision and then held fixed: at
// the nearest point the distance is stationary in it, so the derivative with respect to the
// ellipse is exact without differentiating the search (the envelope theorem), and the residual
// needs no per-point parameter block. The Jacobian is written out (it is what autodiff gave,
// at a fifth of the cost: bench_measure, BM_Fit/0). The semi-axes enter as |a| and |b|, so that
// a step through zero stays an ellipse (the solver has no bounds).
// ellipse_foot_point_near, inlined into the fit's loop over the points.
inline bool foot_point_near(double u, double v, double a, double b, double* cos_t, double* sin_t) {
  double c = *cos_t;
  double s = *sin_t;
  const double d = a * a - b * b;
  for (int it = 0; it < 3; ++it) {
    const double g = d * s * c - u * a * s + v * b * c;
    const double dg = d * (c * c - s * s) - u * a * c - v * b * s;
    // A minimum of the distance, and close to it: else the full search.
    if (!(dg < 0.0)) return false;
    const double step = g / dg;
    if (!(std::abs(step) < 1e-2)) return false;
    // Newton's error after this step is about step^2 g'' / (2 g'), g'' = -4 d s c + u a s - v b c
    // = -3 d s c - g: under 1e-17 rad (5e-16 of a semi-axis) the foot is at rounding.
    const double ddg = -3.0 * d * s * c - g;
    const bool last = std::abs(step * step * ddg) < 2e-17 * std::abs(dg);
    const double step2 = step * step;
    const double cs = 1.0 - 0.5 * step2 * (1.0 - step2 / 12.0);
    const double sn = step * (1.0 - step2 / 6.0 * (1.0 - step2 / 20.0));
    const double c2 = c * cs + s * sn;
    const double s2 = s * cs - c * sn;
    c = c2;
    s = s2;
    if (last) {
      // Back onto the unit circle: the rotations drift from it at rounding level only, where one
      // Newton step for 1 / sqrt(c^2 + s^2) is exact.
      const double k = 1.5 - 0.5 * (c * c + s * s);
      *cos_t = c * k;
      *sin_t = s * k;
      return true;
    }
  }
  return false;
}

// The points' feet (cos t, sin t) on the ellipse, the unit normals there, the signed distances
// and the points in the ellipse's frame (u, v), one array each so that the passes over them are
// vectorised (Eigen's packets).
struct Feet {
  Eigen::ArrayXd ct, st, nx, ny, distance, u, v;
  void resize(Eigen::Index n) {
    for (Eigen::ArrayXd* a : {&ct, &st, &nx, &ny, &distance, &u, &v}) {
      if (a->size() != n) a->resize(n);
    }
  }
};

class EllipseResiduals final : public detail::ResidualModel {
 public:
  // `feet` holds the feet between evaluations (resized to the points).
  EllipseResiduals(std::span<const Eigen::Vector2d> pts, Feet* feet) : pts_(pts), feet_(*feet) {
    feet_.resize(static_cast<Eigen::Index>(pts.size()));
  }

  // Each residual (and its Jacobian row) times its weight; empty: all 1.
  void set_weights(std::span<const double> weights) { weights_ = weights; }

  int residual_count() const override { return static_cast<int>(pts_.size()); }
  int parameter_count() const override { return 5; }

  // r may be nullptr (the feet only).
  bool evaluate(const double* e, double* r, double* jacobian) override {
    const double c = std::cos(e[4]);
    const double s = std::sin(e[4]);
    const double a = std::abs(e[2]);
    const double b = std::abs(e[3]);
    const double sign_a = e[2] < 0.0 ? -1.0 : 1.0;
    const double sign_b = e[3] < 0.0 ? -1.0 : 1.0;
    const Eigen::Index n = static_cast<Eigen::Index>(pts_.size());
    Feet& f = feet_;
    // The solver evaluates the Jacobian at the point whose residuals it has just accepted: the
    // feet found there, and their distances and normals, are kept.
    if (!(feet_valid_ && std::equal(e, e + 5, feet_at_))) {
      for (Eigen::Index i = 0; i < n; ++i) {
        const double dx = pts_[i].x() - e[0];
        const double dy = pts_[i].y() - e[1];
        f.u(i) = c * dx + s * dy;
        f.v(i) = -s * dx + c * dy;
      }
      if (!feet_valid_) {
        for (Eigen::Index i = 0; i < n; ++i) {
          ellipse_foot_point(f.u(i), f.v(i), a, b, &f.ct(i), &f.st(i));
        }
      } else {
        // From the foot of the previous evaluation: the ellipse has moved by a solver step, and
        // one or two Newton steps reach the new foot.
        for (Eigen::Index i = 0; i < n; ++i) {
          if (!foot_point_near(f.u(i), f.v(i), a, b, &f.ct(i), &f.st(i))) {
            ellipse_foot_point(f.u(i), f.v(i), a, b, &f.ct(i), &f.st(i));
          }
        }
      }
      // Outward unit normal at the foot, and the signed distance along it.
      f.nx = b * f.ct;
      f.ny = a * f.st;
      f.distance = (f.nx * f.nx + f.ny * f.ny).sqrt().inverse();  // (the norm's inverse)
      f.nx *= f.distance;
      f.ny *= f.distance;
      f.distance = (f.u - a * f.ct) * f.nx + (f.v - b * f.st) * f.ny;
      std::copy(e, e + 5, feet_at_);
      feet_valid_ = true;
    }
    if (r == nullptr) return true;
    Eigen::Map<Eigen::ArrayXd> rv(r, n);
    const bool weighted = !weights_.empty();
    const Eigen::Map<const Eigen::ArrayXd> w(weighted ? weights_.data() : r, n);
    if (weighted) {
      rv = w * f.distance;
    } else {
      rv = f.distance;
    }
    if (jacobian == nullptr) return true;
    // d/de of (u - a ct) Nx + (v - b st) Ny with the foot (ct, st) and the normal (Nx, Ny)
    // fixed; du/de = (-c, -s, 0, 0, v), dv/de = (s, -c, 0, 0, -u). Column-major.
    Eigen::Map<Eigen::ArrayXd> j0(jacobian, n), j1(jacobian + n, n), j2(jacobian + 2 * n, n),
        j3(jacobian + 3 * n, n), j4(jacobian + 4 * n, n);
    // Nx and Ny (the weighted normal) go in j0 and j1 first.
    if (weighted) {
      j0 = w * f.nx;
      j1 = w * f.ny;
    } else {
      j0 = f.nx;
      j1 = f.ny;
    }
    j2 = -j0 * f.ct * sign_a;
    j3 = -j1 * f.st * sign_b;
    j4 = j0 * f.v - j1 * f.u;
    for (Eigen::Index i = 0; i < n; ++i) {
      const double nxw = j0(i);
      const double nyw = j1(i);
      j0(i) = -c * nxw + s * nyw;
      j1(i) = -s * nxw - c * nyw;
    }
    return true;
  }

  // Angular extent of the points (the ellipse's parameter is the angle around the cylinder's
  // axis): the parameters of the feet at e.
  double arc_deg(const double* e, std::vector<double>* buffer) {
    if (!(feet_valid_ && std::equal(e, e + 5, feet_at_))) evaluate(e, nullptr, nullptr);
    std::vector<double>& angles = *buffer;
    angles.resize(pts_.size());
    for (size_t i = 0; i < pts_.size(); ++i) {
      angles[i] = std::atan2(feet_.st(static_cast<Eigen::Index>(i)),
                             feet_.ct(static_cast<Eigen::Index>(i)));
    }
    return detail::arc_span_deg(&angles);
  }

 private:
  std::span<const Eigen::Vector2d> pts_;
  std::span<const double> weights_;
  Feet& feet_;
  double feet_at_[5] = {0, 0, 0, 0, 0};
  bool feet_valid_ = false;
};

std::optional<Ellipse2d> conic_to_ellipse(const Eigen::Matrix<double, 6, 1>& q) {
  const double A = q(0), B = q(1), C = q(2), D = q(3), E = q(4), F = q(5);
  const double det = 4.0 * A * C - B * B;
  if (!(std::abs(det) > 1e-300) || det < 0.0) return std::nullopt;
  const double x0 = (B * E - 2.0 * C * D) / det;
  const double y0 = (B * D - 2.0 * A * E) / det;
  const double f0 = A * x0 * x0 + B * x0 * y0 + C * y0 * y0 + D * x0 + E * y0 + F;
  Eigen::Matrix2d Q;
  Q << A, 0.5 * B, 0.5 * B, C;
  const Eigen::SelfAdjointEigenSolver<Eigen::Matrix2d> eig(Q);
  const double l0 = eig.eigenvalues()(0);
  const double l1 = eig.eigenvalues()(1);
  const double s0 = -f0 / l0;
  const double s1 = -f0 / l1;
  if (!(s0 > 0.0 && s1 > 0.0)) return std::nullopt;
  Ellipse2d e;
  e.centre = {x0, y0};
  // The larger semi-axis goes with the eigenvalue of smaller magnitude.
  const int major = std::abs(l0) < std::abs(l1) ? 0 : 1;
  const Eigen::Vector2d v = eig.eigenvectors().col(major);
  e.a = std::sqrt(major == 0 ? s0 : s1);
  e.b = std::sqrt(major == 0 ? s1 : s0);
  e.angle = std::atan2(v.y(), v.x());
  return e;
}

// The buffers of a fit, kept between fits (one set per thread) so that a fit allocates nothing
// once they have grown to its size.
struct Workspace {
  std::vector<Eigen::Vector2d> pts;
  Feet feet;
  std::vector<double> residuals, weights, angles;
  Eigen::MatrixXd cov;
};

Workspace& workspace() {
  thread_local Workspace w;
  return w;
}

// The semi-axes of the fitted ellipse without their noise bias (FitOptions::
// ellipse_noise_bias_correction). Write the ellipse (cx, cy, a, b, phi) as m +- |v|: m = (a + b) /
// 2 and v = ((a - b) / 2) (cos 2 phi, sin 2 phi), the eccentricity vector, both smooth in the
// conic (v is zero for a circle, and swapping a and b while turning phi by 90 degrees leaves it
// as it is), so that the fit's error in them is close to Gaussian even at a circle, where phi is
// not defined: v + e, e ~ N(0, S), S = G C G' with C the fit's covariance of (a, b, phi) and G =
// dv / d(a, b, phi). The length |v + e| is biased: to second order E|v + e| = |v| + s_perp^2 /
// (2 |v|), s_perp^2 the variance of e across v (the mean of a Rice distribution, S. O. Rice,
// "Mathematical analysis of random noise", Bell Syst. Tech. J. 24, 1945, sec. 3.10), and at a
// circle E|e| is about 1.25 sigma (Rayleigh). So 2b = 2 (m - |v|) is biased low by about 2.5
// sigma of v at a circle and by s_perp^2 / |v| on a clear ellipse, and the major axis high by as
// much: that is most of the paper's diameter error at a circle (-0.08 mm at a scatter of 0.19 mm,
// tests/measure/test_fit_ellipse_bias.cpp), and it is not the conic's own O(sigma^2) bias that
// K. Kanatani's hyperaccurate fit removes ("Ellipse fitting with hyperaccuracy", IEICE Trans. Inf.
// & Syst. E89-D(10), 2006), which moves m and v by a few micrometres here (a second-order
// correction of the orthogonal-distance fit in M. J. Box's form, "Bias in nonlinear estimation",
// J. R. Stat. Soc. B 33(2), 1971, was tried: 0.003 mm where the expansion holds, and three times
// too much on a 57-point arc at 1.1 mm of scatter, where it does not; not kept).
//
// The length is estimated as rho = sign(q) sqrt(|q|), q = |v|^2 - s_perp^2 - kBiasAlpha s_par^2
// exp(-kBiasBeta |v|^2 / tr S), s_par^2 the variance of e along v: for |v| of many sigmas rho =
// |v| - s_perp^2 / (2 |v|), the second-order term taken out, and at v = 0 the last term makes the
// mean of rho zero within 0.03 sigma for any shape of S (kBiasAlpha 1.3 and kBiasBeta 1 from a
// Monte Carlo over shapes and lengths). No estimator of a length is unbiased at every length (a
// length is not an analytic function of the mean): between, at |v| of 0.5 to 2 sigmas (3 to 6
// degrees of tilt at D 101 mm and 0.2 mm of scatter), rho errs low by up to 0.4 sigma, where |v|
// errs high by as much.
constexpr double kBiasAlpha = 1.3;
constexpr double kBiasBeta = 1.0;

struct Axes {
  double minor, major;
};

// `cov`: the fit's (J'J)^-1 of (cx, cy, a, b, phi) (detail::robust_covariance); variance_scale
// turns it into mm^2 (sigma^2, and the correlation time where it is counted).
Axes debiased_axes(const double* e, const Eigen::MatrixXd& cov, double variance_scale) {
  const double m = 0.5 * (e[2] + e[3]);
  const double h = 0.5 * (e[2] - e[3]);
  const double c2 = std::cos(2.0 * e[4]);
  const double s2 = std::sin(2.0 * e[4]);
  const Eigen::Vector2d v(h * c2, h * s2);
  Eigen::Matrix<double, 2, 3> G;
  G << 0.5 * c2, -0.5 * c2, -2.0 * h * s2, 0.5 * s2, -0.5 * s2, 2.0 * h * c2;
  const Eigen::Matrix3d C = variance_scale * cov.block<3, 3>(2, 2);
  const Eigen::Matrix2d S = G * C * G.transpose();
  const double trace = S.trace();
  const double length2 = v.squaredNorm();
  if (!(trace > 0.0) || !std::isfinite(trace)) return {m - std::abs(h), m + std::abs(h)};
  const Eigen::Vector2d u =
      length2 > 0.0 ? Eigen::Vector2d(v / std::sqrt(length2)) : Eigen::Vector2d(c2, s2);
  const double s_par = u.dot(S * u);
  const double s_perp = std::max(0.0, trace - s_par);
  const double q = length2 - s_perp - kBiasAlpha * s_par * std::exp(-kBiasBeta * length2 / trace);
  const double rho = q >= 0.0 ? std::sqrt(q) : -std::sqrt(-q);
  return {m - rho, m + rho};
}

}  // namespace

void ellipse_foot_point(double u, double v, double a, double b, double* cos_t, double* sin_t) {
  // Start at the angle atan2(a v, b u), exact for a circle, carried as (cos t, sin t).
  double c = b * u;
  double s = a * v;
  double norm = std::sqrt(c * c + s * s);
  if (norm > 0.0) {
    c /= norm;
    s /= norm;
  } else {
    c = 1.0;
    s = 0.0;
  }
  const double d = a * a - b * b;
  for (int it = 0; it < 30; ++it) {
    // d/dt of half the squared distance is -g; g' < 0 at the minimum.
    const double g = d * s * c - u * a * s + v * b * c;
    const double dg = d * (c * c - s * s) - u * a * c - v * b * s;
    if (dg == 0.0) break;
    const double step = g / dg;  // t -= step
    // Rotate (cos t, sin t) by -step; a short series is exact to rounding for small steps.
    double cs, sn;
    if (std::abs(step) > 1e-2) {
      cs = std::cos(step);
      sn = std::sin(step);
    } else {
      const double step2 = step * step;
      cs = 1.0 - 0.5 * step2 * (1.0 - step2 / 12.0);
      sn = step * (1.0 - step2 / 6.0 * (1.0 - step2 / 20.0));
    }
    // A rotation keeps the pair on the unit circle (the series to ~step^6); it is renormalised
    // once at the end.
    const double c2 = c * cs + s * sn;
    const double s2 = s * cs - c * sn;
    c = c2;
    s = s2;
    // Quadratic convergence: one more step after one under 1e-9 is below rounding.
    if (std::abs(step) < 1e-9) {
      const double g2 = d * s * c - u * a * s + v * b * c;
      const double dg2 = d * (c * c - s * s) - u * a * c - v * b * s;
      if (dg2 != 0.0) {
        const double last = g2 / dg2;
        const double c3 = c + last * s;
        const double s3 = s - last * c;
        c = c3;
        s = s3;
      }
      break;
    }
  }
  norm = std::sqrt(c * c + s * s);
  *cos_t = c / norm;
  *sin_t = s / norm;
}

bool ellipse_foot_point_near(double u, double v, double a, double b, double* cos_t, double* sin_t) {
  return foot_point_near(u, v, a, b, cos_t, sin_t);
}

double ellipse_foot_parameter(double u, double v, double a, double b) {
  double c, s;
  ellipse_foot_point(u, v, a, b, &c, &s);
  return std::atan2(s, c);
}

std::optional<Ellipse2d> fit_ellipse_direct(std::span<const Eigen::Vector2d> points) {
  if (points.size() < 5) return std::nullopt;
  // Centred and scaled so that the RMS distance from the centroid is sqrt(2).
  const auto norm = calib::normalization<2>(points, calib::Spread::kRms, std::sqrt(2.0));
  if (!norm.spread) return std::nullopt;
  // Halir & Flusser: the design matrix split into its quadratic part D1 and linear part D2, and
  // the scatter matrices S1 = D1'D1, S2 = D1'D2, S3 = D2'D2.
  Eigen::Matrix3d S1 = Eigen::Matrix3d::Zero();
  Eigen::Matrix3d S2 = Eigen::Matrix3d::Zero();
  Eigen::Matrix3d S3 = Eigen::Matrix3d::Zero();
  for (const auto& p : points) {
    const Eigen::Vector2d q = norm.apply(p);
    const double x = q.x();
    const double y = q.y();
    const Eigen::Vector3d d1(x * x, x * y, y * y);
    const Eigen::Vector3d d2(x, y, 1.0);
    S1 += d1 * d1.transpose();
    S2 += d1 * d2.transpose();
    S3 += d2 * d2.transpose();
  }
  const Eigen::FullPivLU<Eigen::Matrix3d> lu(S3);
  if (!lu.isInvertible()) return std::nullopt;
  const Eigen::Matrix3d T = -lu.solve(S2.transpose());
  const Eigen::Matrix3d M = S1 + S2 * T;
  // Premultiplied by the inverse of the constraint matrix C1 = [[0 0 2], [0 -1 0], [2 0 0]].
  Eigen::Matrix3d Mc;
  Mc.row(0) = 0.5 * M.row(2);
  Mc.row(1) = -M.row(1);
  Mc.row(2) = 0.5 * M.row(0);
  const Eigen::EigenSolver<Eigen::Matrix3d> es(Mc);
  int best = -1;
  for (int i = 0; i < 3; ++i) {
    const Eigen::Vector3d v = es.eigenvectors().col(i).real();
    if (4.0 * v(0) * v(2) - v(1) * v(1) > 0.0) {
      best = i;
      break;
    }
  }
  if (best < 0) return std::nullopt;
  const Eigen::Vector3d a1 = es.eigenvectors().col(best).real();
  Eigen::Matrix<double, 6, 1> q;
  q << a1, T * a1;
  auto e = conic_to_ellipse(q);
  if (!e) return std::nullopt;
  e->centre = norm.unapply(e->centre);
  e->a /= norm.scale;
  e->b /= norm.scale;
  return e;
}

FitResult fit_ellipse(std::span<const Eigen::Vector3d> points, const FitOptions& options) {
  validate(options);
  const FitModel model = FitModel::kEllipse;
  const int n = static_cast<int>(points.size());
  if (auto why = detail::check_points(points, options); !why.empty()) {
    return detail::invalid_result(model, why, n);
  }
  const PlaneFit plane = fit_plane_robust(points);
  // A curve bends in its plane by much more than the points scatter out of it; collinear points
  // (or a straight stripe) spread along one direction only.
  if (!plane.valid || plane.spread_mm(1) < 5.0 * plane.spread_mm(2)) {
    std::ostringstream os;
    os << "points are collinear (spread across the line " << plane.spread_mm(1)
       << " mm, out of the plane " << plane.spread_mm(2) << " mm): no curve to fit";
    return detail::invalid_result(model, os.str(), n);
  }
  Eigen::Vector3d e1, e2;
  plane.plane.basis(&e1, &e2);
  Workspace& ws = workspace();
  std::vector<Eigen::Vector2d>& pts = ws.pts;
  detail::to_plane(points, plane.plane.point, e1, e2, &pts);

  std::optional<Ellipse2d> start = fit_ellipse_direct(pts);
  if (!start) {
    // On a short noisy arc the direct fit can return no ellipse; a circle starts as well.
    if (const auto c = fit_circle_kasa(pts))
      start = Ellipse2d{c->centre, c->radius, c->radius, 0.0};
  }
  if (!start) return detail::invalid_result(model, "no ellipse fits the points", n);
  double e[5] = {start->centre.x(), start->centre.y(), start->a, start->b, start->angle};

  FitResult result;
  result.model = model;
  EllipseResiduals residual_model(pts, &ws.feet);
  std::vector<double>& residuals = ws.residuals;
  // Expected weights (FitOptions::weights) from the start; residual weights after the first fit.
  std::vector<double>& weights = ws.weights;
  const int sizes[] = {n};
  const bool expected = detail::expected_weights(options, sizes, &weights);
  if (expected) residual_model.set_weights(weights);
  residuals.resize(pts.size());
  residual_model.evaluate(e, residuals.data(), nullptr);
  double scale = detail::loss_scale(options, detail::robust_sigma(residuals));
  double cost = 0.0;
  double arc_deg = 0.0;
  Eigen::MatrixXd& cov = ws.cov;
  bool cov_ok = false;
  detail::SharedLoss loss(options.loss, scale);
  // Two rounds: the loss scale from the start's residuals, then from the first fit's; the second
  // is skipped when the scale has settled (within 25%), as it then changes nothing that matters,
  // unless the first fit's residuals set weights (FitWeights::kResiduals).
  for (int round = 0; round < 2; ++round) {
    if (round == 1) loss.set_scale(scale);
    const detail::RobustSummary summary = detail::solve_robust(
        &residual_model, loss.get(), options.max_iterations, e, detail::kSectionStepTolerance);
    if (!summary.usable) {
      return detail::invalid_result(model, "the ellipse fit failed: " + summary.message, n);
    }
    // The ellipse of |a| and |b| (EllipseResiduals).
    e[2] = std::abs(e[2]);
    e[3] = std::abs(e[3]);
    result.iterations += summary.iterations;
    result.converged = result.converged && summary.converged;
    cost = summary.cost;
    residual_model.evaluate(e, residuals.data(), nullptr);
    bool reweighted = false;
    if (round == 0 && detail::residual_weighting(options, expected)) {
      reweighted = detail::local_weights(residuals, options.weight_half_window,
                                         options.outlier_sigmas, &weights);
      if (reweighted) {
        residual_model.set_weights(weights);
        residual_model.evaluate(e, residuals.data(), nullptr);
      }
    }
    const double next = detail::loss_scale(options, detail::robust_sigma(residuals));
    const bool last = round == 1 || (!reweighted && std::abs(next - scale) <= 0.25 * scale);
    scale = next;
    if (!last) continue;
    arc_deg = residual_model.arc_deg(e, &ws.angles);
    if (arc_deg >= options.min_arc_deg) {
      // The angle of a circle is undefined; the pseudo-inverse leaves it out, and the semi-axes
      // are independent of it there. (Skipped for an arc too short to be valid anyway.)
      cov_ok = detail::robust_covariance(&residual_model, loss.get(), e, true, &cov);
    }
    break;
  }
  // Sigma and correlation time from the weighted residuals, which the covariance is of; the RMS
  // reported is of the plain distances, in mm.
  detail::finish_statistics(residuals, cost, 5, options, &result);
  if (!weights.empty()) {
    residual_model.set_weights({});
    residual_model.evaluate(e, residuals.data(), nullptr);
    result.rms_mm = detail::rms(residuals);
  }

  const int minor = e[3] <= e[2] ? 3 : 2;
  const int major = 5 - minor;
  const double a = e[major];
  const double b = e[minor];
  const double angle = e[4] + (major == 3 ? 0.5 * std::numbers::pi : 0.0);
  result.arc_deg = arc_deg;
  result.diameter_mm = 2.0 * b;
  result.major_axis_mm = 2.0 * a;
  if (options.ellipse_noise_bias_correction && cov_ok) {
    // The covariance in mm^2: as the uncertainty's (detail::diameter_uncertainty).
    const double tau = options.correlated_residuals ? result.correlation_time : 1.0;
    const Axes axes = debiased_axes(e, cov, result.sigma_mm * result.sigma_mm * tau);
    result.diameter_mm = 2.0 * axes.minor;
    result.major_axis_mm = 2.0 * axes.major;
  }
  result.uncertainty_mm =
      cov_ok ? detail::diameter_uncertainty(cov(minor, minor), result, options) : std::nan("");

  SectionEllipse s;
  s.centre = plane.plane.point + e[0] * e1 + e[1] * e2;
  s.major_direction = (std::cos(angle) * e1 + std::sin(angle) * e2).normalized();
  s.minor_direction = plane.plane.normal.cross(s.major_direction).normalized();
  s.semi_major_mm = a;
  s.semi_minor_mm = b;
  // The cylinder's axis leans from the plane normal towards the major axis by acos(b / a); the
  // sign of the lean is not observable from one section.
  const double lean = std::acos(std::clamp(b / a, 0.0, 1.0));
  const Eigen::Vector3d axis =
      (std::cos(lean) * plane.plane.normal + std::sin(lean) * s.major_direction).normalized();
  const Eigen::Vector3d radial0 = s.major_direction - s.major_direction.dot(axis) * axis;
  s.radial0 = radial0.norm() > 1e-12 ? radial0.normalized() : s.major_direction;
  result.section = s;
  result.centre = s.centre;
  result.axis_direction = axis;
  result.plane_normal = plane.plane.normal;

  detail::judge_fit(options, "ellipse", "centre", cov_ok,
                    "the ellipse fit's covariance could not be computed (degenerate points)",
                    &result);
  return result;
}

FitResult fit_ellipse_profiles(std::span<const calib::Point3List> profiles,
                               const FitOptions& options) {
  return fit_ellipse(profiles.front(), options);
}

}  // namespace station::measure

// Linear and reprojection-optimal two-view triangulation.
#include "calib/triangulate.h"

#include <algorithm>
#include <array>
#include <cmath>
#include <limits>

#include <ceres/jet.h>
#include <ceres/tiny_solver.h>
#include <Eigen/Dense>

namespace station::calib {

std::optional<TriangulationMethod> parse_triangulation_method(std::string_view name) {
  if (name == "linear") return TriangulationMethod::kLinear;
  if (name == "optimal") return TriangulationMethod::kOptimal;
  return std::nullopt;
}

namespace {

// A world point's distorted pixel in one camera, with its 2 x 3 Jacobian d(u, v) / dX.
// The pixel is camera_to_pixel's own (calib/distortion.h), so every distortion model is stated
// once. The paper model's projection is a Newton inversion of its closed-form undistortion map
// U(a, b) = (a (1 + k1 d^2), b (1 + k2 d^2)) on pixel offsets; its Jacobian is dU^-1 at the
// converged offsets (implicit function theorem), which is what the Jet derivative of the Newton
// iteration converges to, without carrying derivatives through every Newton step. Other models
// are differentiated with ceres::Jet.
class CameraProjection {
 public:
  explicit CameraProjection(const Camera& cam)
      : cam_(&cam), intr_(cam.intrinsics.as_array()), R_(cam.pose.R), t_(cam.pose.t) {}

  // uv: 2 values; J: 2 x 3 row-major. False where the point does not project (behind the camera,
  // or past the fold of the paper model). `near`: a pixel close to the projection (the observed
  // one), where the paper model's Newton inversion starts.
  bool operator()(const double* X, const Eigen::Vector2d& near, double* uv, double* J) const {
    if (cam_->model != DistortionModel::kPaper) return with_jets(X, uv, J);
    double pc[3];
    for (int k = 0; k < 3; ++k) {
      pc[k] = R_(k, 0) * X[0] + R_(k, 1) * X[1] + R_(k, 2) * X[2] + t_(k);
    }
    if (!paper_pixel_from(pc, near, uv) &&
        !camera_to_pixel(cam_->model, intr_.data(), cam_->dist.data(), pc, &uv[0], &uv[1])) {
      return false;
    }
    // dU / d(a, b) at the measured offsets of the projected pixel, inverted.
    const double k1 = cam_->dist[0];
    const double k2 = cam_->dist[1];
    const double a = uv[0] - intr_[kCx];
    const double b = uv[1] - intr_[kCy];
    const double u11 = 1.0 + k1 * (3.0 * a * a + b * b);
    const double u12 = 2.0 * k1 * a * b;
    const double u21 = 2.0 * k2 * a * b;
    const double u22 = 1.0 + k2 * (a * a + 3.0 * b * b);
    const double inv_det = 1.0 / (u11 * u22 - u12 * u21);
    // d(a, b) / d(x, y) = dU^-1 [[fx, skew], [0, fy]], x = pc0 / pc2, y = pc1 / pc2.
    const double fx = intr_[kFx], fy = intr_[kFy], s = intr_[kSkew];
    const double dax = u22 * fx * inv_det;
    const double day = (u22 * s - u12 * fy) * inv_det;
    const double dbx = -u21 * fx * inv_det;
    const double dby = (u11 * fy - u21 * s) * inv_det;
    const double iz = 1.0 / pc[2];
    const double x = pc[0] * iz;
    const double y = pc[1] * iz;
    // d(u, v) / d pc, then through R.
    const double g[2][3] = {{dax * iz, day * iz, -(dax * x + day * y) * iz},
                            {dbx * iz, dby * iz, -(dbx * x + dby * y) * iz}};
    for (int i = 0; i < 2; ++i) {
      for (int k = 0; k < 3; ++k) {
        J[3 * i + k] = g[i][0] * R_(0, k) + g[i][1] * R_(1, k) + g[i][2] * R_(2, k);
      }
    }
    return true;
  }

 private:
  // camera_to_pixel's paper-model projection (calib/distortion.h) with its Newton inversion
  // started at `near` instead of at the ideal pixel: from the observed pixel, a fraction of a
  // pixel away, it takes fewer steps, and it stops once the value has converged (the extra step
  // of camera_to_pixel lets Jet derivatives settle). False (camera_to_pixel decides) where it
  // does not converge or meets the fold.
  bool paper_pixel_from(const double* pc, const Eigen::Vector2d& near, double* uv) const {
    if (!(pc[2] > 0.0)) return false;
    const double x = pc[0] / pc[2];
    const double y = pc[1] / pc[2];
    const double X = intr_[kFx] * x + intr_[kSkew] * y;
    const double Y = intr_[kFy] * y;
    double a = near.x() - intr_[kCx];
    double b = near.y() - intr_[kCy];
    if (!paper_distorted_offsets(cam_->dist[0], cam_->dist[1], X, Y, 1, &a, &b)) return false;
    uv[0] = a + intr_[kCx];
    uv[1] = b + intr_[kCy];
    return true;
  }

  bool with_jets(const double* X, double* uv, double* J) const {
    using Jet = ceres::Jet<double, 3>;
    const Jet Xj[3] = {Jet(X[0], 0), Jet(X[1], 1), Jet(X[2], 2)};
    Jet pc[3];
    for (int k = 0; k < 3; ++k) {
      pc[k] = R_(k, 0) * Xj[0] + R_(k, 1) * Xj[1] + R_(k, 2) * Xj[2] + t_(k);
    }
    Jet intr[kIntrinsicCount];
    Jet dist[5];
    for (int k = 0; k < kIntrinsicCount; ++k) intr[k] = Jet(intr_[k]);
    for (int k = 0; k < 5; ++k) dist[k] = Jet(cam_->dist[k]);
    Jet u, v;
    if (!camera_to_pixel(cam_->model, intr, dist, pc, &u, &v)) return false;
    uv[0] = u.a;
    uv[1] = v.a;
    for (int k = 0; k < 3; ++k) {
      J[k] = u.v[k];
      J[3 + k] = v.v[k];
    }
    return true;
  }

  const Camera* cam_;
  std::array<double, kIntrinsicCount> intr_;
  Eigen::Matrix3d R_;
  Eigen::Vector3d t_;
};

// The reprojection residuals of a world point in both distorted images (observed subtracted), for
// ceres::TinySolver. The Jacobian costs little next to the projection, so it is always computed
// and the last two evaluations are kept: the solver evaluates a trial point without it, then again
// with it once the point is accepted.
class TwoViewResiduals {
 public:
  using Scalar = double;
  enum { NUM_RESIDUALS = 4, NUM_PARAMETERS = 3 };

  TwoViewResiduals(const Camera& left, const Camera& right, const Eigen::Vector2d& left_px,
                   const Eigen::Vector2d& right_px)
      : cams_{CameraProjection(left), CameraProjection(right)}, observed_{left_px, right_px} {}

  // r: 4 values; jacobian: 4 x 3 column-major, or nullptr. False where the point does not
  // project (behind a camera, or past the fold of the paper model).
  bool operator()(const double* X, double* r, double* jacobian) const {
    const Evaluation& e = evaluate(X);
    // TinySolver ignores the return value of a trial step's evaluation: NaN residuals make it
    // reject the step.
    if (!e.ok) {
      std::fill(r, r + 4, std::numeric_limits<double>::quiet_NaN());
      return false;
    }
    std::copy(e.r, e.r + 4, r);
    if (jacobian != nullptr) std::copy(e.J, e.J + 12, jacobian);
    return true;
  }

  struct Evaluation {
    double X[3];
    double r[4];
    double J[12];  // column-major
    bool ok = false;
    bool used = false;
  };

  // The evaluation at X, computed unless it is one of the last two.

  const Evaluation& evaluate(const double* X) const {
    for (const Evaluation& e : cache_) {
      if (e.used && e.X[0] == X[0] && e.X[1] == X[1] && e.X[2] == X[2]) return e;
    }
    Evaluation& e = cache_[next_];
    next_ = 1 - next_;
    std::copy(X, X + 3, e.X);
    e.used = true;
    e.ok = true;
    for (int c = 0; c < 2 && e.ok; ++c) {
      double uv[2] = {0.0, 0.0};
      double J[6];
      e.ok = cams_[c](X, observed_[c], uv, J);
      e.r[2 * c] = uv[0] - observed_[c].x();
      e.r[2 * c + 1] = uv[1] - observed_[c].y();
      for (int k = 0; k < 3; ++k) {
        e.J[4 * k + 2 * c] = J[k];
        e.J[4 * k + 2 * c + 1] = J[3 + k];
      }
    }
    return e;
  }

 private:
  CameraProjection cams_[2];
  Eigen::Vector2d observed_[2];
  mutable Evaluation cache_[2];
  mutable int next_ = 0;
};

void fill_errors(const Camera& left, const Camera& right, const Eigen::Vector2d& left_px,
                 const Eigen::Vector2d& right_px, Triangulated* t) {
  const auto pl = left.project(t->point);
  const auto pr = right.project(t->point);
  t->valid = pl.has_value() && pr.has_value() && t->point.allFinite();
  if (t->valid) {
    t->error_left_px = (*pl - left_px).norm();
    t->error_right_px = (*pr - right_px).norm();
  }
}

// x = A^-1 b for a symmetric positive definite 3 x 3 A, by its adjugate (Cramer's rule): the
// systems here are well conditioned (rays meeting at a real angle), where this agrees with a
// Cholesky solve to rounding, at a fraction of its cost. False where A is not positive definite
// (as a failed Cholesky factorisation).
bool solve_spd3(const Eigen::Matrix3d& A, const Eigen::Vector3d& b, Eigen::Vector3d* x) {
  const double c00 = A(1, 1) * A(2, 2) - A(1, 2) * A(2, 1);
  const double c01 = A(1, 2) * A(2, 0) - A(1, 0) * A(2, 2);
  const double c02 = A(1, 0) * A(2, 1) - A(1, 1) * A(2, 0);
  const double det = A(0, 0) * c00 + A(0, 1) * c01 + A(0, 2) * c02;
  const double minor2 = A(0, 0) * A(1, 1) - A(0, 1) * A(1, 0);
  if (!(A(0, 0) > 0.0 && minor2 > 0.0 && det > 0.0)) return false;
  const double c11 = A(0, 0) * A(2, 2) - A(0, 2) * A(2, 0);
  const double c12 = A(0, 1) * A(2, 0) - A(0, 0) * A(2, 1);
  const double c22 = minor2;
  const double inv = 1.0 / det;
  // The adjugate of a symmetric matrix is symmetric: c10 = c01, c20 = c02, c21 = c12.
  (*x)(0) = (c00 * b(0) + c01 * b(1) + c02 * b(2)) * inv;
  (*x)(1) = (c01 * b(0) + c11 * b(1) + c12 * b(2)) * inv;
  (*x)(2) = (c02 * b(0) + c12 * b(1) + c22 * b(2)) * inv;
  return x->allFinite();
}

// The point of triangulate_linear, for the optimal method's start, from the 3 x 3 normal
// equations of the same 4 x 3 system instead of its SVD: the rows have unit scale and the rays
// meet at a real angle, so the system is well conditioned; rays parallel to 1e-12 rad are
// rejected on the rays themselves. False if undistortion fails or the rays are parallel.
bool linear_start(const Camera& left, const Camera& right, const Eigen::Vector2d& left_px,
                  const Eigen::Vector2d& right_px, Eigen::Vector3d* X) {
  const auto l = left.undistort(left_px);
  const auto r = right.undistort(right_px);
  if (!l || !r) return false;
  Eigen::Matrix3d N = Eigen::Matrix3d::Zero();
  Eigen::Vector3d v = Eigen::Vector3d::Zero();
  const Camera* cams[2] = {&left, &right};
  const Eigen::Vector2d xs[2] = {*l, *r};
  Eigen::Vector3d rays[2];
  for (int c = 0; c < 2; ++c) {
    const Eigen::Matrix3d& R = cams[c]->pose.R;
    const Eigen::Vector3d& t = cams[c]->pose.t;
    for (int k = 0; k < 2; ++k) {
      const Eigen::RowVector3d row = R.row(k) - xs[c](k) * R.row(2);
      const double b = xs[c](k) * t(2) - t(k);
      N += row.transpose() * row;
      v += row.transpose() * b;
    }
    rays[c] = R.transpose() * Eigen::Vector3d(xs[c].x(), xs[c].y(), 1.0);
  }
  if (!(rays[0].cross(rays[1]).norm() > 1e-12 * rays[0].norm() * rays[1].norm())) return false;
  return solve_spd3(N, v, X);
}

// Gauss-Newton on the summed squared reprojection error from X, each step from the 3 x 3 normal
// equations: from the linear point the errors are a fraction of a pixel, where each step gains
// about five digits. It runs until the step is below 1e-11 |X|, and takes that last step without
// the cost test (its cost change is at rounding level), which puts X within rounding of the
// minimum. False, with X the last point reached, where a step raises the cost (past its rounding)
// or the point does not project: Levenberg-Marquardt takes over from there.
bool gauss_newton(const TwoViewResiduals& f, Eigen::Vector3d* X) {
  constexpr double kStepTolerance = 1e-11;
  constexpr int kMaxSteps = 20;
  const TwoViewResiduals::Evaluation* e = &f.evaluate(X->data());
  if (!e->ok) return false;
  double previous = 0.0;  // the last step's length
  for (int step = 0; step < kMaxSteps; ++step) {
    const Eigen::Map<const Eigen::Matrix<double, 4, 3>> J(e->J);
    const Eigen::Map<const Eigen::Vector4d> r(e->r);
    Eigen::Vector3d dx;
    if (!solve_spd3(J.transpose() * J, -(J.transpose() * r), &dx)) return false;
    const bool last = dx.norm() < kStepTolerance * (X->norm() + kStepTolerance);
    const Eigen::Vector3d next = *X + dx;
    const TwoViewResiduals::Evaluation& en = f.evaluate(next.data());
    if (last) {
      if (en.ok) *X = next;
      return true;
    }
    // The residuals are good to about 1e-12 px (rounding, and the paper model's Newton
    // inversion), so the cost to 2e-12 |r|_1: a step that changes it by less is not a rise.
    const double noise = 2e-12 * r.lpNorm<1>();
    if (!en.ok ||
        !(Eigen::Map<const Eigen::Vector4d>(en.r).squaredNorm() <= r.squaredNorm() + noise)) {
      return false;
    }
    *X = next;
    e = &en;
    // The steps shrink by a steady factor (the ratio of the last two): when the next step it
    // predicts is under the tolerance, X is already within it of the minimum, and the evaluation
    // of that step (which would only confirm it) is saved.
    const double size = dx.norm();
    if (previous > 0.0 && size * size < kStepTolerance * (X->norm() + kStepTolerance) * previous) {
      return true;
    }
    previous = size;
  }
  return true;
}

}  // namespace

Triangulated triangulate_linear(const Camera& left, const Camera& right,
                                const Eigen::Vector2d& left_px, const Eigen::Vector2d& right_px) {
  Triangulated out;
  const auto l = left.undistort(left_px);
  const auto r = right.undistort(right_px);
  if (!l || !r) return out;
  // Normalised rays with [R | t] are the paper's ideal-pixel equations with K divided out, which
  // keeps the 4x3 system well scaled.
  Eigen::Matrix<double, 4, 3> A;
  Eigen::Vector4d b;
  const Camera* cams[2] = {&left, &right};
  const Eigen::Vector2d xs[2] = {*l, *r};
  for (int c = 0; c < 2; ++c) {
    const Eigen::Matrix3d& R = cams[c]->pose.R;
    const Eigen::Vector3d& t = cams[c]->pose.t;
    for (int k = 0; k < 2; ++k) {
      A.row(2 * c + k) = R.row(k) - xs[c](k) * R.row(2);
      b(2 * c + k) = xs[c](k) * t(2) - t(k);
    }
  }
  const Eigen::JacobiSVD<Eigen::Matrix<double, 4, 3>> svd(
      A, Eigen::ComputeFullU | Eigen::ComputeFullV);
  const Eigen::Vector3d sv = svd.singularValues();
  if (!(sv(2) > 1e-12 * sv(0))) return out;  // parallel rays
  out.point = svd.solve(b);
  fill_errors(left, right, left_px, right_px, &out);
  return out;
}

Triangulated triangulate_optimal(const Camera& left, const Camera& right,
                                 const Eigen::Vector2d& left_px, const Eigen::Vector2d& right_px) {
  Triangulated out;
  Eigen::Vector3d X;
  if (!linear_start(left, right, left_px, right_px, &X)) return out;
  const TwoViewResiduals residuals(left, right, left_px, right_px);
  Eigen::Vector4d r;
  // Invalid where the linear point does not project (behind a camera), as triangulate_linear.
  if (!residuals(X.data(), r.data(), nullptr)) return out;
  // Gauss-Newton, and where a step of it raises the cost Levenberg-Marquardt from the point it
  // reached, which rejects a step that raises the cost: the result is never worse than the start.
  // Both run until the step is at rounding level; the cost change alone would stop them early,
  // the costs being a fraction of a pixel squared.
  if (!gauss_newton(residuals, &X)) {
    ceres::TinySolver<TwoViewResiduals> solver;
    solver.options.max_num_iterations = 20;
    solver.options.gradient_tolerance = 0.0;
    solver.options.function_tolerance = 0.0;
    solver.options.parameter_tolerance = 1e-11;
    solver.Solve(residuals, &X);
  }
  // A point the solver cannot evaluate is never accepted, so X still projects.
  if (!X.allFinite() || !residuals(X.data(), r.data(), nullptr)) return out;
  out.point = X;
  out.error_left_px = r.head<2>().norm();
  out.error_right_px = r.tail<2>().norm();
  out.valid = true;
  return out;
}

Triangulated triangulate(const Camera& left, const Camera& right, const Eigen::Vector2d& left_px,
                         const Eigen::Vector2d& right_px, TriangulationMethod method) {
  return method == TriangulationMethod::kLinear
             ? triangulate_linear(left, right, left_px, right_px)
             : triangulate_optimal(left, right, left_px, right_px);
}

}  // namespace station::calib

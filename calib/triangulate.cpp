// Linear and reprojection-optimal two-view triangulation.
#include "calib/triangulate.h"

#include <algorithm>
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

// The reprojection residuals of a world point in both distorted images (observed subtracted), for
// ceres::TinySolver. The Jacobian is camera_to_pixel's own, differentiated with ceres::Jet, so
// every distortion model is stated once (calib/distortion.h).
class TwoViewResiduals {
 public:
  using Scalar = double;
  enum { NUM_RESIDUALS = 4, NUM_PARAMETERS = 3 };

  TwoViewResiduals(const Camera& left, const Camera& right, const Eigen::Vector2d& left_px,
                   const Eigen::Vector2d& right_px)
      : cams_{&left, &right}, observed_{left_px, right_px} {}

  // r: 4 values; jacobian: 4 x 3 column-major, or nullptr. False where the point does not
  // project (behind a camera, or past the fold of the paper model).
  bool operator()(const double* X, double* r, double* jacobian) const {
    // TinySolver ignores the return value of a trial step's evaluation: NaN residuals make it
    // reject the step.
    std::fill(r, r + 4, std::numeric_limits<double>::quiet_NaN());
    if (jacobian == nullptr) return residuals(X, r);
    using Jet = ceres::Jet<double, 3>;
    const Jet Xj[3] = {Jet(X[0], 0), Jet(X[1], 1), Jet(X[2], 2)};
    Jet rj[4];
    if (!residuals(Xj, rj)) return false;
    for (int i = 0; i < 4; ++i) {
      r[i] = rj[i].a;
      for (int k = 0; k < 3; ++k) jacobian[4 * k + i] = rj[i].v[k];
    }
    return true;
  }

 private:
  template <typename T>
  bool residuals(const T* X, T* r) const {
    for (int c = 0; c < 2; ++c) {
      const Camera& cam = *cams_[c];
      const Eigen::Matrix3d& R = cam.pose.R;
      T pc[3];
      for (int k = 0; k < 3; ++k) {
        pc[k] = R(k, 0) * X[0] + R(k, 1) * X[1] + R(k, 2) * X[2] + cam.pose.t(k);
      }
      const auto intr_d = cam.intrinsics.as_array();
      T intr[kIntrinsicCount];
      T dist[5];
      for (int k = 0; k < kIntrinsicCount; ++k) intr[k] = T(intr_d[k]);
      for (int k = 0; k < 5; ++k) dist[k] = T(cam.dist[k]);
      T u, v;
      if (!camera_to_pixel(cam.model, intr, dist, pc, &u, &v)) return false;
      r[2 * c] = u - observed_[c].x();
      r[2 * c + 1] = v - observed_[c].y();
    }
    return true;
  }

  const Camera* cams_[2];
  Eigen::Vector2d observed_[2];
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
  *X = N.ldlt().solve(v);
  return X->allFinite();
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
  // Levenberg-Marquardt on the summed squared reprojection error from the linear point, which is
  // close (the errors are a fraction of a pixel): a step that raises the cost is rejected, so the
  // result is never worse than the start. It runs until the step is at rounding level; the cost
  // change alone would stop it early, the costs being a fraction of a pixel squared.
  ceres::TinySolver<TwoViewResiduals> solver;
  solver.options.max_num_iterations = 20;
  solver.options.gradient_tolerance = 0.0;
  solver.options.function_tolerance = 0.0;
  solver.options.parameter_tolerance = 1e-11;
  solver.Solve(residuals, &X);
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

// Linear and reprojection-optimal two-view triangulation.
#include "calib/triangulate.h"

#include <cmath>

#include <Eigen/Dense>
#include <ceres/tiny_solver.h>
#include <ceres/tiny_solver_autodiff_function.h>

namespace station::calib {

std::optional<TriangulationMethod> parse_triangulation_method(std::string_view name) {
  if (name == "linear") return TriangulationMethod::kLinear;
  if (name == "optimal") return TriangulationMethod::kOptimal;
  return std::nullopt;
}

namespace {

// Summed reprojection residuals of one world point in both distorted images.
struct TwoViewError {
  const Camera* left;
  const Camera* right;
  Eigen::Vector2d left_px;
  Eigen::Vector2d right_px;

  template <typename T>
  bool operator()(const T* X, T* residual) const {
    return one(*left, left_px, X, residual) && one(*right, right_px, X, residual + 2);
  }

  template <typename T>
  static bool one(const Camera& cam, const Eigen::Vector2d& observed, const T* X, T* r) {
    T pc[3];
    for (int i = 0; i < 3; ++i) {
      pc[i] = T(cam.pose.R(i, 0)) * X[0] + T(cam.pose.R(i, 1)) * X[1] +
              T(cam.pose.R(i, 2)) * X[2] + T(cam.pose.t(i));
    }
    const auto k = cam.intrinsics.as_array();
    const T intr[kIntrinsicCount] = {T(k[0]), T(k[1]), T(k[2]), T(k[3]), T(k[4])};
    T dist[5];
    for (int i = 0; i < 5; ++i) dist[i] = T(cam.dist[i]);
    T u, v;
    if (!camera_to_pixel(cam.model, intr, dist, pc, &u, &v)) return false;
    r[0] = u - T(observed.x());
    r[1] = v - T(observed.y());
    return true;
  }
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
  const Eigen::JacobiSVD<Eigen::Matrix<double, 4, 3>> svd(A, Eigen::ComputeFullU |
                                                                 Eigen::ComputeFullV);
  const Eigen::Vector3d sv = svd.singularValues();
  if (!(sv(2) > 1e-12 * sv(0))) return out;  // parallel rays
  out.point = svd.solve(b);
  fill_errors(left, right, left_px, right_px, &out);
  return out;
}

Triangulated triangulate_optimal(const Camera& left, const Camera& right,
                                 const Eigen::Vector2d& left_px, const Eigen::Vector2d& right_px) {
  Triangulated start = triangulate_linear(left, right, left_px, right_px);
  if (!start.valid) return start;
  using Function = ceres::TinySolverAutoDiffFunction<TwoViewError, 4, 3>;
  const TwoViewError error{&left, &right, left_px, right_px};
  Function f(error);
  ceres::TinySolver<Function> solver;
  solver.options.max_num_iterations = 20;
  solver.options.gradient_tolerance = 1e-14;
  solver.options.parameter_tolerance = 1e-14;
  solver.options.function_tolerance = 1e-16;
  Eigen::Vector3d X = start.point;
  solver.Solve(f, &X);
  Triangulated out;
  out.point = X;
  fill_errors(left, right, left_px, right_px, &out);
  // Never worse than the start.
  if (!out.valid || out.error_left_px * out.error_left_px + out.error_right_px * out.error_right_px >
                        start.error_left_px * start.error_left_px +
                            start.error_right_px * start.error_right_px) {
    return start;
  }
  return out;
}

Triangulated triangulate(const Camera& left, const Camera& right, const Eigen::Vector2d& left_px,
                         const Eigen::Vector2d& right_px, TriangulationMethod method) {
  return method == TriangulationMethod::kLinear
             ? triangulate_linear(left, right, left_px, right_px)
             : triangulate_optimal(left, right, left_px, right_px);
}

}  // namespace station::calib

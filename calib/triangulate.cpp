// Linear and reprojection-optimal two-view triangulation.
#include "calib/triangulate.h"

#include <cmath>

#include <Eigen/Dense>

namespace station::calib {

std::optional<TriangulationMethod> parse_triangulation_method(std::string_view name) {
  if (name == "linear") return TriangulationMethod::kLinear;
  if (name == "optimal") return TriangulationMethod::kOptimal;
  return std::nullopt;
}

namespace {

// The distorted pixel of a world point and its derivative with respect to the point. The value
// is camera_to_pixel's; the derivative is written out (autodiff through the paper model's
// Newton inversion cost twice the rest of the triangulation: bench_measure).
bool project_with_jacobian(const Camera& cam, const Eigen::Vector3d& Xw, Eigen::Vector2d* uv,
                           Eigen::Matrix<double, 2, 3>* J) {
  const Eigen::Vector3d pc = cam.pose.R * Xw + cam.pose.t;
  const auto intr = cam.intrinsics.as_array();
  if (!camera_to_pixel(cam.model, intr.data(), cam.dist.data(), pc.data(), &uv->x(), &uv->y())) {
    return false;
  }
  const double iz = 1.0 / pc.z();
  const double x = pc.x() * iz;
  const double y = pc.y() * iz;
  // d(x, y) / d pc for x = X / Z, y = Y / Z.
  Eigen::Matrix<double, 2, 3> dn;
  dn << iz, 0.0, -x * iz, 0.0, iz, -y * iz;
  const Intrinsics& k = cam.intrinsics;
  Eigen::Matrix2d K2;  // pixel offsets from the principal point per normalised coordinate
  K2 << k.fx, k.skew, 0.0, k.fy;
  Eigen::Matrix2d dpix;  // d(u, v) / d(x, y)
  switch (cam.model) {
    case DistortionModel::kNone:
      dpix = K2;
      break;
    case DistortionModel::kBrown: {
      const double k1 = cam.dist[0], k2 = cam.dist[1], p1 = cam.dist[2], p2 = cam.dist[3],
                   k3 = cam.dist[4];
      const double r2 = x * x + y * y;
      const double radial = 1.0 + r2 * (k1 + r2 * (k2 + r2 * k3));
      const double dradial = k1 + r2 * (2.0 * k2 + 3.0 * k3 * r2);  // d radial / d r2
      Eigen::Matrix2d D;
      D(0, 0) = radial + 2.0 * x * x * dradial + 2.0 * p1 * y + 6.0 * p2 * x;
      D(0, 1) = 2.0 * x * y * dradial + 2.0 * p1 * x + 2.0 * p2 * y;
      D(1, 0) = D(0, 1);
      D(1, 1) = radial + 2.0 * y * y * dradial + 6.0 * p1 * y + 2.0 * p2 * x;
      dpix = K2 * D;
      break;
    }
    case DistortionModel::kPaper: {
      // The measured offsets (a, b) solve a (1 + k1 d^2) = X, b (1 + k2 d^2) = Y for the ideal
      // offsets (X, Y) = K2 (x, y): d(a, b) / d(X, Y) is the inverse of that map's Jacobian.
      const double a = uv->x() - k.cx;
      const double b = uv->y() - k.cy;
      const double k1 = cam.dist[0], k2 = cam.dist[1];
      Eigen::Matrix2d F;
      F(0, 0) = 1.0 + k1 * (3.0 * a * a + b * b);
      F(0, 1) = 2.0 * k1 * a * b;
      F(1, 0) = 2.0 * k2 * a * b;
      F(1, 1) = 1.0 + k2 * (a * a + 3.0 * b * b);
      dpix = F.inverse() * K2;
      break;
    }
  }
  *J = dpix * dn * cam.pose.R;
  return J->allFinite();
}

// Reprojection residuals of a world point in both distorted images (observed subtracted), and
// their 4 x 3 Jacobian.
bool two_view_residuals(const Camera& left, const Camera& right, const Eigen::Vector2d& left_px,
                        const Eigen::Vector2d& right_px, const Eigen::Vector3d& X,
                        Eigen::Vector4d* r, Eigen::Matrix<double, 4, 3>* J) {
  Eigen::Vector2d ul, ur;
  Eigen::Matrix<double, 2, 3> Jl, Jr;
  if (!project_with_jacobian(left, X, &ul, &Jl) || !project_with_jacobian(right, X, &ur, &Jr)) {
    return false;
  }
  r->head<2>() = ul - left_px;
  r->tail<2>() = ur - right_px;
  J->topRows<2>() = Jl;
  J->bottomRows<2>() = Jr;
  return true;
}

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
  Triangulated out;
  Eigen::Vector3d X;
  if (!linear_start(left, right, left_px, right_px, &X)) return out;
  Eigen::Vector4d r, r_try;
  Eigen::Matrix<double, 4, 3> J, J_try;
  // Invalid where the linear point does not project (behind a camera), as triangulate_linear.
  if (!two_view_residuals(left, right, left_px, right_px, X, &r, &J)) return out;
  // Gauss-Newton on the summed squared reprojection error from the linear point, which is close
  // (the errors are a fraction of a pixel). A step that would raise the cost is halved, so the
  // result is never worse than the start, and the iteration stops once the step is at rounding
  // level.
  double cost = r.squaredNorm();
  for (int it = 0; it < 20; ++it) {
    const Eigen::Matrix3d H = J.transpose() * J;
    const Eigen::Vector3d g = J.transpose() * r;
    Eigen::Vector3d step = -H.ldlt().solve(g);
    if (!step.allFinite()) break;
    bool accepted = false;
    for (int halving = 0; halving < 8; ++halving) {
      const Eigen::Vector3d X_try = X + step;
      if (two_view_residuals(left, right, left_px, right_px, X_try, &r_try, &J_try) &&
          r_try.squaredNorm() <= cost) {
        X = X_try;
        r = r_try;
        J = J_try;
        cost = r.squaredNorm();
        accepted = true;
        break;
      }
      step *= 0.5;
    }
    // Quadratic convergence: after a step of 1e-11 the error is far below rounding.
    if (!accepted || step.norm() <= 1e-11 * (X.norm() + 1e-11)) break;
  }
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

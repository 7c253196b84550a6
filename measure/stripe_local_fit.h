// Small least-squares fits along a polyline, shared by the cleaning, Steger's curvature correction
// and the column extractor's Gaussian fit.
#pragma once

#include <span>

#include <Eigen/Core>

#include "measure/stripe_polylines.h"

namespace station::measure {

// Solves the 3 x 3 symmetric positive definite system m c = r by Cholesky (Eigen's LLT, which reads
// the lower triangle); false if it is not positive definite (a degenerate fit): a first pivot that
// is not positive, or a later one not above 1e-12 of its diagonal entry.
bool solve_spd3(const Eigen::Matrix3d& m, const Eigen::Vector3d& r, Eigen::Vector3d* c);

// A quadratic fitted across a polyline around point i, in the frame of the chord of points
// i - half .. i + half with its origin at point i (u along the chord, v = u rotated +90 degrees):
// v = c0 + c1 s + c2 s^2. Its curvature at the point is 2 c2 / (1 + c1^2)^1.5, the centre of
// curvature on the +v side when c2 > 0. False when the window has too few points.
struct LocalQuadratic {
  double ux = 1.0, uy = 0.0;
  double c0 = 0.0, c1 = 0.0, c2 = 0.0;
};
bool fit_local_quadratic(std::span<const StripePoint> line, int i, int half, bool include_self,
                         LocalQuadratic* fit);

// The normal equations of the polynomial fits v = c0 + c1 s + ... + c_d s^d (d = 2 or 3) over the
// window of fit_local_quadratic, in its chord frame: m[p] the sum of s^p (p = 0 .. 2d), r[p] the
// sum of s^p v (p = 0 .. d), the matrix the Hankel matrix H(p, q) = m[p + q]. Point i, the
// origin, adds only 1 to m[0]: with include_self false that is the one difference.
struct WindowSums {
  double ux = 1.0, uy = 0.0;
  int count = 0;  // points summed
  double m[7] = {};
  double r[4] = {};
};
// False when the chord is degenerate (as fit_local_quadratic); the sums up to degree `degree`.
bool window_sums(std::span<const StripePoint> line, int i, int half, int degree, bool include_self,
                 WindowSums* w);

// LDL^T of the n x n (3 or 4) Hankel matrix of WindowSums::m, without pivoting: the leading 3 x 3
// block of the 4 x 4 factors is the quadratic's factorisation, so one factorisation serves both
// fits. d[k] is the k-th pivot, which is the square of Cholesky's (solve_spd3's) k-th diagonal.
struct HankelLdlt {
  double l[4][4] = {};  // unit lower triangular; l[i][j] for j < i
  double d[4] = {};
  double inv_d[4] = {};
  // n is 3 or 4.
  void factor(const double* m, int n) {
    d[0] = m[0];
    inv_d[0] = 1.0 / d[0];
    l[1][0] = m[1] * inv_d[0];
    l[2][0] = m[2] * inv_d[0];
    d[1] = m[2] - l[1][0] * l[1][0] * d[0];
    inv_d[1] = 1.0 / d[1];
    l[2][1] = (m[3] - l[2][0] * l[1][0] * d[0]) * inv_d[1];
    d[2] = m[4] - l[2][0] * l[2][0] * d[0] - l[2][1] * l[2][1] * d[1];
    inv_d[2] = 1.0 / d[2];
    if (n < 4) return;
    l[3][0] = m[3] * inv_d[0];
    l[3][1] = (m[4] - l[3][0] * l[1][0] * d[0]) * inv_d[1];
    l[3][2] = (m[5] - l[3][0] * l[2][0] * d[0] - l[3][1] * l[2][1] * d[1]) * inv_d[2];
    d[3] = m[6] - l[3][0] * l[3][0] * d[0] - l[3][1] * l[3][1] * d[1] - l[3][2] * l[3][2] * d[2];
    inv_d[3] = 1.0 / d[3];
  }
  // True if the leading 3 x 3 block passes solve_spd3's test by a margin of 1e6 (every pivot
  // above 1e-6 of its diagonal entry): no rounding difference from solve_spd3's factorisation can
  // reverse the verdict, and the solutions agree to rounding.
  bool quadratic_clearly_regular(const double* m) const {
    return d[0] > 0.0 && d[1] > 1e-6 * m[2] && d[2] > 1e-6 * m[4];
  }
  // A lower bound on the reciprocal condition number in the 1-norm of the 4 x 4 matrix, the
  // quantity Eigen's LDLT::rcond() estimates from above: 1 / (|H|_1 sum_k |w_k|_1^2 / d_k), w_k
  // the rows of L^-1 (H^-1 = sum_k w_k w_k^T / d_k). 0 unless every pivot is positive.
  double rcond_lower_bound(const double* m) const;
  // Solves the leading n x n block (n = 3 or 4, at most the factorised size) for r; c[0 .. n-1].
  void solve(const double* r, int n, double* c) const {
    const double y1 = r[1] - l[1][0] * r[0];
    const double y2 = r[2] - l[2][0] * r[0] - l[2][1] * y1;
    if (n < 4) {
      c[2] = y2 * inv_d[2];
    } else {
      const double y3 = r[3] - l[3][0] * r[0] - l[3][1] * y1 - l[3][2] * y2;
      c[3] = y3 * inv_d[3];
      c[2] = y2 * inv_d[2] - l[3][2] * c[3];
    }
    c[1] = y1 * inv_d[1] - l[2][1] * c[2];
    if (n == 4) c[1] -= l[3][1] * c[3];
    c[0] = r[0] * inv_d[0] - l[1][0] * c[1] - l[2][0] * c[2];
    if (n == 4) c[0] -= l[3][0] * c[3];
  }
};

}  // namespace station::measure

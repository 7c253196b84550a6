// The 3 x 3 normal-equation solve and the local quadratic along a polyline.
#include "measure/stripe_local_fit.h"

#include <algorithm>
#include <cmath>

#include <Eigen/Cholesky>

namespace station::measure {

bool solve_spd3(const Eigen::Matrix3d& m, const Eigen::Vector3d& r, Eigen::Vector3d* c) {
  const Eigen::LLT<Eigen::Matrix3d> llt(m);
  if (llt.info() != Eigen::Success) return false;
  // Eigen stops only at a pivot <= 0 (and lets a NaN through); a pivot within rounding of zero
  // next to its diagonal entry is as degenerate: collinear or too few distinct samples.
  const Eigen::Matrix3d& l = llt.matrixLLT();
  if (!(l(0, 0) > 0.0)) return false;
  for (int k = 1; k < 3; ++k) {
    if (!(l(k, k) * l(k, k) > 1e-12 * m(k, k))) return false;
  }
  *c = llt.solve(r);
  return true;
}

bool fit_local_quadratic(std::span<const StripePoint> line, int i, int half, bool include_self,
                         LocalQuadratic* fit) {
  const int n = static_cast<int>(line.size());
  const int lo = std::max(0, i - half);
  const int hi = std::min(n - 1, i + half);
  double ux = line[hi].x - line[lo].x;
  double uy = line[hi].y - line[lo].y;
  const double norm = std::sqrt(ux * ux + uy * uy);
  if (norm < 1e-9) return false;
  ux /= norm;
  uy /= norm;
  // The normal equations of v = c0 + c1 s + c2 s^2 hold the sums of s^0 .. s^4 (each entry m(p, q)
  // is the sum of s^(p + q)) and of a, s a and s^2 a.
  double m0 = 0.0, m1 = 0.0, m2 = 0.0, m3 = 0.0, m4 = 0.0;
  double r0 = 0.0, r1 = 0.0, r2 = 0.0;
  int count = 0;
  for (int j = lo; j <= hi; ++j) {
    if (j == i && !include_self) continue;
    const double dx = line[j].x - line[i].x;
    const double dy = line[j].y - line[i].y;
    const double s = dx * ux + dy * uy;
    const double a = -dx * uy + dy * ux;
    const double s2 = s * s;
    m0 += 1.0;
    m1 += s;
    m2 += s2;
    m3 += s2 * s;
    m4 += s2 * s2;
    r0 += a;
    r1 += s * a;
    r2 += s2 * a;
    ++count;
  }
  if (count < 4) return false;
  Eigen::Matrix3d m;
  m << m0, m1, m2, m1, m2, m3, m2, m3, m4;
  Eigen::Vector3d c;
  if (!solve_spd3(m, Eigen::Vector3d(r0, r1, r2), &c)) return false;
  fit->ux = ux;
  fit->uy = uy;
  fit->c0 = c(0);
  fit->c1 = c(1);
  fit->c2 = c(2);
  return true;
}

}  // namespace station::measure

// The 3 x 3 normal-equation solve, the local quadratic along a polyline, and the power sums and
// Hankel factorisation that the cleaning and the curvature correction use for many windows.
#include "measure/stripe_local_fit.h"

#include <algorithm>
#include <cmath>

#include <Eigen/Cholesky>
#include <opencv2/core/hal/intrin.hpp>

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

namespace {

// The running sums of window_sums in lanes of type V: double, or two doubles in a register.
template <typename V, bool kCubic>
struct PowerSums {
  V m1, m2, m3, m4, m5, m6, r0, r1, r2, r3;
  explicit PowerSums(V zero)
      : m1(zero),
        m2(zero),
        m3(zero),
        m4(zero),
        m5(zero),
        m6(zero),
        r0(zero),
        r1(zero),
        r2(zero),
        r3(zero) {}
  // A point at s along the chord and a across it.
  void add(V s, V a) {
    const V s2 = s * s;
    const V s3 = s2 * s;
    m1 += s;
    m2 += s2;
    m3 += s3;
    m4 += s2 * s2;
    r0 += a;
    r1 += s * a;
    r2 += s2 * a;
    if constexpr (kCubic) {
      m5 += s2 * s3;
      m6 += s3 * s3;
      r3 += s3 * a;
    }
  }
  // m[1 .. 2 degree] and r[0 .. degree], the lanes summed by `total`.
  template <typename Total>
  void write(Total total, double* m, double* r) const {
    m[1] = total(m1);
    m[2] = total(m2);
    m[3] = total(m3);
    m[4] = total(m4);
    r[0] = total(r0);
    r[1] = total(r1);
    r[2] = total(r2);
    if constexpr (kCubic) {
      m[5] = total(m5);
      m[6] = total(m6);
      r[3] = total(r3);
    }
  }
};

// The sums of window_sums over points lo .. hi, two points at a time where the CPU has 2-lane
// double registers (the origin, point i, pads an odd count: it adds 0 to every sum). m and r
// receive m[1 .. 2 degree] and r[0 .. degree].
template <bool kCubic>
void power_sums(std::span<const StripePoint> line, int i, int lo, int hi, double ux, double uy,
                double* m, double* r) {
  const StripePoint& origin = line[i];
#if CV_SIMD128_64F
  const cv::v_float64x2 xi = cv::v_setall_f64(origin.x), yi = cv::v_setall_f64(origin.y);
  const cv::v_float64x2 vux = cv::v_setall_f64(ux), vuy = cv::v_setall_f64(uy);
  PowerSums<cv::v_float64x2, kCubic> sums(cv::v_setzero_f64());
  for (int j = lo; j <= hi; j += 2) {
    const StripePoint& p = line[j];
    const StripePoint& q = j < hi ? line[j + 1] : origin;
    const cv::v_float64x2 dx = cv::v_float64x2(p.x, q.x) - xi;
    const cv::v_float64x2 dy = cv::v_float64x2(p.y, q.y) - yi;
    sums.add(dx * vux + dy * vuy, dy * vux - dx * vuy);
  }
  sums.write([](const cv::v_float64x2& v) { return cv::v_reduce_sum(v); }, m, r);
#else
  PowerSums<double, kCubic> sums(0.0);
  for (int j = lo; j <= hi; ++j) {
    const double dx = line[j].x - origin.x;
    const double dy = line[j].y - origin.y;
    sums.add(dx * ux + dy * uy, dy * ux - dx * uy);
  }
  sums.write([](double v) { return v; }, m, r);
#endif
}

}  // namespace

bool window_sums(std::span<const StripePoint> line, int i, int half, int degree, bool include_self,
                 WindowSums* w) {
  const int n = static_cast<int>(line.size());
  const int lo = std::max(0, i - half);
  const int hi = std::min(n - 1, i + half);
  // The chord frame exactly as fit_local_quadratic computes it.
  double ux = line[hi].x - line[lo].x;
  double uy = line[hi].y - line[lo].y;
  const double norm = std::sqrt(ux * ux + uy * uy);
  if (norm < 1e-9) return false;
  ux /= norm;
  uy /= norm;
  w->ux = ux;
  w->uy = uy;
  w->count = hi - lo + (include_self ? 1 : 0);
  w->m[0] = w->count;
  // Point i is in the sums either way: it adds 0 to each but m[0].
  if (degree >= 3) {
    power_sums<true>(line, i, lo, hi, ux, uy, w->m, w->r);
  } else {
    power_sums<false>(line, i, lo, hi, ux, uy, w->m, w->r);
  }
  return true;
}

double HankelLdlt::rcond_lower_bound(const double* m) const {
  if (!(d[0] > 0.0 && d[1] > 0.0 && d[2] > 0.0 && d[3] > 0.0)) return 0.0;
  // |H|_1, the largest column sum of magnitudes (m[0], m[2], m[4], m[6] are not negative).
  const double a1 = std::abs(m[1]), a3 = std::abs(m[3]), a5 = std::abs(m[5]);
  const double norm = std::max(std::max(m[0] + a1 + m[2] + a3, a1 + m[2] + a3 + m[4]),
                               std::max(m[2] + a3 + m[4] + a5, a3 + m[4] + a5 + m[6]));
  // The rows of L^-1: w0 = e0, w1 = (-l10, 1), w2 = (l21 l10 - l20, -l21, 1), w3 = ...
  const double w10 = -l[1][0];
  const double w21 = -l[2][1];
  const double w20 = -l[2][0] - l[2][1] * w10;
  const double w32 = -l[3][2];
  const double w31 = -l[3][1] - l[3][2] * w21;
  const double w30 = -l[3][0] - l[3][1] * w10 - l[3][2] * w20;
  const double n1 = std::abs(w10) + 1.0;
  const double n2 = std::abs(w20) + std::abs(w21) + 1.0;
  const double n3 = std::abs(w30) + std::abs(w31) + std::abs(w32) + 1.0;
  const double inverse_norm =
      inv_d[0] + n1 * n1 * inv_d[1] + n2 * n2 * inv_d[2] + n3 * n3 * inv_d[3];
  return 1.0 / (norm * inverse_norm);
}

}  // namespace station::measure

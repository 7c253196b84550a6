// Point normalisation for linear fits: the similarity x -> scale * (x - centroid) that moves the
// centroid to the origin and gives the points a set spread, so that the fit's design matrix is
// well conditioned (R. Hartley, "In defense of the eight-point algorithm", IEEE TPAMI 19(6),
// 1997; Hartley & Zisserman, Multiple View Geometry, 2nd ed., sec. 4.4.4).
#pragma once

#include <cmath>
#include <span>

#include <Eigen/Core>

namespace station::calib {

// How the spread is measured: the mean distance from the centroid (Hartley's choice) or the
// root-mean-square distance (which a least-squares fit's sums need no square root for).
enum class Spread { kMeanDistance, kRms };

template <int D>
struct Normalization {
  using Vector = Eigen::Matrix<double, D, 1>;
  using Matrix = Eigen::Matrix<double, D + 1, D + 1>;

  Vector centroid = Vector::Zero();
  // 1 where the points do not spread (all equal, or none): the similarity is then a translation.
  double scale = 1.0;
  // False where the points had no spread (scale left at 1).
  bool spread = false;

  Vector apply(const Vector& p) const { return scale * (p - centroid); }
  Vector unapply(const Vector& q) const { return centroid + q / scale; }
  // The similarity as a homogeneous matrix.
  Matrix matrix() const {
    Matrix T = Matrix::Identity();
    T.template topLeftCorner<D, D>() *= scale;
    T.template topRightCorner<D, 1>() = -scale * centroid;
    return T;
  }
};

// The normalisation that gives `points` the spread `target` (measured as `spread` says), for
// example sqrt(D) by mean distance for Hartley's DLT.
template <int D>
Normalization<D> normalization(std::span<const Eigen::Matrix<double, D, 1>> points, Spread spread,
                               double target) {
  Normalization<D> out;
  if (points.empty()) return out;
  const auto n = static_cast<double>(points.size());
  for (const auto& p : points) out.centroid += p;
  out.centroid /= n;
  double sum = 0.0;
  if (spread == Spread::kMeanDistance) {
    for (const auto& p : points) sum += (p - out.centroid).norm();
    const double mean_distance = sum / n;
    if (mean_distance > 0.0) {
      out.scale = target / mean_distance;
      out.spread = true;
    }
  } else {
    for (const auto& p : points) sum += (p - out.centroid).squaredNorm();
    if (sum > 0.0) {
      out.scale = target * std::sqrt(n / sum);
      out.spread = true;
    }
  }
  return out;
}

}  // namespace station::calib

// Stripe centre sigmas, the triangulated points' covariance and their error across the section.
#include "measure/point_precision.h"

#include <algorithm>
#include <cmath>
#include <limits>
#include <numbers>

#include <Eigen/Dense>

namespace station::measure {

namespace {

// Depth / focal length at X: the mm across the ray that one pixel is worth there.
double mm_per_px(const calib::Camera& camera, const Eigen::Vector3d& X) {
  const double f = 0.5 * (std::abs(camera.intrinsics.fx) + std::abs(camera.intrinsics.fy));
  return std::abs(camera.pose.to_camera(X).z()) / f;
}

// Chord half-span, in points, of the stripe's local direction.
constexpr int kTangentHalfSpan = 3;

}  // namespace

double stripe_centre_sigma_px(double strength_dn, double width_px,
                              const PrecisionOptions& options) {
  const double speckle2 = options.speckle_px * options.speckle_px;
  if (!(strength_dn > 0.0) || !(width_px > 0.0)) return std::sqrt(speckle2);
  const double noise = options.pixel_noise_dn *
                       std::sqrt(width_px / (2.0 * std::sqrt(std::numbers::pi))) / strength_dn;
  return std::sqrt(speckle2 + noise * noise);
}

double stripe_point_sigma_mm(const calib::Camera& left, const calib::Camera& right,
                             const Eigen::Vector3d& X, const Eigen::Vector3d& tangent,
                             const Eigen::Vector3d& across, double sigma_left_px,
                             double sigma_right_px) {
  const calib::Camera* cameras[2] = {&left, &right};
  const double sigmas[2] = {sigma_left_px, sigma_right_px};
  Eigen::Vector3d m[2];
  double s[2];
  for (int k = 0; k < 2; ++k) {
    const Eigen::Vector3d d = (X - cameras[k]->pose.center()).normalized();
    m[k] = d.cross(tangent).normalized();
    s[k] = sigmas[k] * mm_per_px(*cameras[k], X);
  }
  // dX = [m_L m_R] G^-1 e with G the normals' Gram matrix; along `across`: (G^-1 a) . e, a the
  // normals' components along it.
  const double c = m[0].dot(m[1]);
  const double det = 1.0 - c * c;
  if (!(det > 1e-9)) return std::numeric_limits<double>::infinity();
  const Eigen::Vector2d a(across.dot(m[0]), across.dot(m[1]));
  const Eigen::Vector2d g = Eigen::Matrix2d{{1.0, -c}, {-c, 1.0}} * a / det;
  return std::hypot(g(0) * s[0], g(1) * s[1]);
}

void expected_sigmas(const calib::Camera& left, const calib::Camera& right,
                     std::span<const StripePair> pairs, std::span<const int> kept,
                     std::span<const Eigen::Vector3d> points, const PrecisionOptions& options,
                     std::vector<double>* sigmas_mm) {
  sigmas_mm->clear();
  const int n = static_cast<int>(points.size());
  if (n < 3 || kept.size() != points.size()) return;
  // The profile's plane: the normal is the scatter's least eigenvector.
  Eigen::Vector3d centroid = Eigen::Vector3d::Zero();
  for (const auto& p : points) centroid += p;
  centroid /= n;
  Eigen::Matrix3d scatter = Eigen::Matrix3d::Zero();
  for (const auto& p : points) scatter += (p - centroid) * (p - centroid).transpose();
  const Eigen::SelfAdjointEigenSolver<Eigen::Matrix3d> eig(scatter);
  if (!(eig.eigenvalues()(1) > 0.0)) return;
  const Eigen::Vector3d normal = eig.eigenvectors().col(0);
  for (int k = 0; k < n; ++k) {
    if (kept[k] < 0 || static_cast<size_t>(kept[k]) >= pairs.size()) {
      sigmas_mm->clear();  // the points are not those kept from these pairs
      return;
    }
    const StripePair& pair = pairs[kept[k]];
    const Eigen::Vector3d chord =
        points[std::min(k + kTangentHalfSpan, n - 1)] - points[std::max(k - kTangentHalfSpan, 0)];
    const Eigen::Vector3d across = normal.cross(chord);
    // Without a chord (repeated points) the point gets the largest sigma of the profile.
    const double sigma =
        across.norm() > 0.0
            ? stripe_point_sigma_mm(
                  left, right, points[k], chord.normalized(), across.normalized(),
                  stripe_centre_sigma_px(pair.left_strength_dn, pair.left_width_px, options),
                  stripe_centre_sigma_px(pair.right_strength_dn, pair.right_width_px, options))
            : std::numeric_limits<double>::infinity();
    sigmas_mm->push_back(sigma);
  }
  // Unbounded sigmas (parallel surfaces, no chord) get the profile's largest finite one.
  double largest = 0.0;
  for (double sigma : *sigmas_mm) {
    if (std::isfinite(sigma)) largest = std::max(largest, sigma);
  }
  if (!(largest > 0.0)) {
    sigmas_mm->clear();
    return;
  }
  for (double& sigma : *sigmas_mm) sigma = std::min(sigma, largest);
}

}  // namespace station::measure

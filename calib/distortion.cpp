// The distortion models' table (names, coefficients, solve scales) and the pixel-to-ray inversion.
#include "calib/distortion.h"

#include <iterator>

#include <Eigen/Dense>

#include "core/text.h"

namespace station::calib {

namespace {

// The models' facts; their projections are normalized_to_pixel (distortion.h) and
// pixel_to_normalized (below).
constexpr DistortionModelInfo kModels[] = {
    // The paper's coefficients are ~1e-9 px^-2 and their Jacobian columns ~1e8 times larger than
    // those of the other parameters: solved in units of 1e-6 px^-2, J^T J stays well conditioned.
    {DistortionModel::kPaper, "paper", {"k1", "k2"}, 2, 2, 1e-6},
    {DistortionModel::kBrown, "brown", {"k1", "k2", "p1", "p2", "k3"}, 5, 2, 1.0},
    {DistortionModel::kNone, "none", {}, 0, 0, 1.0},
};

}  // namespace

std::span<const DistortionModelInfo> distortion_models() { return kModels; }

const DistortionModelInfo& distortion_info(DistortionModel model) {
  for (const auto& m : kModels) {
    if (m.model == model) return m;
  }
  return kModels[std::size(kModels) - 1];  // not reached: every model has an entry
}

std::string distortion_model_choices() {
  return choice_list(kModels, &DistortionModelInfo::name);
}

std::string_view to_string(DistortionModel model) { return distortion_info(model).name; }

std::optional<DistortionModel> parse_distortion_model(std::string_view name) {
  for (const auto& m : kModels) {
    if (m.name == name) return m.model;
  }
  return std::nullopt;
}

int distortion_size(DistortionModel model) { return distortion_info(model).size; }

std::vector<std::string> distortion_term_names(DistortionModel model) {
  const DistortionModelInfo& m = distortion_info(model);
  return {m.terms.begin(), m.terms.begin() + m.size};
}

namespace {

// Ideal pixel offsets from the principal point to normalised coordinates (inverse of K).
void offsets_to_normalized(const double* intr, double X, double Y, double* x, double* y) {
  *y = Y / intr[kFy];
  *x = (X - intr[kSkew] * *y) / intr[kFx];
}

}  // namespace

bool pixel_to_normalized(DistortionModel model, const double* intr, const double* dist, double u,
                         double v, double* x, double* y) {
  if (!std::isfinite(u) || !std::isfinite(v)) return false;
  const double a = u - intr[kCx];
  const double b = v - intr[kCy];
  switch (model) {
    case DistortionModel::kNone:
      offsets_to_normalized(intr, a, b, x, y);
      return true;
    case DistortionModel::kPaper: {
      // Closed form: the paper's model maps measured pixels to ideal ones (sec. 2.2).
      const double d2 = a * a + b * b;
      offsets_to_normalized(intr, a * (1.0 + dist[0] * d2), b * (1.0 + dist[1] * d2), x, y);
      return true;
    }
    case DistortionModel::kBrown: {
      // Distorted normalised target, then Newton on the forward model from the undistorted guess.
      double xd = 0.0;
      double yd = 0.0;
      offsets_to_normalized(intr, a, b, &xd, &yd);
      const double k1 = dist[0], k2 = dist[1], p1 = dist[2], p2 = dist[3], k3 = dist[4];
      Eigen::Vector2d p(xd, yd);
      for (int it = 0; it < 100; ++it) {
        const double px = p.x(), py = p.y();
        const double r2 = px * px + py * py;
        const double radial = 1.0 + r2 * (k1 + r2 * (k2 + r2 * k3));
        const double dradial = k1 + r2 * (2.0 * k2 + 3.0 * k3 * r2);  // d radial / d r2
        const Eigen::Vector2d f(px * radial + 2.0 * p1 * px * py + p2 * (r2 + 2.0 * px * px) - xd,
                                py * radial + p1 * (r2 + 2.0 * py * py) + 2.0 * p2 * px * py - yd);
        Eigen::Matrix2d J;
        J(0, 0) = radial + 2.0 * px * px * dradial + 2.0 * p1 * py + 6.0 * p2 * px;
        J(0, 1) = 2.0 * px * py * dradial + 2.0 * p1 * px + 2.0 * p2 * py;
        J(1, 0) = 2.0 * px * py * dradial + 2.0 * p1 * px + 2.0 * p2 * py;
        J(1, 1) = radial + 2.0 * py * py * dradial + 6.0 * p1 * py + 2.0 * p2 * px;
        const double det = J.determinant();
        if (!(std::abs(det) > 1e-12)) return false;
        const Eigen::Vector2d step = J.inverse() * f;
        p -= step;
        if (!p.allFinite()) return false;
        if (step.lpNorm<1>() < 1e-15 * (1.0 + p.lpNorm<1>())) break;
        if (it == 99 && step.lpNorm<1>() > 1e-10) return false;
      }
      // A converged point past the fold of the radial polynomial is not the physical ray.
      const double r2 = p.squaredNorm();
      // d(r radial(r))/dr = 1 + 3 k1 r^2 + 5 k2 r^4 + 7 k3 r^6 must stay positive.
      if (1.0 + r2 * (3.0 * k1 + r2 * (5.0 * k2 + 7.0 * k3 * r2)) <= 0.0) return false;
      *x = p.x();
      *y = p.y();
      return true;
    }
  }
  return false;
}

}  // namespace station::calib

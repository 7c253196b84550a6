// Lens distortion models (paper, brown, none), templated so that Ceres can differentiate them.
#pragma once

#include <array>
#include <cmath>
#include <optional>
#include <span>
#include <string>
#include <string_view>
#include <vector>

#include <ceres/jet.h>

namespace station::calib {

// The three models of DESIGN.md.
//  - kPaper: the seed paper's per-axis first-order radial model (sec. 2.2, with the errata),
//    written in the undistortion direction on pixel offsets from the principal point:
//      x - u0 = (x^ - u0)(1 + k1 d^2),  y - v0 = (y^ - v0)(1 + k2 d^2),
//      d^2 = (x^ - u0)^2 + (y^ - v0)^2, with (x^, y^) the measured pixel.
//  - kBrown: OpenCV's k1 k2 p1 p2 k3 on normalised coordinates, distortion direction, the same
//    numbers as cv::projectPoints.
//  - kNone: a pure pinhole.
enum class DistortionModel { kNone, kPaper, kBrown };

// What the rest of the code knows of a model, one entry per model in distortion.cpp's table: the
// name table of the files and the command line, the refinement (calib/refine.cpp) and the camera
// YAML (calib/camera_yaml.cpp) read it. The projection itself is normalized_to_pixel below and
// its inverse pixel_to_normalized.
struct DistortionModelInfo {
  DistortionModel model;
  std::string_view name;  // in the calibration and rig files and on the command line
  // Names of the model's coefficients in storage order; the first `size` of them exist.
  std::array<std::string_view, 5> terms;
  int size;
  int default_terms;  // the first this many terms are estimated unless the user names others
  // The refinement solves for coefficient / solve_scale, so that the solver and the covariance
  // see the coefficients in units where their Jacobian columns are like the other parameters'.
  double solve_scale;
};

// Every model, in the order the messages list them (paper, brown, none).
std::span<const DistortionModelInfo> distortion_models();
const DistortionModelInfo& distortion_info(DistortionModel model);
// "paper, brown or none": the models' names for messages.
std::string distortion_model_choices();

std::string_view to_string(DistortionModel model);
// Parses a model's name ("none", "paper" or "brown"); nullopt for anything else.
std::optional<DistortionModel> parse_distortion_model(std::string_view name);

// Number of coefficients the model stores: none 0, paper 2 (k1 k2), brown 5 (k1 k2 p1 p2 k3).
int distortion_size(DistortionModel model);
// Names of the model's coefficients in storage order.
std::vector<std::string> distortion_term_names(DistortionModel model);

// Coefficients are stored in a fixed-size array so that a camera is a plain value.
using DistortionCoeffs = std::array<double, 5>;

namespace detail {

template <typename T>
double scalar(const T& v) {
  if constexpr (std::is_same_v<T, double>) {
    return v;
  } else {
    return v.a;
  }
}

}  // namespace detail

// Intrinsic parameter vector layout shared by every model and by the Ceres blocks.
enum IntrinsicIndex { kFx = 0, kFy = 1, kSkew = 2, kCx = 3, kCy = 4, kIntrinsicCount = 5 };

// The paper model's distorted pixel offsets (a, b) from the principal point whose undistortion
// (a, b) -> (a (1 + k1 d^2), b (1 + k2 d^2)), d^2 = a^2 + b^2, gives the ideal offsets (X, Y): by
// Newton's method from the start held in *a, *b. Newton converges quadratically; it runs until
// `settle` steps have been under 1e-13 of the offsets (1: the value has converged; 2: the Jet
// derivative parts have settled as well). False past the fold of the map (its Jacobian no longer
// positive: the model has no physical inverse there) or without convergence.
template <typename T>
bool paper_distorted_offsets(const T& k1, const T& k2, const T& X, const T& Y, int settle, T* a,
                             T* b) {
  int settled = 0;
  for (int it = 0; it < 50 && settled < settle; ++it) {
    const T d2 = *a * *a + *b * *b;
    const T f1 = *a * (T(1.0) + k1 * d2) - X;
    const T f2 = *b * (T(1.0) + k2 * d2) - Y;
    const T j11 = T(1.0) + k1 * (T(3.0) * *a * *a + *b * *b);
    const T j12 = T(2.0) * k1 * *a * *b;
    const T j21 = T(2.0) * k2 * *a * *b;
    const T j22 = T(1.0) + k2 * (*a * *a + T(3.0) * *b * *b);
    const T det = j11 * j22 - j12 * j21;
    if (!(detail::scalar(j11) > 0.0 && detail::scalar(j22) > 0.0 && detail::scalar(det) > 1e-12)) {
      return false;
    }
    const T da = (j22 * f1 - j12 * f2) / det;
    const T db = (j11 * f2 - j21 * f1) / det;
    *a -= da;
    *b -= db;
    const double step = std::abs(detail::scalar(da)) + std::abs(detail::scalar(db));
    const double size = std::abs(detail::scalar(*a)) + std::abs(detail::scalar(*b));
    if (step < 1e-13 * (1.0 + size)) ++settled;
  }
  return settled > 0 && std::isfinite(detail::scalar(*a)) && std::isfinite(detail::scalar(*b));
}

// Ideal normalised coordinates (x, y) on the z = 1 plane to a distorted pixel.
// Returns false where the model cannot be inverted (paper model far outside its valid region).
template <typename T>
bool normalized_to_pixel(DistortionModel model, const T* intr, const T* dist, const T& x,
                         const T& y, T* u, T* v) {
  const T& fx = intr[kFx];
  const T& fy = intr[kFy];
  const T& s = intr[kSkew];
  const T& cx = intr[kCx];
  const T& cy = intr[kCy];
  switch (model) {
    case DistortionModel::kNone:
      *u = fx * x + s * y + cx;
      *v = fy * y + cy;
      return true;
    case DistortionModel::kBrown: {
      const T& k1 = dist[0];
      const T& k2 = dist[1];
      const T& p1 = dist[2];
      const T& p2 = dist[3];
      const T& k3 = dist[4];
      const T r2 = x * x + y * y;
      const T radial = T(1.0) + r2 * (k1 + r2 * (k2 + r2 * k3));
      const T xd = x * radial + T(2.0) * p1 * x * y + p2 * (r2 + T(2.0) * x * x);
      const T yd = y * radial + p1 * (r2 + T(2.0) * y * y) + T(2.0) * p2 * x * y;
      *u = fx * xd + s * yd + cx;
      *v = fy * yd + cy;
      return true;
    }
    case DistortionModel::kPaper: {
      // Ideal pixel offsets from the principal point, then the measured offsets that the
      // undistortion map takes to them, found from the ideal ones.
      const T X = fx * x + s * y;
      const T Y = fy * y;
      T a = X;
      T b = Y;
      if (!paper_distorted_offsets(dist[0], dist[1], X, Y, 2, &a, &b)) return false;
      *u = a + cx;
      *v = b + cy;
      return true;
    }
  }
  return false;
}

// A camera-frame point to a distorted pixel. False for a point at or behind the camera.
template <typename T>
bool camera_to_pixel(DistortionModel model, const T* intr, const T* dist, const T* pc, T* u, T* v) {
  if (!(detail::scalar(pc[2]) > 0.0)) return false;
  const T x = pc[0] / pc[2];
  const T y = pc[1] / pc[2];
  return normalized_to_pixel(model, intr, dist, x, y, u, v);
}

// A distorted pixel to ideal normalised coordinates (the inverse of normalized_to_pixel).
// The paper model is closed form; brown is inverted by Newton's method to full precision
// (OpenCV's fixed-point iteration stops earlier). Returns false if it does not converge.
bool pixel_to_normalized(DistortionModel model, const double* intr, const double* dist, double u,
                         double v, double* x, double* y);

}  // namespace station::calib

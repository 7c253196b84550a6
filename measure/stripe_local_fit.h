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

}  // namespace station::measure

// Expected precision of the triangulated stripe points: each stripe centre's sigma from its
// strength and width, and the point's error along the section's normal from the two rays.
#pragma once

#include <span>
#include <vector>

#include <Eigen/Core>

#include "calib/camera.h"
#include "calib/triangulate.h"
#include "measure/pairing.h"

namespace station::measure {

struct PrecisionOptions {
  // Noise of one pixel of the laser-on frame minus the laser-off frame, 8-bit DN: the stripe
  // options' min_contrast_dn of 15 is five times it (measure/stripe_options.h); 2.5 matches the
  // scatter of the simulator's stripe centres (RenderedAccuracy.ExpectedSigmasMatchTheScatter).
  double pixel_noise_dn = 2.5;
  // The part of a centre's error that no strength or width explains (laser speckle, the
  // surface's grain), px RMS: 0.03 px in the bright middle of the simulator's stripes at speckle
  // contrast 0.1 (RenderedAccuracy.ExpectedSigmasMatchTheScatter).
  double speckle_px = 0.03;
};

// Expected RMS error of a stripe centre across the stripe, px: the Cramer-Rao bound of the
// position of a Gaussian line profile of peak `strength_dn` over the background and 1/e^2 full
// width `width_px` under white pixel noise, noise * sqrt(width / (2 sqrt(pi))) / strength (S. M.
// Kay, "Fundamentals of Statistical Signal Processing: Estimation Theory", 1993, sec. 3.7 for a
// signal's delay; C. Steger, "An unbiased detector of curvilinear structures", IEEE PAMI 20(2),
// 1998, for the detector that reaches it to a small factor), in quadrature with
// options.speckle_px. A point without a strength (0 or less) gets the speckle term alone.
double stripe_centre_sigma_px(double strength_dn, double width_px, const PrecisionOptions& options);

// Expected error (mm) along the unit direction `across` (normal to the stripe's 3D tangent
// `tangent`) of the point X that two stripes give, their centres' sigmas sigma_left_px and
// sigma_right_px across each stripe. Each stripe back-projects to a surface through its camera's
// centre (the ray and the tangent span it); an error of s px across the stripe moves that surface
// by s * depth / f along its normal m = ray x tangent, and X, the surfaces' crossing, moves in the
// plane of the two normals by the least-norm solution of m_L . dX = e_L, m_R . dX = e_R (its move
// along the tangent only slides it along the stripe). So the pairing's weak case is in it: where
// a stripe runs along the epipolar lines the two surfaces are nearly parallel and the error
// large. First order in the errors (R. Hartley, A. Zisserman, "Multiple View Geometry", 2nd ed.,
// 2003, sec. 5.2: the covariance of an estimate from its measurements').
double stripe_point_sigma_mm(const calib::Camera& left, const calib::Camera& right,
                             const Eigen::Vector3d& X, const Eigen::Vector3d& tangent,
                             const Eigen::Vector3d& across, double sigma_left_px,
                             double sigma_right_px);

// Each kept point's expected error (mm) along the section's normal at it, the direction of the
// fits' residuals: the normal in the profile's own plane (its points' least-squares plane) across
// the stripe's local direction (the chord over a few points either side). `points` are the
// profile's points in order and `kept` (parallel to them) the index of each one's pair in `pairs`
// (keep_triangulated's, after any gate that dropped points from both); `sigmas_mm` gets one value
// per point (cleared first; empty when the points do not span a plane or an index is not a pair).
void expected_sigmas(const calib::Camera& left, const calib::Camera& right,
                     std::span<const StripePair> pairs, std::span<const int> kept,
                     std::span<const Eigen::Vector3d> points, const PrecisionOptions& options,
                     std::vector<double>* sigmas_mm);

}  // namespace station::measure

// Circle fit along a known axis direction: the points projected onto the plane normal to it.
#pragma once

#include <optional>
#include <span>

#include <Eigen/Core>

#include "calib/dlt.h"
#include "measure/fit.h"

namespace station::measure {

struct Circle2d {
  Eigen::Vector2d centre = Eigen::Vector2d::Zero();
  double radius = 0.0;
};

// Kasa's algebraic circle: linear least squares on x^2 + y^2 + D x + E y + F = 0 (I. Kasa, "A
// circle fitting procedure and its error analysis", IEEE Trans. Instrum. Meas. 25(1), 1976), on
// centred and scaled coordinates. nullopt for fewer than 3 points or collinear ones.
std::optional<Circle2d> fit_circle_kasa(std::span<const Eigen::Vector2d> points);

// Projects the points along `axis_direction` onto the plane normal to it through their centroid,
// starts from the Kasa circle and minimises the geometric distances |p - c| - r under a robust
// loss (detail::solve_robust, ceres::TinySolver). Diameter 2r, its uncertainty from the 3 x 3
// covariance. Invalid, with the reason, for too few points, collinear points, an arc under
// min_arc_deg or a failed fit. FitOptions::point_sigmas_mm, for kExpected weights, are those of
// all the points in order.
//
// `profile_sizes`, if given, splits the points (in order) into profiles, for the residual weights
// (FitWeights::kResiduals): each point's local noise is then taken from its profile's own
// circle, so that a profile that happens to lie off the common circle (its speckle) does not
// count as noisy and lose weight.
FitResult fit_circle_axis(std::span<const Eigen::Vector3d> points,
                          const Eigen::Vector3d& axis_direction, const FitOptions& options,
                          std::span<const int> profile_sizes = {});

// The same as the circle-axis FitFunction (measure/fit_models.h): all the profiles' points
// together, about options.axis_direction (required).
FitResult fit_circle_axis_profiles(std::span<const calib::Point3List> profiles,
                                   const FitOptions& options);

}  // namespace station::measure

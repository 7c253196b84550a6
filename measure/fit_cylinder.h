// Joint fit of a cylinder's axis and radius to one or more stripe profiles.
#pragma once

#include <span>

#include "calib/dlt.h"
#include "measure/fit.h"

namespace station::measure {

// Minimises the distances |(X - P) x d| - r of all points over the axis (P, d) and the radius.
// The axis is an infinite line, 4 degrees of freedom: it is written in a chart around the start
// axis (rotation R0 taking z onto the start direction, origin c0 on it) as
//   d = R0 Rot(alpha, beta, 0) z,   P = c0 + R0 Rot(alpha, beta, 0) (px, py, 0),
// i.e. a tilt of the direction and a shift normal to it; with r that is 5 parameters, the
// minimal set, smooth around the start.
// Starts: options.axis_direction (and axis_point) when given; otherwise the normal of the largest
// profile's ellipse fit and the two axes its shape implies (leaning by acos(b / a) either way),
// plus the line through the ellipse centres of the first and last profiles when they are apart;
// each through a circle-axis fit, and the solution with the smallest residuals wins. With a
// single profile the lean's sign is not observable and either solution fits.
FitResult fit_cylinder(std::span<const calib::Point3List> profiles, const FitOptions& options);

}  // namespace station::measure

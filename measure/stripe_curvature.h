// Steger's correction of a ridge detector's pull towards the centre of curvature.
#pragma once

#include <span>
#include <utility>
#include <vector>

#include "measure/stripe_local_fit.h"
#include "measure/stripe_polylines.h"

namespace station::measure {

// Smoothing a curved ridge moves its maximum towards the centre of curvature: a thin ring of
// radius R blurred by a Gaussian of variance v peaks at R - v / (2R) (the blurred ring's profile
// goes as exp(-(r - R)^2 / 2v) / sqrt(r)). Here v = sigma^2 + psf^2 + 1/6: the filter, the lens
// and the boxes of the integrated kernel and of the pixel, 1/12 each (the laser sheet's own
// width is a band on the surface, not a blur of the image, and pulls nothing). In a rig that sees
// the laser plane at a grazing angle a few thousandths of a pixel matter (docs/measurement.md),
// so each point is moved back by v * kappa / 2, the curvature taken at the point from a cubic
// fitted to the polyline around it.
//
// `v` is that variance (px^2), `half_window` the points either side in the local fits. The object
// keeps its buffer from call to call.
class CurvatureCorrection {
 public:
  void correct(double v, int half_window, Polylines* lines);

 private:
  std::vector<std::pair<double, double>> shifts_;
};

// A cubic in the chord frame cannot follow a tight circle: the circle's s^4 / (8 R^3) and higher
// terms leak into the fitted c2, which overstates the curvature by 2% at R = 20 px and 28% at
// R = 6 px (6 points either side; the correction then errs by 0.0009 and 0.039 px at v = 1.66
// px^2). So where the curvature is tight (|kappa| above 0.01 / px) the fit is redone on the points
// less the non-cubic part of a circle through them: first the algebraic (Kasa) circle of the
// window, then the circle that the last fit osculates (same point, slope and curvature), a few
// times over. A circle is then followed exactly, a curvature that changes linearly along the
// window still goes to the cubic's own term, and the noise passes as through the cubic. Only
// full, symmetric windows are refined: in a polyline's one-sided end windows, where a stripe that
// curls towards the part's limb bends ever faster, the circle's term is not the one that matters
// (on an ellipse's vertex the refinement there errs more than the cubic).
// `q` is the cubic's fit of point i (fit_slope_and_curvature's, as CurvatureCorrection makes it);
// its c0, c1 and c2 are replaced where the refinement is made, and left alone where it is not.
void refine_on_circle(std::span<const StripePoint> line, int i, int half, LocalQuadratic* q);

}  // namespace station::measure

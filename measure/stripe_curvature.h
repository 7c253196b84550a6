// Steger's correction of a ridge detector's pull towards the centre of curvature.
#pragma once

#include <utility>
#include <vector>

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

}  // namespace station::measure

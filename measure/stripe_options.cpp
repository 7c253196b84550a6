// Validation of the stripe options and the messages of the work caps.
#include "measure/stripe_options.h"

#include <algorithm>
#include <cmath>
#include <sstream>
#include <string>

#include "measure/error.h"

namespace station::measure {

namespace {

void require(bool ok, const char* field, const char* what) {
  if (!ok) throw MeasureError(std::string("stripe option ") + field + " " + what);
}

}  // namespace

void validate(const StripeOptions& o) {
  require(o.width_px > 0.0 && o.width_px < 100.0, "width_px", "must be in (0, 100) px");
  require(o.sigma_px >= 0.0 && o.sigma_px < 50.0, "sigma_px",
          "must be 0 (automatic) or in (0, 50)");
  require(o.psf_sigma_px >= 0.0 && o.psf_sigma_px < 20.0, "psf_sigma_px",
          "must be in [0, 20) px (0: a lens that does not blur)");
  require(o.min_contrast_dn > 0.0, "min_contrast_dn", "must be positive");
  require(o.start_contrast_dn >= o.min_contrast_dn, "start_contrast_dn",
          "must be at least min_contrast_dn");
  require(o.bit_depth == 0 || (o.bit_depth >= 8 && o.bit_depth <= 16), "bit_depth",
          "must be 0 (from each frame) or 8 to 16 bits");
  require(o.saturation_dn >= 0.0, "saturation_dn", "must be 0 (from the image depth) or positive");
  require(o.roi.width >= 0 && o.roi.height >= 0, "roi", "must have a non-negative size");
  require(o.min_length_px >= 0.0, "min_length_px", "must not be negative");
  require(o.max_polylines >= 1, "max_polylines", "must be at least 1");
  require(o.max_gap_px >= 0.0 && o.max_gap_px <= 100.0, "max_gap_px", "must be in [0, 100] px");
  require(o.max_join_angle_deg >= 0.0 && o.max_join_angle_deg <= 90.0, "max_join_angle_deg",
          "must be in [0, 90]");
  require(o.smooth_half_window >= 2, "smooth_half_window", "must be at least 2");
  require(o.max_smooth_residual_px > 0.0, "max_smooth_residual_px", "must be positive");
  require(o.trim_ends_px >= 0.0, "trim_ends_px", "must not be negative");
  require(o.max_step_px > 0.0, "max_step_px", "must be positive");
  require(o.max_skip >= 0, "max_skip", "must not be negative");
  require(o.max_candidates >= 1, "max_candidates", "must be at least 1");
  require(o.max_linked_polylines >= 1, "max_linked_polylines", "must be at least 1");
  require(o.max_join_candidates >= 0, "max_join_candidates", "must not be negative");
}

double steger_sigma_px(const StripeOptions& o) {
  return o.sigma_px > 0.0 ? o.sigma_px : std::max(o.width_px / (2.0 * std::sqrt(3.0)), 1.0);
}

double ridge_blur_variance_px2(const StripeOptions& o) {
  const double sigma = steger_sigma_px(o);
  return sigma * sigma + o.psf_sigma_px * o.psf_sigma_px + 1.0 / 6.0;
}

void check_candidates(const StripeOptions& options, int candidates, double searched_fraction) {
  if (candidates <= options.max_candidates) return;
  std::ostringstream os;
  os << "stripe: " << candidates << " line candidates";
  if (searched_fraction < 1.0) {
    os << " in the first " << std::max(1, static_cast<int>(std::lround(100.0 * searched_fraction)))
       << "% of the lit area";
  }
  os << ", more than max_candidates " << options.max_candidates
     << ": the frame is lit all over or is noise; check the laser-off frame, the exposure and "
        "bit_depth, or raise max_candidates";
  throw MeasureError(os.str());
}

void check_linked_polylines(const StripeOptions& options, int polylines, bool stopped_early) {
  if (polylines <= options.max_linked_polylines) return;
  std::ostringstream os;
  if (stopped_early) {
    os << "stripe: more than max_linked_polylines " << options.max_linked_polylines
       << " linked polylines (linking stopped there)";
  } else {
    os << "stripe: " << polylines << " linked polylines, more than max_linked_polylines "
       << options.max_linked_polylines;
  }
  os << ": the frame is noise or full of short streaks rather than one stripe; check the "
        "laser-off frame, the exposure and bit_depth, or raise max_linked_polylines";
  throw MeasureError(os.str());
}

}  // namespace station::measure

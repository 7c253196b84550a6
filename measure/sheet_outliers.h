// Stereo points off the calibrated laser sheet: a reflection paired by accident, dropped.
#pragma once

#include <limits>
#include <string>
#include <vector>

#include "calib/dlt.h"
#include "calib/laser_plane.h"

namespace station::measure {

// The outlier gate against the calibrated laser plane (PipelineOptions::laser_plane; without it
// the gate is off). Every stereo point of a profile lies in the sheet, within the stripe noise's
// scatter of it; a point further than the limit is one whose left and right stripe points are
// not the same spot of the sheet (a reflection or a glint seen by one camera, paired with the
// other camera's true stripe along the epipolar line), and is dropped before the fit. Limit:
// max(max_distance_factor x the stripe noise's scatter, min_distance_mm) (the scatter as for the
// plausibility gates: gates.stripe_noise_px x mm per px at the points). docs/measurement.md
// ("Outliers off the laser sheet") has the figures behind the defaults.
struct SheetOutlierOptions {
  // Normal points reach 3.1 times the scatter (the furthest of 302 on the paper rig's render,
  // tests/measure/test_sheet_outliers.cpp); a reflection paired by accident lands mm off. 0 is
  // off.
  double max_distance_factor = 10.0;
  // The floor: the calibrated plane's own error (its sigma_offset_mm and its tilt over a part's
  // width, 0.01 mm and 0.01 degrees over 100 mm give about 0.02 mm) and a real fan's bow.
  double min_distance_mm = 0.1;
  // More than this share of a profile's points off the plane: it is not one reflection but the
  // sheet that is elsewhere (the rig or the laser moved): the result is invalid.
  double max_off_fraction = 0.5;
};

// Throws MeasureError naming the field (sheet_outliers.<name>) for an option out of range.
void validate(const SheetOutlierOptions& options);

// What the gate did to one profile.
struct SheetOutlierStats {
  static constexpr double kNaN = std::numeric_limits<double>::quiet_NaN();
  int points = 0;                    // before the gate
  int off_sheet = 0;                 // dropped
  double limit_mm = kNaN;            // the distance limit applied
  double max_distance_mm = kNaN;     // the furthest point's distance, dropped or not
  double median_distance_mm = kNaN;  // over all the points, dropped or not
  double off_fraction() const { return points > 0 ? double(off_sheet) / points : 0.0; }
};

// The limit, mm, for points whose stripe noise's scatter is scatter_mm.
double sheet_outlier_limit_mm(const SheetOutlierOptions& options, double scatter_mm);

// Removes from `points` (world mm) those further than limit_mm from `plane`, keeping the order of
// the rest, and the same entries from `parallel` (a value per point, such as the index of each
// point's stereo pair, keep_triangulated's `kept`) when it is given and as long as `points`.
SheetOutlierStats drop_off_sheet(const calib::LaserPlane& plane, double limit_mm,
                                 calib::Point3List* points, std::vector<int>* parallel = nullptr);

// The reason of an invalid result when stats.off_fraction() exceeds options.max_off_fraction
// (empty otherwise): it names the laser plane, the distances and the fix.
std::string off_sheet_reason(const SheetOutlierStats& stats, const SheetOutlierOptions& options);

}  // namespace station::measure

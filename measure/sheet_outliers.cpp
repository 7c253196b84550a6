// Stereo points off the calibrated laser sheet, dropped (measure/sheet_outliers.h).
#include "measure/sheet_outliers.h"

#include <algorithm>
#include <cmath>
#include <cstdio>
#include <vector>

#include "measure/error.h"
#include "measure/keep_points.h"

namespace station::measure {

namespace {

std::string fixed(double v, int decimals) {
  char buf[64];
  std::snprintf(buf, sizeof buf, "%.*f", decimals, v);
  return buf;
}

}  // namespace

void validate(const SheetOutlierOptions& o) {
  auto fail = [](const char* field, const char* what) {
    throw MeasureError(std::string("sheet_outliers option ") + field + " " + what);
  };
  if (!(o.max_distance_factor >= 0.0 && std::isfinite(o.max_distance_factor))) {
    fail("max_distance_factor", "must be 0 (off) or positive");
  }
  if (!(o.min_distance_mm >= 0.0 && std::isfinite(o.min_distance_mm))) {
    fail("min_distance_mm", "must be a non-negative number of mm");
  }
  if (!(o.max_off_fraction > 0.0 && o.max_off_fraction <= 1.0)) {
    fail("max_off_fraction", "must be in (0, 1] (1: never invalid, only the points dropped)");
  }
}

double sheet_outlier_limit_mm(const SheetOutlierOptions& options, double scatter_mm) {
  return std::max(options.max_distance_factor * scatter_mm, options.min_distance_mm);
}

SheetOutlierStats drop_off_sheet(const calib::LaserPlane& plane, double limit_mm,
                                 calib::Point3List* points, std::vector<int>* parallel) {
  SheetOutlierStats s;
  s.points = static_cast<int>(points->size());
  s.limit_mm = limit_mm;
  if (points->empty()) return s;
  calib::LaserPlane unit = plane;
  unit.normal.normalize();
  std::vector<double> distance;
  distance.reserve(points->size());
  for (const Eigen::Vector3d& p : *points) distance.push_back(std::abs(unit.signed_distance(p)));
  s.max_distance_mm = *std::max_element(distance.begin(), distance.end());
  s.off_sheet = static_cast<int>(keep_points(
      points, [&](size_t k) { return distance[k] <= limit_mm; }, parallel));
  auto mid = distance.begin() + static_cast<std::ptrdiff_t>(distance.size() / 2);
  std::nth_element(distance.begin(), mid, distance.end());
  s.median_distance_mm = *mid;
  return s;
}

std::string off_sheet_reason(const SheetOutlierStats& s, const SheetOutlierOptions& options) {
  if (!(s.off_fraction() > options.max_off_fraction)) return {};
  return "the points are off the calibrated laser plane: " + std::to_string(s.off_sheet) + " of " +
         std::to_string(s.points) + " stereo points (" + fixed(100.0 * s.off_fraction(), 0) +
         "%) lie further than " + fixed(s.limit_mm, 3) + " mm from it (median distance " +
         fixed(s.median_distance_mm, 3) + " mm, largest " + fixed(s.max_distance_mm, 3) +
         " mm), more than sheet_outliers.max_off_fraction " +
         fixed(100.0 * options.max_off_fraction, 0) +
         "%: the rig or the laser has moved since the laser plane was calibrated; recalibrate "
         "it (stationctl calibrate --laser)";
}

}  // namespace station::measure

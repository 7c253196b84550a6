// Leave-one-out cross-validation of a calibration: how well it predicts points it has not seen.
#pragma once

#include <vector>

#include "calib/refine.h"
#include "calib/stereo.h"

namespace station::calib {

struct LeaveOneOut {
  // Per point: the reprojection error (px) of the point in each camera when that point was left
  // out of the calibration, and for a pair, the 3D error (mm) of the point triangulated from its
  // two pixels with those calibrations. NaN where a point could not be predicted.
  std::vector<std::vector<double>> error_px;  // [camera][point]
  std::vector<double> error_mm;               // stereo only
  std::vector<double> rms_px;                 // per camera
  double rms_mm = 0.0;                        // stereo only
  double max_mm = 0.0;
  int failed = 0;  // calibrations that failed without the point (counted, not fatal)
};

// One calibration per point (n calibrations in all, of each camera). The same options as the
// calibration itself.
LeaveOneOut leave_one_out(const Point3List& world, const std::vector<Point2List>& image,
                          ImageSize image_size, const RefineOptions& options);

}  // namespace station::calib

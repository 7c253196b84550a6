// Calibration results as stationctl prints them: one JSON object, or a readable report.
#pragma once

#include <optional>
#include <ostream>
#include <string>
#include <vector>

#include <nlohmann/json_fwd.hpp>

#include "calib/cross_validation.h"
#include "calib/refine.h"
#include "calib/stereo.h"

namespace station::daemon {

// Everything a report says about one calibration run.
struct CalibrationReport {
  std::string points_file;
  std::vector<int> line_numbers;  // CSV line (or target point id) of each point
  std::string point_key = "line";  // what line_numbers hold: "line" (CSV) or "id" (images)
  calib::RefineOptions options;
  std::vector<calib::CameraCalibration> cameras;  // "camera", or "left" and "right"
  std::optional<calib::RigGeometry> rig;          // for a stereo pair
  double epipolar_rms_px = 0.0;
  std::string target_id;
  std::string saved_to;  // the calibration file written, empty if none
  std::optional<calib::LeaveOneOut> loo;  // with --loo
};

// The --json form: {"cameras": [...], "stereo": {...}} (stereo only for a pair), plus the inputs.
// NaN (an unavailable standard deviation) becomes null.
nlohmann::ordered_json calibration_json(const CalibrationReport& report);

// The text form: every parameter with its standard deviation, the residuals, the outliers and
// the rig, in the spirit of mrcal's tools.
void print_calibration_text(std::ostream& out, const CalibrationReport& report);

// Things the operator should act on (unknown image size, outliers), one sentence each, for
// stderr in text mode.
std::vector<std::string> calibration_notes(const CalibrationReport& report);

// A double for JSON: null where it is NaN or infinite, since JSON has no such numbers.
nlohmann::ordered_json json_number(double value);

}  // namespace station::daemon

// What stationctl writes: calibration results (one JSON object, or a readable report), overlay
// images, and the checks that no output lands on an input or on another output.
#pragma once

#include <optional>
#include <ostream>
#include <string>
#include <vector>

#include <nlohmann/json_fwd.hpp>
#include <opencv2/core/mat.hpp>

#include "calib/cross_validation.h"
#include "calib/laser_plane.h"
#include "calib/model_selection.h"
#include "calib/refine.h"
#include "calib/stereo.h"
#include "calib/world_frame.h"

namespace station::daemon {

// The laser plane of `stationctl calibrate --laser`: the estimate and what led to it.
struct LaserPlaneReport {
  calib::LaserPlaneEstimate estimate;
  std::string images;  // the laser-on images, "L_ON R_ON"
  int left_stripe_points = 0;
  int right_stripe_points = 0;
  int pairs = 0;            // stereo pairs of stripe points
  double max_rms_mm = 0.0;  // the RMS the stripe noise allows (calib::LaserPlaneOptions)
  // --laser-cylinder: the part's diameter given, and the ellipse fit's of the stripe points.
  std::optional<double> cylinder_mm;
  double fitted_diameter_mm = 0.0;
  double fitted_uncertainty_mm = 0.0;
};

// Everything a report says about one calibration run.
struct CalibrationReport {
  std::string points_file;
  std::vector<int> line_numbers;   // CSV line (or target point id) of each point
  std::string point_key = "line";  // what line_numbers hold: "line" (CSV) or "id" (images)
  calib::RefineOptions options;
  std::vector<calib::CameraCalibration> cameras;  // "camera", or "left" and "right"
  std::optional<calib::RigGeometry> rig;          // for a stereo pair
  double epipolar_rms_px = 0.0;
  // The cameras' poses map this frame's calibration frame; centres are reported in the user's.
  calib::WorldFrame world_frame;
  std::string target_id;
  std::string saved_to;                   // the calibration file written, empty if none
  std::optional<calib::LeaveOneOut> loo;  // with --loo
  // With --model auto: every candidate's scores and the one chosen (`options` holds its model).
  std::optional<calib::ModelSelection> model_selection;
  std::optional<LaserPlaneReport> laser_plane;  // with --laser
};

// The --json form: {"cameras": [...], "stereo": {...}} (stereo only for a pair), the world frame
// ("world_frame": "right-handed" or "left-handed", "world_mirror_axis": "z" or null), with --model
// auto "model_selection": {"candidates": [...], "chosen": {...}, "rule": "..."}, with --laser
// "laser_plane": {"point", "normal", "sigma_offset_mm", "sigma_tilt_deg", "rms_mm", "points",
// "dropped", "source", "baseline_angle_deg", ...}, plus the inputs.
// NaN (an unavailable standard deviation) becomes null.
nlohmann::ordered_json calibration_json(const CalibrationReport& report);

// The text form: every parameter with its standard deviation, the residuals, the outliers and
// the rig, in the spirit of mrcal's tools; with --model auto first the table of the candidates.
void print_calibration_text(std::ostream& out, const CalibrationReport& report);

// Things the operator should act on (unknown image size, outliers), one sentence each, for
// stderr in text mode.
std::vector<std::string> calibration_notes(const CalibrationReport& report);

// A double for JSON: null where it is NaN or infinite, since JSON has no such numbers.
nlohmann::ordered_json json_number(double value);

// A file that a command reads or writes, as the user named it.
struct FileUse {
  std::string option;  // "--out", "--images"
  std::string given;   // the option's value: the file, or the directory for --report, --overlay
  std::string path;    // the file itself: `given`, or a file in it ("DIR/left_overlay.png")
};

// Refuses, before any work, an output that names one of the inputs or another output. Throws
// UsageError naming both options and their values, e.g. "--out 'left.png' is the file given to
// --images 'left.png': writing it would destroy that input; give --out another path".
void check_outputs(const std::vector<FileUse>& inputs, const std::vector<FileUse>& outputs);

// Refuses, before any work, an output file (--out) that cannot be saved: a path that is a
// directory or another file that is not regular (a link is not followed), or whose directory does
// not exist. Throws UsageError naming the option.
void check_output_file(const std::string& option, const std::string& path);

// Writes `image` as a PNG file atomically (temporary, rename), creating its directory if needed:
// a symbolic link planted at the name is refused, never followed, and a reader never sees half a
// file. Throws calib::CalibError naming `what` and the path.
void write_png(const std::string& path, const cv::Mat& image, const std::string& what);

// A new directory of this user only (mode 0700), <temporary directory>/<prefix>-XXXXXX, for
// files that have no place given by the user. Throws calib::CalibError if it cannot be made.
std::string make_private_temp_dir(const std::string& prefix);

}  // namespace station::daemon

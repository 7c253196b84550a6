// The calibration file: YAML written with cv::FileStorage, saved atomically (docs/calibration.md).
#pragma once

#include <optional>
#include <string>
#include <vector>

#include "calib/camera.h"
#include "calib/camera_covariance.h"
#include "calib/laser_plane.h"
#include "calib/refine.h"
#include "calib/stereo.h"
#include "calib/world_frame.h"

namespace station::calib {

// One camera as the file stores it: the model plus how well it was estimated.
struct CameraRecord {
  Camera camera;  // name, image size, intrinsics, distortion model and coefficients, R, t
  ParameterStd std;
  double rms_px = 0.0;
  int n_points = 0;
  // The joint covariance of the camera's parameters (calib/camera_covariance.h has the order),
  // when the calibration computed it; files without it load as before, and the measurement's
  // uncertainty then has no share of this camera's calibration.
  std::optional<CameraCovariance> covariance;
};

struct CalibrationData {
  std::vector<CameraRecord> cameras;  // one (a single camera) or two ("left", "right")
  // Present when there are two cameras: the right camera relative to the left.
  std::optional<RigGeometry> rig;
  double epipolar_rms_px = 0.0;
  // The laser sheet's plane in the world frame (the cameras' calibration frame), when it was
  // calibrated (`stationctl calibrate --laser`); files without it load as before.
  std::optional<LaserPlane> laser_plane;
  // The frame the cameras' poses map: the user's (right-handed), or the mirror of a left-handed
  // user frame (calib/world_frame.h). Triangulated points go back through world_frame.
  WorldFrame world_frame;
  std::string target_id;
  std::string created;           // ISO 8601 UTC, set by save_calibration if empty
  std::string software_version;  // set by save_calibration if empty

  // The camera with that name; nullptr if absent.
  const CameraRecord* find(const std::string& name) const;
};

CameraRecord make_record(const CameraCalibration& c);
CalibrationData make_calibration_data(const CameraCalibration& c, const std::string& target_id);
CalibrationData make_calibration_data(const StereoCalibration& s, const std::string& target_id);

// Writes the file atomically: a temporary file in the same directory, fsync, the previous file
// (if any) kept as `<path>.bak`, rename over `path`, fsync of the directory.
// Throws CalibError naming the path on any I/O failure; the old file is then left untouched.
void save_calibration(const std::string& path, const CalibrationData& data);

// Reads and validates every field. Throws CalibError naming the file and the field for a missing
// file, bad YAML, a missing field, a wrong type or size, a non-finite number, an R that is not a
// rotation, an unknown distortion model, a non-positive focal length or image size, a world_frame
// that is neither right-handed nor left-handed, a mirror axis that is not x, y or z, and in the
// optional laser_plane a non-finite point or normal, a normal that is not unit (1e-6), a negative
// standard deviation or RMS, fewer than 3 points or an unknown source, and in a camera's optional
// covariance a matrix that is not 16x16, not finite, not symmetric (1e-6 of the root of its
// diagonal entries' product) or with a negative diagonal entry.
CalibrationData load_calibration(const std::string& path);

}  // namespace station::calib

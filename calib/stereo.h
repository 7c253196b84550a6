// A stereo rig: two cameras calibrated in one world frame (paper sec. 3), its relative pose and
// how well it satisfies the epipolar constraint.
#pragma once

#include <Eigen/Core>

#include "calib/camera.h"
#include "calib/refine.h"

namespace station::calib {

struct RigGeometry {
  // Right camera relative to the left: X_right = R X_left + t (mm).
  Eigen::Matrix3d R = Eigen::Matrix3d::Identity();
  Eigen::Vector3d t = Eigen::Vector3d::Zero();
  double baseline_mm = 0.0;
  // Angle between the optical axes, degrees.
  double convergence_deg = 0.0;
};

RigGeometry rig_geometry(const Camera& left, const Camera& right);

// Fundamental matrix between ideal (undistorted) pixels: xR^T F xL = 0.
Eigen::Matrix3d fundamental_matrix(const Camera& left, const Camera& right);

// RMS distance (px) of undistorted point pairs to each other's epipolar lines, over both images.
// Points that cannot be undistorted are skipped; NaN if none is left.
double epipolar_rms_px(const Camera& left, const Camera& right, const Point2List& left_px,
                       const Point2List& right_px);

struct StereoCalibration {
  CameraCalibration left;
  CameraCalibration right;
  RigGeometry geometry;
  double epipolar_rms_px = 0.0;
};

// Calibrates both cameras against the same target points and reports the rig.
StereoCalibration calibrate_stereo(const Point3List& world, const Point2List& left_px,
                                   const Point2List& right_px, ImageSize left_size,
                                   ImageSize right_size, const RefineOptions& options);

}  // namespace station::calib

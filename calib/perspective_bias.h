// Perspective bias of imaged circle centres (Heikkila 2000) and its correction for dot targets.
#pragma once

#include <optional>
#include <vector>

#include <Eigen/Core>

#include "calib/camera.h"
#include "calib/target.h"

namespace station::calib {

struct DetectionResult;

// The image of a circle is an ellipse (a distorted one through a real lens) whose centre is not
// the image of the circle's centre: Heikkila, "Geometric camera calibration using circular
// control points", IEEE TPAMI 22(10), 2000. The dot detector measures the area centroid
// of the imaged dot (a grey-level moment), so the bias of a dot is the area centroid of its
// outline, projected through the full camera model, minus the projection of its centre.
//
// The bias grows with the square of the dot's image radius and with the tilt of the plane: about
// 0.02 to 0.05 px for the paper's 8 mm dots at 600 mm. It is removed after a first calibration
// from the uncorrected centres, and the camera is calibrated again from the corrected ones
// (calibrate_from_images does detect -> calibrate -> correct -> recalibrate until the correction
// settles).

// Number of outline samples: the polygon's area centroid then differs from the curve's by less
// than 1e-6 px for dots of up to 100 px.
inline constexpr int kCircleOutlineSamples = 720;

// The boundary of the circle of `radius_mm` centred on `centre` in `plane`, projected through
// camera.project at `samples` equally spaced angles. nullopt if a sample does not project.
std::optional<std::vector<Eigen::Vector2d>> project_circle(const Camera& camera,
                                                           const TargetPlane& plane,
                                                           const Eigen::Vector3d& centre,
                                                           double radius_mm,
                                                           int samples = kCircleOutlineSamples);

// Area centroid of a simple polygon (cv::moments on the outline). nullopt if its area is zero.
std::optional<Eigen::Vector2d> polygon_centroid(const std::vector<Eigen::Vector2d>& polygon);

// Bias of the area-centroid estimate of the dot of `diameter_mm` centred on `centre` in `plane`:
// centroid(projected outline) - project(centre), px. nullopt if the dot does not project.
std::optional<Eigen::Vector2d> dot_centre_bias(const Camera& camera, const TargetPlane& plane,
                                               const Eigen::Vector3d& centre, double diameter_mm);

// Sets image_px = measured_px - bias for every point of a dot detection, from its measured
// centres (so that it can be called again with a better camera) and marks it corrected.
// Returns the largest |bias| applied, px. Throws CalibError if the target is not a dot target or
// a dot does not project through the camera.
double correct_perspective_bias(DetectionResult& detection, const Target& target,
                                const Camera& camera);

}  // namespace station::calib

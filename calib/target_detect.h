// Finding the calibration target in an image: the result type, grid identification (which image
// point is which target point), failure reports with an overlay, and calibration from images.
#pragma once

#include <string>
#include <vector>

#include <Eigen/Core>
#include <opencv2/core.hpp>

#include "calib/camera.h"
#include "calib/detect_corners.h"
#include "calib/detect_dots.h"
#include "calib/dlt.h"
#include "calib/error.h"
#include "calib/refine.h"
#include "calib/stereo.h"
#include "calib/target.h"

namespace station::calib {

// One identified target point.
struct DetectedPoint {
  int id = -1;  // index into Target::points()
  // The position to calibrate with, px (OpenCV convention: pixel (x, y) is centred on (x, y)).
  // For dots it is measured_px until correct_perspective_bias changes it.
  Eigen::Vector2d image_px = Eigen::Vector2d::Zero();
  Eigen::Vector2d measured_px = Eigen::Vector2d::Zero();  // what the detector measured
  int plane = -1;                                         // index into Target::planes
  int row = -1;
  int column = -1;
};

// How the grids are identified. The paper (sec. 4.1) leaves it open; this is the product's method:
//  1. Lattice growing: from a seed feature with two opposite neighbour pairs (that span the
//     lattice, not a sublattice), step along the lattice, predicting each next site with a
//     homography fitted to the labelled sites around it and accepting the nearest feature within
//     `lattice_tolerance` of the local spacing. The fold between the planes bends the lattice,
//     so each plane grows as its own connected grid. Of the best few seeds, the largest grid
//     wins, so that one seed that happens to look regular across the fold does no harm.
//  2. Pieces of one grid cut apart by a hidden row are joined when a homography of the larger
//     piece maps the smaller one onto free lattice sites; lone features join the same way.
//  3. Labelling: the largest grids are assigned to the planes, each in the 8 orientations of the
//     square lattice and every offset that fits the plane's rows and columns. Every combination
//     is scored by the reprojection RMS of a normalised DLT (calib/dlt.h) over all its points,
//     after setting aside the few that miss by more than max(outlier_min_px, outlier_factor x
//     median); a labelling that needs a mirror-image camera (det M < 0) is rejected. The best
//     one must beat every labelling that gives some feature another id by `ambiguity_ratio`,
//     after a non-linear fit with two radial terms when the DLT alone cannot tell (a strong
//     lens), or the target is ambiguous: a symmetric target, a grid offset that the visible
//     points do not fix, or the end columns of both planes hidden (a shift along the fold).
struct GridOptions {
  // Fraction of the local spacing. On the paper rig a homography from the neighbours predicts a
  // site to 0.001-0.005 of a step; the strays that joined across the fold with a looser bound
  // (features of the other plane, clutter) were 0.08-0.1 off.
  double lattice_tolerance = 0.08;
  double ambiguity_ratio = 3.0;  // runner-up RMS / best RMS needed to accept the best
  double min_coverage = 0.8;     // fraction of the target's points that must be found
  // Identified points whose DLT residual exceeds max(outlier_min_px, outlier_factor x median)
  // are dropped (clutter that took the site of a missing feature).
  double outlier_min_px = 1.0;
  double outlier_factor = 6.0;
  int max_components = 3;  // largest lattice components tried against the planes
};

struct DetectOptions {
  DotOptions dots;
  CornerOptions corners;
  GridOptions grid;
};

enum class DetectionFailure {
  kNone,
  kEmptyImage,  // no pixels, or an unsupported pixel type
  kNoTarget,    // no grid of features at all
  kIncomplete,  // a grid, but fewer than min_coverage of the points, or not on two planes
  kAmbiguous,   // more than one labelling explains the image equally well
};
std::string_view to_string(DetectionFailure failure);

struct DetectionDiagnostics {
  DetectionFailure failure = DetectionFailure::kNone;
  int candidates = 0;                // features that passed the detector's shape tests
  std::vector<int> component_sizes;  // lattice components, largest first
  int labellings_tried = 0;
  double best_rms_px = 0.0;         // DLT reprojection RMS of the labelling kept
  double runner_up_rms_px = 0.0;    // of the best labelling that disagrees with it (0: none)
  bool refined_comparison = false;  // labellings compared after a non-linear fit
  int outliers_dropped = 0;
  double coverage = 0.0;  // identified points / target points
  std::string summary;    // one line for logs and the overlay
};

struct DetectionResult {
  TargetFeature feature = TargetFeature::kDots;
  ImageSize image_size;
  std::vector<DetectedPoint> points;  // sorted by id
  // Every feature that passed the detector's tests, and its lattice component (-1: none).
  std::vector<Eigen::Vector2d> candidates_px;
  std::vector<int> candidate_component;
  bool bias_corrected = false;  // image_px of dots corrected (calib/perspective_bias.h)
  DetectionDiagnostics diagnostics;

  const DetectedPoint* find(int id) const;
  // The target points and image positions of the identified points, in the same order.
  Point3List world(const Target& target) const;
  Point2List image() const;
};

// A detection failure: a CalibError whose message says what was wrong (no target, too few
// points, ambiguous), with an overlay of what was found that the caller can write.
class TargetDetectionError : public CalibError {
 public:
  TargetDetectionError(DetectionFailure failure, const std::string& message,
                       DetectionResult partial, cv::Mat overlay);
  DetectionFailure failure() const { return failure_; }
  const DetectionResult& partial() const { return partial_; }
  const cv::Mat& overlay() const { return overlay_; }  // BGR, empty for an empty image

 private:
  DetectionFailure failure_;
  DetectionResult partial_;
  cv::Mat overlay_;
};

// Finds the target's features (dots or corners, per target.feature) in an 8- or 16-bit grey or
// BGR image, identifies them and returns them sorted by id, uncorrected. Throws
// TargetDetectionError for an empty image, no target, fewer than min_coverage of the points or
// an ambiguous labelling.
DetectionResult detect_target(const cv::Mat& image, const Target& target,
                              const DetectOptions& options = {});

// Step 2 alone, on feature positions from any detector: lattice growing and labelling. Throws
// TargetDetectionError (without an overlay) like detect_target.
DetectionResult identify_target_points(const std::vector<Eigen::Vector2d>& features_px,
                                       const Target& target, ImageSize image_size,
                                       const GridOptions& options = {});

// A BGR copy of the image with the candidates (grey rings), the identified points (a cross per
// plane colour, with the id), the residual vectors scaled by `residual_scale` (red, one per
// entry of `residuals_px`, in detection.points order; empty for none) and the summary line.
cv::Mat draw_detection_overlay(const cv::Mat& image, const DetectionResult& detection,
                               const Point2List& residuals_px = {}, double residual_scale = 100.0);
// The same, with residuals of a calibrated camera: project(target point) - image_px.
cv::Mat draw_detection_overlay(const cv::Mat& image, const DetectionResult& detection,
                               const Target& target, const Camera& camera,
                               double residual_scale = 100.0);

// Reads an image file as it is stored (8- or 16-bit, grey or colour). Throws CalibError naming
// the path if it cannot be read.
cv::Mat load_target_image(const std::string& path);
// Writes an image (an overlay) as PNG. Throws CalibError naming the path on failure.
void save_overlay(const std::string& path, const cv::Mat& overlay);

// One camera from one image: detect, calibrate, and for dots correct the centres' perspective
// bias with that camera and calibrate again until the correction settles.
struct ImageCalibration {
  CameraCalibration calibration;
  DetectionResult detection;  // image_px as used for the final calibration
  int bias_iterations = 0;    // recalibrations after the first
  double max_bias_px = 0.0;   // largest perspective correction applied
};
ImageCalibration calibrate_from_image(const cv::Mat& image, const Target& target,
                                      const RefineOptions& options,
                                      const DetectOptions& detect = {},
                                      const std::string& name = "camera");

// Both cameras from one image each (paper sec. 4.1): detect in both, keep the points found in
// both, calibrate the rig (calib/stereo.h), correct the dots' perspective bias and recalibrate.
struct StereoImageCalibration {
  StereoCalibration stereo;
  DetectionResult left;  // image_px as used for the final calibration
  DetectionResult right;
  std::vector<int> ids;  // target point ids used, found in both images
  int bias_iterations = 0;
  double max_bias_px = 0.0;
};
// Detection errors name the camera ("left image: ...") and carry its overlay.
StereoImageCalibration calibrate_from_images(const cv::Mat& left, const cv::Mat& right,
                                             const Target& target, const RefineOptions& options,
                                             const DetectOptions& detect = {});

}  // namespace station::calib

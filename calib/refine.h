// Non-linear refinement of one camera by reprojection error (paper sec. 2.3, done with Ceres).
#pragma once

#include <optional>
#include <string>
#include <vector>

#include <Eigen/Core>

#include "calib/camera.h"
#include "calib/camera_covariance.h"
#include "calib/dlt.h"
#include "calib/world_frame.h"

namespace station::calib {

enum class LossKind { kNone, kHuber, kCauchy };
std::optional<LossKind> parse_loss(std::string_view name);
std::string_view to_string(LossKind loss);

struct RefineOptions {
  DistortionModel model = DistortionModel::kBrown;
  // Distortion terms to estimate, by name (k1 k2 for paper; any of k1 k2 p1 p2 k3 for brown).
  // The others stay at zero.
  std::vector<std::string> terms = {"k1", "k2"};
  bool fix_skew = false;             // skew = 0
  bool equal_focal = false;          // fy = fx
  bool fix_principal_point = false;  // cx, cy stay at their start values
  LossKind loss = LossKind::kNone;
  double loss_scale_px = 1.0;  // where the robust loss starts to bend, in pixels
  int max_iterations = 200;
  double outlier_sigma = 3.0;  // residuals past this many robust RMS are reported as outliers
  DltMethod dlt = DltMethod::kNormalized;
};

// The distortion terms estimated unless the user names others: k1 k2, none for the `none` model.
std::vector<std::string> default_terms(DistortionModel model);

// Throws CalibError if a term is unknown for the model or given twice.
void validate_options(const RefineOptions& options);

// Standard deviations of the estimated parameters (zero for a fixed one). NaN where the
// covariance could not be computed (rank-deficient problem).
struct ParameterStd {
  double fx = 0, fy = 0, skew = 0, cx = 0, cy = 0;
  DistortionCoeffs dist{};
  Eigen::Vector3d rotation = Eigen::Vector3d::Zero();  // angle-axis, rad
  Eigen::Vector3d t = Eigen::Vector3d::Zero();         // mm
};

struct CameraCalibration {
  Camera camera;
  Camera initial;  // the linear (DLT) estimate the refinement started from
  int n_points = 0;
  double rms_px = 0.0;    // sqrt(mean |residual|^2), as OpenCV reports it
  double sigma_px = 0.0;  // per-coordinate residual sigma, sqrt(SSR / (2n - parameters))
  int n_parameters = 0;   // free parameters estimated
  std::vector<Eigen::Vector2d> residuals;  // projected minus observed, px, per point
  std::vector<int> outliers;               // indices of points past outlier_sigma
  ParameterStd std;
  // The joint covariance of the parameters (calib/camera_covariance.h for the order), scaled by
  // the residual variance sigma_px^2 as std is: std's entries are the roots of its diagonal. Zero
  // rows and columns for fixed parameters; NaN where covariance_ok is false.
  CameraCovariance covariance = CameraCovariance::Zero();
  bool covariance_ok = false;
  int iterations = 0;
  bool converged = false;
};

// Refines every parameter that the options leave free, from `initial`.
CameraCalibration refine_camera(const Camera& initial, const Point3List& world,
                                const Point2List& image, const RefineOptions& options);

// The whole chain for one camera: validate, DLT, decomposition, refinement. The world frame must
// be right-handed (detect_world_frame below; a left-handed one is calibrated in its mirror).
CameraCalibration calibrate_camera(const Point3List& world, const Point2List& image,
                                   ImageSize image_size, const RefineOptions& options,
                                   const std::string& name = "camera");

// calibrate_camera for data a user gave: one wrong pixel drags the linear solution so far that
// good points can end up behind the camera, and the failure then names one of those. When it
// fails, the point without which the linear solution fits the others far better is blamed instead
// (searched for up to 2000 points).
CameraCalibration calibrate_camera_blaming(const Point3List& world, const Point2List& image,
                                           ImageSize image_size, const RefineOptions& options,
                                           const std::string& name = "camera");

// The handedness of the world frame that one camera's correspondences imply: the linear (DLT)
// solution with every point in front of the camera is a proper camera (right-handed) or a mirror
// image of one (left-handed: det of its left 3x3 block is negative once the sign puts the points in
// front, Hartley-Zisserman 6.2.3). nullopt when no sign puts every point in front: then no mirror
// explains the data (mixed-up points, or one wrong pixel dragging the linear solution).
// Throws CalibError for degenerate data, as estimate_projection_dlt does.
std::optional<Handedness> world_handedness(const Point3List& world, const Point2List& image,
                                           DltMethod method = DltMethod::kNormalized);

// The world frame of correspondences seen by one or two cameras (`names` as in the messages),
// from world_handedness of each: left-handed when a camera implies it and none implies
// right-handed, mirrored in z; right-handed otherwise (a camera whose points no sign puts in front
// then fails its calibration with the point named). Throws CalibError when one camera implies a
// right-handed frame and the other a left-handed one: no one frame explains both.
WorldFrame detect_world_frame(const Point3List& world, const std::vector<Point2List>& image,
                              const std::vector<std::string>& names,
                              DltMethod method = DltMethod::kNormalized);

}  // namespace station::calib

// The laser sheet's plane, estimated from triangulated stripe points, with its uncertainty.
#pragma once

#include <limits>
#include <span>
#include <string>
#include <vector>

#include <Eigen/Core>

namespace station::calib {

// The plane the line laser lights, as the calibration file stores it (calib/calib_file.h).
struct LaserPlane {
  static constexpr double kNaN = std::numeric_limits<double>::quiet_NaN();

  Eigen::Vector3d point = Eigen::Vector3d::Zero();  // on the plane, world mm: the points' centroid
  Eigen::Vector3d normal = Eigen::Vector3d::UnitZ();  // unit, its largest component positive
  // Standard deviations from the fit's covariance: of the plane's position along the normal at
  // `point` (mm), and of the normal's tilt (deg) towards the points' longest in-plane direction
  // (first) and towards the in-plane direction across it (second, the larger one).
  double sigma_offset_mm = kNaN;
  Eigen::Vector2d sigma_tilt_deg = Eigen::Vector2d::Constant(kNaN);
  double rms_mm = 0.0;  // RMS distance of the points used from the plane
  int points = 0;       // points used
  std::string source;   // where the points came from: "target images", "cylinder", "online"

  double signed_distance(const Eigen::Vector3d& x) const { return normal.dot(x - point); }
};

struct LaserPlaneOptions {
  // Fewer points than this are refused: a stripe across a target gives hundreds.
  int min_points = 20;
  // The points must spread at least this much (standard deviation, mm) across their longest
  // direction in the plane: a stripe on one flat plate is a line, which leaves the sheet free to
  // turn about it.
  double min_width_mm = 2.0;
  // Refused when the RMS distance from the plane exceeds this (mm): the points do not lie on one
  // sheet (a stripe seen through a reflection, a wrong calibration). 0 is off; callers set it
  // from the stripe noise (daemon/cmd_calibrate.cpp).
  double max_rms_mm = 0.0;
  // Points further from the robust plane than this many robust sigmas (1.4826 x the median
  // distance) are dropped before the final fit.
  double outlier_sigmas = 3.5;
  // Reweighting rounds of the robust fit (Huber weights at 2 robust sigmas).
  int iterations = 5;
};

struct LaserPlaneEstimate {
  LaserPlane plane;
  int used = 0;
  int dropped = 0;  // past options.outlier_sigmas
  // Standard deviations of the points used along the plane's two in-plane principal directions
  // (largest first) and along the normal, mm.
  Eigen::Vector3d spread_mm = Eigen::Vector3d::Zero();
  // The in-plane principal directions that sigma_tilt_deg refers to (unit, world frame).
  Eigen::Vector3d long_axis = Eigen::Vector3d::UnitX();
  Eigen::Vector3d short_axis = Eigen::Vector3d::UnitY();
};

// The plane through `points` (world mm, e.g. a stripe triangulated across the two plates of the
// target): total least squares (the smallest principal direction of the centred scatter), made
// robust by Huber reweighting, then the points past options.outlier_sigmas dropped and the plane
// fitted again to the rest. The standard deviations come from the covariance of the total least
// squares plane with the residual variance s^2 = sum d^2 / (n - 3): s / sqrt(n) for the offset,
// s / sqrt(n lambda_k) rad for the tilt towards in-plane principal direction k, lambda_k its
// scatter variance: at the centroid the Hessian of sum d^2 in (offset, tilt 1, tilt 2) is
// 2 diag(n, n lambda_1, n lambda_2) (J. Weingarten, G. Gruener, R. Siegwart, "Probabilistic plane
// fitting in 3D and an application to robotic mapping", ICRA 2004).
//
// Throws CalibError naming `input` (the images or file the points came from), what is wrong and
// what to do, when the points do not fix a plane: fewer than options.min_points, all along one
// line (or at one spot), or an RMS past options.max_rms_mm. `source` is stored in the result.
LaserPlaneEstimate estimate_laser_plane(std::span<const Eigen::Vector3d> points,
                                        const LaserPlaneOptions& options, const std::string& input,
                                        const std::string& source);

// The robust total-least-squares plane through points: the smallest principal direction of their
// weighted centred scatter, iteratively reweighted `iterations` times with Huber weights at
// kPlaneHuberSigmas robust sigmas (1.4826 x the median distance), so that a few stray points do
// not tilt it. The one fit behind estimate_laser_plane and the measure module's per-profile plane
// (measure/plane.h). `weights` and `distances` (resized to the points) hold each point's last
// weight and |distance| from the plane on return, `scratch` the median's copy: buffers a caller
// may keep between fits so that one allocates nothing.
inline constexpr double kPlaneHuberSigmas = 2.0;
struct PlaneScatter {
  Eigen::Vector3d centroid = Eigen::Vector3d::Zero();   // weighted
  Eigen::Matrix3d axes = Eigen::Matrix3d::Identity();   // principal directions, columns, ascending
  Eigen::Vector3d variances = Eigen::Vector3d::Zero();  // along them, ascending, >= 0
};
PlaneScatter fit_plane_huber(std::span<const Eigen::Vector3d> points, int iterations,
                             std::vector<double>& weights, std::vector<double>& distances,
                             std::vector<double>& scratch);

// Angle between a direction (e.g. the stereo baseline) and the plane, degrees: 0 when it lies in
// the plane, 90 along the normal.
double angle_to_plane_deg(const LaserPlane& plane, const Eigen::Vector3d& direction);

}  // namespace station::calib

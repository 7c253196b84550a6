// The laser's shading shift of the stripe centre, predicted from the geometry and taken off.
#pragma once

#include <optional>
#include <span>

#include <Eigen/Core>

#include "calib/camera.h"
#include "calib/dlt.h"
#include "calib/laser_plane.h"
#include "measure/fit.h"

namespace station::measure {

// The tilt-bias correction (PipelineOptions::tilt_bias). Off by default; it needs the calibrated
// laser plane (PipelineOptions::laser_plane), the sheet's width and the laser's position, none of
// which the stereo points tell. docs/measurement.md ("Tilt bias") has its figures on the
// simulator's noise-free renders, for both models.
// How the stripe centre's shift is predicted at each point.
enum class TiltBiasModel {
  // The closed form of predicted_sheet_offset's derivation: first order in the shading's slopes
  // over a linear map of the tangent plane into the image.
  kFirstOrder,
  // The stripe's cross-section traced through the camera: rays along the ridge's image normal
  // meet the fitted cylinder, each hit lit by the Gaussian sheet and shaded as below, and the
  // profile smoothed by blur_variance_px2 as Steger's detector does; the shift is where that
  // smoothed profile peaks. It keeps what the first order drops: the map's curvature where a
  // camera sees the surface at a grazing angle, the part's outline next to the stripe, the
  // shading's curvature where the laser grazes. It reduces to kFirstOrder where those vanish.
  kProfile,
};

struct TiltBiasOptions {
  bool enabled = false;
  TiltBiasModel model = TiltBiasModel::kFirstOrder;
  // kProfile: the variance (px^2) of the blur between the sheet's light and the detected centre
  // (ridge_blur_variance_px2 of the stripe options: Steger's smoothing, the lens, the pixel
  // boxes). 0: the Pipeline takes it from its StripeOptions.
  double blur_variance_px2 = 0.0;
  // kProfile: the points along the stripe (Gauss-Hermite nodes of the blur) at which its
  // cross-section is traced; 1 traces the section through the point alone.
  int profile_nodes = 1;
  // The sheet's 1/e^2 full width at the part, mm (the laser's data sheet or a knife-edge scan at
  // the working distance; the simulator's sim::LaserSheet::width_mm, 0.3 mm). The Gaussian
  // profile's sigma is a quarter of it.
  double sheet_width_mm = 0.0;
  // The fan's apex (the laser's exit window), world mm: where the light comes from, for the
  // angle of incidence at each point (sim::LaserSheet::source).
  std::optional<Eigen::Vector3d> laser_source;
};

// Throws MeasureError naming the field (tilt_bias.<name>) when enabled with an option missing or
// out of range (blur_variance_px2 must be finite and not negative).
void validate(const TiltBiasOptions& options);

// The part's surface as the first fit found it: a cylinder.
struct PartCylinder {
  Eigen::Vector3d axis_point = Eigen::Vector3d::Zero();
  Eigen::Vector3d axis_direction = Eigen::Vector3d::UnitY();  // unit
  double radius_mm = 0.0;
};

// The point of the part's surface radially nearest q (world mm) and the outward unit normal there;
// nullopt on the axis.
struct SurfacePoint {
  Eigen::Vector3d x;
  Eigen::Vector3d n;
};
std::optional<SurfacePoint> on_surface(const PartCylinder& part, const Eigen::Vector3d& q);

// The cylinder of a valid fit with an axis (FitResult::centre, axis_direction, diameter), or
// nullopt.
std::optional<PartCylinder> part_cylinder(const FitResult& fit);

// Where the stereo point near `point` (world mm) lies off the sheet's centre on the surface, mm
// (a world vector: the point minus where the sheet's central plane meets the surface), predicted
// from the shading; nullopt where the geometry does not allow it (the point off the cylinder's
// lit side, a camera seeing the surface edge-on).
//
// The derivation (first order). On the surface, with x the arc length across the stripe along
// the gradient of the distance d from the sheet's central plane (unit direction e_x, |grad d| = g)
// and y along the stripe (e_y = n x e_x), the sheet's light is exp(-d^2 / (2 s^2)) with
// s = sheet_width_mm / 4, i.e. a Gaussian of sigma s_x = s / g in x, times the irradiance
// I = (n . l) / |source - X| (Lambertian: the radiance is proportional to it for both cameras),
// whose logarithm varies as a x + b y over the footprint. A Gaussian times exp(a x) is the
// Gaussian moved by s_x^2 a (the centroid of a Gaussian of width w times a linearly varying
// irradiance moves by w^2 d ln I / dx). A camera maps the tangent plane to its image by the
// 2 x 2 Jacobian A (surface coordinates to px); in the image the stripe is a Gaussian ridge
// times exp(c . u) with c = A^-T (a, b), and the lens blur (isotropic) leaves the ridge where it
// was. Its centre across the ridge (Steger's, C. Steger, "An unbiased detector of curvilinear
// structures", IEEE PAMI 20(2), 1998: the first derivative across the line vanishes) is where
// the gradient is orthogonal to the ridge's image normal A^-T e_x, which is at
//   x_k = s_x^2 (a + b M_xy / M_xx),  M = (A^T A)^-1,
// a surface point that differs between the cameras where the irradiance changes along the
// stripe (b) and the camera sees the surface sheared (M_xy). Each camera's stripe centre is thus
// moved by x_k / sqrt(M_xx) px along the ridge's image normal; the stereo point is moved by the
// delta (in the plane of n and e_x) whose projections into both cameras move by those amounts
// across their stripes. With TiltBiasModel::kProfile each camera's shift across its ridge comes
// from the traced cross-section instead of x_k (the ridge's direction and the move of the stereo
// point are the same). sim/scene_cylinder.h states the renderer's model (the same irradiance, the
// same Gaussian sheet), which the tests check this against.
std::optional<Eigen::Vector3d> predicted_sheet_offset(
    const calib::LaserPlane& plane, const TiltBiasOptions& options, const PartCylinder& part,
    const calib::Camera& left, const calib::Camera& right, const Eigen::Vector3d& point);

// One camera's stripe centre near the surface point `point` (world mm, on `part`): moved by
// shift_px along the unit image direction across_px (across the stripe, towards increasing
// distance from the sheet) from the image of the sheet's centre, as predicted_sheet_offset
// derives; nullopt where it is not defined.
struct StripeShift {
  Eigen::Vector2d across_px = Eigen::Vector2d::UnitX();
  double shift_px = 0.0;
};
std::optional<StripeShift> predicted_stripe_shift(const calib::LaserPlane& plane,
                                                  const TiltBiasOptions& options,
                                                  const PartCylinder& part,
                                                  const calib::Camera& camera,
                                                  const Eigen::Vector3d& point);

struct TiltBiasStats {
  int corrected = 0;          // points moved
  double max_shift_mm = 0.0;  // the largest move
  double mean_shift_mm = 0.0;
};

// Moves each point back by its predicted_sheet_offset (points where it is not defined stay); the
// points as the cameras saw them, with `to_world` added to them first (the profile's travel, when
// the points were moved into the part's frame) and taken off after.
TiltBiasStats correct_tilt_bias(const calib::LaserPlane& plane, const TiltBiasOptions& options,
                                const PartCylinder& part, const calib::Camera& left,
                                const calib::Camera& right, const Eigen::Vector3d& to_world,
                                calib::Point3List* points);

}  // namespace station::measure

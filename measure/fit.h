// Section fits of the triangulated stripe: shared options and result, and the fit by model or name
// (the models: measure/fit_models.h).
#pragma once

#include <limits>
#include <optional>
#include <span>
#include <string>
#include <string_view>
#include <vector>

#include <Eigen/Core>

#include "calib/dlt.h"
#include "calib/refine.h"
#include "measure/cylinder_section.h"
#include "measure/fit_models.h"

namespace station::measure {

// Where the fits' point weights come from (FitOptions::weights).
enum class FitWeights { kExpected, kResiduals, kNone };

struct FitOptions {
  // Robust loss of the geometric fit; it bends at loss_scale_sigmas robust sigmas, the sigma
  // being 1.4826 times the median absolute deviation of the residuals of the initial fit (and
  // again of the first robust fit), never below min_loss_scale_mm.
  calib::LossKind loss = calib::LossKind::kHuber;
  double loss_scale_sigmas = 2.0;
  double min_loss_scale_mm = 1e-4;
  // Fewer points than this, or a lit arc narrower than this, give an invalid result.
  int min_points = 30;
  double min_arc_deg = 20.0;
  // A fit that has not converged after this many iterations (of one round of its solver) is
  // invalid: normal measurements take 5 to 30 (docs/measurement.md, "Plausibility gates").
  int max_iterations = 100;
  // More points than this are refused before any work (invalid, naming the cap): a fit costs in
  // proportion to its points, and a normal profile has a few hundred (a few thousand for a
  // long stripe on a large sensor, times the profiles fitted together).
  int max_points = 100000;
  // Residuals past this many robust sigmas are counted as outliers (they stay in the fit, with
  // the robust loss's small weight).
  double outlier_sigmas = 3.0;
  // circle-axis: the axis direction (world), required. cylinder: an optional start.
  std::optional<Eigen::Vector3d> axis_direction;
  // cylinder: an optional start point on the axis.
  std::optional<Eigen::Vector3d> axis_point;
  // The laser plane's normal, for the major axis of circle-axis and cylinder fits; without it the
  // plane is fitted to the points.
  std::optional<Eigen::Vector3d> laser_plane_normal;
  // Points come in order along the stripe, and neighbours' errors may be correlated (smoothing
  // in the stripe detector, laser speckle): the covariance of independent residuals is then too
  // optimistic. With this on, the uncertainty is scaled by sqrt(tau), tau >= 1 the integrated
  // autocorrelation time of the residuals in point order (C. J. Geyer, "Practical Markov chain
  // Monte Carlo", Statistical Science 7(4), 1992: the initial monotone positive sequence).
  bool correlated_residuals = true;
  // Points are not equally precise: where a camera sees the surface at a grazing angle or the
  // stripe is dim, a pixel of stripe error is worth more millimetres. circle-axis, ellipse and
  // cylinder weight each residual by a point's weight (normalised to a mean of 1) and take the
  // uncertainty from the weighted fit's covariance (the residual-variance scaling and the
  // correlation time still apply):
  //   kExpected: 1 / the point's expected sigma along the section's normal, point_sigmas_mm (the
  //     pipeline's, from each stripe centre's strength and width and the two rays' geometry:
  //     measure/point_precision.h); without them (or unless every profile's vector is as long
  //     as its points) as kResiduals.
  //   kResiduals: 1 / the local RMS over the 2h + 1 neighbours in point order of the first robust
  //     fit's residuals (feasible weighted least squares), h = weight_half_window, and a second
  //     fit (with several profiles, circle-axis and cylinder pool sectors around the axis
  //     instead); these residuals share each point's own speckle, so the weights favour the
  //     points that happen to lie close (docs/measurement.md, "Fits"). h = 0 fits unweighted.
  //   kNone: unweighted.
  // The default is kExpected: weights that do not share the points' own speckle leave the fit's
  // covariance, and so the uncertainty and the free ellipse's noise-bias correction, right
  // (docs/measurement.md, "Fits": on one profile the residual weights scatter about 10% less, but
  // their covariance is some 20% low, and the ellipse's correction falls short by as much).
  FitWeights weights = FitWeights::kExpected;
  int weight_half_window = 15;
  // Expected sigma (mm) of each point along the section's normal, one vector per profile given to
  // the fit, parallel to its points (Pipeline fills it); a view, valid for the call. Empty: none.
  // A vector count or length that is not the profiles' is not used (kExpected falls back).
  std::span<const std::vector<double>> point_sigmas_mm;
  // ellipse: the minor axis of a fitted ellipse is biased low under noise (and the major axis
  // high), by about 2.5 standard deviations of the fitted eccentricity at a circle. On: the
  // diameter and major axis of fit_ellipse.cpp's debiased_axes, from the fit's covariance, which
  // removes that bias when the covariance is right (tests/measure/test_fit_ellipse_bias.cpp) but
  // over- or under-corrects in proportion to its error, and errs high for sections within 0.5 to
  // 2 sigmas of a circle (docs/measurement.md, "Fits"). Off (the default): 2b and 2a of the fitted
  // ellipse, the paper's method (sec. 4.2). The section's shape and the axis direction are the
  // fitted ellipse's either way.
  bool ellipse_noise_bias_correction = false;
};

// Throws MeasureError naming the field if an option is out of range.
void validate(const FitOptions& options);

struct FitResult {
  FitModel model = FitModel::kEllipse;
  bool valid = false;
  std::string reason;  // why not valid; empty if valid
  double diameter_mm = std::numeric_limits<double>::quiet_NaN();
  // Standard uncertainty of the diameter: the fit's covariance scaled by the residual variance
  // SSR / (n - p) (and by the residuals' correlation time, see FitOptions).
  double uncertainty_mm = std::numeric_limits<double>::quiet_NaN();
  // Major axis of the section ellipse in the laser plane: 2a for the ellipse; the diameter over
  // the cosine of the angle between the laser plane's normal and the axis otherwise.
  double major_axis_mm = std::numeric_limits<double>::quiet_NaN();
  int n_points = 0;    // points in the fit
  int n_outliers = 0;  // past outlier_sigmas
  int n_parameters = 0;
  double rms_mm = std::numeric_limits<double>::quiet_NaN();    // of the orthogonal residuals
  double sigma_mm = std::numeric_limits<double>::quiet_NaN();  // sqrt(SSR / (n - p))
  // Integrated autocorrelation time of the residuals (1 for independent ones): the uncertainty
  // includes a factor sqrt(correlation_time) when options.correlated_residuals is on.
  double correlation_time = 1.0;
  // Angular extent of the points around the fitted centre or axis (360 minus the widest gap).
  double arc_deg = std::numeric_limits<double>::quiet_NaN();
  // Geometry of the fit: a point on the axis (the section centre for ellipse and, with a laser
  // plane, circle-axis), the axis direction (unit; for the ellipse, one of the two axes its shape
  // implies, the other mirrored about the plane normal), the laser plane's normal.
  Eigen::Vector3d centre = Eigen::Vector3d::Constant(std::numeric_limits<double>::quiet_NaN());
  Eigen::Vector3d axis_direction =
      Eigen::Vector3d::Constant(std::numeric_limits<double>::quiet_NaN());
  Eigen::Vector3d plane_normal =
      Eigen::Vector3d::Constant(std::numeric_limits<double>::quiet_NaN());
  std::optional<SectionEllipse> section;  // the fitted section, where one is defined
  int iterations = 0;
  // False when a round of the solver stopped at options.max_iterations (the result is then
  // invalid and says so).
  bool converged = true;
};

// Fits one model; invalid, with the reason, for a profile count or a missing axis the model does
// not take (its FitModelInfo).
FitResult fit_profiles(FitModel model, std::span<const calib::Point3List> profiles,
                       const FitOptions& options);

// The same by the model's name; throws MeasureError naming the choices for an unknown one.
FitResult fit_by_name(std::string_view model, std::span<const calib::Point3List> profiles,
                      const FitOptions& options);

}  // namespace station::measure

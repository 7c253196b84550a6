// Internal helpers of the fits (robust scale, losses, covariance, arcs); not for other modules.
#pragma once

#include <optional>
#include <span>
#include <string>
#include <vector>

#include <ceres/loss_function.h>
#include <Eigen/Core>

#include "measure/fit.h"

namespace station::measure::detail {

// 1.4826 times the median absolute deviation from the median: sigma for Gaussian residuals.
double robust_sigma(std::span<const double> residuals);

// The robust loss of a fit, whose scale changes between its two rounds (held in place, without
// allocation); get() is nullptr for kNone.
class SharedLoss {
 public:
  SharedLoss(calib::LossKind kind, double scale);
  const ceres::LossFunction* get() const;
  void set_scale(double scale);

 private:
  calib::LossKind kind_;
  std::optional<ceres::HuberLoss> huber_;
  std::optional<ceres::CauchyLoss> cauchy_;
};

// The loss scale of the options for residuals with this robust sigma.
double loss_scale(const FitOptions& options, double sigma);

// Angular extent of a set of angles (radians): 360 degrees minus the widest gap between them.
double arc_span_deg(std::vector<double>* angles);

// The uncertainty of a parameter 2 * sqrt(variance) * sigma, with the correlation time if the
// options ask for it: the diameter's from its radius-like parameter's unscaled variance.
double diameter_uncertainty(double variance, const FitResult& result, const FitOptions& options);

// Common input checks (options.min_points, options.max_points, finite coordinates); the reason is
// empty when the points can be fitted.
std::string check_points(std::span<const Eigen::Vector3d> points, const FitOptions& options);

// Geyer's initial monotone positive sequence estimate of the integrated autocorrelation time of
// a series, at least 1.
double correlation_time(std::span<const double> series);

// Weights of FitOptions::weight_half_window: 1 / the local RMS of the residuals (in point order),
// normalised to a mean of 1. False (and all weights 1) when the window is 0 or the points too few
// (fewer than four windows).
bool local_weights(std::span<const double> residuals, int half_window, double outlier_sigmas,
                   std::vector<double>* weights);

// Weights from options.point_sigmas_mm (FitWeights::kExpected) for the points of the fit (all
// profiles' in order; profile_sizes: how many points each profile holds): 1 / sigma, each sigma
// floored at a quarter of the median (weights at most 4 times the typical one, as local_weights),
// normalised to a mean of 1. False (weights emptied) when options.weights is not kExpected, the
// fit has no points, or the sigmas are not one vector per profile of as many finite positive
// values as that profile's points.
bool expected_weights(const FitOptions& options, std::span<const int> profile_sizes,
                      std::vector<double>* weights);

// Whether a fit weights its points from its first robust fit's residuals (kResiduals, or kExpected
// without expected weights), given what expected_weights returned.
bool residual_weighting(const FitOptions& options, bool expected);

// The same from the residuals in each sector of sector_deg around a centre (angles_rad, in
// (-pi, pi]) instead of each point's neighbours: for several profiles of one section, where the
// points at one angle are equally precise whichever profile they come from, and a point's own
// neighbours share its errors (speckle is correlated along a stripe; weights from them favour
// the profiles that happen to be smooth there). False (all weights 1) for no points.
bool sector_weights(std::span<const double> angles_rad, std::span<const double> residuals,
                    double sector_deg, double outlier_sigmas, std::vector<double>* weights);

// Root mean square of the values; NaN for none.
double rms(std::span<const double> values);

// Fills rms, sigma, correlation time and outlier count from the final residuals (in point order)
// and the robust cost.
void finish_statistics(std::span<const double> residuals, double cost, int n_parameters,
                       const FitOptions& options, FitResult* result);

FitResult invalid_result(FitModel model, std::string reason, int n_points);

// The section of the fitted cylinder (axis point, axis, radius) by the laser plane through
// `plane_point` with `normal`, when a normal is known: the result's section, centre, plane
// normal and major axis. Without a normal, or if the plane does not cut the cylinder in an
// ellipse, the major axis is the diameter and the rest stays as it is.
void set_laser_section(const Eigen::Vector3d& axis_point, const Eigen::Vector3d& axis,
                       double radius, const std::optional<Eigen::Vector3d>& normal,
                       const Eigen::Vector3d& plane_point, FitResult* result);

// The verdict of a finished fit, the first that applies: not valid when the diameter is not
// finite and positive, the arc is narrower than options.min_arc_deg ("around `centre_name`"), a
// solver round ran out of options.max_iterations (result->converged), or the covariance failed
// (`covariance_failure`, also when the uncertainty is not finite). Sets reason and valid.
void judge_fit(const FitOptions& options, const char* fit_name, const char* centre_name,
               bool covariance_ok, const char* covariance_failure, FitResult* result);

// Plane coordinates of 3D points: (X - origin) . e1, (X - origin) . e2.
void to_plane(std::span<const Eigen::Vector3d> points, const Eigen::Vector3d& origin,
              const Eigen::Vector3d& e1, const Eigen::Vector3d& e2,
              std::vector<Eigen::Vector2d>* out);

}  // namespace station::measure::detail

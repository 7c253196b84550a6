// The calibration's share of a diameter's uncertainty: each camera's parameter covariance
// propagated through triangulation and the fit.
#pragma once

#include <limits>
#include <optional>
#include <span>
#include <vector>

#include <Eigen/Core>

#include "calib/camera.h"
#include "calib/camera_covariance.h"
#include "measure/fit.h"
#include "measure/pairing.h"
#include "measure/triangulate_pairs.h"

namespace station::measure {

// Pairs per profile re-triangulated for the share: an evenly spaced subsample of the profile's
// stereo pairs. The share is a difference of diameters, which the subsample carries as the whole
// profile would (the points' errors from a camera's parameters are smooth along the stripe). The
// extra time a pair is some 60 fits of this many points (bench/bench_measure.cpp,
// BM_MeasurePairWithCovariance).
constexpr int kCalibrationSharePairs = 32;

// The diameter's standard uncertainty from each camera's calibration, mm (NaN where a camera has
// no covariance, or where a perturbed fit failed).
struct CalibrationShare {
  static constexpr double kNaN = std::numeric_limits<double>::quiet_NaN();
  double left_mm = kNaN;
  double right_mm = kNaN;
};

// One profile's stereo pairs (those of the points fitted: Pipeline::point_pairs; a pair whose
// point a gate dropped would be re-triangulated into the share) and where they go in the fit's
// frame: the points are moved by `shift_mm` after triangulation (PipelineOptions::
// travel_direction). A profile without pairs (measured by one camera through the laser plane)
// keeps `fixed_points` in every fit: its share of the cameras is not propagated. `sigmas_mm`, when
// parallel to `pairs`, are the points' expected sigmas (Pipeline::point_sigmas): with
// FitWeights::kExpected the share's fits weight the subsample by them, as the measurement's fit
// weighted the points, so that the share is the sensitivity of the diameter that was reported.
struct ShareProfile {
  std::span<const StripePair> pairs;
  Eigen::Vector3d shift_mm = Eigen::Vector3d::Zero();
  std::span<const Eigen::Vector3d> fixed_points;
  std::span<const double> sigmas_mm;
};

// First-order propagation by central differences: with C = S R S (S the standard deviations, R
// the correlations) and R = sum l_k v_k v_k^T, the steps +-sqrt(l_k) S v_k span C exactly
// (C = sum of the steps' outer products), so the variance of the diameter is the sum over k of
// ((D(+step_k) - D(-step_k)) / 2)^2 (GUM, JCGM 100:2008, 5.1.2 with the sensitivities by finite
// differences). Each D re-triangulates the subsample's pairs (those that triangulated within
// triangulation.max_reprojection_px with the nominal cameras) with the stepped camera (linear
// triangulation) and refits (fit.min_points lowered to the subsample's size).
// Eigenvalues under 1e-12 of the largest (fixed parameters) are skipped.
CalibrationShare calibration_share(const calib::Camera& left, const calib::Camera& right,
                                   const std::optional<calib::CameraCovariance>& left_covariance,
                                   const std::optional<calib::CameraCovariance>& right_covariance,
                                   std::span<const ShareProfile> profiles, FitModel model,
                                   const FitOptions& fit,
                                   const TriangulationOptions& triangulation);

}  // namespace station::measure

// Shared by the tests that measure rendered frames over many trials (test_rendered_*.cpp): the
// statistics of the diameter errors and the pipeline options they measure with.
#pragma once

#include <cmath>
#include <cstdlib>
#include <string_view>
#include <vector>

#include <Eigen/Core>

#include "measure/pipeline.h"

namespace station::measure::trials {

struct Stats {
  double mean = 0, sigma = 0, reported = 0;
  int n = 0;
  double ratio() const { return reported / sigma; }
};

// Mean and sample standard deviation of the finite entries of err, and the mean of unc over the
// same trials.
inline Stats summarise(const std::vector<double>& err, const std::vector<double>& unc) {
  Stats s;
  std::vector<double> e, u;
  for (size_t i = 0; i < err.size(); ++i) {
    if (std::isfinite(err[i])) e.push_back(err[i]), u.push_back(unc[i]);
  }
  s.n = static_cast<int>(e.size());
  if (s.n < 2) return s;
  for (double x : e) s.mean += x / s.n;
  for (double x : e) s.sigma += (x - s.mean) * (x - s.mean) / (s.n - 1);
  s.sigma = std::sqrt(s.sigma);
  for (double x : u) s.reported += x / s.n;
  return s;
}

// The integer in environment variable `var` (a diagnosis switch), or `fallback` when it is unset.
inline int env_int(const char* var, int fallback) {
  const char* v = std::getenv(var);
  return v ? std::atoi(v) : fallback;
}

// The default pipeline with `model`, the part's axis known along world Y (the default scene's).
// STATION_TEST_WEIGHTS=expected|residuals|none sets FitOptions::weights (diagnosis: the figures
// of docs/measurement.md's weights table).
inline PipelineOptions rendered_options(FitModel model) {
  PipelineOptions o;
  o.model = model;
  o.fit.axis_direction = Eigen::Vector3d(0, 1, 0);
  // STATION_TEST_ELLIPSE_CORRECTION (diagnosis): FitOptions::ellipse_noise_bias_correction on.
  if (std::getenv("STATION_TEST_ELLIPSE_CORRECTION")) o.fit.ellipse_noise_bias_correction = true;
  // STATION_TEST_MAX_VIEW_DEG=deg (diagnosis): PipelineOptions::grazing.max_view_angle_deg.
  if (const char* g = std::getenv("STATION_TEST_MAX_VIEW_DEG")) {
    o.grazing.max_view_angle_deg = std::atof(g);
  }
  if (const char* w = std::getenv("STATION_TEST_WEIGHTS")) {
    const std::string_view v(w);
    if (v == "expected") o.fit.weights = FitWeights::kExpected;
    if (v == "residuals") o.fit.weights = FitWeights::kResiduals;
    if (v == "none") o.fit.weights = FitWeights::kNone;
  }
  return o;
}

}  // namespace station::measure::trials

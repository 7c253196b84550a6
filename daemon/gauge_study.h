// A type-1 gauge study: Cg, Cgk, the bias and its t-test, and the resolution check, from repeated
// measurements of one reference part (VDA Volume 5; Robert Bosch GmbH, booklet 10 "Capability of
// measurement processes", the type-1 study).
#pragma once

#include <vector>

namespace station::daemon {

// The study's constants, where plants vary. With the defaults (VDA 5, Bosch booklet 10):
//   Cg  = (0.2 T) / (6 s)                  >= 1.33
//   Cgk = (0.1 T - |x_mean - x_m|) / (3 s) >= 1.33
// In general Cg = (percent/100 T) / (sigmas s), Cgk = (percent/200 T - |bias|) / (sigmas/2 s).
struct GaugeStudyOptions {
  double reference_mm = 0.0;  // x_m: the reference part's known size
  double tolerance_mm = 0.0;  // T: the whole tolerance of the feature (upper minus lower limit)
  double percent = 20.0;      // share of T the gauge's spread may take, percent
  double sigmas = 6.0;        // the spread counted as this many standard deviations
  double limit = 1.33;        // Cg and Cgk pass at or above this
  double alpha = 0.05;        // the bias is significant when the t-test's p is below this
  // The smallest step of the result (the PLC's register holds whole micrometres,
  // docs/register-map.md), and the largest share of T it may be (VDA 5: 5 %).
  double resolution_mm = 0.001;
  double max_resolution_percent = 5.0;
};

struct GaugeStudy {
  int n = 0;           // values in the study
  double mean_mm = 0;  // x_mean
  double s_mm = 0;     // sample standard deviation (n - 1 in the denominator)
  double se_mm = 0;    // standard error of the mean, s / sqrt(n)
  double min_mm = 0, max_mm = 0;
  double bias_mm = 0;  // x_mean - x_m
  double t = 0;        // |bias| / (s / sqrt(n)), Student's t with n - 1 degrees of freedom
  double p = 1;        // its two-sided p
  bool bias_significant = false;  // p < alpha
  double cg = 0, cgk = 0;
  bool cg_pass = false, cgk_pass = false;
  double resolution_percent = 0;  // resolution / T, percent
  bool resolution_pass = false;
  bool pass = false;  // Cg, Cgk and the resolution all pass
};

// The figures of `values_mm` (at least 2, all finite) under `options` (reference, tolerance,
// percent in (0, 100], sigmas, limit, resolution all positive, alpha in (0, 1)). Throws
// std::invalid_argument otherwise: the caller checks its users' input first and names it. Values
// without scatter (s = 0) give an infinite Cg, a Cgk of +-infinity, t infinite or 0; the caller
// decides what that means.
GaugeStudy compute_gauge_study(const std::vector<double>& values_mm,
                               const GaugeStudyOptions& options);

// The two-sided p of Student's t with `dof` degrees of freedom: P(|T| >= |t|) =
// I_{dof / (dof + t^2)}(dof / 2, 1 / 2), the regularised incomplete beta function (Abramowitz and
// Stegun, Handbook of Mathematical Functions, section 26.7), here Eigen's betainc.
double student_t_two_sided_p(double t, double dof);

}  // namespace station::daemon

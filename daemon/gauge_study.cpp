// The type-1 gauge study's figures (daemon/gauge_study.h).
#include "daemon/gauge_study.h"

#include <algorithm>
#include <cmath>
#include <limits>
#include <stdexcept>
#include <string>

#include <Eigen/Core>
#include <unsupported/Eigen/SpecialFunctions>

namespace station::daemon {

namespace {

constexpr double kInf = std::numeric_limits<double>::infinity();

void require(bool ok, const std::string& what) {
  if (!ok) throw std::invalid_argument("compute_gauge_study: " + what);
}

}  // namespace

double student_t_two_sided_p(double t, double dof) {
  if (!(dof > 0.0) || std::isnan(t)) return std::numeric_limits<double>::quiet_NaN();
  if (std::isinf(t)) return 0.0;
  const double x = dof / (dof + t * t);
  Eigen::Array<double, 1, 1> a, b, xs;
  a << dof / 2.0;
  b << 0.5;
  xs << x;
  const Eigen::Array<double, 1, 1> p = Eigen::betainc(a, b, xs);
  return p(0);
}

GaugeStudy compute_gauge_study(const std::vector<double>& values_mm, const GaugeStudyOptions& o) {
  require(values_mm.size() >= 2, "at least 2 values are needed");
  require(std::isfinite(o.reference_mm) && o.reference_mm > 0.0, "the reference must be positive");
  require(std::isfinite(o.tolerance_mm) && o.tolerance_mm > 0.0, "the tolerance must be positive");
  require(std::isfinite(o.percent) && o.percent > 0.0 && o.percent <= 100.0,
          "the percent must be in (0, 100]");
  require(std::isfinite(o.sigmas) && o.sigmas > 0.0, "the sigmas must be positive");
  require(std::isfinite(o.limit) && o.limit > 0.0, "the limit must be positive");
  require(o.alpha > 0.0 && o.alpha < 1.0, "alpha must be in (0, 1)");
  require(std::isfinite(o.resolution_mm) && o.resolution_mm > 0.0,
          "the resolution must be positive");
  for (const double v : values_mm) require(std::isfinite(v), "every value must be finite");

  GaugeStudy g;
  g.n = static_cast<int>(values_mm.size());
  g.min_mm = g.max_mm = values_mm.front();
  double sum = 0.0;
  for (const double v : values_mm) {
    sum += v;
    g.min_mm = std::min(g.min_mm, v);
    g.max_mm = std::max(g.max_mm, v);
  }
  g.mean_mm = sum / g.n;
  // Two passes: the deviations from the mean are small against the values (micrometres on 100 mm).
  double squares = 0.0;
  for (const double v : values_mm) squares += (v - g.mean_mm) * (v - g.mean_mm);
  g.s_mm = std::sqrt(squares / (g.n - 1));
  g.se_mm = g.s_mm / std::sqrt(static_cast<double>(g.n));
  g.bias_mm = g.mean_mm - o.reference_mm;

  // The bias's t-test: H0 "the gauge's mean is the reference", two-sided.
  if (g.s_mm > 0.0) {
    g.t = std::abs(g.bias_mm) / g.se_mm;
  } else {
    g.t = g.bias_mm == 0.0 ? 0.0 : kInf;
  }
  g.p = student_t_two_sided_p(g.t, g.n - 1);
  g.bias_significant = g.p < o.alpha;

  // Cg = (percent/100 T) / (sigmas s), Cgk = (percent/200 T - |bias|) / (sigmas/2 s): with the
  // defaults VDA 5's and Bosch booklet 10's (0.2 T) / (6 s) and (0.1 T - |bias|) / (3 s).
  const double band_mm = o.percent / 100.0 * o.tolerance_mm;
  const double half_band_mm = band_mm / 2.0;
  if (g.s_mm > 0.0) {
    g.cg = band_mm / (o.sigmas * g.s_mm);
    g.cgk = (half_band_mm - std::abs(g.bias_mm)) / (o.sigmas / 2.0 * g.s_mm);
  } else {
    g.cg = kInf;
    g.cgk = half_band_mm >= std::abs(g.bias_mm) ? kInf : -kInf;
  }
  g.cg_pass = g.cg >= o.limit;
  g.cgk_pass = g.cgk >= o.limit;

  g.resolution_percent = 100.0 * o.resolution_mm / o.tolerance_mm;
  // A relative margin, so that 0.001 mm of 0.02 mm counts as the 5 % it is despite the rounding.
  g.resolution_pass = g.resolution_percent <= o.max_resolution_percent * (1.0 + 1e-12);
  g.pass = g.cg_pass && g.cgk_pass && g.resolution_pass;
  return g;
}

}  // namespace station::daemon

// Fit options, dispatch by model or name, and the helpers shared by the fits.
#include "measure/fit.h"

#include <algorithm>
#include <cmath>
#include <numbers>
#include <sstream>

#include "measure/cylinder_section.h"
#include "measure/error.h"
#include "measure/fit_detail.h"

namespace station::measure {

void validate(const FitOptions& o) {
  auto fail = [](const char* field, const char* what) {
    throw MeasureError(std::string("fit option ") + field + " " + what);
  };
  if (!(o.loss_scale_sigmas > 0.0)) fail("loss_scale_sigmas", "must be positive");
  if (!(o.min_loss_scale_mm > 0.0)) fail("min_loss_scale_mm", "must be positive");
  if (o.min_points < 6) fail("min_points", "must be at least 6 (a cylinder has 5 parameters)");
  if (!(o.min_arc_deg >= 0.0 && o.min_arc_deg < 360.0)) fail("min_arc_deg", "must be in [0, 360)");
  if (o.max_iterations < 1) fail("max_iterations", "must be at least 1");
  if (o.max_points < o.min_points) fail("max_points", "must be at least min_points");
  if (!(o.outlier_sigmas > 0.0)) fail("outlier_sigmas", "must be positive");
  if (o.weight_half_window < 0) fail("weight_half_window", "must be 0 (off) or positive");
  for (const auto* v : {&o.axis_direction, &o.laser_plane_normal}) {
    if (v->has_value() && !((*v)->allFinite() && (*v)->norm() > 1e-12)) {
      fail(v == &o.axis_direction ? "axis_direction" : "laser_plane_normal",
           "must be a finite, non-zero vector");
    }
  }
}

namespace {

// fit_profiles' words for a model's unmet needs (check_fit_needs).
const FitNeedMessages& library_messages() {
  static const FitNeedMessages messages{
      [](const FitModelInfo& m) {
        return "the " + std::string(m.name) +
               " model needs the axis direction; configure it or use " +
               fit_model_names([](const FitModelInfo& o) { return o.axis == AxisUse::kUnused; });
      },
      [](const FitModelInfo& m, int profiles) {
        if (profiles < m.min_profiles) return std::string("no profiles to fit: give at least one");
        return "the " + std::string(m.name) +
               " model fits exactly one profile (one laser plane); use " +
               fit_model_names([](const FitModelInfo& o) {
                 return o.max_profiles > 1 && o.axis != AxisUse::kRequired;
               }) +
               " for several";
      }};
  return messages;
}

}  // namespace

FitResult fit_profiles(FitModel model, std::span<const calib::Point3List> profiles,
                       const FitOptions& options) {
  validate(options);
  const FitModelInfo& info = fit_model_info(model);
  const std::string why = check_fit_needs(info, static_cast<int>(profiles.size()),
                                          options.axis_direction.has_value(), library_messages());
  if (!why.empty()) return detail::invalid_result(model, why, 0);
  return info.fit(profiles, options);
}

FitResult fit_by_name(std::string_view model, std::span<const calib::Point3List> profiles,
                      const FitOptions& options) {
  const FitModelInfo* info = find_fit_model(model);
  if (info == nullptr) {
    throw MeasureError("unknown fit model '" + std::string(model) + "'; choose " +
                       fit_model_choices());
  }
  return fit_profiles(info->model, profiles, options);
}

namespace detail {

double robust_sigma(std::span<const double> residuals) {
  if (residuals.empty()) return 0.0;
  std::vector<double> v(residuals.begin(), residuals.end());
  const size_t mid = v.size() / 2;
  std::nth_element(v.begin(), v.begin() + mid, v.end());
  const double median = v[mid];
  for (auto& x : v) x = std::abs(x - median);
  std::nth_element(v.begin(), v.begin() + mid, v.end());
  return 1.4826 * v[mid];
}

SharedLoss::SharedLoss(calib::LossKind kind, double scale) : kind_(kind) { set_scale(scale); }

const ceres::LossFunction* SharedLoss::get() const {
  switch (kind_) {
    case calib::LossKind::kNone:
      return nullptr;
    case calib::LossKind::kHuber:
      return &*huber_;
    case calib::LossKind::kCauchy:
      return &*cauchy_;
  }
  return nullptr;
}

void SharedLoss::set_scale(double scale) {
  if (kind_ == calib::LossKind::kHuber) huber_.emplace(scale);
  if (kind_ == calib::LossKind::kCauchy) cauchy_.emplace(scale);
}

double loss_scale(const FitOptions& options, double sigma) {
  return std::max(options.loss_scale_sigmas * sigma, options.min_loss_scale_mm);
}

double arc_span_deg(std::vector<double>* angles) {
  if (angles->size() < 2) return 0.0;
  for (auto& a : *angles) {
    a = std::fmod(a, 2.0 * std::numbers::pi);
    if (a < 0.0) a += 2.0 * std::numbers::pi;
  }
  std::sort(angles->begin(), angles->end());
  double gap = angles->front() + 2.0 * std::numbers::pi - angles->back();
  for (size_t i = 1; i < angles->size(); ++i) gap = std::max(gap, (*angles)[i] - (*angles)[i - 1]);
  return (2.0 * std::numbers::pi - gap) * 180.0 / std::numbers::pi;
}

std::string check_points(std::span<const Eigen::Vector3d> points, const FitOptions& options) {
  if (static_cast<int>(points.size()) < options.min_points) {
    std::ostringstream os;
    os << "too few points: " << points.size() << " < fit.min_points " << options.min_points
       << " (is the stripe seen by both cameras?)";
    return os.str();
  }
  if (points.size() > static_cast<size_t>(options.max_points)) {
    std::ostringstream os;
    os << "too many points for the fit: " << points.size() << " > fit.max_points "
       << options.max_points
       << " (a cap on the fit's work); check that the stripes are the laser's, or raise the cap";
    return os.str();
  }
  for (const auto& p : points) {
    if (!p.allFinite()) return "a point is not finite (NaN or infinite coordinates)";
  }
  return {};
}

double correlation_time(std::span<const double> series) {
  const int n = static_cast<int>(series.size());
  if (n < 8) return 1.0;
  double mean = 0.0;
  for (double v : series) mean += v;
  mean /= n;
  double var = 0.0;
  for (double v : series) var += (v - mean) * (v - mean);
  if (!(var > 0.0)) return 1.0;
  auto rho = [&](int k) {
    double c = 0.0;
    for (int i = 0; i + k < n; ++i) c += (series[i] - mean) * (series[i + k] - mean);
    return c / var;
  };
  // tau = -1 + 2 sum_m G_m, G_m = rho(2m) + rho(2m + 1), while positive and non-increasing.
  double tau = -1.0;
  double previous = std::numeric_limits<double>::infinity();
  for (int m = 0; 2 * m + 1 < std::min(n / 4, 200); ++m) {
    double g = rho(2 * m) + rho(2 * m + 1);
    if (g <= 0.0) break;
    g = std::min(g, previous);
    previous = g;
    tau += 2.0 * g;
  }
  return std::max(1.0, tau);
}

double diameter_uncertainty(double variance, const FitResult& result, const FitOptions& options) {
  const double factor = options.correlated_residuals ? std::sqrt(result.correlation_time) : 1.0;
  return 2.0 * std::sqrt(std::max(variance, 0.0)) * result.sigma_mm * factor;
}

namespace {

// The weights' common part. Squared residuals are clipped at the outlier level, so that an
// outlier does not take the weight of the points it is pooled with; each point's variance
// estimate is floored at a sixteenth of the global one (weights at most 4 times the typical
// one), so that a run of lucky residuals does not pin the fit; the weights 1 / sqrt(variance)
// are normalised to a mean of 1. `pool` turns the clipped squares into each point's variance.
template <typename Pool>
bool inverse_rms_weights(std::span<const double> residuals, double outlier_sigmas, Pool pool,
                         std::vector<double>* weights) {
  const int n = static_cast<int>(residuals.size());
  const double sigma = robust_sigma(residuals);
  if (!(sigma > 0.0)) return false;
  const double clip = outlier_sigmas * outlier_sigmas * sigma * sigma;
  std::vector<double> sq(n);
  for (int i = 0; i < n; ++i) sq[i] = std::min(residuals[i] * residuals[i], clip);
  pool(sq, weights);  // the variances, in place of the weights
  const double floor = sigma * sigma / 16.0;
  double sum = 0.0;
  for (double& w : *weights) w = 1.0 / std::sqrt(std::max(w, floor)), sum += w;
  for (double& w : *weights) w *= n / sum;
  return true;
}

}  // namespace

bool local_weights(std::span<const double> residuals, int half_window, double outlier_sigmas,
                   std::vector<double>* weights) {
  const int n = static_cast<int>(residuals.size());
  weights->assign(n, 1.0);
  if (half_window <= 0 || n < 4 * half_window + 2) return false;
  const auto window_means = [&](const std::vector<double>& sq, std::vector<double>* var) {
    const int width = 2 * half_window + 1;
    double window = 0.0;
    for (int j = 0; j < width; ++j) window += sq[j];
    int first = 0;  // window = sq[first .. first + width - 1]
    for (int i = 0; i < n; ++i) {
      const int want = std::clamp(i - half_window, 0, n - width);
      while (first < want) window += sq[first + width] - sq[first], ++first;
      (*var)[i] = window / width;
    }
  };
  if (!inverse_rms_weights(residuals, outlier_sigmas, window_means, weights)) {
    weights->assign(n, 1.0);
    return false;
  }
  return true;
}

bool expected_weights(const FitOptions& options, std::span<const int> profile_sizes,
                      std::vector<double>* weights) {
  weights->clear();
  if (options.weights != FitWeights::kExpected) return false;
  // One vector of sigmas per profile, each as long as its profile: a count that matches only in
  // total would pair one profile's points with another's sigmas.
  if (options.point_sigmas_mm.size() != profile_sizes.size()) return false;
  size_t n = 0;
  for (size_t k = 0; k < profile_sizes.size(); ++k) {
    if (options.point_sigmas_mm[k].size() != static_cast<size_t>(profile_sizes[k])) return false;
    n += options.point_sigmas_mm[k].size();
  }
  if (n == 0) return false;
  for (const auto& profile : options.point_sigmas_mm) {
    for (double sigma : profile) {
      if (!(sigma > 0.0 && std::isfinite(sigma))) {
        weights->clear();
        return false;
      }
      weights->push_back(sigma);
    }
  }
  // The median, in place (the order is restored from the sigmas below).
  const auto middle = weights->begin() + static_cast<std::ptrdiff_t>(n / 2);
  std::nth_element(weights->begin(), middle, weights->end());
  const double floor = 0.25 * *middle;
  size_t i = 0;
  double sum = 0.0;
  for (const auto& profile : options.point_sigmas_mm) {
    for (double sigma : profile) sum += (*weights)[i++] = 1.0 / std::max(sigma, floor);
  }
  for (double& w : *weights) w *= static_cast<double>(n) / sum;
  return true;
}

bool residual_weighting(const FitOptions& options, bool expected) {
  return !expected && options.weights != FitWeights::kNone;
}

bool sector_weights(std::span<const double> angles_rad, std::span<const double> residuals,
                    double sector_deg, double outlier_sigmas, std::vector<double>* weights) {
  const int n = static_cast<int>(residuals.size());
  weights->assign(n, 1.0);
  if (n == 0 || angles_rad.size() != residuals.size() || !(sector_deg > 0.0)) return false;
  const int sectors = static_cast<int>(std::ceil(360.0 / sector_deg));
  std::vector<int> sector(n);
  for (int i = 0; i < n; ++i) {
    const double a = angles_rad[i] * 180.0 / std::numbers::pi + 180.0;
    sector[i] = std::clamp(static_cast<int>(a / sector_deg), 0, sectors - 1);
  }
  const auto sector_means = [&](const std::vector<double>& sq, std::vector<double>* var) {
    std::vector<double> sum(sectors, 0.0);
    std::vector<int> count(sectors, 0);
    for (int i = 0; i < n; ++i) sum[sector[i]] += sq[i], ++count[sector[i]];
    for (int i = 0; i < n; ++i) (*var)[i] = sum[sector[i]] / count[sector[i]];
  };
  if (!inverse_rms_weights(residuals, outlier_sigmas, sector_means, weights)) {
    weights->assign(n, 1.0);
    return false;
  }
  return true;
}

double rms(std::span<const double> values) {
  if (values.empty()) return std::nan("");
  double ss = 0.0;
  for (double v : values) ss += v * v;
  return std::sqrt(ss / static_cast<double>(values.size()));
}

void finish_statistics(std::span<const double> residuals, double cost, int n_parameters,
                       const FitOptions& options, FitResult* result) {
  result->correlation_time = correlation_time(residuals);
  const int n = static_cast<int>(residuals.size());
  result->n_points = n;
  result->n_parameters = n_parameters;
  result->rms_mm = rms(residuals);
  // SSR as the robust fit sees it: 2 * cost (the squared residuals for the inliers).
  result->sigma_mm = n > n_parameters ? std::sqrt(2.0 * cost / (n - n_parameters)) : std::nan("");
  const double sigma = robust_sigma(residuals);
  int outliers = 0;
  for (double r : residuals) outliers += std::abs(r) > options.outlier_sigmas * sigma && sigma > 0;
  result->n_outliers = outliers;
}

FitResult invalid_result(FitModel model, std::string reason, int n_points) {
  FitResult r;
  r.model = model;
  r.valid = false;
  r.reason = std::move(reason);
  r.n_points = n_points;
  return r;
}

void set_laser_section(const Eigen::Vector3d& axis_point, const Eigen::Vector3d& axis,
                       double radius, const std::optional<Eigen::Vector3d>& normal,
                       const Eigen::Vector3d& plane_point, FitResult* result) {
  result->major_axis_mm = result->diameter_mm;
  if (!normal) return;
  const Plane laser{plane_point, normal->normalized()};
  result->plane_normal = laser.normal;
  if (const auto s = cylinder_plane_section(Cylinder{axis_point, axis, radius}, laser)) {
    result->section = *s;
    result->centre = s->centre;
    result->major_axis_mm = 2.0 * s->semi_major_mm;
  }
}

void judge_fit(const FitOptions& options, const char* fit_name, const char* centre_name,
               bool covariance_ok, const char* covariance_failure, FitResult* result) {
  if (!(std::isfinite(result->diameter_mm) && result->diameter_mm > 0.0)) {
    result->reason = std::string("the ") + fit_name + " fit gave no finite diameter";
  } else if (!(result->arc_deg >= options.min_arc_deg)) {
    std::ostringstream os;
    os.precision(3);
    os << "degenerate arc: the points span " << result->arc_deg << " deg < fit.min_arc_deg "
       << options.min_arc_deg << " deg around the " << centre_name
       << "; light and view more of the part";
    result->reason = os.str();
  } else if (!result->converged) {
    std::ostringstream os;
    os << "the " << fit_name << " fit did not converge in fit.max_iterations "
       << options.max_iterations
       << " iterations (normal fits take under 50): the points do not settle on one section; "
          "check the stripes and the calibration";
    result->reason = os.str();
  } else if (!covariance_ok || !std::isfinite(result->uncertainty_mm)) {
    result->reason = covariance_failure;
  }
  result->valid = result->reason.empty();
}

void to_plane(std::span<const Eigen::Vector3d> points, const Eigen::Vector3d& origin,
              const Eigen::Vector3d& e1, const Eigen::Vector3d& e2,
              std::vector<Eigen::Vector2d>* out) {
  out->clear();
  for (const auto& p : points) {
    const Eigen::Vector3d d = p - origin;
    out->emplace_back(d.dot(e1), d.dot(e2));
  }
}

}  // namespace detail

}  // namespace station::measure

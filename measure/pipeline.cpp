// The diameter pipeline: stripes, pairs, points, fit, decision, with stage timings.
#include "measure/pipeline.h"

#include <algorithm>
#include <chrono>
#include <sstream>
#include <string>

#include "measure/error.h"
#include "measure/stripe_columns.h"
#include "measure/stripe_steger.h"

namespace station::measure {

namespace {

using Clock = std::chrono::steady_clock;

double ms_since(Clock::time_point start) {
  return std::chrono::duration<double, std::milli>(Clock::now() - start).count();
}

bool same_camera(const calib::Camera& a, const calib::Camera& b) {
  return a.image_size.width == b.image_size.width && a.image_size.height == b.image_size.height &&
         a.intrinsics.as_array() == b.intrinsics.as_array() && a.model == b.model &&
         a.dist == b.dist && a.pose.R == b.pose.R && a.pose.t == b.pose.t;
}

std::string size_mismatch(const char* which, const cv::Mat& image, const calib::Camera& cam) {
  std::ostringstream os;
  os << "the " << which << " image is " << image.cols << "x" << image.rows
     << " px but its calibration is for " << cam.image_size.width << "x" << cam.image_size.height
     << " px; load the calibration of this camera";
  return os.str();
}

}  // namespace

void validate(const PipelineOptions& o) {
  validate(o.stripe);
  validate(o.pairing);
  validate(o.fit);
  validate(o.tolerance);
  if (!(o.triangulation.max_reprojection_px > 0.0)) {
    throw MeasureError("triangulation option max_reprojection_px must be positive");
  }
  if (o.model == FitModel::kCircleAxis && !o.fit.axis_direction) {
    throw MeasureError(
        "the circle-axis fit needs the part's axis direction (world coordinates); configure it "
        "or choose the ellipse or cylinder model");
  }
}

Pipeline::Pipeline(const PipelineOptions& options) : options_(options) {
  validate(options_);
  if (options_.stripe.method == StripeMethod::kSteger) {
    steger_ = std::make_unique<StegerExtractor>(options_.stripe);
  } else {
    columns_ = std::make_unique<ColumnExtractor>(options_.stripe);
  }
  ensure_profiles(1);
}

Pipeline::~Pipeline() = default;

void Pipeline::ensure_profiles(int n) {
  const size_t old = left_lines_.size();
  if (old >= static_cast<size_t>(n)) return;
  left_lines_.resize(n);
  right_lines_.resize(n);
  pairs_.resize(n);
  points_.resize(n);
  stats_.resize(n);
  for (size_t i = old; i < static_cast<size_t>(n); ++i) {
    for (auto* lines : {&left_lines_[i], &right_lines_[i]}) lines->reserve(8192, 64);
    pairs_[i].reserve(8192);
    points_[i].reserve(8192);
  }
}

void Pipeline::prepare(cv::Size image_size, int type) {
  if (steger_) steger_->prepare(image_size, type);
  if (columns_) columns_->prepare(image_size, type);
  ensure_profiles(1);
}

void Pipeline::extract(const cv::Mat& image, const cv::Mat& off, Polylines* out,
                       StripeStats* stats) {
  if (steger_) {
    steger_->extract(image, off, out);
    *stats = steger_->stats();
  } else {
    columns_->extract(image, off, out);
    *stats = columns_->stats();
  }
}

Result Pipeline::measure_pair(const calib::Camera& left, const calib::Camera& right,
                              const cv::Mat& left_image, const cv::Mat& right_image,
                              const cv::Mat& left_off, const cv::Mat& right_off) {
  // Shallow copies (reference-counted headers), so that one pair is the one-profile case.
  const StereoFrames frames{left_image, right_image, left_off, right_off};
  return measure_profiles(left, right, std::span(&frames, 1));
}

Result Pipeline::measure_profiles(const calib::Camera& left, const calib::Camera& right,
                                  std::span<const StereoFrames> frames) {
  const auto captured = std::chrono::system_clock::now();
  const auto start = Clock::now();
  timings_ = StageTimings{};
  ensure_profiles(std::max<int>(1, static_cast<int>(frames.size())));
  for (size_t i = 0; i < left_lines_.size(); ++i) {
    left_lines_[i].clear();
    right_lines_[i].clear();
    pairs_[i].clear();
    points_[i].clear();
    stats_[i] = PipelineStats{};
  }
  profile_count_ = static_cast<int>(frames.size());
  fit_ = FitResult{};
  fit_.model = options_.model;
  Result r;
  try {
    r = run(left, right, frames);
  } catch (const MeasureError& e) {
    // Bad frames (wrong type, a laser-off frame of another size) fail this measurement only.
    r = invalid_result(e.what());
  }
  r.model = std::string(to_string(options_.model));
  r.measurement_id = next_id_++;
  r.captured_at = captured;
  r.nominal_mm = options_.tolerance.nominal_mm;
  r.tolerance_mm = options_.tolerance.tolerance_mm;
  timings_.total_ms = ms_since(start);
  r.timings = timings_;
  r.cycle_time_ms = timings_.total_ms;
  r.completed_at = std::chrono::system_clock::now();
  return r;
}

std::string Pipeline::profile(const calib::Camera& left, const calib::Camera& right,
                              const StereoFrames& frames, int i) {
  for (const auto& [which, image, cam] :
       {std::tuple{"left", &frames.left, &left}, std::tuple{"right", &frames.right, &right}}) {
    if (image->empty()) return std::string("the ") + which + " image is empty";
    if (!cam->image_size.empty() &&
        (image->cols != cam->image_size.width || image->rows != cam->image_size.height)) {
      return size_mismatch(which, *image, *cam);
    }
  }
  PipelineStats& stats = stats_[i];
  Polylines& left_lines = left_lines_[i];
  Polylines& right_lines = right_lines_[i];

  auto t = Clock::now();
  extract(frames.left, frames.left_off, &left_lines, &stats.left_stripe);
  timings_.stripe_left_ms += ms_since(t);
  t = Clock::now();
  extract(frames.right, frames.right_off, &right_lines, &stats.right_stripe);
  timings_.stripe_right_ms += ms_since(t);
  const bool seen_left = !left_lines.empty();
  const bool seen_right = !right_lines.empty();
  if (!seen_left || !seen_right) {
    std::ostringstream os;
    if (!seen_left && !seen_right) {
      os << "no laser stripe found in either image (nothing of at least "
         << options_.stripe.min_length_px << " px reaching " << options_.stripe.start_contrast_dn
         << " DN over the laser-off frame); check the laser, the exposure and the part";
    } else {
      os << "laser stripe found in the " << (seen_left ? "left" : "right")
         << " image only; check the other camera's view and exposure";
    }
    return os.str();
  }

  t = Clock::now();
  if (!pairer_ || !same_camera(left, pairer_left_) || !same_camera(right, pairer_right_)) {
    pairer_ = std::make_unique<StereoPairer>(left, right, options_.pairing);
    pairer_left_ = left;
    pairer_right_ = right;
  }
  std::vector<StripePair>& pairs = pairs_[i];
  pairer_->pair(left_lines, right_lines, &pairs);
  stats.pairing = pairer_->stats();
  timings_.pairing_ms += ms_since(t);
  const int min_points = options_.fit.min_points;
  if (static_cast<int>(pairs.size()) < min_points) {
    const PairingStats& p = stats.pairing;
    std::ostringstream os;
    os << "too few stereo pairs: " << pairs.size() << " < " << min_points << " (of "
       << p.left_points << " left points: " << p.no_crossing << " without, " << p.ambiguous
       << " with several crossings, " << p.tangent << " too shallow, " << p.gap
       << " in gaps); check the calibration and the stripes";
    return os.str();
  }

  t = Clock::now();
  calib::Point3List& points = points_[i];
  triangulate_pairs(left, right, pairs, options_.triangulation, &points, &stats.triangulation);
  timings_.triangulation_ms += ms_since(t);
  if (static_cast<int>(points.size()) < min_points) {
    std::ostringstream os;
    os << "too few points after triangulation: " << points.size() << " < " << min_points << " ("
       << stats.triangulation.rejected << " pairs reproject worse than "
       << options_.triangulation.max_reprojection_px << " px); check the calibration";
    return os.str();
  }
  return {};
}

Result Pipeline::run(const calib::Camera& left, const calib::Camera& right,
                     std::span<const StereoFrames> frames) {
  const int n = static_cast<int>(frames.size());
  if (n == 0) return invalid_result("no frames to measure: give at least one stereo pair");
  if (n > 1 && options_.model == FitModel::kEllipse) {
    return invalid_result(
        "the ellipse model fits one section, from one pair of frames; use "
        "circle-axis or cylinder for " +
        std::to_string(n) + " profiles");
  }
  for (int i = 0; i < n; ++i) {
    if (std::string why = profile(left, right, frames[i], i); !why.empty()) {
      if (n > 1) {
        why = "profile " + std::to_string(i + 1) + " of " + std::to_string(n) + ": " + why;
      }
      return invalid_result(why);
    }
  }

  const auto t = Clock::now();
  fit_ = fit_profiles(options_.model, std::span<const calib::Point3List>(points_.data(), n),
                      options_.fit);
  timings_.fit_ms = ms_since(t);

  if (!fit_.valid) {
    Result r = invalid_result(fit_.reason);
    r.n_points = fit_.n_points;
    r.rms_fit_mm = fit_.rms_mm;
    r.arc_deg = fit_.arc_deg;
    return r;
  }
  Result r;
  r.diameter_mm = fit_.diameter_mm;
  r.uncertainty_mm = fit_.uncertainty_mm;
  r.major_axis_mm = fit_.major_axis_mm;
  r.n_points = fit_.n_points;
  r.n_profiles = n;
  r.rms_fit_mm = fit_.rms_mm;
  r.arc_deg = fit_.arc_deg;
  r.decision = decide(r.diameter_mm, options_.tolerance);
  return r;
}

Result measure_pair(const calib::Camera& left, const calib::Camera& right,
                    const cv::Mat& left_image, const cv::Mat& right_image, const cv::Mat& left_off,
                    const cv::Mat& right_off, const PipelineOptions& options) {
  Pipeline pipeline(options);
  return pipeline.measure_pair(left, right, left_image, right_image, left_off, right_off);
}

}  // namespace station::measure

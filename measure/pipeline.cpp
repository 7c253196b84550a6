// The diameter pipeline: stripes, pairs, points, fit, decision, with stage timings.
#include "measure/pipeline.h"

#include <chrono>
#include <sstream>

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
  profiles_.resize(1);
}

Pipeline::~Pipeline() = default;

void Pipeline::prepare(cv::Size image_size, int type) {
  if (steger_) steger_->prepare(image_size, type);
  if (columns_) columns_->prepare(image_size, type);
  for (auto* lines : {&left_lines_, &right_lines_}) lines->reserve(8192, 64);
  pairs_.reserve(8192);
  points_.reserve(8192);
  profiles_[0].reserve(8192);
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
  const auto captured = std::chrono::system_clock::now();
  const auto start = Clock::now();
  timings_ = StageTimings{};
  stats_ = PipelineStats{};
  left_lines_.clear();
  right_lines_.clear();
  pairs_.clear();
  points_.clear();
  fit_ = FitResult{};
  fit_.model = options_.model;
  Result r;
  try {
    r = run(left, right, left_image, right_image, left_off, right_off);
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

Result Pipeline::run(const calib::Camera& left, const calib::Camera& right,
                     const cv::Mat& left_image, const cv::Mat& right_image, const cv::Mat& left_off,
                     const cv::Mat& right_off) {
  for (const auto& [which, image, cam] :
       {std::tuple{"left", &left_image, &left}, std::tuple{"right", &right_image, &right}}) {
    if (image->empty()) return invalid_result(std::string("the ") + which + " image is empty");
    if (!cam->image_size.empty() &&
        (image->cols != cam->image_size.width || image->rows != cam->image_size.height)) {
      return invalid_result(size_mismatch(which, *image, *cam));
    }
  }

  auto t = Clock::now();
  extract(left_image, left_off, &left_lines_, &stats_.left_stripe);
  timings_.stripe_left_ms = ms_since(t);
  t = Clock::now();
  extract(right_image, right_off, &right_lines_, &stats_.right_stripe);
  timings_.stripe_right_ms = ms_since(t);
  const bool seen_left = !left_lines_.empty();
  const bool seen_right = !right_lines_.empty();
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
    return invalid_result(os.str());
  }

  t = Clock::now();
  if (!pairer_ || !same_camera(left, pairer_left_) || !same_camera(right, pairer_right_)) {
    pairer_ = std::make_unique<StereoPairer>(left, right, options_.pairing);
    pairer_left_ = left;
    pairer_right_ = right;
  }
  pairer_->pair(left_lines_, right_lines_, &pairs_);
  stats_.pairing = pairer_->stats();
  timings_.pairing_ms = ms_since(t);
  const int min_points = options_.fit.min_points;
  if (static_cast<int>(pairs_.size()) < min_points) {
    const PairingStats& p = stats_.pairing;
    std::ostringstream os;
    os << "too few stereo pairs: " << pairs_.size() << " < " << min_points << " (of "
       << p.left_points << " left points: " << p.no_crossing << " without, " << p.ambiguous
       << " with several crossings, " << p.tangent << " too shallow, " << p.gap
       << " in gaps); check the calibration and the stripes";
    return invalid_result(os.str());
  }

  t = Clock::now();
  triangulate_pairs(left, right, pairs_, options_.triangulation, &points_, &stats_.triangulation);
  timings_.triangulation_ms = ms_since(t);
  if (static_cast<int>(points_.size()) < min_points) {
    std::ostringstream os;
    os << "too few points after triangulation: " << points_.size() << " < " << min_points << " ("
       << stats_.triangulation.rejected << " pairs reproject worse than "
       << options_.triangulation.max_reprojection_px << " px); check the calibration";
    return invalid_result(os.str());
  }

  t = Clock::now();
  profiles_[0].swap(points_);
  fit_ = fit_profiles(options_.model, profiles_, options_.fit);
  profiles_[0].swap(points_);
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

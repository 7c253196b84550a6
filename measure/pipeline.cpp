// The diameter pipeline: stripes, pairs, points, fit, decision, with stage timings.
#include "measure/pipeline.h"

#include <pthread.h>

#include <algorithm>
#include <atomic>
#include <chrono>
#include <cmath>
#include <condition_variable>
#include <cstdio>
#include <exception>
#include <mutex>
#include <numbers>
#include <sstream>
#include <string>
#include <system_error>
#include <thread>
#include <utility>

#include <Eigen/Geometry>

#include "measure/calibration_share.h"
#include "measure/error.h"
#include "measure/plane.h"
#include "measure/stripe_extractor.h"
#include "measure/stripe_methods.h"
#include "measure/stripe_options.h"

namespace station::measure {

namespace {

using Clock = std::chrono::steady_clock;

double ms_since(Clock::time_point start) {
  return std::chrono::duration<double, std::milli>(Clock::now() - start).count();
}

// The pipeline's words for a fit model's unmet needs (check_fit_needs).
const FitNeedMessages& fit_need_messages() {
  static const FitNeedMessages messages{
      [](const FitModelInfo& m) {
        return "the " + std::string(m.name) +
               " fit needs the part's axis direction (world coordinates); configure it or "
               "choose the " +
               fit_model_names([](const FitModelInfo& o) { return o.axis != AxisUse::kRequired; }) +
               " model";
      },
      [](const FitModelInfo& m, int profiles) {
        return "the " + std::string(m.name) +
               " model fits one section, from one pair of frames; use " +
               fit_model_names([&](const FitModelInfo& o) { return o.takes(profiles); }) + " for " +
               std::to_string(profiles) + " profiles";
      }};
  return messages;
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

// A number with `decimals` decimals, for reasons.
std::string fixed(double v, int decimals = 3) {
  char buf[64];
  std::snprintf(buf, sizeof buf, "%.*f", decimals, v);
  return buf;
}

// Runs a stripe extractor, naming the camera in what it throws (a cap, a frame of the wrong type).
template <typename Extract>
void on_camera(const char* which, Extract extract) {
  try {
    extract();
  } catch (const MeasureError& e) {
    throw MeasureError(std::string(which) + " image: " + e.what());
  }
}

}  // namespace

void validate(const PlausibilityOptions& o) {
  auto fail = [](const char* field, const char* what) {
    throw MeasureError(std::string("gates option ") + field + " " + what);
  };
  if (!(o.stripe_noise_px > 0.0 && std::isfinite(o.stripe_noise_px))) {
    fail("stripe_noise_px", "must be a positive number of pixels");
  }
  if (!(o.max_rms_factor >= 0.0 && std::isfinite(o.max_rms_factor))) {
    fail("max_rms_factor", "must be 0 (off) or positive");
  }
  if (!(o.min_rms_limit_mm >= 0.0 && std::isfinite(o.min_rms_limit_mm))) {
    fail("min_rms_limit_mm", "must be a non-negative number of mm");
  }
  if (!(o.max_plane_rms_factor >= 0.0 && std::isfinite(o.max_plane_rms_factor))) {
    fail("max_plane_rms_factor", "must be 0 (off) or positive");
  }
  if (!(o.max_rejected_fraction > 0.0 && o.max_rejected_fraction <= 1.0)) {
    fail("max_rejected_fraction", "must be in (0, 1] (1 is off)");
  }
  if (!(o.nominal_range_fraction >= 0.0 && o.nominal_range_fraction < 1.0)) {
    fail("nominal_range_fraction", "must be in [0, 1)");
  }
  if (!(o.nominal_range_tolerances >= 0.0 && std::isfinite(o.nominal_range_tolerances))) {
    fail("nominal_range_tolerances", "must be a non-negative number");
  }
  if (o.check_nominal_range && o.nominal_range_fraction == 0.0 &&
      o.nominal_range_tolerances == 0.0) {
    fail("nominal_range_fraction",
         "and nominal_range_tolerances are both 0: the range would be the nominal alone; turn "
         "check_nominal_range off instead");
  }
}

std::optional<DiameterRange> plausible_range(const Tolerance& t, const PlausibilityOptions& o) {
  if (!o.check_nominal_range || !t.configured()) return std::nullopt;
  const double half = std::max(o.nominal_range_fraction * t.nominal_mm,
                               o.nominal_range_tolerances * t.tolerance_mm);
  return DiameterRange{t.nominal_mm - half, t.nominal_mm + half};
}

// One camera's rays closer than this to the laser sheet are not crossed with it (one_camera).
constexpr double kMinRaySheetAngleDeg = 5.0;

double mean_mm_per_px(const calib::Camera& left, const calib::Camera& right,
                      std::span<const Eigen::Vector3d> points) {
  if (points.empty()) return std::nan("");
  double sum = 0.0;
  for (const calib::Camera* cam : {&left, &right}) {
    const double f = 0.5 * (std::abs(cam->intrinsics.fx) + std::abs(cam->intrinsics.fy));
    double depth = 0.0;
    for (const auto& p : points) depth += std::abs(cam->pose.to_camera(p).z());
    sum += depth / static_cast<double>(points.size()) / f;
  }
  return 0.5 * sum;
}

void validate(const PipelineOptions& o) {
  validate(o.stripe);
  validate(o.pairing);
  validate(o.fit);
  validate(o.tolerance);
  validate(o.gates);
  validate(o.sheet_outliers);
  validate(o.tilt_bias);
  validate(o.grazing);
  if (!(o.triangulation.max_reprojection_px > 0.0)) {
    throw MeasureError("triangulation option max_reprojection_px must be positive");
  }
  for (const auto& [name, cov] : {std::pair{"left_covariance", &o.left_covariance},
                                  std::pair{"right_covariance", &o.right_covariance}}) {
    if (*cov && !((*cov)->allFinite() && (*cov)->diagonal().minCoeff() >= 0.0)) {
      throw MeasureError(
          std::string("pipeline option ") + name +
          " must be finite with a non-negative diagonal (a camera's calibration "
          "covariance, calib::CameraRecord::covariance); leave it unset without one");
    }
  }
  if (o.travel_direction &&
      !(o.travel_direction->allFinite() && o.travel_direction->norm() > 0.0)) {
    throw MeasureError(
        "pipeline option travel_direction must be a finite, non-zero vector (the direction the "
        "part moves in, world frame); leave it unset for profiles taken where they are seen");
  }
  if (o.stripe_threads != 1 && o.stripe_threads != 2) {
    throw MeasureError("pipeline option stripe_threads " + std::to_string(o.stripe_threads) +
                       " must be 1 (both cameras' stripes on the calling thread) or 2 (the right "
                       "camera's on a thread of its own)");
  }
  const std::string why = check_fit_needs(fit_model_info(o.model), std::nullopt,
                                          o.fit.axis_direction.has_value(), fit_need_messages());
  if (!why.empty()) throw MeasureError(why);
}

// Spins until ready() or for at most `budget`, with the CPU's pause hint, yielding the core every
// 64 turns to any other thread that wants it; true if ready. A hand-over through a condition
// variable costs a wake-up of the sleeping thread (some 40 us on this project's CI machine,
// docs/measurement.md "Threads"), two thirds of the triangulation's half.
template <typename Ready>
bool spin_until(Ready ready, std::chrono::microseconds budget) {
  const auto end = Clock::now() + budget;
  for (int i = 0;; ++i) {
    if (ready()) return true;
#if defined(__x86_64__) || defined(__i386__)
    __builtin_ia32_pause();
#endif
    if (i % 64 == 63) {
      if (Clock::now() >= end) return ready();
      std::this_thread::yield();
    }
  }
}

// A thread that lives as long as the Pipeline, for the right camera's stripe extraction (with an
// extractor of its own) and for half of the pairs' triangulation: one job at a time, handed over
// under a mutex, so that no measurement starts a thread. A job touches only what its caller
// leaves alone from start() until wait() returns (the job's outputs, the worker's extractor);
// what it throws is carried back and rethrown by the caller, so that the result and its reason
// are those of the one-thread path.
class Pipeline::Worker {
 public:
  explicit Worker(const StripeOptions& options) : extractor_(make_stripe_extractor(options)) {
    try {
      thread_ = std::thread([this] { loop(); });
    } catch (const std::system_error& e) {
      throw MeasureError(std::string("cannot start the stripe thread (") + e.what() +
                         "); set stripe_threads to 1 to extract both cameras on one thread");
    }
    // Its name in top -H and in a debugger (at most 15 characters); a failure costs only that.
    pthread_setname_np(thread_.native_handle(), "stripe-right");
  }

  ~Worker() {
    {
      std::lock_guard lock(mutex_);
      stop_ = true;
    }
    job_ready_.notify_one();
    thread_.join();
  }

  Worker(const Worker&) = delete;
  Worker& operator=(const Worker&) = delete;

  // Between jobs only: the thread does not touch it then.
  StripeExtractor& extractor() { return *extractor_; }

  // Runs job() on the thread; `job` (a callable, not copied: nothing is allocated) must stay put
  // until wait() returns.
  template <typename Job>
  void start(Job& job) {
    {
      std::lock_guard lock(mutex_);
      job_ = &job;
      run_ = [](void* j) { (*static_cast<Job*>(j))(); };
      done_ = false;
      done_flag_.store(false, std::memory_order_relaxed);
      pending_flag_.store(true, std::memory_order_release);
    }
    job_ready_.notify_one();
  }

  struct Outcome {
    double ms = 0.0;           // the job's wall time
    std::exception_ptr error;  // what it threw, or null
  };
  // Blocks until the job started last is done.
  Outcome wait() {
    // The two halves of a stage end close together: spin a little before sleeping.
    spin_until([this] { return done_flag_.load(std::memory_order_acquire); }, kSpin);
    std::unique_lock lock(mutex_);
    job_done_.wait(lock, [this] { return done_; });
    return Outcome{ms_, std::exchange(error_, nullptr)};
  }

 private:
  void loop() {
    std::unique_lock lock(mutex_);
    for (;;) {
      if (job_ == nullptr && !stop_) {
        // The triangulation's half follows the stripes' within the pairing's time: spin for it
        // a little before sleeping (at most kSpin of CPU after each job).
        lock.unlock();
        spin_until([this] { return pending_flag_.load(std::memory_order_acquire); }, kSpin);
        lock.lock();
      }
      job_ready_.wait(lock, [this] { return job_ != nullptr || stop_; });
      // The Pipeline waits for every job it starts, so stop never comes with one pending.
      if (stop_) return;
      void* const job = std::exchange(job_, nullptr);
      pending_flag_.store(false, std::memory_order_relaxed);
      void (*const run)(void*) = run_;
      lock.unlock();
      const auto t = Clock::now();
      std::exception_ptr error;
      try {
        run(job);
      } catch (...) {
        error = std::current_exception();
      }
      const double ms = ms_since(t);
      lock.lock();
      ms_ = ms;
      error_ = std::move(error);
      done_ = true;
      done_flag_.store(true, std::memory_order_release);
      job_done_.notify_one();
    }
  }

  static constexpr std::chrono::microseconds kSpin{150};

  std::unique_ptr<StripeExtractor> extractor_;
  std::mutex mutex_;
  std::condition_variable job_ready_;
  std::condition_variable job_done_;
  // Under mutex_:
  void* job_ = nullptr;  // pending, until the thread takes it
  void (*run_)(void*) = nullptr;
  bool done_ = false;
  bool stop_ = false;
  double ms_ = 0.0;
  std::exception_ptr error_;
  // Copies of job_ != nullptr and done_ for the spins, written under mutex_; the decisions are
  // taken under mutex_ as before.
  std::atomic<bool> pending_flag_{false};
  std::atomic<bool> done_flag_{false};
  std::thread thread_;  // started last, once everything it reads is constructed
};

Pipeline::Pipeline(const PipelineOptions& options) : options_(options) {
  validate(options_);
  if (options_.tilt_bias.blur_variance_px2 == 0.0) {
    options_.tilt_bias.blur_variance_px2 = ridge_blur_variance_px2(options_.stripe);
  }
  extractor_ = make_stripe_extractor(options_.stripe);
  if (options_.stripe_threads == 2) worker_ = std::make_unique<Worker>(options_.stripe);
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
  kept_.resize(n);
  sigmas_.resize(n);
  stats_.resize(n);
  for (size_t i = old; i < static_cast<size_t>(n); ++i) {
    for (auto* lines : {&left_lines_[i], &right_lines_[i]}) lines->reserve(8192, 64);
    pairs_[i].reserve(8192);
    points_[i].reserve(8192);
    kept_[i].reserve(8192);
    sigmas_[i].reserve(8192);
  }
}

void Pipeline::prepare(cv::Size image_size, int type) {
  extractor_->prepare(image_size, type);
  if (worker_) worker_->extractor().prepare(image_size, type);
  ensure_profiles(1);
  triangulated_.reserve(8192);
  if (worker_) {
    worker_pairs_.reserve(8192);
    worker_triangulated_.reserve(8192);
  }
}

void Pipeline::extract(const cv::Mat& image, const cv::Mat& off, Polylines* out,
                       StripeStats* stats) {
  extractor_->extract(image, off, out);
  *stats = extractor_->stats();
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
    kept_[i].clear();
    sigmas_[i].clear();
    stats_[i] = PipelineStats{};
  }
  profile_count_ = static_cast<int>(frames.size());
  gates_ = GateFigures{};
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

  // The pairer of these cameras (made again when they change). What its making throws (cameras
  // that coincide) is held for the pairing stage, so that a stripe missing is said first.
  std::exception_ptr pairer_error;
  if (!pairer_ || !same_camera(left, pairer_left_) || !same_camera(right, pairer_right_)) {
    pairer_.reset();
    try {
      pairer_ = std::make_unique<StereoPairer>(left, right, options_.pairing);
      pairer_left_ = left;
      pairer_right_ = right;
    } catch (const MeasureError&) {
      pairer_error = std::current_exception();
    }
  }

  const auto stripes = Clock::now();
  auto t = stripes;
  if (worker_) {
    // The worker also prepares the right stripe for the pairing, while this thread extracts the
    // left one.
    auto right_job = [&] {
      worker_->extractor().extract(frames.right, frames.right_off, &right_lines);
      stats.right_stripe = worker_->extractor().stats();
      if (pairer_) pairer_->prepare(right_lines);
    };
    worker_->start(right_job);
    t = Clock::now();
    std::exception_ptr left_error;
    try {
      on_camera("left",
                [&] { extract(frames.left, frames.left_off, &left_lines, &stats.left_stripe); });
    } catch (...) {
      // Held until the worker is done: it writes into this profile and reads the frames.
      left_error = std::current_exception();
    }
    timings_.stripe_left_ms += ms_since(t);
    Worker::Outcome right = worker_->wait();
    timings_.stripe_right_ms += right.ms;
    timings_.stripe_ms += ms_since(stripes);
    if (left_error) {
      // As on one thread, which stops at the left camera: nothing of the right one is kept.
      right_lines.clear();
      stats.right_stripe = StripeStats{};
      std::rethrow_exception(left_error);
    }
    if (right.error) on_camera("right", [&] { std::rethrow_exception(right.error); });
  } else {
    on_camera("left",
              [&] { extract(frames.left, frames.left_off, &left_lines, &stats.left_stripe); });
    timings_.stripe_left_ms += ms_since(t);
    t = Clock::now();
    on_camera("right",
              [&] { extract(frames.right, frames.right_off, &right_lines, &stats.right_stripe); });
    timings_.stripe_right_ms += ms_since(t);
    timings_.stripe_ms += ms_since(stripes);
  }
  const bool seen_left = !left_lines.empty();
  const bool seen_right = !right_lines.empty();
  if (seen_left != seen_right && options_.one_camera && options_.laser_plane) {
    if (pairer_error) std::rethrow_exception(pairer_error);
    return seen_left ? one_camera(left, left_lines, i) : one_camera(right, right_lines, i);
  }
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
  if (pairer_error) std::rethrow_exception(pairer_error);
  std::vector<StripePair>& pairs = pairs_[i];
  calib::Point3List& points = points_[i];
  const auto method = options_.triangulation.method;
  // With the worker, it pairs and triangulates the first half of the left points while this
  // thread does the second (2 x 165 for the paper rig: 0.06 ms for each half's pairing and
  // as much for its triangulation, against some 0.01 ms for the hand-over).
  constexpr int kSplitPoints = 64;
  bool triangulated = false;
  auto searched = t;
  if (worker_ && left_lines.total_points() >= kSplitPoints) {
    PairingStats total = pairer_->plan(left_lines);
    PairingStats first;
    PairingStats second;
    auto first_half = [&] {
      pairer_->search(left_lines, 0, 2, &worker_pairs_, &first);
      worker_triangulated_.resize(worker_pairs_.size());
      triangulate_each(left, right, worker_pairs_, method, worker_triangulated_);
    };
    worker_->start(first_half);
    std::exception_ptr error;
    try {
      pairer_->search(left_lines, 1, 2, &pairs, &second);
      searched = Clock::now();
      triangulated_.resize(pairs.size());
      triangulate_each(left, right, pairs, method, triangulated_);
    } catch (...) {
      error = std::current_exception();  // held until the worker is done with the stripes
    }
    Worker::Outcome worker = worker_->wait();
    if (error) std::rethrow_exception(error);
    if (worker.error) std::rethrow_exception(worker.error);
    // In the left points' order, as pair() and triangulate_each() on one thread give them.
    pairs.insert(pairs.begin(), worker_pairs_.begin(), worker_pairs_.end());
    triangulated_.insert(triangulated_.begin(), worker_triangulated_.begin(),
                         worker_triangulated_.end());
    StereoPairer::merge(first, &total);
    StereoPairer::merge(second, &total);
    stats.pairing = total;
    // This thread's pairing, then its triangulation and the wait for the worker's.
    timings_.pairing_ms += std::chrono::duration<double, std::milli>(searched - t).count();
    triangulated = true;
  } else {
    pairer_->pair(left_lines, right_lines, &pairs);
    stats.pairing = pairer_->stats();
    timings_.pairing_ms += ms_since(t);
  }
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

  t = triangulated ? searched : Clock::now();
  if (!triangulated) {
    triangulated_.resize(pairs.size());
    triangulate_each(left, right, pairs, method, triangulated_);
  }
  keep_triangulated(triangulated_, options_.triangulation, &points, &stats.triangulation,
                    &kept_[i]);
  timings_.triangulation_ms += ms_since(t);
  const TriangulationStats& tri = stats.triangulation;
  const int lost = tri.invalid + tri.rejected;
  const double lost_fraction = tri.pairs > 0 ? static_cast<double>(lost) / tri.pairs : 0.0;
  gates_.rejected_fraction = std::isnan(gates_.rejected_fraction)
                                 ? lost_fraction
                                 : std::max(gates_.rejected_fraction, lost_fraction);
  if (lost_fraction > options_.gates.max_rejected_fraction) {
    std::ostringstream os;
    os << "cameras disagree: " << lost << " of " << tri.pairs << " stereo pairs ("
       << fixed(100.0 * lost_fraction, 0) << "%) do not triangulate (" << tri.invalid
       << ") or reproject worse than triangulation.max_reprojection_px "
       << options_.triangulation.max_reprojection_px << " px (" << tri.rejected
       << "), more than gates.max_rejected_fraction "
       << fixed(100.0 * options_.gates.max_rejected_fraction, 0)
       << "%; check that the calibration is this rig's";
    return os.str();
  }
  if (static_cast<int>(points.size()) < min_points) {
    std::ostringstream os;
    os << "too few points after triangulation: " << points.size() << " < " << min_points << " ("
       << stats.triangulation.rejected << " pairs reproject worse than "
       << options_.triangulation.max_reprojection_px << " px); check the calibration";
    return os.str();
  }
  stats.mm_per_px = mean_mm_per_px(left, right, points);
  if (std::string why = drop_off_sheet_points(i); !why.empty()) return why;
  // Only for the fits that use them: 0.027 ms a profile of 330 points (bench_measure).
  if (options_.fit.weights == FitWeights::kExpected) {
    t = Clock::now();
    expected_sigmas(left, right, pairs, kept_[i], points, options_.triangulation.precision,
                    &sigmas_[i]);
    timings_.triangulation_ms += ms_since(t);
  }
  // The laser sheet is a plane: its points off their own plane are what the sheet gate judges.
  const PlaneFit plane = fit_plane_robust(points);
  if (plane.valid) stats.plane_rms_mm = plane.rms_mm;
  stats.cameras_used = 2;
  return {};
}

std::string Pipeline::one_camera(const calib::Camera& camera, const Polylines& lines, int i,
                                 double offset_mm, const Eigen::Vector2d& tilt) {
  const calib::LaserPlane& sheet = *options_.laser_plane;
  // The plane, moved and turned about its point for the uncertainty (in-plane axes u, v).
  const Eigen::Vector3d n0 = sheet.normal.normalized();
  const Eigen::Vector3d u = n0.unitOrthogonal();
  const Eigen::Vector3d v = n0.cross(u);
  const Eigen::Vector3d n = (n0 + tilt.x() * u + tilt.y() * v).normalized();
  const Eigen::Vector3d origin = sheet.point + offset_mm * n0;
  const Eigen::Matrix3d Rt = camera.pose.R.transpose();
  const Eigen::Vector3d centre = camera.pose.center();
  const double f = 0.5 * (std::abs(camera.intrinsics.fx) + std::abs(camera.intrinsics.fy));
  // A ray within this angle of the sheet crosses it too far from where a pixel's error allows.
  const double min_sin = std::sin(kMinRaySheetAngleDeg * std::numbers::pi / 180.0);
  calib::Point3List& points = points_[i];
  points.clear();
  sigmas_[i].clear();
  kept_[i].clear();
  double sheet_mm_per_px = 0.0;
  int grazing = 0;
  for (const StripePoint& p : lines.all_points()) {
    const auto ideal = camera.undistort(Eigen::Vector2d(p.x, p.y));
    if (!ideal) continue;
    const Eigen::Vector3d d = (Rt * ideal->homogeneous()).normalized();
    const double along = n.dot(d);
    if (std::abs(along) < min_sin) {
      ++grazing;
      continue;
    }
    const double s = n.dot(origin - centre) / along;
    if (!(s > 0.0)) continue;  // the sheet behind the camera along this ray
    const Eigen::Vector3d x = centre + s * d;
    points.push_back(x);
    // A pixel across the ray moves the crossing by depth / f, over the ray's angle to the sheet.
    sheet_mm_per_px += camera.pose.to_camera(x).z() / f / std::abs(along);
  }
  PipelineStats& stats = stats_[i];
  stats.cameras_used = 1;
  stats.plane_rms_mm = std::nan("");  // on the plane by construction: no sheet gate
  const int min_points = options_.fit.min_points;
  if (static_cast<int>(points.size()) < min_points) {
    std::ostringstream os;
    os << "laser stripe found in the " << camera.name << " image only, and too few of its "
       << "points cross the calibrated laser plane: " << points.size() << " < " << min_points
       << " (" << grazing << " rays within " << kMinRaySheetAngleDeg
       << " degrees of the sheet); check the other camera's view and exposure";
    return os.str();
  }
  stats.mm_per_px = sheet_mm_per_px / static_cast<double>(points.size());
  return {};
}

std::string Pipeline::drop_off_sheet_points(int i) {
  PipelineStats& stats = stats_[i];
  stats.sheet = SheetOutlierStats{};
  stats.off_sheet = 0;
  const SheetOutlierOptions& o = options_.sheet_outliers;
  if (!options_.laser_plane || o.max_distance_factor == 0.0) return {};
  const double limit = sheet_outlier_limit_mm(o, options_.gates.stripe_noise_px * stats.mm_per_px);
  // The pairs' indices stay parallel to the points (for the expected sigmas and the calibration's
  // share).
  stats.sheet = drop_off_sheet(*options_.laser_plane, limit, &points_[i], &kept_[i]);
  stats.off_sheet = stats.sheet.off_sheet;
  if (std::string why = off_sheet_reason(stats.sheet, o); !why.empty()) return why;
  const int min_points = options_.fit.min_points;
  if (static_cast<int>(points_[i].size()) < min_points) {
    return "too few points on the calibrated laser plane: " + std::to_string(points_[i].size()) +
           " < " + std::to_string(min_points) + " (" + std::to_string(stats.off_sheet) +
           " further than " + fixed(limit, 3) +
           " mm from it); check the stripes for reflections, or recalibrate the laser plane "
           "(stationctl calibrate --laser) if the rig or the laser moved";
  }
  return {};
}

std::string Pipeline::refine_from_first_fit(const calib::Camera& left, const calib::Camera& right,
                                            std::span<const StereoFrames> frames) {
  const auto part = part_cylinder(fit_);
  if (!part) return {};
  const bool tilt = corrects_tilt_bias();
  const int n = static_cast<int>(frames.size());
  bool changed = false;
  for (int i = 0; i < n; ++i) {
    if (stats_[i].cameras_used != 2) continue;
    // The points and the part where the cameras saw them, when run() moved them along the travel.
    const Eigen::Vector3d to_world = -travel_shift(frames[i].travel_mm);
    PartCylinder seen = *part;
    seen.axis_point += to_world;
    if (options_.grazing.enabled()) {
      stats_[i].grazing = drop_grazing(options_.grazing, seen, left, right, to_world, &points_[i],
                                       &kept_[i], &sigmas_[i]);
      changed = changed || stats_[i].grazing.dropped > 0;
      const int min_points = options_.fit.min_points;
      if (static_cast<int>(points_[i].size()) < min_points) {
        const std::string prefix =
            n > 1 ? "profile " + std::to_string(i + 1) + " of " + std::to_string(n) + ": " : "";
        return prefix +
               "too few points after the grazing gate: " + std::to_string(points_[i].size()) +
               " < " + std::to_string(min_points) + " (" +
               std::to_string(stats_[i].grazing.dropped) +
               " dropped where a camera sees the surface more than grazing.max_view_angle_deg " +
               fixed(options_.grazing.max_view_angle_deg, 1) +
               " degrees from its normal); raise the limit, or aim the cameras at the lit side";
      }
    }
    if (tilt) {
      stats_[i].tilt_bias = correct_tilt_bias(*options_.laser_plane, options_.tilt_bias, seen, left,
                                              right, to_world, &points_[i]);
      changed = changed || stats_[i].tilt_bias.corrected > 0;
    }
  }
  if (changed) {
    fit_ = fit_profiles(options_.model, std::span<const calib::Point3List>(points_.data(), n),
                        fit_options(n));
  }
  return {};
}

Eigen::Vector3d Pipeline::travel_shift(double travel_mm) const {
  if (!options_.travel_direction) return Eigen::Vector3d::Zero();
  return -travel_mm * options_.travel_direction->normalized();
}

void Pipeline::move_along_travel(int i, double travel_mm) {
  const Eigen::Vector3d shift = travel_shift(travel_mm);
  for (Eigen::Vector3d& p : points_[i]) p += shift;
}

double Pipeline::laser_plane_share(const calib::Camera& left, const calib::Camera& right,
                                   std::span<const StereoFrames> frames) {
  const int n = static_cast<int>(frames.size());
  // The diameter's change when the plane moves by its standard deviation along its normal and
  // turns by its larger tilt's about either in-plane axis, in quadrature (a first-order
  // propagation by finite differences; the tilts' axes are not stored, so the larger one serves
  // for both). The points of the one-camera profiles are made again from their stripes, and
  // placed along the travel as run() placed them; put back as they were after.
  const calib::LaserPlane& sheet = *options_.laser_plane;
  const double offset = std::isfinite(sheet.sigma_offset_mm) ? sheet.sigma_offset_mm : 0.0;
  const double tilt_deg = sheet.sigma_tilt_deg.allFinite() ? sheet.sigma_tilt_deg.maxCoeff() : 0.0;
  const double tilt = tilt_deg * std::numbers::pi / 180.0;
  const FitResult nominal = fit_;
  double sum = 0.0;
  const std::pair<double, Eigen::Vector2d> steps[] = {
      {offset, {0, 0}}, {0.0, {tilt, 0}}, {0.0, {0, tilt}}};
  // Profile i's points from its one camera with the plane moved by dz and turned by dt.
  const auto remake = [&](int i, double dz, const Eigen::Vector2d& dt) {
    const bool left_seen = !left_lines_[i].empty();
    const bool ok = one_camera(left_seen ? left : right,
                               left_seen ? left_lines_[i] : right_lines_[i], i, dz, dt)
                        .empty();
    if (ok && options_.travel_direction) move_along_travel(i, frames[i].travel_mm);
    return ok;
  };
  for (const auto& [dz, dt] : steps) {
    if (dz == 0.0 && dt.isZero()) continue;
    bool ok = true;
    for (int i = 0; i < n && ok; ++i) {
      if (stats_[i].cameras_used == 1) ok = remake(i, dz, dt);
    }
    const FitResult moved =
        ok ? fit_profiles(options_.model, std::span<const calib::Point3List>(points_.data(), n),
                          fit_options(n))
           : FitResult{};
    // A perturbed fit that fails leaves the share unknown: NaN, so the result is not trusted.
    const double d = moved.valid ? moved.diameter_mm - nominal.diameter_mm : std::nan("");
    sum += d * d;
  }
  for (int i = 0; i < n; ++i) {
    if (stats_[i].cameras_used == 1) remake(i, 0.0, Eigen::Vector2d::Zero());
  }
  fit_ = nominal;
  return std::sqrt(sum);
}

FitOptions Pipeline::fit_options(int n) const {
  FitOptions options = options_.fit;
  // The fits check the sigmas against each profile's points (detail::expected_weights).
  options.point_sigmas_mm = std::span<const std::vector<double>>(sigmas_.data(), n);
  return options;
}

std::string Pipeline::judge(int n, double diameter_mm) {
  const PlausibilityOptions& o = options_.gates;
  double weighted = 0.0;
  int count = 0;
  int worst = -1;
  for (int i = 0; i < n; ++i) {
    const int m = static_cast<int>(points_[i].size());
    weighted += stats_[i].mm_per_px * m;
    count += m;
    if (std::isfinite(stats_[i].plane_rms_mm) &&
        (worst < 0 || stats_[i].plane_rms_mm > stats_[worst].plane_rms_mm)) {
      worst = i;
    }
  }
  GateFigures& g = gates_;
  g.mm_per_px = count > 0 ? weighted / count : std::nan("");
  g.scatter_mm = o.stripe_noise_px * g.mm_per_px;
  g.rms_mm = fit_.rms_mm;
  const std::string scale = "gates.stripe_noise_px " + fixed(o.stripe_noise_px, 3) + " px x " +
                            fixed(g.mm_per_px, 4) + " mm/px at the points";
  if (o.max_rms_factor > 0.0) {
    g.rms_limit_mm = std::max(o.max_rms_factor * g.scatter_mm, o.min_rms_limit_mm);
    // Also a residual that is not a number: nothing finite may pass as plausible.
    if (!(g.rms_mm <= g.rms_limit_mm)) {
      return "fit residual too large: RMS " + fixed(g.rms_mm, 4) + " mm, more than the " +
             fixed(g.rms_limit_mm, 4) + " mm the stripe noise allows (gates.max_rms_factor " +
             fixed(o.max_rms_factor, 1) + " x " + scale + ", at least gates.min_rms_limit_mm " +
             fixed(o.min_rms_limit_mm, 3) +
             " mm): the points are not one section of the part; check the stripes (exposure, "
             "bit depth, laser-off frames, reflections) and the calibration";
    }
  }
  if (o.max_plane_rms_factor > 0.0 && worst >= 0) {
    g.plane_rms_mm = stats_[worst].plane_rms_mm;
    g.plane_limit_mm = std::max(o.max_plane_rms_factor * g.scatter_mm, o.min_rms_limit_mm);
    if (g.plane_rms_mm > g.plane_limit_mm) {
      std::string which =
          n > 1 ? "profile " + std::to_string(worst + 1) + "'s points lie " : "the points lie ";
      return "cameras disagree: " + which + fixed(g.plane_rms_mm, 4) +
             " mm RMS off their plane, more than the " + fixed(g.plane_limit_mm, 4) +
             " mm a laser sheet allows (gates.max_plane_rms_factor " +
             fixed(o.max_plane_rms_factor, 1) + " x " + scale +
             "): the two cameras do not see the same stripe; check that the left and right images "
             "(and calibrations) are not swapped and that the calibration is this rig's";
    }
  }
  if (const auto range = plausible_range(options_.tolerance, o)) {
    if (!(diameter_mm >= range->min_mm && diameter_mm <= range->max_mm)) {
      return "diameter " + fixed(diameter_mm, 3) + " mm is implausibly far from the nominal " +
             fixed(options_.tolerance.nominal_mm, 3) + " mm (range " + fixed(range->min_mm, 3) +
             " to " + fixed(range->max_mm, 3) + " mm: the larger of gates.nominal_range_fraction " +
             fixed(100.0 * o.nominal_range_fraction, 0) +
             "% of the nominal and gates.nominal_range_tolerances " +
             fixed(o.nominal_range_tolerances, 1) + " x the tolerance " +
             fixed(options_.tolerance.tolerance_mm, 3) +
             " mm); check the part type, the calibration and the stripes";
    }
  }
  return {};
}

Result Pipeline::run(const calib::Camera& left, const calib::Camera& right,
                     std::span<const StereoFrames> frames) {
  const int n = static_cast<int>(frames.size());
  if (n == 0) return invalid_result("no frames to measure: give at least one stereo pair");
  if (std::string why =
          check_fit_needs(fit_model_info(options_.model), n,
                          options_.fit.axis_direction.has_value(), fit_need_messages());
      !why.empty()) {
    return invalid_result(std::move(why));
  }
  for (int i = 0; i < n; ++i) {
    const std::string prefix =
        n > 1 ? "profile " + std::to_string(i + 1) + " of " + std::to_string(n) + ": " : "";
    std::string why;
    try {
      why = profile(left, right, frames[i], i);
    } catch (const MeasureError& e) {
      throw MeasureError(prefix + e.what());
    }
    if (!why.empty()) return invalid_result(prefix + why);
    if (options_.travel_direction) {
      const double travel = frames[i].travel_mm;
      if (!std::isfinite(travel)) {
        return invalid_result(prefix + "its travel_mm is not a finite number; check the encoder");
      }
      move_along_travel(i, travel);
    }
  }

  const auto t = Clock::now();
  fit_ = fit_profiles(options_.model, std::span<const calib::Point3List>(points_.data(), n),
                      fit_options(n));
  if (fit_.valid && (options_.grazing.enabled() || corrects_tilt_bias())) {
    if (std::string why = refine_from_first_fit(left, right, frames); !why.empty()) {
      return invalid_result(std::move(why));
    }
  }
  int cameras_used = 2;
  for (int i = 0; i < n; ++i) cameras_used = std::min(cameras_used, stats_[i].cameras_used);
  double plane_share_mm = 0.0;  // the laser plane's share of the uncertainty, one camera only
  if (cameras_used == 1 && fit_.valid) plane_share_mm = laser_plane_share(left, right, frames);
  CalibrationShare calibration;
  // The cameras' shares are propagated through stereo profiles only (measure/calibration_share.h).
  const int stereo =
      static_cast<int>(std::count_if(stats_.begin(), stats_.begin() + n,
                                     [](const PipelineStats& s) { return s.cameras_used == 2; }));
  if (fit_.valid && stereo > 0 && (options_.left_covariance || options_.right_covariance)) {
    std::vector<ShareProfile> share(n);
    // The pairs of the points fitted: without those the gates dropped (a reflection off the sheet
    // would be re-triangulated into the share's fits).
    std::vector<std::vector<StripePair>> fitted_pairs(n);
    for (int i = 0; i < n; ++i) {
      if (stats_[i].cameras_used == 2) {
        fitted_pairs[i].reserve(kept_[i].size());
        for (const int k : kept_[i]) fitted_pairs[i].push_back(pairs_[i][k]);
        share[i].pairs = fitted_pairs[i];
        share[i].sigmas_mm = sigmas_[i];
      }
      share[i].fixed_points = points_[i];
      share[i].shift_mm = travel_shift(frames[i].travel_mm);
    }
    calibration =
        calibration_share(left, right, options_.left_covariance, options_.right_covariance, share,
                          options_.model, options_.fit, options_.triangulation);
  }
  timings_.fit_ms = ms_since(t);

  std::string doubt = fit_.valid ? judge(n, fit_.diameter_mm) : fit_.reason;
  if (!doubt.empty()) {
    // The fit's figures stay for diagnosis; the diameter never comes with an invalid result.
    Result r = invalid_result(std::move(doubt));
    r.n_points = fit_.n_points;
    r.n_profiles = n;
    r.rms_fit_mm = fit_.rms_mm;
    r.arc_deg = fit_.arc_deg;
    return r;
  }
  Result r;
  r.diameter_mm = fit_.diameter_mm;
  std::vector<UncertaintyComponent> budget = {{kStripeNoiseComponent, fit_.uncertainty_mm}};
  std::string missing, not_propagated;
  const auto add = [](std::string* list, const char* name) {
    *list += list->empty() ? name : std::string(" and ") + name;
  };
  for (const auto& [name, cov, mm] :
       {std::tuple{kLeftCameraComponent, &options_.left_covariance, calibration.left_mm},
        std::tuple{kRightCameraComponent, &options_.right_covariance, calibration.right_mm}}) {
    if (!cov->has_value()) {
      add(&missing, name);
    } else if (stereo == 0) {
      add(&not_propagated, name);
    } else {
      budget.push_back({name, mm});
    }
  }
  if (cameras_used == 1) budget.push_back({kLaserPlaneComponent, plane_share_mm});
  set_uncertainty(r, std::move(budget));
  std::vector<std::string> notes;
  if (!missing.empty()) {
    notes.push_back(missing +
                    ": not in the calibration file (no covariance); recalibrate with `stationctl "
                    "calibrate` to include the calibration's share");
  }
  if (!not_propagated.empty()) {
    notes.push_back(not_propagated +
                    ": not propagated through the laser plane (every profile "
                    "measured by one camera)");
  } else if (cameras_used == 1 && stereo > 0 && missing.empty()) {
    notes.push_back("the cameras' shares are those of the stereo profiles only");
  }
  for (const std::string& note : notes) {
    r.uncertainty_note += (r.uncertainty_note.empty() ? "" : "; ") + note;
  }
  r.cameras_used = cameras_used;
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

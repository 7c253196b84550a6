// The station's jobs other than calibration (station_calibrate.cpp): a measurement, a snapshot
// of the cameras, and a reload of the configuration.
#include <chrono>
#include <cstdio>
#include <filesystem>
#include <stdexcept>
#include <string>
#include <utility>
#include <vector>

#include <opencv2/imgcodecs.hpp>

#include "daemon/log.h"
#include "daemon/station.h"
#include "daemon/station_util.h"
#include "drivers/capture_cycle.h"
#include "drivers/error.h"

namespace station::daemon {

namespace {

using Clock = std::chrono::steady_clock;
using detail::compact_utc;
using detail::error_reply;
using detail::fault_of;
using detail::format_mm;
using detail::ok_reply;
using detail::pipeline_options;
using nlohmann::json;

// A measurement that cannot be captured is retried this often before it is given up as invalid.
constexpr int kCaptureAttempts = 3;
// Consecutive measurements that could not be captured before the station goes to fault.
constexpr int kFailuresToFault = 3;

}  // namespace

namespace detail {

// The measurement's options; the stripe stage's levels follow the cameras' bit depth.
measure::PipelineOptions pipeline_options(const MeasureConfig& m, const CamerasConfig& c,
                                          const MeasureCalibration& calibration) {
  const calib::WorldFrame& frame = calibration.frame;
  measure::PipelineOptions o;
  o.stripe.bit_depth = drivers::bit_depth(drivers::parse_pixel_format(c.pixel_format));
  o.model = m.model;
  if (m.axis) {
    o.fit.axis_direction =
        frame.to_calibration_frame(Eigen::Vector3d((*m.axis)[0], (*m.axis)[1], (*m.axis)[2]));
  }
  o.tolerance.nominal_mm = m.nominal_mm;
  o.tolerance.tolerance_mm = m.tolerance_mm;
  o.gates = m.gates;
  o.stripe_threads = m.stripe_threads;
  // The part travels along its axis (measure.profile_pitch_mm): StereoFrames::travel_mm.
  if (m.profile_pitch_mm > 0.0 && o.fit.axis_direction) o.travel_direction = o.fit.axis_direction;
  // The calibration's plane drops stereo points off the sheet; one camera measures with it if
  // measure.one_camera allows.
  o.laser_plane = calibration.laser_plane;
  o.one_camera = m.one_camera;
  // The cameras' shares of the uncertainty budget, when the file has their covariances.
  o.left_covariance = calibration.left_covariance;
  o.right_covariance = calibration.right_covariance;
  measure::validate(o);
  return o;
}

}  // namespace detail

void Station::apply_measure_config() {
  pipeline_options_ = pipeline_options(config_.measure, config_.cameras, measure_calibration_);
  pipeline_ = std::make_unique<measure::Pipeline>(pipeline_options_);
  if (devices_) {
    pipeline_->prepare(devices_->left->frame_size(),
                       drivers::cv_type(devices_->left->config().pixel_format));
  }
}

json Station::run_job(Job& job) {
  switch (job.kind) {
    case JobKind::kMeasure:
      return measure(job);
    case JobKind::kCalibrate:
      return calibrate(job);
    case JobKind::kSnapshot:
      return snapshot(job);
    case JobKind::kReload:
      return reload();
  }
  return error_reply("unknown job");
}

json Station::measure(const Job& job) {
  const auto t0 = Clock::now();
  const auto captured_at = std::chrono::system_clock::now();
  link_.begin_measurement();
  set_state(StationState::kBusy);

  measure::Result result;
  std::vector<measure::StereoFrames> frames;
  std::string capture_error;
  drivers::ErrorKind capture_kind = drivers::ErrorKind::kIo;
  bool disconnected = false;
  bool laser_failed = false;
  drivers::CycleOptions cycle_options;
  cycle_options.measurement.laser_settle = std::chrono::microseconds(config_.laser.settle_us);
  cycle_options.reconnect_timeout = std::chrono::milliseconds(config_.cameras.reconnect_timeout_ms);
  try {
    for (int p = 0; p < config_.measure.profiles && capture_error.empty(); ++p) {
      for (int attempt = 1;; ++attempt) {
        drivers::CycleResult r =
            drivers::run_capture_cycle(*devices_->stereo, devices_->laser.get(), cycle_options);
        if (r.ok()) {
          measure::StereoFrames f;
          f.left = std::move(r.frames->lit.left.image);
          f.right = std::move(r.frames->lit.right.image);
          f.left_off = std::move(r.frames->dark.left.image);
          f.right_off = std::move(r.frames->dark.right.image);
          f.travel_mm = p * config_.measure.profile_pitch_mm;
          frames.push_back(std::move(f));
          break;
        }
        log(Priority::kWarning, "capture of profile " + std::to_string(p + 1) + ", attempt " +
                                    std::to_string(attempt) + ": " + r.error);
        if (r.still_disconnected || attempt >= kCaptureAttempts) {
          capture_error = r.error;
          capture_kind = r.error_kind;
          disconnected = r.still_disconnected;
          break;
        }
      }
    }
  } catch (const drivers::DeviceError& e) {
    capture_error = e.what();
    capture_kind = e.kind();
    // The cycle throws what is not a camera's frame error; a laser that cannot be switched is
    // fault 4 at once (docs/register-map.md): every further cycle would fail the same way, and
    // its I/O error kind would otherwise read as a camera that went away.
    laser_failed = devices_->laser && e.device() == devices_->laser->description();
  }

  if (!capture_error.empty()) {
    result = measure::invalid_result("capture failed: " + capture_error);
    ++consecutive_capture_failures_;
    std::lock_guard lock(mutex_);
    ++capture_failures_;
  } else {
    consecutive_capture_failures_ = 0;
    try {
      result = pipeline_->measure_profiles(*left_camera_, *right_camera_, frames);
    } catch (const std::exception& e) {
      result = measure::invalid_result(std::string("measurement failed: ") + e.what());
    }
  }
  result.part_id = job.part_id;
  result.captured_at = captured_at;
  result.completed_at = std::chrono::system_clock::now();
  result.cycle_time_ms = std::chrono::duration<double, std::milli>(Clock::now() - t0).count();
  result.nominal_mm = config_.measure.nominal_mm;
  result.tolerance_mm = config_.measure.tolerance_mm;
  std::uint64_t id = 0;
  {
    std::lock_guard lock(mutex_);
    id = last_id_ + 1;
  }
  result.measurement_id = id;

  // Stored before the PLC may see it: a result the PLC saw valid is never lost.
  try {
    store_.append(result, calibration_created_);
  } catch (const std::exception& e) {
    link_.end_measurement();
    set_fault(FaultCode::kResultStore, e.what());
    return error_reply(std::string("the result could not be stored, so it was not published: ") +
                       e.what());
  }
  {
    std::lock_guard lock(mutex_);
    last_id_ = id;
    last_result_ = result;
    ++measurements_;
    if (!result.valid()) ++invalid_results_;
  }
  link_.publish(result, job.part_number);

  std::string line =
      "measurement " + std::to_string(id) + " part '" + result.part_id + "' (" + job.source + "): ";
  if (result.valid()) {
    line += format_mm(result.diameter_mm) + " mm +- " + format_mm(result.uncertainty_mm) + " " +
            std::string(measure::to_string(result.decision));
  } else {
    line += "invalid: " + result.reason;
  }
  char tail[128];
  std::snprintf(tail, sizeof tail, " (%s, %d profiles, %d points, %.1f ms)", result.model.c_str(),
                result.n_profiles, result.n_points, result.cycle_time_ms);
  line += tail;
  log_fields(result.valid() ? Priority::kInfo : Priority::kWarning, line,
             {{"MEASUREMENT_ID", std::to_string(id)},
              {"PART_ID", result.part_id},
              {"DIAMETER_MM", format_mm(result.diameter_mm, 6)},
              {"UNCERTAINTY_MM", format_mm(result.uncertainty_mm, 6)},
              {"DECISION", std::string(measure::to_string(result.decision))}});

  if (laser_failed) {
    set_fault(FaultCode::kLaser, capture_error);
  } else if (disconnected) {
    set_fault(FaultCode::kCameraDisconnected, capture_error);
  } else if (consecutive_capture_failures_ >= kFailuresToFault) {
    set_fault(fault_of(capture_kind),
              std::to_string(consecutive_capture_failures_) +
                  " measurements in a row could not be captured: " + capture_error);
  } else {
    set_state(StationState::kReady);
  }
  return ok_reply({{"result", json(result)}});
}

json Station::snapshot(const Job& job) {
  set_state(StationState::kBusy);
  json reply;
  try {
    std::string dir = job.args.value("dir", std::string());
    if (dir.empty()) {
      dir = (std::filesystem::path(config_.results.database).parent_path() / "snapshots" /
             compact_utc(std::chrono::system_clock::now()))
                .string();
    }
    std::filesystem::create_directories(dir);
    // Retried as a measurement's capture is: one desync or lost frame (a loaded host, a busy
    // link) must not refuse a commissioning snapshot.
    drivers::CycleResult r;
    for (int attempt = 1; attempt <= kCaptureAttempts; ++attempt) {
      r = drivers::run_capture_cycle(*devices_->stereo, devices_->laser.get());
      if (r.ok() || r.still_disconnected) break;
      log(Priority::kWarning,
          "snapshot capture, attempt " + std::to_string(attempt) + ": " + r.error);
    }
    if (!r.ok()) {
      reply = error_reply("snapshot capture failed: " + r.error);
    } else {
      json files = json::array();
      const std::vector<std::pair<std::string, const cv::Mat*>> images = {
          {"left_lit.png", &r.frames->lit.left.image},
          {"right_lit.png", &r.frames->lit.right.image},
          {"left_dark.png", &r.frames->dark.left.image},
          {"right_dark.png", &r.frames->dark.right.image}};
      for (const auto& [name, image] : images) {
        const std::string path = (std::filesystem::path(dir) / name).string();
        if (!cv::imwrite(path, *image)) {
          throw std::runtime_error("cannot write " + path +
                                   ": check that stationd may write there");
        }
        files.push_back(path);
      }
      reply = ok_reply({{"files", files}});
    }
  } catch (const std::exception& e) {
    reply = error_reply(std::string("snapshot: ") + e.what());
  }
  set_state(left_camera_ ? StationState::kReady : StationState::kNotCalibrated);
  return reply;
}

json Station::reload() {
  notifier_.reloading();
  json reply;
  try {
    // The file as the operator left it, with the --set overrides stationd was started with.
    Config fresh = load_config(config_.source, overrides_);
    const std::vector<std::string> changed = changed_keys(config_, fresh);
    std::vector<std::string> applied, need_restart;
    for (const std::string& key : changed) {
      if (key.rfind("measure.", 0) == 0 || key.rfind("calibration.", 0) == 0) {
        applied.push_back(key);
      } else {
        need_restart.push_back(key);
      }
    }
    pipeline_options(fresh.measure, config_.cameras);  // Throws before anything is replaced.
    {
      std::lock_guard lock(mutex_);
      config_.measure = fresh.measure;
      config_.calibration = fresh.calibration;
    }
    apply_measure_config();
    for (const std::string& key : need_restart) {
      log(Priority::kWarning, "reload: " + key + " changed; restart stationd to apply it");
    }
    reply = ok_reply({{"applied", applied}, {"need_restart", need_restart}});
    log(Priority::kNotice, "reload: configuration " + config_.source + " read, " +
                               std::to_string(applied.size()) + " keys applied");
  } catch (const std::exception& e) {
    reply = error_reply(std::string("reload: kept the running configuration: ") + e.what());
    log(Priority::kWarning, reply["error"].get<std::string>());
  }
  load_calibration_file();
  if (state_ != StationState::kFault) {
    set_state(left_camera_ ? StationState::kReady : StationState::kNotCalibrated);
  }
  notifier_.ready();
  return reply;
}

}  // namespace station::daemon

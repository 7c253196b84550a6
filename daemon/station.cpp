// The station loop: one thread owns the devices, the pipeline and the store; the PLC, the
// control socket and the free-run timer hand it jobs, one at a time. Its other parts: the control
// requests (station_control.cpp), state and status (station_status.cpp), devices and the
// calibration file (station_devices.cpp), the jobs (station_jobs.cpp, station_calibrate.cpp).
#include "daemon/station.h"

#include <algorithm>
#include <cmath>
#include <string>
#include <utility>

#include "daemon/log.h"
#include "daemon/station_util.h"

namespace station::daemon {

namespace {

using Clock = std::chrono::steady_clock;
using detail::error_reply;
using nlohmann::json;

std::int64_t steady_ns() {
  return std::chrono::duration_cast<std::chrono::nanoseconds>(Clock::now().time_since_epoch())
      .count();
}

}  // namespace

Station::Station(Config config, std::vector<std::string> overrides)
    : config_(std::move(config)),
      overrides_(std::move(overrides)),
      link_(config_.plc.word_order == WordOrder::kCDAB ? FloatWordOrder::kCDAB
                                                       : FloatWordOrder::kABCD),
      store_(config_.results.database),
      started_at_(Clock::now()) {
  last_id_ = store_.last_measurement_id();
  pipeline_options_ = detail::pipeline_options(config_.measure, config_.cameras);
  pipeline_ = std::make_unique<measure::Pipeline>(pipeline_options_);

  link_.set_trigger_handler([this](std::uint32_t part) { return on_plc_trigger(part); });
  link_.set_clear_fault_handler([this] { on_plc_clear_fault(); });
  link_.set_station(StationState::kStarting, false, FaultCode::kNone);

  ModbusServerOptions m;
  m.tcp_enabled = config_.plc.tcp_enabled;
  m.bind = config_.plc.bind;
  m.port = config_.plc.tcp_port;
  m.unit_id = config_.plc.unit_id;
  m.max_clients = config_.plc.max_clients;
  m.idle_timeout = std::chrono::milliseconds(
      static_cast<std::int64_t>(std::llround(config_.plc.idle_timeout_s * 1000.0)));
  m.rtu_device = config_.plc.rtu_device;
  m.rtu_baud = config_.plc.rtu_baud;
  m.rtu_parity = config_.plc.rtu_parity == Parity::kNone  ? 'N'
                 : config_.plc.rtu_parity == Parity::kOdd ? 'O'
                                                          : 'E';
  m.rtu_data_bits = config_.plc.rtu_data_bits;
  m.rtu_stop_bits = config_.plc.rtu_stop_bits;
  m.log = [](const std::string& message) { log(Priority::kWarning, "plc: " + message); };
  modbus_ = std::make_unique<ModbusServer>(link_, m);

  control_ = std::make_unique<ControlServer>(
      config_.control.socket, [this](const json& request, const PeerCredentials& peer) {
        return handle_control(request, peer);
      });
}

Station::~Station() {
  if (control_) control_->stop();
  if (modbus_) modbus_->stop();
  heartbeat_ = {};
  close_devices();
}

// ---- the threads around the loop ----------------------------------------------------------

bool Station::on_plc_trigger(std::uint32_t part_id) {
  std::lock_guard lock(mutex_);
  // The state says whether a job runs (busy from its start to its end); a job that has
  // published its result is over for the PLC even while the loop still finishes its bookkeeping.
  if (state_ != StationState::kReady || job_ || stop_) {
    ++refused_requests_;
    return false;
  }
  Job job;
  job.kind = JobKind::kMeasure;
  job.source = "plc";
  job.part_number = part_id;
  job.part_id = std::to_string(part_id);
  job_ = std::move(job);
  cv_.notify_all();
  return true;
}

void Station::on_plc_clear_fault() {
  std::lock_guard lock(mutex_);
  clear_fault_ = true;
  cv_.notify_all();
}

void Station::request_stop() {
  std::lock_guard lock(mutex_);
  stop_ = true;
  cv_.notify_all();
}

void Station::request_reload() {
  std::lock_guard lock(mutex_);
  reload_ = true;
  cv_.notify_all();
}

void Station::heartbeat_loop(std::stop_token stop) {
  // Counts once a second while the loop shows signs of life: a hung loop stops the heartbeat, so
  // the PLC sees it as well as systemd's watchdog does. A calibration may hold the loop for
  // several seconds, hence the generous margin.
  std::mutex m;
  std::condition_variable_any cv;
  auto next = Clock::now() + std::chrono::seconds(1);
  while (!stop.stop_requested()) {
    std::unique_lock lock(m);
    cv.wait_until(lock, stop, next, [] { return false; });
    if (stop.stop_requested()) return;
    next += std::chrono::seconds(1);
    if (steady_ns() - loop_alive_ns_.load() < std::int64_t{30} * 1000000000) link_.tick_heartbeat();
  }
}

// ---- the loop ------------------------------------------------------------------------------

void Station::tick(Clock::time_point now) {
  loop_alive_ns_.store(steady_ns());
  if (notifier_.watchdog_interval() && now >= next_watchdog_) {
    notifier_.watchdog();
    next_watchdog_ = now + *notifier_.watchdog_interval();
  }
}

int Station::run() {
  loop_alive_ns_.store(steady_ns());
  heartbeat_ = std::jthread([this](std::stop_token stop) { heartbeat_loop(stop); });
  modbus_->start();
  control_->start();
  check_devices();
  if (devices_ && state_ != StationState::kFault) {
    set_state(left_camera_ ? StationState::kReady : StationState::kNotCalibrated);
  }
  notifier_.ready();
  publish_status();
  log(Priority::kNotice, std::string("stationd ") + STATION_VERSION + " " +
                             std::string(to_string(state_)) + "; Modbus TCP on " +
                             config_.plc.bind + ":" + std::to_string(modbus_->tcp_port()) +
                             ", control socket " + config_.control.socket + ", results " +
                             store_.path() + " (last id " + std::to_string(last_id_) + ")");
  if (store_.migrated_from() > 0) {
    log(Priority::kNotice,
        "results " + store_.path() + " migrated from schema " +
            std::to_string(store_.migrated_from()) +
            " to 2 (columns cameras_used and uncertainty_json added; every earlier "
            "result stereo, without a budget)");
  }
  if (config_.measure.free_run_interval_ms > 0) {
    next_free_run_ = Clock::now() + std::chrono::microseconds(static_cast<std::int64_t>(
                                        config_.measure.free_run_interval_ms * 1000.0));
  }

  for (;;) {
    std::optional<Job> job;
    bool do_reload = false, do_clear = false;
    {
      std::unique_lock lock(mutex_);
      auto wake = Clock::now() + std::chrono::milliseconds(250);
      if (config_.measure.free_run_interval_ms > 0) wake = std::min(wake, next_free_run_);
      cv_.wait_until(lock, wake, [&] { return stop_ || job_ || reload_ || clear_fault_; });
      if (stop_) break;
      do_reload = std::exchange(reload_, false);
      do_clear = std::exchange(clear_fault_, false);
      if (job_) {
        job = std::move(job_);
        job_.reset();
        job_running_ = true;
      }
    }
    const auto now = Clock::now();
    tick(now);
    if (do_clear) {
      log(Priority::kNotice, "clear fault requested");
      if (state_ == StationState::kFault && fault_ == FaultCode::kLaser && devices_) {
        // The fault stays while its cause does (docs/register-map.md): a laser that still
        // cannot be switched off is not cleared, and the PLC sees no trigger ready.
        try {
          devices_->laser->off();
        } catch (const std::exception& e) {
          log(Priority::kWarning, std::string("clear fault: the laser still fails: ") + e.what());
          do_clear = false;
        }
      }
      if (do_clear && state_ == StationState::kFault && fault_ != FaultCode::kCameraDisconnected) {
        consecutive_capture_failures_ = 0;
        if (!devices_) next_device_retry_ = {};
        clear_fault();
      }
    }
    if (do_reload) {
      log(Priority::kNotice, "SIGHUP: reloading " + config_.source);
      reload();
    }
    check_devices();
    if (!job && config_.measure.free_run_interval_ms > 0 && now >= next_free_run_) {
      next_free_run_ = now + std::chrono::microseconds(static_cast<std::int64_t>(
                                 config_.measure.free_run_interval_ms * 1000.0));
      const std::uint32_t part = link_.part_id();  // Before the station's lock (lock order).
      std::lock_guard lock(mutex_);
      if (state_ == StationState::kReady && !job_) {
        Job j;
        j.kind = JobKind::kMeasure;
        j.source = "free-run";
        j.part_number = part;
        j.part_id = std::to_string(j.part_number);
        job = std::move(j);
        job_running_ = true;
      }
    }
    if (!job) continue;

    json reply;
    const bool needs_devices = job->kind != JobKind::kReload;
    if (needs_devices && (!devices_ || state_ == StationState::kFault)) {
      reply = error_reply("the station is in fault: " + fault_message_);
      if (job->source == "plc") link_.end_measurement();
    } else if (job->kind == JobKind::kMeasure && !left_camera_) {
      reply = error_reply("not calibrated: " + calibration_problem_);
      if (job->source == "plc") link_.end_measurement();
    } else {
      try {
        reply = run_job(*job);
      } catch (const std::exception& e) {
        reply = error_reply(std::string("internal error: ") + e.what());
        log(Priority::kErr, reply["error"].get<std::string>());
        if (job->kind == JobKind::kMeasure) link_.end_measurement();
        set_state(left_camera_ ? StationState::kReady : StationState::kNotCalibrated);
      }
    }
    {
      std::lock_guard lock(mutex_);
      job_running_ = false;
    }
    if (job->reply) job->reply->set_value(reply);
    tick(Clock::now());
  }

  // SIGTERM: the cycle in progress has finished (jobs run to their end in this thread); the laser
  // goes off, queued requests are answered, and every stored result is already durable.
  notifier_.stopping();
  log(Priority::kNotice,
      "stopping: laser off, " + std::to_string(last_id_) + " is the last measurement id");
  {
    std::lock_guard lock(mutex_);
    if (job_ && job_->reply) job_->reply->set_value(error_reply("stationd is stopping"));
    job_.reset();
  }
  control_->stop();
  modbus_->stop();
  link_.end_measurement();
  link_.set_station(StationState::kStarting, false, FaultCode::kNone);
  heartbeat_ = {};
  close_devices();
  return kStationExitOk;
}

}  // namespace station::daemon

// The station loop: one thread owns the devices, the pipeline and the store; the PLC, the
// control socket and the free-run timer hand it jobs, one at a time.
#include "daemon/station.h"

#include <sys/stat.h>

#include <charconv>
#include <cmath>
#include <cstdio>
#include <ctime>
#include <filesystem>
#include <sstream>
#include <utility>

#include <opencv2/imgcodecs.hpp>

#include "calib/calib_file.h"
#include "calib/distortion.h"
#include "calib/error.h"
#include "calib/target.h"
#include "calib/target_detect.h"
#include "calib/target_file.h"
#include "calib/triangulate.h"
#include "daemon/log.h"
#include "daemon/report.h"
#include "daemon/station_util.h"
#include "drivers/capture_cycle.h"
#include "drivers/error.h"
#include "drivers/registry.h"
#include "measure/error.h"
#include "sim/sim_backend.h"

namespace station::daemon {

namespace {

using Clock = std::chrono::steady_clock;
using detail::compact_utc;
using detail::error_reply;
using detail::format_mm;
using detail::ok_reply;
using detail::sim_station_name;
using nlohmann::json;

// A measurement that cannot be captured is retried this often before it is given up as invalid.
constexpr int kCaptureAttempts = 3;
// Consecutive measurements that could not be captured before the station goes to fault.
constexpr int kFailuresToFault = 3;
constexpr auto kDeviceRetry = std::chrono::seconds(2);

std::int64_t steady_ns() {
  return std::chrono::duration_cast<std::chrono::nanoseconds>(Clock::now().time_since_epoch())
      .count();
}

json number_or_null(double v) { return std::isfinite(v) ? json(v) : json(nullptr); }

// The part id a PLC register can echo: a decimal uint32, else 0.
std::uint32_t part_number(const std::string& part_id) {
  std::uint32_t n = 0;
  const auto* end = part_id.data() + part_id.size();
  const auto r = std::from_chars(part_id.data(), end, n);
  return (r.ec == std::errc() && r.ptr == end) ? n : 0;
}

FaultCode fault_of(drivers::ErrorKind kind) {
  switch (kind) {
    case drivers::ErrorKind::kTimeout:
      return FaultCode::kCameraTimeout;
    case drivers::ErrorKind::kDesync:
    case drivers::ErrorKind::kDroppedFrame:
      return FaultCode::kCaptureDesync;
    case drivers::ErrorKind::kConfig:
    case drivers::ErrorKind::kPermission:
    case drivers::ErrorKind::kUnsupported:
    case drivers::ErrorKind::kBusy:
      return FaultCode::kConfiguration;
    case drivers::ErrorKind::kDisconnected:
    case drivers::ErrorKind::kNotFound:
    case drivers::ErrorKind::kIo:
      return FaultCode::kCameraDisconnected;
  }
  return FaultCode::kInternal;
}

// The camera options the config gives, with the [sim] section for the sim backend.
drivers::BackendOptions camera_options(const Config& c, bool left) {
  drivers::BackendOptions o;
  if (c.cameras.backend == "sim") {
    // Every digit of a double, so the sim backend reads back the configured value.
    const auto number = [](double v) {
      char text[64];
      std::snprintf(text, sizeof text, "%.17g", v);
      return std::string(text);
    };
    o["diameter_mm"] = number(c.sim.diameter_mm);
    o["laser_tilt_deg"] = number(c.sim.laser_tilt_deg);
    o["noise_scale"] = number(c.sim.noise_scale);
    if (c.sim.speckle) o["speckle"] = number(*c.sim.speckle);
    o["seed"] = std::to_string(c.sim.seed);
    o["speckle_pool"] = std::to_string(c.sim.speckle_pool);
    if (!c.sim.rig.empty()) o["rig"] = c.sim.rig;
  }
  for (const auto& [k, v] : c.cameras.options) o[k] = v;
  for (const auto& [k, v] : left ? c.cameras.left_options : c.cameras.right_options) o[k] = v;
  return o;
}

// The measurement's options; the stripe stage's levels follow the cameras' bit depth.
measure::PipelineOptions pipeline_options(const MeasureConfig& m, const CamerasConfig& c) {
  measure::PipelineOptions o;
  o.stripe.bit_depth = drivers::bit_depth(drivers::parse_pixel_format(c.pixel_format));
  o.model = m.model;
  if (m.axis) o.fit.axis_direction = Eigen::Vector3d((*m.axis)[0], (*m.axis)[1], (*m.axis)[2]);
  o.tolerance.nominal_mm = m.nominal_mm;
  o.tolerance.tolerance_mm = m.tolerance_mm;
  o.gates = m.gates;
  measure::validate(o);
  return o;
}

}  // namespace

std::string_view to_string(StationState state) {
  switch (state) {
    case StationState::kStarting:
      return "starting";
    case StationState::kNotCalibrated:
      return "not-calibrated";
    case StationState::kReady:
      return "ready";
    case StationState::kBusy:
      return "busy";
    case StationState::kFault:
      return "fault";
  }
  return "unknown";
}

Station::Station(Config config, std::vector<std::string> overrides)
    : config_(std::move(config)),
      overrides_(std::move(overrides)),
      link_(config_.plc.word_order == WordOrder::kCDAB ? FloatWordOrder::kCDAB
                                                       : FloatWordOrder::kABCD),
      store_(config_.results.database),
      started_at_(Clock::now()) {
  last_id_ = store_.last_measurement_id();
  pipeline_options_ = pipeline_options(config_.measure, config_.cameras);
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

json Station::submit(Job job, std::chrono::seconds timeout) {
  auto reply = std::make_shared<std::promise<json>>();
  auto future = reply->get_future();
  job.reply = reply;
  {
    std::lock_guard lock(mutex_);
    if (stop_) return error_reply("stationd is stopping");
    const bool measuring = job.kind == JobKind::kMeasure;
    if (job_ || (job_running_ && state_ == StationState::kBusy)) {
      ++refused_requests_;
      return error_reply("the station is busy with another measurement or command; try again");
    }
    if (measuring && state_ != StationState::kReady) {
      ++refused_requests_;
      std::string why = std::string("the station is ") + std::string(to_string(state_));
      if (state_ == StationState::kFault) why += " (" + fault_message_ + ")";
      if (state_ == StationState::kNotCalibrated) why += " (" + calibration_problem_ + ")";
      return error_reply(why);
    }
    // A calibration, and a snapshot (commissioning looks at the cameras first), need working
    // cameras but no calibration.
    if ((job.kind == JobKind::kCalibrate || job.kind == JobKind::kSnapshot) &&
        state_ != StationState::kReady && state_ != StationState::kNotCalibrated) {
      ++refused_requests_;
      return error_reply(std::string(job.kind == JobKind::kCalibrate ? "cannot calibrate"
                                                                     : "cannot take a snapshot") +
                         " while the station is " + std::string(to_string(state_)) +
                         (fault_message_.empty() ? "" : " (" + fault_message_ + ")"));
    }
    job_ = std::move(job);
    cv_.notify_all();
  }
  // In steps, so that a request queued while stationd stops is answered at once.
  const auto deadline = Clock::now() + timeout;
  while (future.wait_for(std::chrono::milliseconds(100)) != std::future_status::ready) {
    std::lock_guard lock(mutex_);
    if (stop_ && !job_running_) return error_reply("stationd is stopping");
    if (Clock::now() > deadline) {
      return error_reply("no answer from the station loop within " +
                         std::to_string(timeout.count()) + " s");
    }
  }
  return future.get();
}

json Station::handle_control(const json& request, const PeerCredentials& peer) {
  if (!request.is_object() || !request.contains("command") || !request["command"].is_string()) {
    return error_reply(
        "a request is a JSON object with a \"command\" string: status, measure, calibrate, "
        "snapshot or reload");
  }
  const std::string command = request["command"].get<std::string>();
  if (command == "status") return ok_reply(status_json());
  const std::string who = "uid " + std::to_string(peer.uid) + " pid " + std::to_string(peer.pid);
  if (command == "measure") {
    Job job;
    job.kind = JobKind::kMeasure;
    job.source = "stationctl";
    if (request.contains("part_id")) {
      if (!request["part_id"].is_string() || request["part_id"].get<std::string>().size() > 64) {
        return error_reply("part_id must be a string of at most 64 characters");
      }
      job.part_id = request["part_id"].get<std::string>();
      job.part_number = part_number(job.part_id);
    }
    log(Priority::kNotice, "control: measure (part '" + job.part_id + "') from " + who);
    return submit(std::move(job), std::chrono::seconds(120));
  }
  // The other commands change something: each is logged with who asked, then queued.
  const auto queue = [&](JobKind kind, std::string what, std::chrono::seconds timeout) {
    Job job;
    job.kind = kind;
    job.source = "stationctl";
    job.args = request;
    log(Priority::kNotice, "control: " + what + " from " + who);
    return submit(std::move(job), timeout);
  };
  for (const char* key : {"dry_run", "force"}) {
    if (request.contains(key) && !request[key].is_boolean()) {
      return error_reply(std::string(key) + " must be true or false");
    }
  }
  if (request.contains("dir") && !request["dir"].is_string()) {
    return error_reply("dir must be a string: the directory stationd writes the frames into");
  }
  if (command == "calibrate") {
    return queue(JobKind::kCalibrate,
                 std::string("calibrate") + (request.value("dry_run", false) ? " --dry-run" : "") +
                     (request.value("force", false) ? " --force" : ""),
                 std::chrono::seconds(600));
  }
  if (command == "snapshot")
    return queue(JobKind::kSnapshot, "snapshot", std::chrono::seconds(120));
  if (command == "reload") return queue(JobKind::kReload, "reload", std::chrono::seconds(120));
  return error_reply("unknown command '" + command +
                     "'; known: status, measure, calibrate, snapshot, reload");
}

// ---- state ---------------------------------------------------------------------------------

void Station::set_state(StationState state) {
  bool calibrated = false;
  FaultCode fault = FaultCode::kNone;
  {
    std::lock_guard lock(mutex_);
    state_ = state;
    calibrated = left_camera_.has_value();
    fault = state == StationState::kFault ? fault_ : FaultCode::kNone;
  }
  link_.set_station(state, calibrated, fault);
  publish_status();
}

void Station::set_fault(FaultCode code, const std::string& message) {
  bool changed = false;
  {
    std::lock_guard lock(mutex_);
    changed = state_ != StationState::kFault || fault_ != code || fault_message_ != message;
    fault_ = code;
    fault_message_ = message;
  }
  if (changed) {
    log(Priority::kErr, "fault " + std::string(to_string(code)) + " (code " +
                            std::to_string(static_cast<int>(code)) + "): " + message);
  }
  set_state(StationState::kFault);
}

void Station::clear_fault() {
  bool was_fault = false;
  {
    std::lock_guard lock(mutex_);
    was_fault = state_ == StationState::kFault;
    fault_ = FaultCode::kNone;
    fault_message_.clear();
  }
  if (was_fault) log(Priority::kNotice, "fault cleared");
  set_state(left_camera_ ? StationState::kReady : StationState::kNotCalibrated);
}

void Station::publish_status() {
  std::string text;
  {
    std::lock_guard lock(mutex_);
    text = std::string(to_string(state_));
    if (state_ == StationState::kFault) text += " (" + fault_message_ + ")";
    if (last_result_) {
      text += "; last " + std::to_string(last_result_->measurement_id) + ": " +
              (last_result_->valid() ? format_mm(last_result_->diameter_mm) + " mm " : "") +
              std::string(measure::to_string(last_result_->decision));
    }
  }
  notifier_.status(text);
}

json Station::status_json() const {
  // The link's and the server's figures first: the Modbus thread holds the link's lock when it
  // calls into the station (on_plc_trigger), so the station's lock is never held while taking it.
  const PlcCounters c = link_.counters();
  const ModbusStats modbus_stats = modbus_ ? modbus_->stats() : ModbusStats{};
  const int modbus_port = modbus_ ? modbus_->tcp_port() : 0;
  json j;
  std::lock_guard lock(mutex_);
  j["state"] = std::string(to_string(state_));
  j["fault"] = {
      {"code", static_cast<int>(state_ == StationState::kFault ? fault_ : FaultCode::kNone)},
      {"name", std::string(to_string(state_ == StationState::kFault ? fault_ : FaultCode::kNone))},
      {"message", state_ == StationState::kFault ? fault_message_ : std::string()}};
  j["calibrated"] = left_camera_.has_value();
  j["calibration"] = {{"file", config_.calibration.file},
                      {"created", calibration_created_},
                      {"problem", calibration_problem_}};
  j["last_measurement_id"] = last_id_;
  j["last_result"] = last_result_ ? json(*last_result_) : json(nullptr);
  j["counters"] = {{"measurements", measurements_},
                   {"invalid_results", invalid_results_},
                   {"capture_failures", capture_failures_},
                   {"refused_requests", refused_requests_}};
  j["plc"] = {{"triggers", c.triggers},
              {"refused_triggers", c.refused_triggers},
              {"result_acks", c.result_acks},
              {"fault_clears", c.fault_clears},
              {"results", c.results}};
  if (modbus_) {
    const ModbusStats& s = modbus_stats;
    j["modbus"] = {{"port", modbus_port},
                   {"requests", s.requests},
                   {"exceptions", s.exceptions},
                   {"malformed", s.malformed},
                   {"clients", s.clients},
                   {"clients_accepted", s.clients_accepted},
                   {"clients_refused", s.clients_refused},
                   {"idle_closed", s.idle_closed}};
  }
  j["results_database"] = store_.path();
  j["uptime_s"] = std::chrono::duration<double>(Clock::now() - started_at_).count();
  j["measure"] = {{"model", std::string(measure::to_string(config_.measure.model))},
                  {"profiles", config_.measure.profiles},
                  {"nominal_mm", number_or_null(config_.measure.nominal_mm)},
                  {"tolerance_mm", number_or_null(config_.measure.tolerance_mm)},
                  {"free_run_interval_ms", config_.measure.free_run_interval_ms}};
  j["version"] = STATION_VERSION;
  return j;
}

// ---- devices and calibration ---------------------------------------------------------------

void Station::open_devices() {
  auto d = std::make_unique<Devices>();
  const CamerasConfig& c = config_.cameras;
  drivers::CameraConfig camera_config;
  camera_config.pixel_format = drivers::parse_pixel_format(c.pixel_format);
  camera_config.exposure_us = c.exposure_us;
  camera_config.gain_db = c.gain_db;
  drivers::StereoCaptureConfig stereo_config;
  stereo_config.grab_timeout = std::chrono::milliseconds(c.grab_timeout_ms);
  stereo_config.max_skew = std::chrono::microseconds(c.max_skew_us);
  if (c.trigger == "hardware") {
    d->trigger_output = drivers::open_trigger_output(c.trigger_output);
    camera_config.trigger = drivers::TriggerMode::kHardware;
    stereo_config.trigger = drivers::StereoTrigger::kHardware;
    stereo_config.trigger_output = d->trigger_output.get();
  } else {
    camera_config.trigger = drivers::TriggerMode::kSoftware;
  }
  try {
    d->laser = drivers::open_laser(config_.laser.spec);
    d->laser->off();
  } catch (const drivers::DeviceError& e) {
    throw drivers::DeviceError(drivers::ErrorKind::kIo, e.device(),
                               std::string("laser ") + config_.laser.spec + ": " + e.what());
  }
  d->left = drivers::open_camera(c.backend, c.left, camera_options(config_, true));
  d->right = drivers::open_camera(c.backend, c.right, camera_options(config_, false));
  for (drivers::Camera* camera : {d->left.get(), d->right.get()}) {
    camera->configure(camera_config);
    camera->start();
  }
  d->stereo = std::make_unique<drivers::StereoCapture>(*d->left, *d->right, stereo_config);
  for (int i = 0; i < c.warmup_pairs; ++i) {
    try {
      d->stereo->capture();
    } catch (const drivers::DeviceError& e) {
      if (e.kind() != drivers::ErrorKind::kDesync && e.kind() != drivers::ErrorKind::kDroppedFrame)
        throw;
    }
  }
  const cv::Size size = d->left->frame_size();
  pipeline_->prepare(size, drivers::cv_type(camera_config.pixel_format));
  log(Priority::kInfo, "cameras " + d->left->info().id + " and " + d->right->info().id + " (" +
                           c.backend + ", " + std::to_string(size.width) + "x" +
                           std::to_string(size.height) + ", " + c.pixel_format + "), laser " +
                           d->laser->description());
  devices_ = std::move(d);
}

void Station::close_devices() {
  if (!devices_) return;
  if (devices_->laser) {
    try {
      devices_->laser->off();
    } catch (const std::exception& e) {
      log(Priority::kErr, std::string("laser off failed: ") + e.what());
    }
  }
  for (drivers::Camera* camera : {devices_->left.get(), devices_->right.get()}) {
    if (!camera) continue;
    try {
      camera->stop();
    } catch (const std::exception&) {
      // Stopping a camera that has gone is not an error worth more than the fault already logged.
    }
  }
  devices_.reset();
}

void Station::load_calibration_file() {
  std::optional<calib::Camera> left, right;
  std::string created, problem;
  const std::string& path = config_.calibration.file;
  std::error_code ec;
  if (!std::filesystem::exists(path, ec)) {
    problem = "no calibration at " + path + ": run stationctl calibrate";
  } else {
    try {
      const calib::CalibrationData data = calib::load_calibration(path);
      const calib::CameraRecord* l = data.find("left");
      const calib::CameraRecord* r = data.find("right");
      if (!l || !r) {
        problem = path + " holds no 'left' and 'right' cameras: run stationctl calibrate";
      } else if (devices_ && (l->camera.image_size.width != devices_->left->frame_size().width ||
                              l->camera.image_size.height != devices_->left->frame_size().height)) {
        problem = path + " is for " + std::to_string(l->camera.image_size.width) + "x" +
                  std::to_string(l->camera.image_size.height) + " images but the cameras give " +
                  std::to_string(devices_->left->frame_size().width) + "x" +
                  std::to_string(devices_->left->frame_size().height) +
                  ": recalibrate with stationctl calibrate";
      } else {
        left = l->camera;
        right = r->camera;
        created = data.created;
      }
    } catch (const std::exception& e) {
      problem = e.what();  // The loader's message says what to do.
    }
  }
  {
    std::lock_guard lock(mutex_);
    left_camera_ = std::move(left);
    right_camera_ = std::move(right);
    calibration_created_ = created;
    calibration_problem_ = problem;
  }
  if (problem.empty()) {
    log(Priority::kInfo, "calibration " + path + " (created " + created + ")");
  } else {
    log(Priority::kWarning, "not calibrated: " + problem);
  }
}

void Station::apply_measure_config() {
  pipeline_options_ = pipeline_options(config_.measure, config_.cameras);
  pipeline_ = std::make_unique<measure::Pipeline>(pipeline_options_);
  if (devices_) {
    pipeline_->prepare(devices_->left->frame_size(),
                       drivers::cv_type(devices_->left->config().pixel_format));
  }
}

// Opens the devices if they are not, reconnects a camera that went, and decides the state.
void Station::check_devices() {
  const auto now = Clock::now();
  if (!devices_) {
    if (now < next_device_retry_) return;
    next_device_retry_ = now + kDeviceRetry;
    try {
      open_devices();
    } catch (const drivers::DeviceError& e) {
      close_devices();
      set_fault(fault_of(e.kind()), e.what());
      return;
    } catch (const std::exception& e) {
      close_devices();
      set_fault(FaultCode::kConfiguration, e.what());
      return;
    }
    load_calibration_file();
    consecutive_capture_failures_ = 0;
    clear_fault();
    return;
  }
  const bool gone = devices_->left->disconnected() || devices_->right->disconnected();
  if (gone) {
    if (state_ != StationState::kFault || fault_ != FaultCode::kCameraDisconnected) {
      set_fault(FaultCode::kCameraDisconnected,
                std::string("camera ") +
                    (devices_->left->disconnected() ? devices_->left->info().id
                                                    : devices_->right->info().id) +
                    " disconnected; reconnecting");
    }
    if (now < next_device_retry_) return;
    next_device_retry_ = now + std::chrono::milliseconds(500);
    try {
      devices_->stereo->reconnect(std::chrono::milliseconds(200));
      log(Priority::kNotice, "cameras reconnected");
      consecutive_capture_failures_ = 0;
      clear_fault();
    } catch (const std::exception&) {
      // Still gone; the fault stays and the next tick tries again.
    }
  }
}

// ---- jobs ----------------------------------------------------------------------------------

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

  if (disconnected) {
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
    drivers::CycleResult r = drivers::run_capture_cycle(*devices_->stereo, devices_->laser.get());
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
      if (state_ == StationState::kFault && fault_ != FaultCode::kCameraDisconnected) {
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

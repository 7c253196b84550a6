// The station's state as the PLC, systemd and `stationctl status` see it, and its faults.
#include <chrono>
#include <cmath>
#include <string>

#include "daemon/log.h"
#include "daemon/station.h"
#include "daemon/station_util.h"

namespace station::daemon {

namespace {

using Clock = std::chrono::steady_clock;
using detail::format_mm;
using nlohmann::json;

json number_or_null(double v) { return std::isfinite(v) ? json(v) : json(nullptr); }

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

}  // namespace station::daemon

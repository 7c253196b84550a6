// Small helpers that the station's source files share (not part of the daemon's API).
#pragma once

#include <chrono>
#include <cmath>
#include <cstdio>
#include <ctime>
#include <memory>
#include <string>
#include <utility>

#include <nlohmann/json.hpp>

#include "calib/world_frame.h"
#include "daemon/config.h"
#include "daemon/station.h"
#include "drivers/station_devices.h"
#include "measure/pipeline.h"

namespace station::daemon {

// The devices the station loop owns; opened and closed as a whole (station_devices.cpp).
struct Station::Devices : drivers::StationDevices {
  explicit Devices(drivers::StationDevices opened) : StationDevices(std::move(opened)) {}
};

namespace detail {

using nlohmann::json;

// The measurement's options; the stripe stage's levels follow the cameras' bit depth, the
// configured axis (in the user's world frame) goes into the calibration's frame, and with
// measure.one_camera the calibration's laser plane lets one camera measure. Throws MeasureError
// for options the pipeline refuses (station_jobs.cpp).
measure::PipelineOptions pipeline_options(const MeasureConfig& m, const CamerasConfig& c,
                                          const MeasureCalibration& calibration = {});

// The fault a device failure of this kind puts the station in (docs/register-map.md); defined
// in station_devices.cpp.
FaultCode fault_of(drivers::ErrorKind kind);

inline std::string compact_utc(std::chrono::system_clock::time_point t) {
  const std::time_t s = std::chrono::system_clock::to_time_t(t);
  std::tm tm{};
  gmtime_r(&s, &tm);
  char text[32];
  std::strftime(text, sizeof text, "%Y%m%dT%H%M%SZ", &tm);
  return text;
}

inline std::string format_mm(double v, int digits = 4) {
  if (!std::isfinite(v)) return "-";
  char text[64];
  std::snprintf(text, sizeof text, "%.*f", digits, v);
  return text;
}

inline json ok_reply(json body = json::object()) {
  body["ok"] = true;
  return body;
}

inline json error_reply(const std::string& message) { return {{"ok", false}, {"error", message}}; }

inline std::string sim_station_name(const Config& c) {
  const auto it = c.cameras.options.find("station");
  return it == c.cameras.options.end() ? "default" : it->second;
}

}  // namespace detail
}  // namespace station::daemon

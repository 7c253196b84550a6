// Small helpers that the station's source files share (not part of the daemon's API).
#pragma once

#include <chrono>
#include <cmath>
#include <cstdio>
#include <ctime>
#include <memory>
#include <string>

#include <nlohmann/json.hpp>

#include "daemon/config.h"
#include "daemon/station.h"
#include "drivers/camera.h"
#include "drivers/laser.h"
#include "drivers/stereo_capture.h"
#include "drivers/trigger_output.h"

namespace station::daemon {

// The devices the station loop owns; opened and closed as a whole.
struct Station::Devices {
  std::unique_ptr<drivers::TriggerOutput> trigger_output;
  std::unique_ptr<drivers::Laser> laser;
  std::unique_ptr<drivers::Camera> left, right;
  std::unique_ptr<drivers::StereoCapture> stereo;
};

namespace detail {

using nlohmann::json;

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

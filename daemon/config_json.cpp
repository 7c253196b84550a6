// stationd's configuration as JSON, for `stationctl status`, and the keys two of them differ in.
#include <cmath>
#include <optional>
#include <string>
#include <vector>

#include <nlohmann/json.hpp>

#include "daemon/config.h"
#include "daemon/config_schema.h"

namespace station::daemon {

namespace {

using config_detail::KeyDef;
using config_detail::schema;
using config_detail::SectionDef;
using json = nlohmann::json;

json optional_json(const std::optional<double>& v) { return v ? json(*v) : json(nullptr); }
json nan_json(double v) { return std::isnan(v) ? json(nullptr) : json(v); }

}  // namespace

json to_json(const Config& c) {
  json j;
  j["plc"] = {
      {"tcp_enabled", c.plc.tcp_enabled},
      {"bind", c.plc.bind},
      {"tcp_port", c.plc.tcp_port},
      {"unit_id", c.plc.unit_id},
      {"word_order", to_string(c.plc.word_order)},
      {"max_clients", c.plc.max_clients},
      {"idle_timeout_s", c.plc.idle_timeout_s},
      {"rtu_device", c.plc.rtu_device},
      {"rtu_baud", c.plc.rtu_baud},
      {"rtu_parity", to_string(c.plc.rtu_parity)},
      {"rtu_data_bits", c.plc.rtu_data_bits},
      {"rtu_stop_bits", c.plc.rtu_stop_bits},
  };
  j["control"] = {{"socket", c.control.socket}};
  j["calibration"] = {
      {"file", c.calibration.file},
      {"target_file", c.calibration.target_file},
      {"model", c.calibration.model},
      {"max_rms_px", c.calibration.max_rms_px},
      {"max_change_mm", c.calibration.max_change_mm},
      {"report_dir", c.calibration.report_dir},
  };
  j["results"] = {{"database", c.results.database}};
  j["cameras"] = {
      {"backend", c.cameras.backend},
      {"left", c.cameras.left},
      {"right", c.cameras.right},
      {"options", c.cameras.options},
      {"left_options", c.cameras.left_options},
      {"right_options", c.cameras.right_options},
      {"pixel_format", c.cameras.pixel_format},
      {"exposure_us", optional_json(c.cameras.exposure_us)},
      {"gain_db", optional_json(c.cameras.gain_db)},
      {"trigger", c.cameras.trigger},
      {"trigger_output", c.cameras.trigger_output},
      {"grab_timeout_ms", c.cameras.grab_timeout_ms},
      {"max_skew_us", c.cameras.max_skew_us},
      {"reconnect_timeout_ms", c.cameras.reconnect_timeout_ms},
      {"warmup_pairs", c.cameras.warmup_pairs},
  };
  j["laser"] = {{"spec", c.laser.spec}, {"settle_us", c.laser.settle_us}};
  j["measure"] = {
      {"model", measure::to_string(c.measure.model)},
      {"axis", c.measure.axis ? json(*c.measure.axis) : json(nullptr)},
      {"profiles", c.measure.profiles},
      {"profile_pitch_mm", c.measure.profile_pitch_mm},
      {"one_camera", c.measure.one_camera},
      {"stripe_threads", c.measure.stripe_threads},
      {"nominal_mm", nan_json(c.measure.nominal_mm)},
      {"tolerance_mm", nan_json(c.measure.tolerance_mm)},
      {"free_run_interval_ms", c.measure.free_run_interval_ms},
      {"check_nominal_range", c.measure.gates.check_nominal_range},
      {"nominal_range_fraction", c.measure.gates.nominal_range_fraction},
      {"stripe_noise_px", c.measure.gates.stripe_noise_px},
      {"max_rms_factor", c.measure.gates.max_rms_factor},
      {"max_plane_rms_factor", c.measure.gates.max_plane_rms_factor},
  };
  j["sim"] = {
      {"diameter_mm", c.sim.diameter_mm},
      {"laser_tilt_deg", c.sim.laser_tilt_deg},
      {"speckle", optional_json(c.sim.speckle)},
      {"seed", c.sim.seed},
      {"noise_scale", c.sim.noise_scale},
      {"speckle_pool", c.sim.speckle_pool},
      {"rig", c.sim.rig},
  };
  j["source"] = c.source;
  return j;
}

std::vector<std::string> changed_keys(const Config& a, const Config& b) {
  // Compared through the JSON form, so that every key to_json shows is compared, and no other.
  const json ja = to_json(a);
  const json jb = to_json(b);
  std::vector<std::string> changed;
  for (const SectionDef& section : schema()) {
    const std::string s(section.name);
    for (const KeyDef& key : section.keys) {
      const std::string k(key.name);
      if (ja.at(s).at(k) != jb.at(s).at(k)) changed.push_back(s + "." + k);
    }
  }
  return changed;
}

}  // namespace station::daemon

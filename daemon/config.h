// stationd's configuration: the TOML file, its --set overrides, validation and resolved paths.
#pragma once

#include <array>
#include <cstdint>
#include <functional>
#include <limits>
#include <map>
#include <optional>
#include <stdexcept>
#include <string>
#include <string_view>
#include <vector>

#include <nlohmann/json_fwd.hpp>

#include "core/error.h"
#include "measure/fit.h"
#include "measure/pipeline.h"

namespace station::daemon {

enum class WordOrder { kABCD, kCDAB };  // float32 word order on the PLC link
enum class Parity { kNone, kEven, kOdd };
std::string_view to_string(WordOrder order);  // "ABCD", "CDAB"
std::string_view to_string(Parity parity);    // "none", "even", "odd"

// Every key with its default; docs/configuration.md gives the ranges and the meaning.
struct PlcConfig {
  bool tcp_enabled = true;                  // plc.tcp_enabled
  std::string bind = "0.0.0.0";             // plc.bind: IPv4 address (dotted quad)
  int tcp_port = 502;                       // plc.tcp_port 1..65535
  int unit_id = 1;                          // plc.unit_id 1..247
  WordOrder word_order = WordOrder::kABCD;  // plc.word_order "ABCD" | "CDAB"
  int max_clients = 8;                      // plc.max_clients 1..64
  double idle_timeout_s = 60.0;             // plc.idle_timeout_s 1..86400
  std::string rtu_device;                   // plc.rtu_device, "" = no Modbus RTU
  int rtu_baud = 19200;                     // plc.rtu_baud: 1200 .. 115200, standard rates
  Parity rtu_parity = Parity::kEven;        // plc.rtu_parity "none" | "even" | "odd"
  int rtu_data_bits = 8;                    // plc.rtu_data_bits 7 or 8
  int rtu_stop_bits = 1;                    // plc.rtu_stop_bits 1 or 2
};

struct ControlConfig {
  std::string socket = "control.sock";  // control.socket (resolved)
};

struct CalibrationConfig {
  std::string file = "calibration.yaml";           // calibration.file (resolved)
  std::string target_file;                         // calibration.target_file; "" = built-in target
  std::string model = "paper";                     // calibration.model: paper | brown | none
  double max_rms_px = 0.5;                         // calibration.max_rms_px (0, 10]
  double max_change_mm = 0.5;                      // calibration.max_change_mm (0, 100]
  std::string report_dir = "calibration-reports";  // calibration.report_dir (resolved)
};

struct ResultsConfig {
  std::string database = "results.db";  // results.database (resolved)
};

struct CamerasConfig {
  std::string backend = "sim";  // cameras.backend (checked later by the registry)
  std::string left = "left";    // cameras.left: id for the backend
  std::string right = "right";  // cameras.right
  // cameras.options (both cameras), cameras.left_options, cameras.right_options: backend options
  // as strings ("true"/"false" for booleans, integers without a decimal point, floats in
  // std::to_chars shortest form).
  std::map<std::string, std::string, std::less<>> options, left_options, right_options;
  std::string pixel_format = "Mono8";  // cameras.pixel_format Mono8 | Mono12 | Mono16
  std::optional<double> exposure_us;   // cameras.exposure_us (1, 1e7]
  std::optional<double> gain_db;       // cameras.gain_db [-20, 60]
  std::string trigger = "software";    // cameras.trigger software | hardware
  std::string trigger_output;          // cameras.trigger_output, required for hardware
  int grab_timeout_ms = 2000;          // cameras.grab_timeout_ms 1..600000
  int max_skew_us = 10000;             // cameras.max_skew_us 1..10000000
  int reconnect_timeout_ms = 5000;     // cameras.reconnect_timeout_ms 100..600000
  int warmup_pairs = 1;                // cameras.warmup_pairs 0..100
};

struct LaserConfig {
  std::string spec = "sim";  // laser.spec: "<backend>[:<args>]", e.g. "gpiod:gpiochip0:17"
  int settle_us = 0;         // laser.settle_us 0..1000000
};

struct MeasureConfig {
  measure::FitModel model = measure::FitModel::kCircleAxis;  // measure.model
  // measure.axis: finite, not all zero; required unless the model is the ellipse.
  std::optional<std::array<double, 3>> axis;
  int profiles = 1;  // measure.profiles 1..64; the ellipse takes 1 only
  // measure.profile_pitch_mm [0, 1000]: how far the part travels along measure.axis between two
  // profiles (the conveyor's speed times the time between them); the profiles are fitted where
  // they were taken along the part (measure::PipelineOptions::travel_direction). 0: where seen.
  double profile_pitch_mm = 0.0;
  // measure.one_camera: a profile whose stripe one camera does not see is measured by the other
  // camera through the calibration's laser plane (measure::PipelineOptions::laser_plane), flagged
  // as degraded (Result::cameras_used 1, PLC status bit 8). Off: such a profile is invalid. It
  // needs a calibration with a laser plane (stationctl calibrate --laser); without one it is off.
  bool one_camera = false;
  // measure.stripe_threads 1..2: 2 extracts the right camera's stripes on a thread of their own
  // (measure::PipelineOptions::stripe_threads).
  int stripe_threads = 2;
  // measure.nominal_mm (0, 10000] and measure.tolerance_mm [0, 1000]: both or neither (NaN).
  double nominal_mm = std::numeric_limits<double>::quiet_NaN();
  double tolerance_mm = std::numeric_limits<double>::quiet_NaN();
  double free_run_interval_ms = 0.0;  // measure.free_run_interval_ms: 0 = off, else 10..3600000
  // The plausibility gates (docs/measurement.md, "Plausibility gates"), their defaults those of
  // measure::PlausibilityOptions: measure.check_nominal_range, measure.nominal_range_fraction
  // (0, 1], measure.stripe_noise_px (0, 5], measure.max_rms_factor and
  // measure.max_plane_rms_factor [1, 1000].
  measure::PlausibilityOptions gates;
};

struct SimConfig {                // [sim]: only read by the sim backend
  double diameter_mm = 101.417;   // sim.diameter_mm [1, 1000]
  double laser_tilt_deg = 0.0;    // sim.laser_tilt_deg [-60, 60]
  std::optional<double> speckle;  // sim.speckle [0, 1]
  std::uint64_t seed = 1;         // sim.seed >= 0
  double noise_scale = 1.0;       // sim.noise_scale [0, 100]
  int speckle_pool = 8;           // sim.speckle_pool 1..64: speckle layers a moving part shows
  std::string rig;                // sim.rig: rig file (resolved), "" = built-in paper rig
};

struct Config {
  PlcConfig plc;
  ControlConfig control;
  CalibrationConfig calibration;
  ResultsConfig results;
  CamerasConfig cameras;
  LaserConfig laser;
  MeasureConfig measure;
  SimConfig sim;
  std::string source;  // the file it was read from ("" for parse_config without a file)
};

// Every problem found, one per line, each naming the file and line (or the --set argument), the
// full key, what is wrong and what to give instead.
class ConfigError : public Error {
 public:
  explicit ConfigError(const std::string& message) : Error(ErrorCode::kConfig, message) {}
};

// Reads the file (at most 1 MiB), applies the overrides ("section.key=value", the part after
// --set) and validates. Relative paths resolve against $STATE_DIRECTORY / $RUNTIME_DIRECTORY
// when set, else against the file's directory. Throws ConfigError.
Config load_config(const std::string& path, const std::vector<std::string>& overrides = {});
// source_name is used in messages as the file name; relative paths resolve against base_dir.
Config parse_config(std::string_view toml_text, const std::string& source_name,
                    const std::string& base_dir, const std::vector<std::string>& overrides = {});

// The keys whose values differ between two configs ("plc.tcp_port", "cameras.options", ...), so
// that a reload (SIGHUP) can apply measure.* and calibration.* and say which other changed keys
// need a restart.
std::vector<std::string> changed_keys(const Config& a, const Config& b);

// The effective configuration as JSON (every key, resolved paths), for `stationctl status`.
nlohmann::json to_json(const Config& config);

}  // namespace station::daemon

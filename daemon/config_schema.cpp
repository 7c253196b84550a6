// The schema of stationd's configuration file: each key's reader and its allowed values.
#include "daemon/config_schema.h"

namespace station::daemon::config_detail {

// The schema: every section and key, in the order the docs give them.
const std::vector<SectionDef>& schema() {
  static const std::vector<SectionDef> sections = {
      {"plc",
       {
           {"tcp_enabled", [](const Field& f, Config& c) { read_bool(f, c.plc.tcp_enabled); }},
           {"bind", [](const Field& f, Config& c) { read_bind(f, c.plc.bind); }, true},
           {"tcp_port", [](const Field& f, Config& c) { read_int(f, 1, 65535, c.plc.tcp_port); }},
           {"unit_id", [](const Field& f, Config& c) { read_int(f, 1, 247, c.plc.unit_id); }},
           {"word_order",
            [](const Field& f, Config& c) {
              read_choice<WordOrder>(f, "a word order",
                                     {{"ABCD", WordOrder::kABCD}, {"CDAB", WordOrder::kCDAB}},
                                     c.plc.word_order);
            },
            true},
           {"max_clients",
            [](const Field& f, Config& c) { read_int(f, 1, 64, c.plc.max_clients); }},
           {"idle_timeout_s",
            [](const Field& f, Config& c) {
              read_number(f, {1, 86400}, c.plc.idle_timeout_s);
            }},
           {"rtu_device", [](const Field& f, Config& c) { read_string(f, c.plc.rtu_device); },
            true},
           {"rtu_baud",
            [](const Field& f, Config& c) {
              read_int_of(f, {1200, 2400, 4800, 9600, 19200, 38400, 57600, 115200}, c.plc.rtu_baud);
            }},
           {"rtu_parity",
            [](const Field& f, Config& c) {
              read_choice<Parity>(
                  f, "a parity",
                  {{"none", Parity::kNone}, {"even", Parity::kEven}, {"odd", Parity::kOdd}},
                  c.plc.rtu_parity);
            },
            true},
           {"rtu_data_bits",
            [](const Field& f, Config& c) {
              read_int_of(f, {7, 8}, c.plc.rtu_data_bits);
            }},
           {"rtu_stop_bits",
            [](const Field& f, Config& c) {
              read_int_of(f, {1, 2}, c.plc.rtu_stop_bits);
            }},
       }},
      {"control",
       {
           {"socket",
            [](const Field& f, Config& c) {
              read_string(f, c.control.socket, "the control socket's path, e.g. \"control.sock\"");
            },
            true},
       }},
      {"calibration",
       {
           {"file",
            [](const Field& f, Config& c) {
              read_string(f, c.calibration.file,
                          "the calibration file's path, e.g. \"calibration.yaml\"");
            },
            true},
           {"target_file",
            [](const Field& f, Config& c) { read_string(f, c.calibration.target_file); }, true},
           {"model",
            [](const Field& f, Config& c) { read_distortion_model(f, c.calibration.model); }, true},
           {"max_rms_px",
            [](const Field& f, Config& c) {
              read_number(f, {0, 10, true}, c.calibration.max_rms_px);
            }},
           {"max_change_mm",
            [](const Field& f, Config& c) {
              read_number(f, {0, 100, true}, c.calibration.max_change_mm);
            }},
           {"report_dir",
            [](const Field& f, Config& c) {
              read_string(f, c.calibration.report_dir,
                          "the report directory, e.g. \"calibration-reports\"");
            },
            true},
       }},
      {"results",
       {
           {"database",
            [](const Field& f, Config& c) {
              read_string(f, c.results.database, "the result database's path, e.g. \"results.db\"");
            },
            true},
       }},
      {"cameras",
       {
           {"backend",
            [](const Field& f, Config& c) {
              read_string(f, c.cameras.backend,
                          "a camera backend's name, e.g. \"aravis\", \"v4l2\" or \"sim\"");
            },
            true},
           {"left",
            [](const Field& f, Config& c) {
              read_string(f, c.cameras.left, "the left camera's id for the backend");
            },
            true},
           {"right",
            [](const Field& f, Config& c) {
              read_string(f, c.cameras.right, "the right camera's id for the backend");
            },
            true},
           {"options", [](const Field& f, Config& c) { read_options(f, c.cameras.options); }},
           {"left_options",
            [](const Field& f, Config& c) { read_options(f, c.cameras.left_options); }},
           {"right_options",
            [](const Field& f, Config& c) { read_options(f, c.cameras.right_options); }},
           {"pixel_format",
            [](const Field& f, Config& c) {
              read_choice<std::string>(
                  f, "a pixel format",
                  {{"Mono8", "Mono8"}, {"Mono12", "Mono12"}, {"Mono16", "Mono16"}},
                  c.cameras.pixel_format);
            },
            true},
           {"exposure_us",
            [](const Field& f, Config& c) {
              read_number(f, {1, 1e7, true}, c.cameras.exposure_us);
            }},
           {"gain_db",
            [](const Field& f, Config& c) {
              read_number(f, {-20, 60}, c.cameras.gain_db);
            }},
           {"trigger",
            [](const Field& f, Config& c) {
              read_choice<std::string>(f, "a trigger mode",
                                       {{"software", "software"}, {"hardware", "hardware"}},
                                       c.cameras.trigger);
            },
            true},
           {"trigger_output",
            [](const Field& f, Config& c) { read_string(f, c.cameras.trigger_output); }, true},
           {"grab_timeout_ms",
            [](const Field& f, Config& c) { read_int(f, 1, 600000, c.cameras.grab_timeout_ms); }},
           {"max_skew_us",
            [](const Field& f, Config& c) { read_int(f, 1, 10000000, c.cameras.max_skew_us); }},
           {"reconnect_timeout_ms",
            [](const Field& f, Config& c) {
              read_int(f, 100, 600000, c.cameras.reconnect_timeout_ms);
            }},
           {"warmup_pairs",
            [](const Field& f, Config& c) { read_int(f, 0, 100, c.cameras.warmup_pairs); }},
       }},
      {"laser",
       {
           {"spec",
            [](const Field& f, Config& c) {
              read_spec(f, c.laser.spec, "\"gpiod:gpiochip0:17\" or \"sim\"");
            },
            true},
           {"settle_us",
            [](const Field& f, Config& c) { read_int(f, 0, 1000000, c.laser.settle_us); }},
       }},
      {"measure",
       {
           {"model", [](const Field& f, Config& c) { read_fit_model(f, c.measure.model); }, true},
           {"axis", [](const Field& f, Config& c) { read_axis(f, c.measure.axis); }},
           {"profiles", [](const Field& f, Config& c) { read_int(f, 1, 64, c.measure.profiles); }},
           {"profile_pitch_mm",
            [](const Field& f, Config& c) {
              read_number(f, {0, 1000}, c.measure.profile_pitch_mm);
            }},
           {"one_camera", [](const Field& f, Config& c) { read_bool(f, c.measure.one_camera); }},
           {"stripe_threads",
            [](const Field& f, Config& c) { read_int(f, 1, 2, c.measure.stripe_threads); }},
           {"nominal_mm",
            [](const Field& f, Config& c) {
              read_number(f, {0, 10000, true}, c.measure.nominal_mm);
            }},
           {"tolerance_mm",
            [](const Field& f, Config& c) {
              read_number(f, {0, 1000}, c.measure.tolerance_mm);
            }},
           {"free_run_interval_ms",
            [](const Field& f, Config& c) { read_free_run(f, c.measure.free_run_interval_ms); }},
           {"check_nominal_range",
            [](const Field& f, Config& c) { read_bool(f, c.measure.gates.check_nominal_range); }},
           {"nominal_range_fraction",
            [](const Field& f, Config& c) {
              read_number(f, {0, 1, true}, c.measure.gates.nominal_range_fraction);
            }},
           {"stripe_noise_px",
            [](const Field& f, Config& c) {
              read_number(f, {0, 5, true}, c.measure.gates.stripe_noise_px);
            }},
           {"max_rms_factor",
            [](const Field& f, Config& c) {
              read_number(f, {1, 1000}, c.measure.gates.max_rms_factor);
            }},
           {"max_plane_rms_factor",
            [](const Field& f, Config& c) {
              read_number(f, {1, 1000}, c.measure.gates.max_plane_rms_factor);
            }},
       }},
      {"sim",
       {
           {"diameter_mm",
            [](const Field& f, Config& c) {
              read_number(f, {1, 1000}, c.sim.diameter_mm);
            }},
           {"laser_tilt_deg",
            [](const Field& f, Config& c) {
              read_number(f, {-60, 60}, c.sim.laser_tilt_deg);
            }},
           {"speckle",
            [](const Field& f, Config& c) {
              read_number(f, {0, 1}, c.sim.speckle);
            }},
           {"seed", [](const Field& f, Config& c) { read_int(f, 0, kInt64Max, c.sim.seed); }},
           {"noise_scale",
            [](const Field& f, Config& c) {
              read_number(f, {0, 100}, c.sim.noise_scale);
            }},
           {"speckle_pool",
            [](const Field& f, Config& c) { read_int(f, 1, 64, c.sim.speckle_pool); }},
           {"rig", [](const Field& f, Config& c) { read_string(f, c.sim.rig); }, true},
       }},
  };
  return sections;
}

const SectionDef* find_section(std::string_view name) {
  for (const SectionDef& s : schema()) {
    if (s.name == name) return &s;
  }
  return nullptr;
}

bool is_option_table(std::string_view section, std::string_view key) {
  return section == "cameras" &&
         (key == "options" || key == "left_options" || key == "right_options");
}

std::string section_names() {
  std::string out;
  for (const SectionDef& s : schema()) out += (out.empty() ? "" : ", ") + std::string(s.name);
  return out;
}

}  // namespace station::daemon::config_detail

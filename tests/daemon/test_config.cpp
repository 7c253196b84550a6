// stationd's configuration file: every key, the defaults, each kind of error with its file, line
// and key, --set overrides, path resolution, the shipped configs, changed_keys and to_json.

#include "daemon/config.h"

#include <sys/stat.h>
#include <unistd.h>

#include <cmath>
#include <cstdlib>
#include <filesystem>
#include <fstream>
#include <optional>
#include <string>
#include <vector>

#include <gmock/gmock.h>
#include <gtest/gtest.h>
#include <nlohmann/json.hpp>

namespace station::daemon {
namespace {

namespace fs = std::filesystem;
using ::testing::AnyOf;
using ::testing::ElementsAre;
using ::testing::HasSubstr;
using ::testing::Not;
using ::testing::StartsWith;

// The least a config must hold: the default model (circle-axis) needs the part's axis.
constexpr std::string_view kMinimal = "[measure]\naxis = [0, 1, 0]\n";

// The repository root is the parent of tests/ (lexically: tests/data need not exist).
const fs::path kRepoRoot = fs::path(STATION_TEST_DATA_DIR).parent_path().parent_path();

// Clears STATE_DIRECTORY and RUNTIME_DIRECTORY for each test and puts back what was there.
class ConfigTest : public ::testing::Test {
 protected:
  void SetUp() override {
    for (const char* name : {"STATE_DIRECTORY", "RUNTIME_DIRECTORY"}) {
      const char* v = std::getenv(name);
      saved_.emplace_back(name, v ? std::optional<std::string>(v) : std::nullopt);
      unsetenv(name);
    }
  }
  void TearDown() override {
    for (const auto& [name, value] : saved_) {
      if (value) {
        setenv(name.c_str(), value->c_str(), 1);
      } else {
        unsetenv(name.c_str());
      }
    }
  }

  static Config parse(std::string_view text, const std::vector<std::string>& overrides = {}) {
    return parse_config(text, "test.toml", "/etc/stationd", overrides);
  }
  // The ConfigError's message, or "" (and a failure) when the text is accepted.
  static std::string error_of(std::string_view text,
                              const std::vector<std::string>& overrides = {}) {
    try {
      parse(text, overrides);
    } catch (const ConfigError& e) {
      return e.what();
    }
    ADD_FAILURE() << "accepted:\n" << text;
    return "";
  }

  // A directory of this test process under the test's temporary directory.
  static fs::path temp_dir() {
    const fs::path dir =
        fs::path(::testing::TempDir()) / ("station_config_" + std::to_string(getpid()));
    fs::create_directories(dir);
    return dir;
  }

  std::vector<std::pair<std::string, std::optional<std::string>>> saved_;
};

TEST_F(ConfigTest, DefaultsFillEveryKeyNotGiven) {
  const Config c = parse(kMinimal);
  EXPECT_TRUE(c.plc.tcp_enabled);
  EXPECT_EQ(c.plc.bind, "0.0.0.0");
  EXPECT_EQ(c.plc.tcp_port, 502);
  EXPECT_EQ(c.plc.unit_id, 1);
  EXPECT_EQ(c.plc.word_order, WordOrder::kABCD);
  EXPECT_EQ(c.plc.max_clients, 8);
  EXPECT_EQ(c.plc.idle_timeout_s, 60.0);
  EXPECT_EQ(c.plc.rtu_device, "");
  EXPECT_EQ(c.plc.rtu_baud, 19200);
  EXPECT_EQ(c.plc.rtu_parity, Parity::kEven);
  EXPECT_EQ(c.plc.rtu_data_bits, 8);
  EXPECT_EQ(c.plc.rtu_stop_bits, 1);
  // Default relative paths resolve against the config's directory when systemd sets nothing.
  EXPECT_EQ(c.control.socket, "/etc/stationd/control.sock");
  EXPECT_EQ(c.calibration.file, "/etc/stationd/calibration.yaml");
  EXPECT_EQ(c.calibration.target_file, "");
  EXPECT_EQ(c.calibration.model, "paper");
  EXPECT_EQ(c.calibration.max_rms_px, 0.5);
  EXPECT_EQ(c.calibration.max_change_mm, 0.5);
  EXPECT_EQ(c.calibration.report_dir, "/etc/stationd/calibration-reports");
  EXPECT_EQ(c.results.database, "/etc/stationd/results.db");
  EXPECT_EQ(c.cameras.backend, "sim");
  EXPECT_EQ(c.cameras.left, "left");
  EXPECT_EQ(c.cameras.right, "right");
  EXPECT_TRUE(c.cameras.options.empty());
  EXPECT_TRUE(c.cameras.left_options.empty());
  EXPECT_TRUE(c.cameras.right_options.empty());
  EXPECT_EQ(c.cameras.pixel_format, "Mono8");
  EXPECT_FALSE(c.cameras.exposure_us);
  EXPECT_FALSE(c.cameras.gain_db);
  EXPECT_EQ(c.cameras.trigger, "software");
  EXPECT_EQ(c.cameras.trigger_output, "");
  EXPECT_EQ(c.cameras.grab_timeout_ms, 2000);
  EXPECT_EQ(c.cameras.max_skew_us, 10000);
  EXPECT_EQ(c.cameras.reconnect_timeout_ms, 5000);
  EXPECT_EQ(c.cameras.warmup_pairs, 1);
  EXPECT_EQ(c.laser.spec, "sim");
  EXPECT_EQ(c.laser.settle_us, 0);
  EXPECT_EQ(c.measure.model, measure::FitModel::kCircleAxis);
  ASSERT_TRUE(c.measure.axis);
  EXPECT_EQ(*c.measure.axis, (std::array<double, 3>{0, 1, 0}));
  EXPECT_EQ(c.measure.profiles, 1);
  EXPECT_EQ(c.measure.profile_pitch_mm, 0.0);
  EXPECT_FALSE(c.measure.one_camera);
  EXPECT_EQ(c.measure.stripe_threads, 2);
  EXPECT_TRUE(std::isnan(c.measure.nominal_mm));
  EXPECT_TRUE(std::isnan(c.measure.tolerance_mm));
  EXPECT_EQ(c.measure.free_run_interval_ms, 0.0);
  EXPECT_TRUE(c.measure.gates.check_nominal_range);
  EXPECT_EQ(c.measure.gates.nominal_range_fraction, 0.10);
  EXPECT_EQ(c.measure.gates.max_rms_factor, 10.0);
  EXPECT_EQ(c.sim.diameter_mm, 101.417);
  EXPECT_EQ(c.sim.laser_tilt_deg, 0.0);
  EXPECT_FALSE(c.sim.speckle);
  EXPECT_EQ(c.sim.seed, 1u);
  EXPECT_EQ(c.sim.noise_scale, 1.0);
  EXPECT_EQ(c.sim.speckle_pool, 8);
  EXPECT_EQ(c.sim.rig, "");
  EXPECT_EQ(c.source, "");
}

// Every key with a value other than its default, so that a key read into the wrong field fails.
constexpr std::string_view kEveryKey = R"(
[plc]
tcp_enabled = false
bind = "192.168.10.5"
tcp_port = 1502
unit_id = 17
word_order = "CDAB"
max_clients = 3
idle_timeout_s = 12.5
rtu_device = "/dev/ttyUSB0"
rtu_baud = 115200
rtu_parity = "odd"
rtu_data_bits = 7
rtu_stop_bits = 2

[control]
socket = "/run/other/ctl.sock"

[calibration]
file = "cal/rig.yaml"
target_file = "targets/t2.yaml"
model = "brown"
max_rms_px = 0.25
max_change_mm = 2
report_dir = "/srv/reports"

[results]
database = "db/results.sqlite"

[cameras]
backend = "aravis"
left = "21345678"
right = "192.168.1.20"
options = { packet_size = 8192, packet_socket = "off", resend = true, delay = 0.5 }
left_options = { buffers = 16 }
right_options = { packet_resend = false }
pixel_format = "Mono12"
exposure_us = 1500
gain_db = -3.5
trigger = "hardware"
trigger_output = "gpiod:gpiochip0:18"
grab_timeout_ms = 750
max_skew_us = 250
reconnect_timeout_ms = 9000
warmup_pairs = 0

[laser]
spec = "gpiod:gpiochip1:4:active-low"
settle_us = 300

[measure]
model = "cylinder"
axis = [0.1, 0.9, -0.2]
profiles = 6
profile_pitch_mm = 2.5
one_camera = true
stripe_threads = 1
nominal_mm = 50.8
tolerance_mm = 0.02
free_run_interval_ms = 250
check_nominal_range = false
nominal_range_fraction = 0.2
stripe_noise_px = 0.1
max_rms_factor = 20
max_plane_rms_factor = 8

[sim]
diameter_mm = 40
laser_tilt_deg = -12.5
speckle = 0.3
seed = 9007199254740993
noise_scale = 0
speckle_pool = 16
rig = "rigs/wide.yaml"
)";

TEST_F(ConfigTest, EveryKeyIsRead) {
  const Config c = parse(kEveryKey);
  EXPECT_FALSE(c.plc.tcp_enabled);
  EXPECT_EQ(c.plc.bind, "192.168.10.5");
  EXPECT_EQ(c.plc.tcp_port, 1502);
  EXPECT_EQ(c.plc.unit_id, 17);
  EXPECT_EQ(c.plc.word_order, WordOrder::kCDAB);
  EXPECT_EQ(c.plc.max_clients, 3);
  EXPECT_EQ(c.plc.idle_timeout_s, 12.5);
  EXPECT_EQ(c.plc.rtu_device, "/dev/ttyUSB0");
  EXPECT_EQ(c.plc.rtu_baud, 115200);
  EXPECT_EQ(c.plc.rtu_parity, Parity::kOdd);
  EXPECT_EQ(c.plc.rtu_data_bits, 7);
  EXPECT_EQ(c.plc.rtu_stop_bits, 2);
  EXPECT_EQ(c.control.socket, "/run/other/ctl.sock");
  EXPECT_EQ(c.calibration.file, "/etc/stationd/cal/rig.yaml");
  EXPECT_EQ(c.calibration.target_file, "/etc/stationd/targets/t2.yaml");
  EXPECT_EQ(c.calibration.model, "brown");
  EXPECT_EQ(c.calibration.max_rms_px, 0.25);
  EXPECT_EQ(c.calibration.max_change_mm, 2.0);
  EXPECT_EQ(c.calibration.report_dir, "/srv/reports");
  EXPECT_EQ(c.results.database, "/etc/stationd/db/results.sqlite");
  EXPECT_EQ(c.cameras.backend, "aravis");
  EXPECT_EQ(c.cameras.left, "21345678");
  EXPECT_EQ(c.cameras.right, "192.168.1.20");
  EXPECT_EQ(c.cameras.options,
            (std::map<std::string, std::string, std::less<>>{{"delay", "0.5"},
                                                             {"packet_size", "8192"},
                                                             {"packet_socket", "off"},
                                                             {"resend", "true"}}));
  EXPECT_EQ(c.cameras.left_options,
            (std::map<std::string, std::string, std::less<>>{{"buffers", "16"}}));
  EXPECT_EQ(c.cameras.right_options,
            (std::map<std::string, std::string, std::less<>>{{"packet_resend", "false"}}));
  EXPECT_EQ(c.cameras.pixel_format, "Mono12");
  EXPECT_EQ(c.cameras.exposure_us, 1500.0);
  EXPECT_EQ(c.cameras.gain_db, -3.5);
  EXPECT_EQ(c.cameras.trigger, "hardware");
  EXPECT_EQ(c.cameras.trigger_output, "gpiod:gpiochip0:18");
  EXPECT_EQ(c.cameras.grab_timeout_ms, 750);
  EXPECT_EQ(c.cameras.max_skew_us, 250);
  EXPECT_EQ(c.cameras.reconnect_timeout_ms, 9000);
  EXPECT_EQ(c.cameras.warmup_pairs, 0);
  EXPECT_EQ(c.laser.spec, "gpiod:gpiochip1:4:active-low");
  EXPECT_EQ(c.laser.settle_us, 300);
  EXPECT_EQ(c.measure.model, measure::FitModel::kCylinder);
  ASSERT_TRUE(c.measure.axis);
  EXPECT_EQ(*c.measure.axis, (std::array<double, 3>{0.1, 0.9, -0.2}));
  EXPECT_EQ(c.measure.profiles, 6);
  EXPECT_EQ(c.measure.profile_pitch_mm, 2.5);
  EXPECT_TRUE(c.measure.one_camera);
  EXPECT_EQ(c.measure.stripe_threads, 1);
  EXPECT_EQ(c.measure.nominal_mm, 50.8);
  EXPECT_EQ(c.measure.tolerance_mm, 0.02);
  EXPECT_EQ(c.measure.free_run_interval_ms, 250.0);
  EXPECT_FALSE(c.measure.gates.check_nominal_range);
  EXPECT_EQ(c.measure.gates.nominal_range_fraction, 0.2);
  EXPECT_EQ(c.measure.gates.stripe_noise_px, 0.1);
  EXPECT_EQ(c.measure.gates.max_rms_factor, 20.0);
  EXPECT_EQ(c.measure.gates.max_plane_rms_factor, 8.0);
  EXPECT_EQ(c.sim.diameter_mm, 40.0);
  EXPECT_EQ(c.sim.laser_tilt_deg, -12.5);
  EXPECT_EQ(c.sim.speckle, 0.3);
  EXPECT_EQ(c.sim.seed, 9007199254740993u);  // above 2^53: kept as an integer, not a double
  EXPECT_EQ(c.sim.noise_scale, 0.0);
  EXPECT_EQ(c.sim.speckle_pool, 16);
  EXPECT_EQ(c.sim.rig, "/etc/stationd/rigs/wide.yaml");
}

TEST_F(ConfigTest, IntegersAreTakenForFloatsButNotFloatsForIntegers) {
  const Config c = parse(std::string(kMinimal) + "[plc]\nidle_timeout_s = 5\n");
  EXPECT_EQ(c.plc.idle_timeout_s, 5.0);
  const std::string e = error_of(std::string(kMinimal) + "[plc]\ntcp_port = 502.0\n");
  EXPECT_EQ(e,
            "test.toml:4:1: plc.tcp_port = 502.0 has the wrong type (a float): give an "
            "integer, 1..65535");
}

TEST_F(ConfigTest, OutOfRangeNamesFileLineKeyAndRange) {
  // Line 12 as in the documentation's example.
  const std::string text = std::string(kMinimal) + "# 3\n# 4\n# 5\n# 6\n# 7\n# 8\n# 9\n# 10\n" +
                           "[plc]\ntcp_port = 70000\n";
  EXPECT_EQ(error_of(text), "test.toml:12:1: plc.tcp_port = 70000 is out of range: give 1..65535");
  EXPECT_EQ(error_of(std::string(kMinimal) + "[calibration]\nmax_rms_px = 0\n"),
            "test.toml:4:1: calibration.max_rms_px = 0 is out of range: give more than 0, up "
            "to 10");
  EXPECT_EQ(error_of(std::string(kMinimal) + "[cameras]\n  gain_db = 60.5\n"),
            "test.toml:4:3: cameras.gain_db = 60.5 is out of range: give -20..60");
  EXPECT_EQ(error_of(std::string(kMinimal) + "profile_pitch_mm = -2\n"),
            "test.toml:3:1: measure.profile_pitch_mm = -2 is out of range: give 0..1000");
  EXPECT_EQ(error_of(std::string(kMinimal) + "[sim]\nseed = -1\n"),
            "test.toml:4:1: sim.seed = -1 is out of range: give 0 or more");
  EXPECT_EQ(error_of(std::string(kMinimal) + "[plc]\nrtu_baud = 14400\n"),
            "test.toml:4:1: plc.rtu_baud = 14400 is not allowed: give one of 1200, 2400, 4800, "
            "9600, 19200, 38400, 57600, 115200");
  EXPECT_THAT(error_of(std::string(kMinimal) + "[plc]\nrtu_stop_bits = 3\n"),
              HasSubstr("plc.rtu_stop_bits = 3 is not allowed: give one of 1, 2"));
  EXPECT_THAT(error_of("[measure]\naxis = [0, 1, 0]\nfree_run_interval_ms = 5\n"),
              HasSubstr("measure.free_run_interval_ms = 5 is out of range: give 0 (off) or "
                        "10..3600000"));
  EXPECT_THAT(error_of("[measure]\naxis = [0, 1, 0]\nstripe_threads = 3\n"),
              HasSubstr("test.toml:3:1: measure.stripe_threads = 3 is out of range: give 1..2"));
  EXPECT_THAT(error_of("[measure]\naxis = [0, 1, 0]\nstripe_threads = 0\n"),
              HasSubstr("measure.stripe_threads = 0 is out of range: give 1..2"));
  // TOML has nan and inf; neither is in any range.
  EXPECT_THAT(error_of(std::string(kMinimal) + "[plc]\nidle_timeout_s = nan\n"),
              HasSubstr("test.toml:4:1: plc.idle_timeout_s = nan is out of range"));
  EXPECT_THAT(error_of(std::string(kMinimal) + "[sim]\nnoise_scale = inf\n"),
              HasSubstr("sim.noise_scale = inf is out of range: give 0..100"));
}

TEST_F(ConfigTest, BoundsOfRangesAreAccepted) {
  const Config c = parse(std::string(kMinimal) +
                         "[plc]\ntcp_port = 65535\nunit_id = 247\n"
                         "[cameras]\nexposure_us = 1e7\ngain_db = -20\n"
                         "[calibration]\nmax_rms_px = 10\n[sim]\nseed = 0\nspeckle = 1\n");
  EXPECT_EQ(c.plc.tcp_port, 65535);
  EXPECT_EQ(c.plc.unit_id, 247);
  EXPECT_EQ(c.cameras.exposure_us, 1e7);
  EXPECT_EQ(c.cameras.gain_db, -20.0);
  EXPECT_EQ(c.calibration.max_rms_px, 10.0);
  EXPECT_EQ(c.sim.seed, 0u);
  EXPECT_EQ(c.sim.speckle, 1.0);
  EXPECT_THAT(error_of(std::string(kMinimal) + "[cameras]\nexposure_us = 1\n"),
              HasSubstr("cameras.exposure_us = 1 is out of range: give more than 1, up to "
                        "1e+07"));
}

TEST_F(ConfigTest, UnknownSectionIsRefusedWithTheSectionList) {
  const std::string e = error_of(std::string(kMinimal) + "[plcc]\ntcp_port = 502\n");
  EXPECT_EQ(e,
            "test.toml:3:1: unknown section [plcc]: the sections are plc, control, "
            "calibration, results, cameras, laser, measure, sim (did you mean plc?)");
  EXPECT_THAT(error_of("port = 502\n" + std::string(kMinimal)),
              HasSubstr("test.toml:1:1: unknown top-level key port: the sections are plc"));
}

TEST_F(ConfigTest, UnknownKeyIsRefusedWithTheKeysOfItsSection) {
  const std::string e = error_of(std::string(kMinimal) + "[plc]\ntcp_prot = 1502\n");
  EXPECT_EQ(e,
            "test.toml:4:1: unknown key plc.tcp_prot: [plc] has tcp_enabled, bind, tcp_port, "
            "unit_id, word_order, max_clients, idle_timeout_s, rtu_device, rtu_baud, "
            "rtu_parity, rtu_data_bits, rtu_stop_bits (did you mean tcp_port?)");
  // A sub-table of a section is an unknown key too, and no suggestion is made for a far miss.
  const std::string sub = error_of(std::string(kMinimal) + "[laser.extra]\nx = 1\n");
  EXPECT_THAT(sub, HasSubstr("test.toml:3:8: unknown key laser.extra: [laser] has spec, "
                             "settle_us"));
  EXPECT_THAT(sub, Not(HasSubstr("did you mean")));
  // A key in the wrong section is named where it belongs.
  EXPECT_THAT(error_of(std::string(kMinimal) + "[plc]\nsocket = \"c.sock\"\n"),
              HasSubstr("test.toml:4:1: unknown key plc.socket: [plc] has tcp_enabled, bind, "
                        "tcp_port, unit_id, word_order, max_clients, idle_timeout_s, rtu_device, "
                        "rtu_baud, rtu_parity, rtu_data_bits, rtu_stop_bits (socket is a key of "
                        "[control])"));
}

TEST_F(ConfigTest, WrongTypeNamesTheTypeAndWhatToGive) {
  EXPECT_EQ(error_of(std::string(kMinimal) + "[plc]\ntcp_port = \"502\"\n"),
            "test.toml:4:1: plc.tcp_port = \"502\" has the wrong type (a string): give an "
            "integer, 1..65535");
  EXPECT_EQ(error_of(std::string(kMinimal) + "[plc]\ntcp_enabled = 1\n"),
            "test.toml:4:1: plc.tcp_enabled = 1 has the wrong type (an integer): give true or "
            "false");
  EXPECT_THAT(error_of(std::string(kMinimal) + "[cameras]\noptions = \"packet_size=1\"\n"),
              HasSubstr("test.toml:4:1: cameras.options = \"packet_size=1\" has the wrong type "
                        "(a string): give a table of backend options"));
  EXPECT_THAT(error_of(std::string(kMinimal) + "[cameras.options]\nx = [1, 2]\n"),
              HasSubstr("test.toml:4:1: cameras.options.x = [1, 2] has the wrong type (an "
                        "array): give a string, an integer, a float or a boolean"));
  EXPECT_THAT(error_of("plc = 5\n" + std::string(kMinimal)),
              HasSubstr("test.toml:1:1: plc = 5 has the wrong type (an integer): give a table, "
                        "the section [plc]"));
  EXPECT_THAT(error_of(std::string(kMinimal) + "[[plc]]\ntcp_port = 5\n"),
              HasSubstr("plc = [{...}] has the wrong type (an array)"));
  EXPECT_THAT(error_of(std::string(kMinimal) + "[laser]\nspec = \"\"\n"),
              HasSubstr("test.toml:4:1: laser.spec = \"\" is empty: give \"<backend>[:<args>]\""));
  EXPECT_THAT(error_of(std::string(kMinimal) + "[laser]\nspec = \":17\"\n"),
              HasSubstr("laser.spec = \":17\" has no backend name before ':'"));
}

TEST_F(ConfigTest, NominalAndToleranceComeTogether) {
  EXPECT_EQ(error_of("[measure]\naxis = [0, 1, 0]\nnominal_mm = 101.4\n"),
            "test.toml:3:1: measure.nominal_mm is given without measure.tolerance_mm: give both "
            "(a pass/fail decision needs the nominal diameter and its tolerance) or neither "
            "(results are not judged)");
  EXPECT_THAT(error_of("[measure]\naxis = [0, 1, 0]\n\ntolerance_mm = 0.1\n"),
              HasSubstr("test.toml:4:1: measure.tolerance_mm is given without "
                        "measure.nominal_mm"));
  const Config both = parse("[measure]\naxis = [0, 1, 0]\nnominal_mm = 101\ntolerance_mm = 0\n");
  EXPECT_EQ(both.measure.nominal_mm, 101.0);
  EXPECT_EQ(both.measure.tolerance_mm, 0.0);
}

TEST_F(ConfigTest, AxisMustBeThreeFiniteNumbersNotAllZero) {
  EXPECT_EQ(error_of("[measure]\naxis = [0, 0, 0.0]\n"),
            "test.toml:2:1: measure.axis = [0, 0, 0.0] is all zeros: give the direction of the "
            "part's axis in world coordinates, e.g. [0, 1, 0]");
  EXPECT_THAT(error_of("[measure]\naxis = [0, 1]\n"),
              HasSubstr("test.toml:2:1: measure.axis = [0, 1] has 2 elements: give three "
                        "numbers"));
  EXPECT_THAT(error_of("[measure]\naxis = [0, \"y\", 0]\n"),
              HasSubstr("measure.axis = [0, \"y\", 0] has a string at index 1"));
  EXPECT_THAT(error_of("[measure]\naxis = [0, nan, 0]\n"),
              HasSubstr("measure.axis = [0, nan, 0] is not finite"));
  EXPECT_THAT(error_of("[measure]\naxis = \"0,1,0\"\n"),
              HasSubstr("measure.axis = \"0,1,0\" has the wrong type (a string)"));
}

TEST_F(ConfigTest, TheEllipseFitsOneProfile) {
  EXPECT_EQ(error_of("[measure]\nmodel = \"ellipse\"\nprofiles = 4\n"),
            "test.toml:3:1: measure.profiles = 4 does not go with measure.model = \"ellipse\", "
            "which fits one profile: give profiles = 1, or model = \"circle-axis\" or "
            "\"cylinder\" to fit several profiles together");
  // The ellipse needs no axis.
  const Config c = parse("[measure]\nmodel = \"ellipse\"\n");
  EXPECT_EQ(c.measure.model, measure::FitModel::kEllipse);
  EXPECT_FALSE(c.measure.axis);
}

TEST_F(ConfigTest, CircleAxisAndCylinderNeedTheAxis) {
  EXPECT_EQ(error_of("[measure]\nmodel = \"circle-axis\"\n"),
            "test.toml:2:1: measure.axis is missing: measure.model = \"circle-axis\" needs the "
            "direction of the part's axis in world coordinates, e.g. axis = [0, 1, 0] in "
            "[measure]");
  EXPECT_THAT(error_of("[measure]\nmodel = \"cylinder\"\n"),
              HasSubstr("test.toml:2:1: measure.axis is missing: measure.model = \"cylinder\""));
  // With no [measure] at all the default model still needs it; the message names the file.
  EXPECT_THAT(error_of(""),
              StartsWith("test.toml: measure.axis is missing: measure.model = \"circle-axis\""));
  EXPECT_THAT(error_of("[plc]\n[measure]\nprofiles = 2\n"),
              StartsWith("test.toml:2:1: measure.axis is missing"));
}

TEST_F(ConfigTest, NamedChoicesListWhatIsAllowed) {
  EXPECT_EQ(error_of(std::string(kMinimal) + "[plc]\nword_order = \"BADC\"\n"),
            "test.toml:4:1: plc.word_order = \"BADC\" is not a word order: give \"ABCD\" or "
            "\"CDAB\"");
  EXPECT_THAT(error_of(std::string(kMinimal) + "[plc]\nrtu_parity = \"E\"\n"),
              HasSubstr("plc.rtu_parity = \"E\" is not a parity: give \"none\", \"even\" or "
                        "\"odd\""));
  EXPECT_THAT(error_of(std::string(kMinimal) + "[cameras]\npixel_format = \"Mono10\"\n"),
              HasSubstr("cameras.pixel_format = \"Mono10\" is not a pixel format: give "
                        "\"Mono8\", \"Mono12\" or \"Mono16\""));
  EXPECT_THAT(error_of(std::string(kMinimal) + "[calibration]\nmodel = \"fisheye\"\n"),
              HasSubstr("calibration.model = \"fisheye\" is not a camera model: give "
                        "\"paper\", \"brown\" or \"none\""));
  EXPECT_THAT(error_of("[measure]\nmodel = \"circle\"\naxis = [0, 1, 0]\n"),
              HasSubstr("test.toml:2:1: measure.model = \"circle\" is not a fit model: give "
                        "\"circle-axis\", \"cylinder\" or \"ellipse\""));
  EXPECT_THAT(error_of(std::string(kMinimal) + "[plc]\nbind = \"localhost\"\n"),
              HasSubstr("test.toml:4:1: plc.bind = \"localhost\" is not an IPv4 address"));
  EXPECT_THAT(error_of(std::string(kMinimal) + "[plc]\nbind = \"10.0.0.256\"\n"),
              HasSubstr("plc.bind = \"10.0.0.256\" is not an IPv4 address"));
}

TEST_F(ConfigTest, CamerasNeedATriggerOutputForHardwareAndTwoIds) {
  EXPECT_EQ(error_of(std::string(kMinimal) + "[cameras]\ntrigger = \"hardware\"\n"),
            "test.toml:4:1: cameras.trigger = \"hardware\" needs cameras.trigger_output, the "
            "line wired to both cameras' trigger inputs, e.g. trigger_output = "
            "\"gpiod:gpiochip0:18\"");
  EXPECT_THAT(error_of(std::string(kMinimal) + "[cameras]\nleft = \"A1\"\nright = \"A1\"\n"),
              HasSubstr("test.toml:5:1: cameras.left and cameras.right are both \"A1\": give "
                        "each camera its own id"));
}

TEST_F(ConfigTest, EveryProblemIsReportedInFileOrder) {
  const std::string e =
      error_of(std::string(kMinimal) + "[sim]\nspeckle_pool = 0\n[plc]\nunit_id = 0\nbogus = 1\n");
  EXPECT_EQ(e,
            "test.toml:4:1: sim.speckle_pool = 0 is out of range: give 1..64\n"
            "test.toml:6:1: plc.unit_id = 0 is out of range: give 1..247\n"
            "test.toml:7:1: unknown key plc.bogus: [plc] has tcp_enabled, bind, tcp_port, "
            "unit_id, word_order, max_clients, idle_timeout_s, rtu_device, rtu_baud, "
            "rtu_parity, rtu_data_bits, rtu_stop_bits");
  // A file of nothing but mistakes gives a bounded message.
  std::string many(kMinimal);
  many += "[plc]\n";
  for (int i = 0; i < 50; ++i) many += "k" + std::to_string(i) + " = 1\n";
  const std::string capped = error_of(many);
  EXPECT_THAT(capped, HasSubstr("... and 30 more problems in test.toml"));
  EXPECT_EQ(std::count(capped.begin(), capped.end(), '\n'), 20);
}

TEST_F(ConfigTest, TomlSyntaxErrorsGiveLineColumnAndTheParsersWords) {
  const std::string e = error_of("[plc]\ntcp_port = 502\nbind = \"0.0.0.0\n");
  EXPECT_THAT(e, StartsWith("test.toml:3:"));
  EXPECT_THAT(e, HasSubstr("TOML syntax error: "));
  EXPECT_THAT(e, HasSubstr("string"));  // toml++'s description of an unterminated string
  EXPECT_THAT(error_of("[plc]\ntcp_port = 502\ntcp_port = 503\n"), StartsWith("test.toml:3:"));
  EXPECT_THAT(error_of("[plc\n"), StartsWith("test.toml:1:"));
}

TEST_F(ConfigTest, HostileInputIsAConfigErrorNotACrash) {
  const std::vector<std::string> inputs = {
      std::string("\xff\xfe\x00\x01", 4),
      std::string(100000, '['),
      "a = " + std::string(5000, '[') + std::string(5000, ']'),
      "[measure]\naxis = [[0], [1], [0]]\n",
      "[cameras.options]\nx = { y = 1 }\n",
      "[cameras]\noptions.a.b.c = 1\n",
      "[measure]\naxis = [1e400, 0, 0]\n",
      std::string(kMinimal) + "[sim]\nseed = 99999999999999999999\n",
  };
  for (const std::string& text : inputs) {
    EXPECT_THROW(parse(text), ConfigError) << text.substr(0, 40);
  }
}

TEST_F(ConfigTest, SetOverridesTheFileBeforeValidation) {
  const std::string file = std::string(kMinimal) + "[plc]\ntcp_port = 502\n";
  Config c = parse(file, {"plc.tcp_port=1503"});
  EXPECT_EQ(c.plc.tcp_port, 1503);
  // The last of two --set for one key wins; a section the file lacks is created.
  c = parse(file, {"plc.tcp_port=1503", "plc.tcp_port = 1504", "sim.seed=7"});
  EXPECT_EQ(c.plc.tcp_port, 1504);
  EXPECT_EQ(c.sim.seed, 7u);
  // Values are TOML; what does not parse as TOML is a string.
  c = parse(file, {"plc.bind=127.0.0.1", "laser.spec=gpiod:gpiochip0:17", "measure.axis=[1, 0, 0]",
                   "plc.word_order=\"CDAB\"", "cameras.exposure_us=2500"});
  EXPECT_EQ(c.plc.bind, "127.0.0.1");
  EXPECT_EQ(c.laser.spec, "gpiod:gpiochip0:17");
  EXPECT_EQ(*c.measure.axis, (std::array<double, 3>{1, 0, 0}));
  EXPECT_EQ(c.plc.word_order, WordOrder::kCDAB);
  EXPECT_EQ(c.cameras.exposure_us, 2500.0);
  // A text key takes a number as written (a serial number), a quoted string as TOML.
  c = parse(file, {"cameras.left=21345678", "cameras.right=\"0042\""});
  EXPECT_EQ(c.cameras.left, "21345678");
  EXPECT_EQ(c.cameras.right, "0042");
  // An option table takes a whole inline table, or one option by a three-part key.
  c = parse(file, {"cameras.options={ packet_size = 1500, packet_socket = \"off\" }",
                   "cameras.left_options.faults=drop@5", "cameras.right_options.ptp=true"});
  EXPECT_EQ(c.cameras.options, (std::map<std::string, std::string, std::less<>>{
                                   {"packet_size", "1500"}, {"packet_socket", "off"}}));
  EXPECT_EQ(c.cameras.left_options.at("faults"), "drop@5");
  EXPECT_EQ(c.cameras.right_options.at("ptp"), "true");
  // The override is applied before the cross-checks: it can mend the file.
  c = parse("[measure]\nmodel = \"ellipse\"\nprofiles = 3\n",
            {"measure.model=cylinder", "measure.axis=[0,0,1]"});
  EXPECT_EQ(c.measure.model, measure::FitModel::kCylinder);
}

TEST_F(ConfigTest, BadSetFormsAndValuesNameTheArgument) {
  EXPECT_EQ(error_of(kMinimal, {"plc.tcp_port"}),
            "--set plc.tcp_port: there is no '=': give --set section.key=value, e.g. --set "
            "plc.tcp_port=1502");
  EXPECT_THAT(error_of(kMinimal, {"tcp_port=5"}),
              HasSubstr("--set tcp_port=5: 'tcp_port' is not a section.key name"));
  EXPECT_THAT(error_of(kMinimal, {"plc.=5"}), HasSubstr("--set plc.=5: 'plc.' is not"));
  EXPECT_THAT(error_of(kMinimal, {"=5"}), HasSubstr("--set =5: '' is not a section.key name"));
  EXPECT_THAT(error_of(kMinimal, {"plc.tcp port=5"}),
              HasSubstr("--set plc.tcp port=5: 'plc.tcp port' is not"));
  EXPECT_THAT(error_of(kMinimal, {"plc.tcp_port.x=5"}),
              HasSubstr("--set plc.tcp_port.x=5: 'plc.tcp_port.x' has too many parts"));
  // Unknown keys, types and ranges name the --set argument instead of a file line.
  EXPECT_EQ(error_of(kMinimal, {"plc.tcp_port=70000"}),
            "--set plc.tcp_port=70000: plc.tcp_port = 70000 is out of range: give 1..65535");
  EXPECT_THAT(error_of(kMinimal, {"plc.tcp_prot=1502"}),
              StartsWith("--set plc.tcp_prot=1502: unknown key plc.tcp_prot: [plc] has "
                         "tcp_enabled, bind, tcp_port"));
  EXPECT_THAT(error_of(kMinimal, {"plcc.tcp_port=1502"}),
              StartsWith("--set plcc.tcp_port=1502: unknown section [plcc]: the sections are "
                         "plc"));
  EXPECT_EQ(error_of(kMinimal, {"plc.tcp_port=abc"}),
            "--set plc.tcp_port=abc: plc.tcp_port = \"abc\" has the wrong type (a string): give "
            "an integer, 1..65535");
  EXPECT_THAT(error_of(kMinimal, {"plc.tcp_port="}),
              HasSubstr("--set plc.tcp_port=: plc.tcp_port = \"\" has the wrong type"));
  // A value with more than one TOML value in it is a string, not two keys.
  EXPECT_THAT(error_of(kMinimal, {"plc.tcp_port=5\nunit_id = 3"}),
              HasSubstr("plc.tcp_port = \"5\\nunit_id = 3\" has the wrong type (a string)"));
  EXPECT_THAT(error_of(kMinimal, {"cameras.options.bad=[1]"}),
              HasSubstr("--set cameras.options.bad=[1]: cameras.options.bad = [1] has the "
                        "wrong type"));
  // The file's problems come first, then the arguments'.
  EXPECT_EQ(error_of(std::string(kMinimal) + "[plc]\nunit_id = 0\n", {"plc.max_clients=0"}),
            "test.toml:4:1: plc.unit_id = 0 is out of range: give 1..247\n"
            "--set plc.max_clients=0: plc.max_clients = 0 is out of range: give 1..64");
}

TEST_F(ConfigTest, RelativePathsResolveAgainstTheConfigsDirectory) {
  const Config c = parse_config(
      "[calibration]\nfile = \"a/../cal.yaml\"\ntarget_file = \"t.yaml\"\n"
      "report_dir = \"/abs/reports\"\n[results]\ndatabase = \"r.db\"\n"
      "[control]\nsocket = \"ctl.sock\"\n[sim]\nrig = \"rig.yaml\"\n[measure]\naxis = [0,1,0]\n",
      "x.toml", "/opt/station/etc");
  EXPECT_EQ(c.calibration.file, "/opt/station/etc/cal.yaml");
  EXPECT_EQ(c.calibration.target_file, "/opt/station/etc/t.yaml");
  EXPECT_EQ(c.calibration.report_dir, "/abs/reports");  // absolute paths stay
  EXPECT_EQ(c.results.database, "/opt/station/etc/r.db");
  EXPECT_EQ(c.control.socket, "/opt/station/etc/ctl.sock");
  EXPECT_EQ(c.sim.rig, "/opt/station/etc/rig.yaml");
}

TEST_F(ConfigTest, RelativePathsResolveAgainstSystemdsDirectories) {
  setenv("STATE_DIRECTORY", "/var/lib/stationd", 1);
  setenv("RUNTIME_DIRECTORY", "/run/stationd:/run/other", 1);  // systemd lists several with ':'
  const Config c = parse(std::string(kMinimal) +
                         "[calibration]\ntarget_file = \"targets/t.yaml\"\n"
                         "[sim]\nrig = \"rig.yaml\"\n");
  EXPECT_EQ(c.calibration.file, "/var/lib/stationd/calibration.yaml");
  EXPECT_EQ(c.calibration.target_file, "/var/lib/stationd/targets/t.yaml");
  EXPECT_EQ(c.calibration.report_dir, "/var/lib/stationd/calibration-reports");
  EXPECT_EQ(c.results.database, "/var/lib/stationd/results.db");
  EXPECT_EQ(c.control.socket, "/run/stationd/control.sock");
  EXPECT_EQ(c.sim.rig, "/etc/stationd/rig.yaml");  // an input beside the config file
  // Only the state directory set: the socket goes beside the config file.
  unsetenv("RUNTIME_DIRECTORY");
  const Config s = parse(kMinimal);
  EXPECT_EQ(s.results.database, "/var/lib/stationd/results.db");
  EXPECT_EQ(s.control.socket, "/etc/stationd/control.sock");
  // An empty variable counts as unset.
  setenv("STATE_DIRECTORY", "", 1);
  EXPECT_EQ(parse(kMinimal).results.database, "/etc/stationd/results.db");
}

TEST_F(ConfigTest, SocketPathMustFitAUnixSocketAddress) {
  const std::string dir = "/run/" + std::string(120, 'd');
  EXPECT_THAT(error_of(std::string(kMinimal) + "[control]\nsocket = \"" + dir + "/c.sock\"\n"),
              HasSubstr("test.toml:4:1: control.socket resolves to \"" + dir +
                        "/c.sock\" (132 bytes), longer than a Unix socket path can be (107)"));
  setenv("RUNTIME_DIRECTORY", dir.c_str(), 1);
  EXPECT_THAT(error_of(kMinimal), StartsWith("test.toml: control.socket resolves to"));
}

TEST_F(ConfigTest, LoadConfigReadsAFileAndResolvesBesideIt) {
  const fs::path dir = temp_dir() / "load";
  fs::create_directories(dir);
  const fs::path file = dir / "station.toml";
  std::ofstream(file) << kMinimal << "[plc]\ntcp_port = 1502\n";
  const Config c = load_config(file.string(), {"plc.unit_id=9"});
  EXPECT_EQ(c.plc.tcp_port, 1502);
  EXPECT_EQ(c.plc.unit_id, 9);
  EXPECT_EQ(c.source, file.string());
  EXPECT_EQ(c.results.database, (dir / "results.db").string());
  EXPECT_EQ(c.control.socket, (dir / "control.sock").string());

  // Errors in the file name its path.
  std::ofstream(file) << kMinimal << "[plc]\ntcp_port = 0\n";
  try {
    load_config(file.string());
    ADD_FAILURE() << "accepted";
  } catch (const ConfigError& e) {
    EXPECT_EQ(std::string(e.what()),
              file.string() + ":4:1: plc.tcp_port = 0 is out of range: give 1..65535");
  }
}

TEST_F(ConfigTest, LoadConfigRefusesWhatIsNotAConfigFile) {
  const fs::path dir = temp_dir() / "refuse";
  fs::create_directories(dir);
  auto error_loading = [](const std::string& path) -> std::string {
    try {
      load_config(path);
    } catch (const ConfigError& e) {
      return e.what();
    }
    ADD_FAILURE() << path << " accepted";
    return "";
  };
  const std::string missing = (dir / "missing.toml").string();
  EXPECT_EQ(error_loading(missing),
            "config file " + missing + " does not exist: check the path given to --config");
  EXPECT_EQ(error_loading(dir.string()), "config file " + dir.string() +
                                             " is a directory: give the TOML file itself, e.g. " +
                                             (dir / "stationd.toml").string());
  EXPECT_THAT(error_loading(""), HasSubstr("no config file given: give --config FILE"));

  const fs::path big = dir / "big.toml";
  {
    std::ofstream out(big);
    const std::string line = "# " + std::string(1000, 'x') + "\n";
    for (int i = 0; i < 1100; ++i) out << line;
  }
  EXPECT_EQ(error_loading(big.string()),
            "config file " + big.string() +
                " is larger than 1 MiB, so it is not a stationd config: check the path given "
                "to --config");
  // A device that never ends is bounded the same way.
  EXPECT_THAT(error_loading("/dev/zero"), HasSubstr("is larger than 1 MiB"));

  if (geteuid() != 0) {  // root reads any file whatever its mode
    const fs::path secret = dir / "secret.toml";
    std::ofstream(secret) << kMinimal;
    chmod(secret.c_str(), 0);
    EXPECT_EQ(error_loading(secret.string()),
              "cannot open config file " + secret.string() +
                  ": Permission denied: check the path and that stationd's user may read it");
  }
}

TEST_F(ConfigTest, TheShippedSimConfigLoads) {
  const fs::path path = kRepoRoot / "systemd" / "stationd.sim.toml";
  const Config c = load_config(path.string());
  EXPECT_EQ(c.cameras.backend, "sim");
  EXPECT_EQ(c.laser.spec, "sim");
  EXPECT_EQ(c.measure.model, measure::FitModel::kCircleAxis);
  EXPECT_EQ(*c.measure.axis, (std::array<double, 3>{0, 1, 0}));
  EXPECT_EQ(c.measure.profiles, 4);
  EXPECT_EQ(c.measure.nominal_mm, 101.417);
  EXPECT_EQ(c.measure.tolerance_mm, 0.05);
  EXPECT_EQ(c.sim.diameter_mm, 101.417);
  EXPECT_EQ(c.plc.bind, "127.0.0.1");
  EXPECT_EQ(c.plc.tcp_port, 1502);
  // Relative paths, so that the file's directory (or systemd's) decides where they go.
  EXPECT_EQ(c.results.database, (path.parent_path() / "results.db").lexically_normal().string());
  setenv("STATE_DIRECTORY", "/var/lib/stationd", 1);
  setenv("RUNTIME_DIRECTORY", "/run/stationd", 1);
  const Config s = load_config(path.string());
  EXPECT_EQ(s.results.database, "/var/lib/stationd/results.db");
  EXPECT_EQ(s.calibration.file, "/var/lib/stationd/calibration.yaml");
  EXPECT_EQ(s.control.socket, "/run/stationd/control.sock");
  // Every key is shown in the file, set or commented out.
  std::ifstream in(path);
  const std::string text{std::istreambuf_iterator<char>(in), {}};
  const nlohmann::json shown = to_json(c);
  for (const auto& [section, keys] : shown.items()) {
    if (!keys.is_object()) continue;
    for (const auto& [key, value] : keys.items()) {
      EXPECT_THAT(text, AnyOf(HasSubstr("\n" + key + " = "), HasSubstr("# " + key + " = "),
                              HasSubstr("[" + section + "." + key + "]")))
          << section << "." << key;
    }
  }
}

TEST_F(ConfigTest, TheShippedProductionConfigLoads) {
  setenv("STATE_DIRECTORY", "/var/lib/stationd", 1);
  setenv("RUNTIME_DIRECTORY", "/run/stationd", 1);
  const fs::path path = kRepoRoot / "systemd" / "stationd.toml";
  const Config c = load_config(path.string());
  EXPECT_EQ(c.cameras.backend, "aravis");
  EXPECT_EQ(c.laser.spec, "gpiod:gpiochip0:17");
  EXPECT_EQ(c.plc.tcp_port, 502);
  EXPECT_EQ(c.plc.bind, "0.0.0.0");
  EXPECT_EQ(c.results.database, "/var/lib/stationd/results.db");
  EXPECT_EQ(c.control.socket, "/run/stationd/control.sock");
  std::ifstream in(path);
  const std::string text{std::istreambuf_iterator<char>(in), {}};
  const nlohmann::json shown = to_json(c);
  for (const auto& [section, keys] : shown.items()) {
    if (!keys.is_object()) continue;
    for (const auto& [key, value] : keys.items()) {
      EXPECT_THAT(text, AnyOf(HasSubstr("\n" + key + " = "), HasSubstr("# " + key + " = "),
                              HasSubstr("[" + section + "." + key + "]")))
          << section << "." << key;
    }
  }
}

TEST_F(ConfigTest, ChangedKeysNamesWhatDiffers) {
  const Config a = parse(kEveryKey);
  EXPECT_TRUE(changed_keys(a, a).empty());
  EXPECT_TRUE(changed_keys(parse(kMinimal), parse(kMinimal)).empty());  // NaN equals NaN here
  const Config b = parse(
      kEveryKey, {"plc.tcp_port=1503", "measure.nominal_mm=50.9", "cameras.left_options.buffers=8",
                  "calibration.max_rms_px=1", "sim.speckle=0.31"});
  EXPECT_THAT(changed_keys(a, b),
              ElementsAre("plc.tcp_port", "calibration.max_rms_px", "cameras.left_options",
                          "measure.nominal_mm", "sim.speckle"));
  // Set against unset counts as a change.
  EXPECT_THAT(changed_keys(parse(kMinimal), parse(kMinimal, {"cameras.gain_db=0"})),
              ElementsAre("cameras.gain_db"));
  // Every key of the default config differs from the every-key config, and each once.
  EXPECT_EQ(changed_keys(parse(kMinimal), a).size(), 58u);
}

TEST_F(ConfigTest, ToJsonShowsEveryKeyWithResolvedPaths) {
  setenv("STATE_DIRECTORY", "/var/lib/stationd", 1);
  const nlohmann::json j = to_json(parse(kEveryKey));
  EXPECT_EQ(j["plc"]["tcp_enabled"], false);
  EXPECT_EQ(j["plc"]["word_order"], "CDAB");
  EXPECT_EQ(j["plc"]["rtu_parity"], "odd");
  EXPECT_EQ(j["plc"]["idle_timeout_s"], 12.5);
  EXPECT_EQ(j["calibration"]["file"], "/var/lib/stationd/cal/rig.yaml");
  EXPECT_EQ(j["results"]["database"], "/var/lib/stationd/db/results.sqlite");
  EXPECT_EQ(j["control"]["socket"], "/run/other/ctl.sock");
  EXPECT_EQ(j["cameras"]["options"]["packet_size"], "8192");
  EXPECT_EQ(j["cameras"]["exposure_us"], 1500.0);
  EXPECT_EQ(j["measure"]["model"], "cylinder");
  EXPECT_EQ(j["measure"]["axis"], nlohmann::json::array({0.1, 0.9, -0.2}));
  EXPECT_EQ(j["measure"]["nominal_mm"], 50.8);
  EXPECT_EQ(j["sim"]["seed"], 9007199254740993u);
  EXPECT_EQ(j["source"], "");
  std::size_t keys = 0;
  for (const auto& [section, value] : j.items()) {
    if (value.is_object()) keys += value.size();
  }
  EXPECT_EQ(keys, 58u);
  // Unset values are null, not a made-up number.
  const nlohmann::json d = to_json(parse(kMinimal));
  EXPECT_TRUE(d["cameras"]["exposure_us"].is_null());
  EXPECT_TRUE(d["cameras"]["gain_db"].is_null());
  EXPECT_TRUE(d["sim"]["speckle"].is_null());
  EXPECT_TRUE(d["measure"]["nominal_mm"].is_null());
  EXPECT_TRUE(d["measure"]["tolerance_mm"].is_null());
  EXPECT_EQ(d["measure"]["axis"], nlohmann::json::array({0.0, 1.0, 0.0}));
  EXPECT_TRUE(to_json(parse("[measure]\nmodel = \"ellipse\"\n"))["measure"]["axis"].is_null());
}

TEST_F(ConfigTest, OptionValuesBecomeStrings) {
  const Config c = parse(std::string(kMinimal) +
                         "[cameras.options]\ns = \"x y\"\ni = -12\nf = 0.1\ne = 1e7\nt = true\n"
                         "g = 2.0\n");
  EXPECT_EQ(c.cameras.options.at("s"), "x y");
  EXPECT_EQ(c.cameras.options.at("i"), "-12");
  EXPECT_EQ(c.cameras.options.at("f"), "0.1");
  EXPECT_EQ(c.cameras.options.at("e"), "1e+07");
  EXPECT_EQ(c.cameras.options.at("t"), "true");
  EXPECT_EQ(c.cameras.options.at("g"), "2");
  EXPECT_THAT(error_of(std::string(kMinimal) + "[cameras.options]\nn = nan\n"),
              HasSubstr("test.toml:4:1: cameras.options.n = nan is not a finite number"));
}

TEST(ConfigNames, EnumsHaveTheirConfigSpelling) {
  EXPECT_EQ(to_string(WordOrder::kABCD), "ABCD");
  EXPECT_EQ(to_string(WordOrder::kCDAB), "CDAB");
  EXPECT_EQ(to_string(Parity::kNone), "none");
  EXPECT_EQ(to_string(Parity::kEven), "even");
  EXPECT_EQ(to_string(Parity::kOdd), "odd");
}

}  // namespace
}  // namespace station::daemon

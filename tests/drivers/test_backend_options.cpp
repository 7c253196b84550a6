// OptionReader: every type, its bounds, unknown keys, and the same spellings on every backend.
#include "drivers/backend_options.h"

#include <chrono>
#include <cstdint>
#include <string>
#include <vector>

#include <gtest/gtest.h>

#include "drivers/error.h"
#include "drivers/registry.h"
#include "sim/sim_camera.h"
#if STATION_DRIVERS_WITH_ARAVIS
#include "drivers/aravis/aravis_camera.h"
#endif
#if STATION_DRIVERS_WITH_V4L2
#include "drivers/v4l2/v4l2_camera.h"
#endif

namespace station::drivers {
namespace {

using std::chrono::milliseconds;

// One reader over a single key, the way a backend reads it.
OptionReader one(const std::string& key, const std::string& value) {
  return OptionReader("dev", {{key, value}}, {key});
}

// The message of the DeviceError(kConfig) that `read` throws, or a note that it threw none.
template <class Read>
std::string config_error(Read read) {
  try {
    read();
  } catch (const DeviceError& e) {
    EXPECT_EQ(e.kind(), ErrorKind::kConfig) << e.what();
    return e.what();
  }
  return "(no error)";
}

// A message without its "DEVICE: " prefix, to compare the wording of two backends.
std::string after_device(const std::string& message, const std::string& device) {
  const std::string prefix = device + ": ";
  EXPECT_EQ(message.compare(0, prefix.size(), prefix), 0) << message;
  return message.substr(std::min(prefix.size(), message.size()));
}

const std::vector<std::string> kTrue = {"on", "ON", "true", "True", "yes", "YES", "1"};
const std::vector<std::string> kFalse = {"off", "Off", "false", "FALSE", "no", "No", "0"};
const std::vector<std::string> kNotFlags = {"", "maybe", "enabled", "2", "o n", "yes!"};

TEST(OptionReader, UnknownKeyNamesItAndTheKnownOnes) {
  try {
    OptionReader("aravis", {{"buffers", "8"}, {"packet_sise", "1400"}}, {"buffers", "packet_size"});
    FAIL() << "accepted a misspelt key";
  } catch (const DeviceError& e) {
    EXPECT_EQ(e.kind(), ErrorKind::kConfig);
    EXPECT_EQ(e.device(), "aravis");
    EXPECT_STREQ(e.what(), "aravis: unknown option 'packet_sise'; known: buffers, packet_size");
  }
  EXPECT_EQ(config_error([] {
              OptionReader("v4l2", {{"x", "1"}}, {});
            }),
            "v4l2: unknown option 'x'; known: none");
  // No options at all is always fine, and absent keys read as nullopt of every type.
  const OptionReader empty("dev", {}, {"a"});
  EXPECT_FALSE(empty.has("a"));
  EXPECT_FALSE(empty.text("a"));
  EXPECT_FALSE(empty.flag("a"));
  EXPECT_FALSE(empty.integer("a", 0, 1));
  EXPECT_FALSE(empty.count("a", 0, 1));
  EXPECT_FALSE(empty.number("a", 0, 1));
  EXPECT_FALSE(empty.duration_ms("a", milliseconds(0), milliseconds(1)));
  EXPECT_FALSE(empty.choice("a", {"x"}));
  EXPECT_FALSE(empty.is("a", "auto"));
}

TEST(OptionReader, TextAndWords) {
  const OptionReader r("dev", {{"rig", "/etc/rig file.yaml"}, {"size", "auto"}}, {"rig", "size"});
  EXPECT_TRUE(r.has("rig"));
  EXPECT_EQ(r.text("rig"), "/etc/rig file.yaml");
  EXPECT_TRUE(r.is("size", "auto"));
  EXPECT_FALSE(r.is("size", "AUTO"));  // Words other than on/off are taken as written.
  EXPECT_FALSE(r.is("rig", "auto"));
  // The reader keeps its own copy: a temporary map is safe.
  const OptionReader from_temporary("dev", parse_backend_options("a=1"), {"a"});
  EXPECT_EQ(from_temporary.integer("a", 0, 9), 1);
}

TEST(OptionReader, FlagsTakeEverySpellingInAnyCase) {
  for (const std::string& v : kTrue) EXPECT_EQ(one("k", v).flag("k"), true) << v;
  for (const std::string& v : kFalse) EXPECT_EQ(one("k", v).flag("k"), false) << v;
  for (const std::string& v : kNotFlags) {
    EXPECT_EQ(config_error([&] { one("k", v).flag("k"); }),
              "dev: option k=" + v + ": not on or off; give on/off, true/false, yes/no or 1/0");
  }
  // An option that takes a word besides on/off: the word reads as nullopt and is in the message.
  EXPECT_EQ(one("k", "auto").flag("k", "auto"), std::nullopt);
  EXPECT_EQ(one("k", "yes").flag("k", "auto"), true);
  EXPECT_EQ(config_error([] { one("k", "sometimes").flag("k", "auto"); }),
            "dev: option k=sometimes: not on or off; give auto or on/off, true/false, yes/no or "
            "1/0");
}

TEST(OptionReader, IntegersAreWholeAndInsideTheirBounds) {
  EXPECT_EQ(one("n", "2").integer("n", 2, 256), 2);
  EXPECT_EQ(one("n", "256").integer("n", 2, 256), 256);
  EXPECT_EQ(one("n", "-5").integer("n", -10, 10), -5);
  EXPECT_EQ(one("n", "9223372036854775807").integer("n", 0, INT64_MAX), INT64_MAX);
  EXPECT_EQ(config_error([] { one("n", "1").integer("n", 2, 256); }),
            "dev: option n=1: out of range; give a whole number in [2, 256]");
  EXPECT_EQ(config_error([] { one("n", "257").integer("n", 2, 256); }),
            "dev: option n=257: out of range; give a whole number in [2, 256]");
  for (const char* bad : {"", "8x", "1.5", " 8", "0x10", "eight", "99999999999999999999"}) {
    EXPECT_EQ(config_error([&] { one("n", bad).integer("n", 2, 256); }),
              std::string("dev: option n=") + bad +
                  ": not a whole number; give a whole number in [2, 256]");
  }
  EXPECT_EQ(one("n", "auto").integer("n", 576, 65000, "auto"), std::nullopt);
  EXPECT_EQ(one("n", "1400").integer("n", 576, 65000, "auto"), 1400);
  EXPECT_EQ(config_error([] { one("n", "100").integer("n", 576, 65000, "auto"); }),
            "dev: option n=100: out of range; give auto or a whole number in [576, 65000]");
}

TEST(OptionReader, CountsUseTheWholeUnsignedRange) {
  EXPECT_EQ(one("seed", "18446744073709551615").count("seed", 0, UINT64_MAX), UINT64_MAX);
  EXPECT_EQ(one("seed", "0").count("seed", 0, UINT64_MAX), 0u);
  EXPECT_EQ(config_error([] { one("seed", "-1").count("seed", 0, UINT64_MAX); }),
            "dev: option seed=-1: not a whole number; give a whole number in [0, "
            "18446744073709551615]");
  EXPECT_EQ(config_error([] { one("p", "65").count("p", 1, 64); }),
            "dev: option p=65: out of range; give a whole number in [1, 64]");
}

TEST(OptionReader, NumbersAreFiniteAndInsideTheirBounds) {
  EXPECT_DOUBLE_EQ(*one("x", "0.5").number("x", 0.0, 1.0), 0.5);
  EXPECT_DOUBLE_EQ(*one("x", "1e3").number("x", 1.0, 1000.0), 1000.0);
  EXPECT_DOUBLE_EQ(*one("x", "-60").number("x", -60.0, 60.0), -60.0);
  EXPECT_DOUBLE_EQ(*one("x", "0.1").number("x", 0.1, 10000.0), 0.1);
  EXPECT_EQ(config_error([] { one("fps", "0.05").number("fps", 0.1, 10000.0); }),
            "dev: option fps=0.05: out of range; give a number in [0.1, 10000]");
  EXPECT_EQ(config_error([] { one("x", "1000.5").number("x", 1.0, 1000.0); }),
            "dev: option x=1000.5: out of range; give a number in [1, 1000]");
  for (const char* bad : {"", "nan", "inf", "-inf", "1,5", "12mm", "one"}) {
    EXPECT_EQ(
        config_error([&] { one("x", bad).number("x", -1e9, 1e9); }),
        std::string("dev: option x=") + bad + ": not a number; give a number in [-1e+09, 1e+09]");
  }
}

TEST(OptionReader, DurationsInMillisecondsOrSeconds) {
  const milliseconds lo(0), hi(3'600'000);
  EXPECT_EQ(one("t", "500ms").duration_ms("t", lo, hi), milliseconds(500));
  EXPECT_EQ(one("t", "2s").duration_ms("t", lo, hi), milliseconds(2000));
  EXPECT_EQ(one("t", "1.5s").duration_ms("t", lo, hi), milliseconds(1500));
  EXPECT_EQ(one("t", "250").duration_ms("t", lo, hi), milliseconds(250));
  EXPECT_EQ(one("t", "3600s").duration_ms("t", lo, hi), hi);
  EXPECT_EQ(config_error([&] { one("t", "3601s").duration_ms("t", lo, hi); }),
            "dev: option t=3601s: out of range; give a duration such as 500ms or 2s, from 0ms to "
            "3600000ms");
  EXPECT_EQ(config_error([&] { one("t", "-1ms").duration_ms("t", lo, hi); }),
            "dev: option t=-1ms: out of range; give a duration such as 500ms or 2s, from 0ms to "
            "3600000ms");
  for (const char* bad : {"", "ms", "s", "2h", "fast", "1 s"}) {
    EXPECT_EQ(config_error([&] { one("t", bad).duration_ms("t", lo, hi); }),
              std::string("dev: option t=") + bad +
                  ": not a duration; give a duration such as 500ms or 2s, from 0ms to 3600000ms");
  }
}

TEST(OptionReader, ChoicesAreTakenAsWritten) {
  EXPECT_EQ(one("scene", "target").choice("scene", {"cylinder", "target"}), "target");
  EXPECT_EQ(config_error([] {
              one("scene", "Target").choice("scene", {"cylinder", "target"});
            }),
            "dev: option scene=Target: not one of the choices; give cylinder or target");
  EXPECT_EQ(config_error([] {
              one("m", "d").choice("m", {"a", "b", "c"});
            }),
            "dev: option m=d: not one of the choices; give a, b or c");
  EXPECT_EQ(config_error([] { one("k", "v").refuse("k", "too big for the MTU", "at most 1500"); }),
            "dev: option k=v: too big for the MTU; give at most 1500");
}

// The backends read their booleans through the reader: the same spellings everywhere, and the
// same words for a bad one after the device's name.
TEST(BackendOptions, SimTakesEveryFlagSpelling) {
  for (const std::string& v : kTrue)
    EXPECT_TRUE(sim::parse_sim_camera_options("left", {{"ptp", v}}).ptp) << v;
  for (const std::string& v : kFalse)
    EXPECT_FALSE(sim::parse_sim_camera_options("left", {{"ptp", v}}).ptp) << v;
  EXPECT_EQ(config_error([] {
              open_camera("sim", "left", {{"ptp", "maybe"}});
            }),
            "sim:left: option ptp=maybe: not on or off; give on/off, true/false, yes/no or 1/0");
  EXPECT_EQ(config_error([] {
              open_camera("sim", "right", {{"sceen", "target"}});
            }).rfind("sim:right: unknown option 'sceen'; known: rig, scene, ", 0),
            0u);
  EXPECT_EQ(config_error([] {
              open_camera("sim", "left", {{"speckle_pool", "65"}});
            }),
            "sim:left: option speckle_pool=65: out of range; give a whole number in [1, 64]");
  EXPECT_EQ(config_error([] {
              open_camera("sim", "left", {{"fps", "fast"}});
            }),
            "sim:left: option fps=fast: not a number; give a number in [0.1, 10000]");
  EXPECT_EQ(config_error([] {
              open_camera("sim", "left", {{"scene", "part"}});
            }),
            "sim:left: option scene=part: not one of the choices; give cylinder or target");
  EXPECT_EQ(config_error([] { open_laser("sim:colour=red"); }),
            "sim laser: unknown option 'colour'; known: station, state_file, name");
  EXPECT_EQ(config_error([] { open_trigger_output("sim:station=a,pin=3"); }),
            "sim trigger output: unknown option 'pin'; known: station");
  // The defaults and the figures stay as they were.
  const sim::SimCameraOptions o = sim::parse_sim_camera_options(
      "right", {{"seed", "18446744073709551615"}, {"speckle_pool", "64"}, {"diameter_mm", "1e3"}});
  EXPECT_EQ(o.scene.seed, UINT64_MAX);
  EXPECT_EQ(o.scene.speckle_pool, 64);
  EXPECT_DOUBLE_EQ(o.scene.diameter_mm, 1000.0);
  EXPECT_FALSE(o.ptp);
  EXPECT_EQ(o.buffers, 8);
  EXPECT_DOUBLE_EQ(o.frame_rate_hz, 25.0);
}

#if STATION_DRIVERS_WITH_ARAVIS
TEST(BackendOptions, AravisTakesEveryFlagSpelling) {
  using aravis::PacketSocket;
  for (const std::string& v : kTrue) {
    EXPECT_TRUE(aravis::parse_options({{"packet_resend", v}}).packet_resend) << v;
    EXPECT_EQ(aravis::parse_options({{"packet_socket", v}}).packet_socket, PacketSocket::kOn) << v;
  }
  for (const std::string& v : kFalse) {
    EXPECT_FALSE(aravis::parse_options({{"packet_resend", v}}).packet_resend) << v;
    EXPECT_EQ(aravis::parse_options({{"packet_socket", v}}).packet_socket, PacketSocket::kOff) << v;
  }
  EXPECT_EQ(aravis::parse_options({{"packet_socket", "auto"}}).packet_socket, PacketSocket::kAuto);
  // The same words as the sim backend's, after the device's name.
  const std::string aravis_bad = config_error([] {
    aravis::parse_options({{"packet_resend", "maybe"}});
  });
  const std::string sim_bad = config_error([] { open_camera("sim", "left", {{"ptp", "maybe"}}); });
  EXPECT_EQ(after_device(aravis_bad, "aravis"),
            "option packet_resend=maybe: not on or off; give on/off, true/false, yes/no or 1/0");
  EXPECT_EQ(after_device(sim_bad, "sim:left"),
            "option ptp=maybe: not on or off; give on/off, true/false, yes/no or 1/0");
  EXPECT_EQ(config_error([] {
              aravis::parse_options({{"packet_socket", "maybe"}});
            }),
            "aravis: option packet_socket=maybe: not on or off; give auto or on/off, true/false, "
            "yes/no or 1/0");
  // Figures, words and defaults as before.
  const aravis::AravisOptions d = aravis::parse_options({});
  EXPECT_EQ(d.buffers, 8);
  EXPECT_FALSE(d.packet_size);
  EXPECT_TRUE(d.packet_resend);
  EXPECT_EQ(d.watchdog_period, milliseconds(250));
  EXPECT_EQ(aravis::parse_options({{"packet_size", "auto"}}).packet_size, 0);
  EXPECT_EQ(aravis::parse_options({{"packet_size", "576"}}).packet_size, 576);
  EXPECT_FALSE(aravis::parse_options({{"socket_buffer", "auto"}}).socket_buffer_bytes);
  EXPECT_EQ(aravis::parse_options({{"socket_buffer", "65536"}}).socket_buffer_bytes, 65536);
  EXPECT_EQ(aravis::parse_options({{"packet_delay_ns", "1000000000"}}).packet_delay_ns,
            1'000'000'000);
  EXPECT_EQ(aravis::parse_options({{"watchdog_ms", "0"}}).watchdog_period, milliseconds(0));
  EXPECT_EQ(aravis::parse_options({{"reconnect_backoff_max_ms", "600000"}}).reconnect_backoff_max,
            milliseconds(600000));
  EXPECT_EQ(config_error([] {
              aravis::parse_options({{"packet_size", "65001"}});
            }),
            "aravis: option packet_size=65001: out of range; give auto or a whole number in [576, "
            "65000]");
  EXPECT_EQ(config_error([] {
              aravis::parse_options({{"buffers", "1"}});
            }),
            "aravis: option buffers=1: out of range; give a whole number in [2, 256]");
  EXPECT_EQ(config_error([] {
              aravis::parse_options({{"packet_sise", "1400"}});
            }).rfind("aravis: unknown option 'packet_sise'; known: buffers, packet_size, ", 0),
            0u);
}
#endif

#if STATION_DRIVERS_WITH_V4L2
// V4L2 has no on/off option; its figures get the same messages as the other backends'.
TEST(BackendOptions, V4l2FiguresAndUnknownKeys) {
  const v4l2::V4l2Options d = v4l2::parse_options({});
  EXPECT_EQ(d.buffers, 4);
  EXPECT_EQ(d.reconnect_backoff_min, milliseconds(100));
  EXPECT_EQ(d.reconnect_backoff_max, milliseconds(1000));
  EXPECT_EQ(v4l2::parse_options({{"buffers", "32"}}).buffers, 32);
  EXPECT_EQ(v4l2::parse_options({{"reconnect_backoff_min_ms", "1"}}).reconnect_backoff_min,
            milliseconds(1));
  EXPECT_EQ(config_error([] {
              v4l2::parse_options({{"buffers", "33"}});
            }),
            "v4l2: option buffers=33: out of range; give a whole number in [2, 32]");
  // stoi took "8abc" as 8 before; a stray character is now refused like everywhere else.
  EXPECT_EQ(config_error([] {
              v4l2::parse_options({{"buffers", "8abc"}});
            }),
            "v4l2: option buffers=8abc: not a whole number; give a whole number in [2, 32]");
  EXPECT_EQ(config_error([] {
              v4l2::parse_options({{"reconnect_backoff_max_ms", "0"}});
            }),
            "v4l2: option reconnect_backoff_max_ms=0: out of range; give a whole number in [1, "
            "2147483647]");
  EXPECT_EQ(config_error([] {
              v4l2::parse_options({{"buffer", "4"}});
            }),
            "v4l2: unknown option 'buffer'; known: buffers, reconnect_backoff_min_ms, "
            "reconnect_backoff_max_ms");
}
#endif

}  // namespace
}  // namespace station::drivers

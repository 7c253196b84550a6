// Registry: built-in backends, a backend registered the way sim/ will, options and unknown names.
#include "drivers/registry.h"

#include <algorithm>
#include <memory>
#include <string>

#include <gtest/gtest.h>

#include "drivers/recording_laser.h"

namespace station::drivers {
namespace {

bool contains(const std::vector<std::string>& v, const std::string& s) {
  return std::find(v.begin(), v.end(), s) != v.end();
}

TEST(Registry, BuiltInsMatchTheBuildOptions) {
  EXPECT_TRUE(contains(laser_backends(), "recording"));
  EXPECT_EQ(contains(camera_backends(), "aravis"), STATION_DRIVERS_WITH_ARAVIS == 1);
  EXPECT_EQ(contains(camera_backends(), "v4l2"), STATION_DRIVERS_WITH_V4L2 == 1);
  EXPECT_EQ(contains(laser_backends(), "gpiod"), STATION_DRIVERS_WITH_GPIOD == 1);
  EXPECT_EQ(contains(trigger_output_backends(), "gpiod"), STATION_DRIVERS_WITH_GPIOD == 1);
}

TEST(Registry, UnknownBackendListsTheKnownOnes) {
  try {
    open_camera("genicam-tl", "cam0");
    FAIL();
  } catch (const DeviceError& e) {
    EXPECT_EQ(e.kind(), ErrorKind::kNotFound);
    const std::string message = e.what();
    EXPECT_NE(message.find("'genicam-tl'"), std::string::npos) << message;
    EXPECT_NE(message.find("this build has"), std::string::npos) << message;
  }
  try {
    open_laser("pwm:0");
    FAIL();
  } catch (const DeviceError& e) {
    EXPECT_NE(std::string(e.what()).find("recording"), std::string::npos) << e.what();
  }
}

// sim/ registers its camera and laser like this, from its own library.
TEST(Registry, ExternalBackendIsOpenedByName) {
  std::string seen_id;
  BackendOptions seen_options;
  register_camera_backend(
      "testsim",
      [&](const std::string& id, const BackendOptions& options) -> std::unique_ptr<Camera> {
        seen_id = id;
        seen_options = options;
        throw DeviceError(ErrorKind::kNotFound, "testsim:" + id, "scene file missing");
      });
  register_laser_backend("testsim", [](const std::string& args) {
    return std::make_unique<RecordingLaser>("testsim-" + args);
  });
  EXPECT_TRUE(contains(camera_backends(), "testsim"));
  EXPECT_THROW(open_camera("testsim", "left", {{"scene", "cyl.yaml"}}), DeviceError);
  EXPECT_EQ(seen_id, "left");
  EXPECT_EQ(seen_options.at("scene"), "cyl.yaml");
  auto laser = open_laser("testsim:line");
  EXPECT_EQ(laser->description(), "recording:testsim-line");
  laser->on();
  EXPECT_EQ(laser->state(), LaserState::kOn);
}

TEST(Registry, RecordingLaserSpec) {
  auto laser = open_laser("recording");
  EXPECT_EQ(laser->state(), LaserState::kOff);
  EXPECT_EQ(laser->description(), "recording:recording");
}

TEST(Registry, ParsesBackendOptions) {
  const auto o = parse_backend_options("packet_size=1400,packet_socket=off,,socket_buffer=auto");
  ASSERT_EQ(o.size(), 3u);
  EXPECT_EQ(o.at("packet_size"), "1400");
  EXPECT_EQ(o.at("packet_socket"), "off");
  EXPECT_EQ(o.at("socket_buffer"), "auto");
  EXPECT_TRUE(parse_backend_options("").empty());
  try {
    parse_backend_options("packet_size");
    FAIL();
  } catch (const DeviceError& e) {
    EXPECT_EQ(e.kind(), ErrorKind::kConfig);
    EXPECT_NE(std::string(e.what()).find("key=value"), std::string::npos);
  }
}

TEST(Registry, PixelFormatNames) {
  EXPECT_EQ(parse_pixel_format("mono12"), PixelFormat::kMono12);
  EXPECT_EQ(to_string(PixelFormat::kMono16), "Mono16");
  EXPECT_EQ(cv_type(PixelFormat::kMono12), CV_16UC1);
  EXPECT_THROW(parse_pixel_format("RGB8"), DeviceError);
}

}  // namespace
}  // namespace station::drivers

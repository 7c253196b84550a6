// V4L2 backend: format conversion, device errors, and a capture through PipeWire's V4L2 shim.
#include <cstdint>
#include <cstdlib>
#include <string>
#include <vector>

#include <gtest/gtest.h>

#include "drivers/error.h"
#include "drivers/registry.h"

#if STATION_DRIVERS_WITH_V4L2
#include <linux/videodev2.h>

#include "drivers/testing/child_process.h"
#include "drivers/v4l2/pixel_convert.h"
#endif

namespace station::drivers {
namespace {

#if STATION_DRIVERS_WITH_V4L2
using v4l2::convert_to_gray;

TEST(V4l2Convert, GreyHonoursTheLineStride) {
  // 3x2 image in rows of 4 bytes (one byte of padding per row).
  const std::vector<std::uint8_t> data = {1, 2, 3, 99, 4, 5, 6, 99};
  const cv::Mat m = convert_to_gray(V4L2_PIX_FMT_GREY, data.data(), data.size(), 3, 2, 4);
  ASSERT_EQ(m.type(), CV_8UC1);
  ASSERT_EQ(m.size(), cv::Size(3, 2));
  EXPECT_EQ(m.at<std::uint8_t>(0, 2), 3);
  EXPECT_EQ(m.at<std::uint8_t>(1, 0), 4);
  EXPECT_EQ(m.at<std::uint8_t>(1, 2), 6);
}

TEST(V4l2Convert, Y16IsLittleEndianSixteenBit) {
  const std::vector<std::uint8_t> data = {0x34, 0x12, 0xff, 0xff};
  const cv::Mat m = convert_to_gray(V4L2_PIX_FMT_Y16, data.data(), data.size(), 2, 1, 0);
  ASSERT_EQ(m.type(), CV_16UC1);
  EXPECT_EQ(m.at<std::uint16_t>(0, 0), 0x1234);
  EXPECT_EQ(m.at<std::uint16_t>(0, 1), 0xffff);
  EXPECT_EQ(v4l2::pixel_format_of(V4L2_PIX_FMT_Y16), PixelFormat::kMono16);
}

TEST(V4l2Convert, Y12KeepsTwelveBitValues) {
  const std::vector<std::uint8_t> data = {0xff, 0x0f, 0x00, 0x08};
  const cv::Mat m = convert_to_gray(V4L2_PIX_FMT_Y12, data.data(), data.size(), 2, 1, 0);
  EXPECT_EQ(m.at<std::uint16_t>(0, 0), 4095);
  EXPECT_EQ(m.at<std::uint16_t>(0, 1), 2048);
  EXPECT_EQ(v4l2::pixel_format_of(V4L2_PIX_FMT_Y12), PixelFormat::kMono12);
}

TEST(V4l2Convert, YuyvKeepsTheLuma) {
  // Y0 U Y1 V for 4x1 pixels: lumas 10, 20, 30, 40 with arbitrary chroma.
  const std::vector<std::uint8_t> data = {10, 200, 20, 50, 30, 7, 40, 250};
  const cv::Mat m = convert_to_gray(V4L2_PIX_FMT_YUYV, data.data(), data.size(), 4, 1, 8);
  ASSERT_EQ(m.type(), CV_8UC1);
  EXPECT_EQ(m.at<std::uint8_t>(0, 0), 10);
  EXPECT_EQ(m.at<std::uint8_t>(0, 1), 20);
  EXPECT_EQ(m.at<std::uint8_t>(0, 2), 30);
  EXPECT_EQ(m.at<std::uint8_t>(0, 3), 40);
}

TEST(V4l2Convert, ShortBufferIsDroppedFrame) {
  const std::vector<std::uint8_t> data(10);
  try {
    convert_to_gray(V4L2_PIX_FMT_GREY, data.data(), data.size(), 4, 4, 4);
    FAIL();
  } catch (const DeviceError& e) {
    EXPECT_EQ(e.kind(), ErrorKind::kDroppedFrame);
    EXPECT_NE(std::string(e.what()).find("needs 16"), std::string::npos) << e.what();
  }
}

TEST(V4l2Convert, ColourFormatsAreRefusedByName) {
  const std::vector<std::uint8_t> data(64);
  try {
    convert_to_gray(V4L2_PIX_FMT_MJPEG, data.data(), data.size(), 4, 4, 0);
    FAIL();
  } catch (const DeviceError& e) {
    EXPECT_EQ(e.kind(), ErrorKind::kUnsupported);
    EXPECT_NE(std::string(e.what()).find("MJPG"), std::string::npos) << e.what();
  }
  EXPECT_EQ(v4l2::fourcc_name(V4L2_PIX_FMT_GREY), "GREY");
}

TEST(V4l2Camera, MissingDeviceNamesThePath) {
  try {
    open_camera("v4l2", "/dev/video97");
    FAIL();
  } catch (const DeviceError& e) {
    EXPECT_EQ(e.kind(), ErrorKind::kNotFound);
    EXPECT_NE(std::string(e.what()).find("/dev/video97"), std::string::npos) << e.what();
    EXPECT_EQ(e.device(), "v4l2:/dev/video97");
  }
  try {
    open_camera("v4l2", "video96");  // A bare node name means /dev/video96.
    FAIL();
  } catch (const DeviceError& e) {
    EXPECT_NE(std::string(e.what()).find("/dev/video96"), std::string::npos) << e.what();
  }
}

TEST(V4l2Camera, NonVideoNodeIsRefused) {
  try {
    open_camera("v4l2", "/dev/null");
    FAIL();
  } catch (const DeviceError& e) {
    EXPECT_EQ(e.kind(), ErrorKind::kUnsupported);
    EXPECT_NE(std::string(e.what()).find("not a V4L2 device"), std::string::npos) << e.what();
  }
}

TEST(V4l2Camera, UnknownOptionIsRefused) {
  EXPECT_THROW(open_camera("v4l2", "/dev/video97", {{"bufers", "4"}}), DeviceError);
}

// Real V4L2 ioctls served by PipeWire's shim: runs this binary again under pw-v4l2 with the
// child filter below, which opens /dev/video0 and grabs frames.
TEST(V4l2Shim, CapturesThroughPwV4l2) {
  const std::string shim = testing::find_program("pw-v4l2");
  if (shim.empty()) {
    GTEST_SKIP() << "pw-v4l2 not installed (Debian package pipewire-v4l2): no V4L2 device can be "
                    "had on this host, so only conversion and error paths are tested";
  }
  const char* runtime = std::getenv("XDG_RUNTIME_DIR");
  const std::string socket =
      std::string(runtime != nullptr ? runtime : "/run/user/0") + "/pipewire-0";
  if (access(socket.c_str(), F_OK) != 0) {
    GTEST_SKIP() << "no PipeWire daemon (" << socket
                 << " missing): pw-v4l2 has no video "
                    "source to serve";
  }
  const std::string self = "/proc/self/exe";
  char path[4096] = {};
  const ssize_t n = readlink(self.c_str(), path, sizeof(path) - 1);
  ASSERT_GT(n, 0);
  setenv("STATION_V4L2_SHIM_CHILD", "1", 1);
  const int code = testing::run_program({shim, path, "--gtest_filter=V4l2Shim.ChildCapture"},
                                        std::chrono::seconds(30));
  unsetenv("STATION_V4L2_SHIM_CHILD");
  EXPECT_EQ(code, 0) << "capture through pw-v4l2 failed";
}

TEST(V4l2Shim, ChildCapture) {
  if (std::getenv("STATION_V4L2_SHIM_CHILD") == nullptr) {
    GTEST_SKIP() << "runs only under pw-v4l2, started by V4l2Shim.CapturesThroughPwV4l2";
  }
  auto camera = open_camera("v4l2", "/dev/video0");
  CameraConfig config;
  config.trigger = TriggerMode::kFreeRun;
  camera->configure(config);
  camera->start();
  for (int i = 0; i < 5; ++i) {
    const Frame f = camera->grab(std::chrono::milliseconds(5000));
    EXPECT_FALSE(f.image.empty());
    EXPECT_GT(f.host_timestamp_ns, 0);
  }
  EXPECT_EQ(camera->statistics().completed, 5u);
}

#else

TEST(V4l2Camera, NotBuilt) { GTEST_SKIP() << "configured with STATION_WITH_V4L2=OFF"; }

#endif

}  // namespace
}  // namespace station::drivers

// V4L2 backend: format conversion, device errors, and a capture through PipeWire's V4L2 shim.
#include <signal.h>
#include <sys/wait.h>
#include <time.h>
#include <unistd.h>

#include <algorithm>
#include <cerrno>
#include <chrono>
#include <cstdint>
#include <cstdlib>
#include <cstring>
#include <filesystem>
#include <fstream>
#include <iostream>
#include <map>
#include <memory>
#include <optional>
#include <sstream>
#include <string>
#include <thread>
#include <utility>
#include <vector>

#include <gtest/gtest.h>
#include <opencv2/core.hpp>

#include "drivers/error.h"
#include "drivers/registry.h"

#if STATION_DRIVERS_WITH_V4L2
#include <linux/videodev2.h>

#include "drivers/v4l2/pixel_convert.h"
#include "drivers/v4l2/v4l2_camera.h"
#include "tests/support/child_process.h"
#include "tests/support/files.h"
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

// ---------------------------------------------------------------------------------------------
// Real V4L2 ioctls served by PipeWire's V4L2 shim (pw-v4l2, LD_PRELOAD). Each test brings up a
// private PipeWire session in a temporary XDG_RUNTIME_DIR: a D-Bus session bus (WirePlumber
// exits without one), the pipewire daemon, WirePlumber (it links the shim's stream to the
// source) and a GStreamer videotestsrc published as a Video/Source node. The test then runs this
// binary again under pw-v4l2 with the V4l2ShimChild.Run filter, which drives the V4L2 backend on
// /dev/video0 and checks what it gets. Every wait is bounded; the children are killed and the
// directory removed at the end, whatever happened.

std::int64_t monotonic_now_ns() {
  timespec ts{};
  clock_gettime(CLOCK_MONOTONIC, &ts);
  return static_cast<std::int64_t>(ts.tv_sec) * 1'000'000'000 + ts.tv_nsec;
}

using test_support::read_text;

std::string last_lines(const std::string& text, std::size_t max_chars = 1500) {
  return text.size() <= max_chars ? text : "..." + text.substr(text.size() - max_chars);
}

// Runs a program to completion (at most `timeout`) with its output in `out_path`; returns the exit
// code (-1 if it did not exit by itself) and the output in `*output`.
int run_and_read(const std::vector<std::string>& argv, const std::string& out_path,
                 std::chrono::milliseconds timeout, std::string* output) {
  std::filesystem::remove(out_path);
  int code = -1;
  try {
    test_support::ChildProcess child(argv, out_path);
    const auto deadline = std::chrono::steady_clock::now() + timeout;
    while (child.running() && std::chrono::steady_clock::now() < deadline) {
      std::this_thread::sleep_for(std::chrono::milliseconds(10));
    }
    const bool finished = !child.running();
    const auto status = child.kill(SIGKILL, std::chrono::milliseconds(500));
    if (finished && status && WIFEXITED(*status)) code = WEXITSTATUS(*status);
  } catch (const std::exception& e) {
    if (output != nullptr) *output = e.what();
    return -1;
  }
  if (output != nullptr) *output = read_text(out_path);
  return code;
}

// object.serial of the node named `name` in `pw-cli ls Node` output; "" if absent.
std::string node_serial(const std::string& listing, const std::string& name) {
  std::size_t pos = 0;
  while ((pos = listing.find("\tid ", pos)) != std::string::npos) {
    const std::size_t next = listing.find("\tid ", pos + 1);
    const std::string block = listing.substr(pos, next == std::string::npos ? next : next - pos);
    pos = next;
    if (block.find("node.name = \"" + name + "\"") == std::string::npos) continue;
    const std::string key = "object.serial = \"";
    const std::size_t at = block.find(key);
    if (at == std::string::npos) return "";
    const std::size_t begin = at + key.size();
    return block.substr(begin, block.find('"', begin) - begin);
  }
  return "";
}

class PipeWireSession {
 public:
  static constexpr const char* kNodeName = "stationd-test";

  PipeWireSession() = default;
  PipeWireSession(const PipeWireSession&) = delete;
  PipeWireSession& operator=(const PipeWireSession&) = delete;

  ~PipeWireSession() {
    source_.reset();  // ChildProcess: SIGKILL and reap.
    wireplumber_.reset();
    pipewire_.reset();
    dbus_.reset();
    for (const auto& [name, value] : saved_env_) {
      if (value) {
        setenv(name.c_str(), value->c_str(), 1);
      } else {
        unsetenv(name.c_str());
      }
    }
    if (!dir_.empty()) {
      std::error_code ec;
      std::filesystem::remove_all(dir_, ec);
    }
  }

  // Starts D-Bus, pipewire and WirePlumber. Returns "" when the session is up, otherwise why
  // it cannot be had on this host (the reason a test skips with).
  std::string start() {
    struct Need {
      const char* program;
      const char* package;
    };
    for (const Need& need :
         {Need{"pw-v4l2", "pipewire-v4l2"}, Need{"pipewire", "pipewire"},
          Need{"pw-cli", "pipewire-bin"}, Need{"wireplumber", "wireplumber"},
          Need{"dbus-daemon", "dbus-daemon"}, Need{"gst-launch-1.0", "gstreamer1.0-tools"},
          Need{"gst-inspect-1.0", "gstreamer1.0-tools"}}) {
      const std::string path = test_support::find_program(need.program);
      if (path.empty()) {
        return std::string(need.program) + " not installed (Debian package " + need.package +
               ", scripts/setup installs it): no V4L2 device can be had on this host";
      }
      programs_[need.program] = path;
    }
    char pattern[] = "/tmp/stationd-pw-XXXXXX";
    if (mkdtemp(pattern) == nullptr) return std::string("mkdtemp failed: ") + strerror(errno);
    dir_ = pattern;
    std::filesystem::create_directories(dir_ + "/config");
    std::filesystem::create_directories(dir_ + "/state");

    // Only this session: its own runtime dir and bus; no user configuration or state.
    set_env("XDG_RUNTIME_DIR", dir_);
    set_env("DBUS_SESSION_BUS_ADDRESS", "unix:path=" + dir_ + "/bus");
    set_env("XDG_CONFIG_HOME", dir_ + "/config");
    set_env("XDG_STATE_HOME", dir_ + "/state");
    set_env("PIPEWIRE_RUNTIME_DIR", std::nullopt);
    set_env("PIPEWIRE_REMOTE", std::nullopt);
    set_env("PIPEWIRE_V4L2_TARGET", std::nullopt);
    set_env("STATION_V4L2_SHIM_CHILD", std::nullopt);
    // WirePlumber would otherwise publish this host's cameras and sound cards as well.
    std::filesystem::create_directories(dir_ + "/config/wireplumber/main.lua.d");
    std::ofstream(dir_ + "/config/wireplumber/main.lua.d/51-stationd-test.lua")
        << "alsa_monitor.enabled = false\nv4l2_monitor.enabled = false\n"
           "libcamera_monitor.enabled = false\n";

    std::string out;
    if (run_and_read({programs_["gst-inspect-1.0"], "pipewiresink"}, dir_ + "/inspect.log",
                     std::chrono::seconds(30), &out) != 0) {
      return "GStreamer has no pipewiresink element (Debian package gstreamer1.0-pipewire): " +
             last_lines(out, 300);
    }

    try {
      dbus_ = std::make_unique<test_support::ChildProcess>(
          std::vector<std::string>{programs_["dbus-daemon"], "--session", "--nofork",
                                   "--address=unix:path=" + dir_ + "/bus"},
          dir_ + "/dbus.log");
      if (!wait_for_path(dir_ + "/bus", *dbus_, std::chrono::seconds(5))) {
        return "dbus-daemon --session did not come up: " +
               last_lines(read_text(dir_ + "/dbus.log"));
      }
      pipewire_ = std::make_unique<test_support::ChildProcess>(
          std::vector<std::string>{programs_["pipewire"]}, dir_ + "/pipewire.log");
      if (!wait_for_path(dir_ + "/pipewire-0", *pipewire_, std::chrono::seconds(5))) {
        return "the pipewire daemon did not create " + dir_ +
               "/pipewire-0: " + last_lines(read_text(dir_ + "/pipewire.log"));
      }
      wireplumber_ = std::make_unique<test_support::ChildProcess>(
          std::vector<std::string>{programs_["wireplumber"]}, dir_ + "/wireplumber.log");
    } catch (const std::exception& e) {
      return std::string("cannot start the PipeWire session: ") + e.what();
    }
    // WirePlumber is ready once its clients are registered with the daemon.
    const auto deadline = std::chrono::steady_clock::now() + std::chrono::seconds(10);
    while (true) {
      if (!wireplumber_->running()) {
        return "wireplumber exited (it links the shim's stream to the source): " +
               last_lines(read_text(dir_ + "/wireplumber.log"));
      }
      run_and_read({programs_["pw-cli"], "ls", "Client"}, dir_ + "/clients.txt",
                   std::chrono::seconds(5), &out);
      if (out.find("application.name = \"WirePlumber\"") != std::string::npos) break;
      if (std::chrono::steady_clock::now() > deadline) {
        return "wireplumber did not register with pipewire within 10 s: " +
               last_lines(read_text(dir_ + "/wireplumber.log"));
      }
      std::this_thread::sleep_for(std::chrono::milliseconds(100));
    }
    return "";
  }

  // Publishes videotestsrc's 8x8 checkerboard in a GStreamer raw format as node kNodeName.
  // Returns "" once the node is visible (its serial goes to PIPEWIRE_V4L2_TARGET), else why not.
  std::string start_source(const std::string& gst_format, int width, int height, int fps) {
    source_.reset();
    const std::string caps =
        "video/x-raw,format=" + gst_format + ",width=" + std::to_string(width) +
        ",height=" + std::to_string(height) + ",framerate=" + std::to_string(fps) + "/1";
    const std::string log = dir_ + "/source-" + gst_format + ".log";
    try {
      source_ = std::make_unique<test_support::ChildProcess>(
          std::vector<std::string>{
              programs_["gst-launch-1.0"], "videotestsrc", "pattern=checkers-8", "is-live=true",
              "!", caps, "!", "pipewiresink", "mode=provide",
              std::string("client-name=") + kNodeName,
              std::string("stream-properties=p,media.class=Video/Source,node.name=") + kNodeName +
                  ",node.description=" + kNodeName},
          log);
    } catch (const std::exception& e) {
      return std::string("cannot start gst-launch-1.0: ") + e.what();
    }
    const auto deadline = std::chrono::steady_clock::now() + std::chrono::seconds(15);
    std::string out;
    while (true) {
      if (!source_->running()) {
        return "the GStreamer source (" + caps +
               " ! pipewiresink) exited: " + last_lines(read_text(log));
      }
      run_and_read({programs_["pw-cli"], "ls", "Node"}, dir_ + "/nodes.txt",
                   std::chrono::seconds(5), &out);
      serial_ = node_serial(out, kNodeName);
      if (!serial_.empty()) break;
      if (std::chrono::steady_clock::now() > deadline) {
        return "node " + std::string(kNodeName) +
               " did not appear within 15 s: " + last_lines(read_text(log));
      }
      std::this_thread::sleep_for(std::chrono::milliseconds(100));
    }
    return "";
  }

  // Runs this test binary again under pw-v4l2 (V4l2ShimChild.Run) with `env` added; returns its
  // exit code and its output in `*output`.
  int run_child(const std::vector<std::pair<std::string, std::string>>& env, std::string* output) {
    char self[4096] = {};
    const ssize_t n = readlink("/proc/self/exe", self, sizeof(self) - 1);
    if (n <= 0) return -1;
    setenv("PIPEWIRE_V4L2_TARGET", serial_.c_str(), 1);
    for (const auto& [name, value] : env) setenv(name.c_str(), value.c_str(), 1);
    const int code = run_and_read({programs_["pw-v4l2"], self, "--gtest_filter=V4l2ShimChild.Run"},
                                  dir_ + "/child-" + std::to_string(++children_) + ".log",
                                  std::chrono::seconds(40), output);
    for (const auto& [name, value] : env) unsetenv(name.c_str());
    unsetenv("PIPEWIRE_V4L2_TARGET");
    return code;
  }

 private:
  void set_env(const std::string& name, const std::optional<std::string>& value) {
    if (saved_env_.count(name) == 0) {
      const char* old = std::getenv(name.c_str());
      saved_env_[name] = old != nullptr ? std::optional<std::string>(old) : std::nullopt;
    }
    if (value) {
      setenv(name.c_str(), value->c_str(), 1);
    } else {
      unsetenv(name.c_str());
    }
  }

  static bool wait_for_path(const std::string& path, test_support::ChildProcess& process,
                            std::chrono::milliseconds timeout) {
    const auto deadline = std::chrono::steady_clock::now() + timeout;
    while (std::chrono::steady_clock::now() < deadline) {
      if (access(path.c_str(), F_OK) == 0) return true;
      if (!process.running()) return false;
      std::this_thread::sleep_for(std::chrono::milliseconds(20));
    }
    return false;
  }

  std::string dir_;
  std::map<std::string, std::string> programs_;
  std::map<std::string, std::optional<std::string>> saved_env_;
  std::unique_ptr<test_support::ChildProcess> dbus_, pipewire_, wireplumber_, source_;
  std::string serial_;
  int children_ = 0;
};

constexpr int kWidth = 640;
constexpr int kHeight = 480;
constexpr int kFps = 30;

class V4l2Shim : public ::testing::Test {
 protected:
  void SetUp() override {
    session_ = std::make_unique<PipeWireSession>();
    const std::string why = session_->start();
    if (!why.empty()) GTEST_SKIP() << why;
  }
  void TearDown() override { session_.reset(); }

  // Publishes `gst_format`, runs the child in `mode` and expects it to pass.
  void run(const std::string& gst_format, const std::string& mode, const std::string& pixel,
           const std::string& fourcc) {
    const std::string why = session_->start_source(gst_format, kWidth, kHeight, kFps);
    ASSERT_TRUE(why.empty()) << why;
    std::string output;
    const int code = session_->run_child({{"STATION_V4L2_SHIM_CHILD", mode},
                                          {"STATION_V4L2_CHILD_PIXEL", pixel},
                                          {"STATION_V4L2_CHILD_FOURCC", fourcc}},
                                         &output);
    EXPECT_EQ(code, 0) << "child under pw-v4l2 failed (exit " << code << "):\n"
                       << last_lines(output, 6000);
    // The child's measured figures, for the log.
    std::istringstream lines(output);
    for (std::string line; std::getline(lines, line);) {
      if (line.rfind("figures:", 0) == 0) std::cout << line << "\n";
    }
  }

  std::unique_ptr<PipeWireSession> session_;
};

TEST_F(V4l2Shim, CapturesGreyAsMono8) { run("GRAY8", "capture", "Mono8", "GREY"); }

TEST_F(V4l2Shim, ConvertsYuyvToMono8) { run("YUY2", "capture", "Mono8", "YUYV"); }

TEST_F(V4l2Shim, CapturesY16AsMono16) { run("GRAY16_LE", "capture", "Mono16", "Y16 "); }

// The shim stamps a buffer (CLOCK_MONOTONIC) and counts its sequence when it is dequeued, not when
// the source produced it, and it does not queue frames up while nobody dequeues. So this checks
// the software-trigger path end to end (configure, trigger, grab), but not that frames exposed
// before the trigger are skipped: that needs a real device.
TEST_F(V4l2Shim, SoftwareTriggerGivesAFrameStampedAfterIt) {
  run("GRAY8", "trigger", "Mono8", "GREY");
}

TEST_F(V4l2Shim, FormatTheSourceLacksIsAConfigError) {
  run("GRAY8", "wrong-format", "Mono16", "GREY");
}

// ----- the child, run under pw-v4l2 by the tests above -----

std::string child_env(const char* name) {
  const char* value = std::getenv(name);
  return value != nullptr ? value : "";
}

// videotestsrc pattern=checkers-8: 8x8 cells of red and green, luma 81 and 145 (x257 in 16 bit),
// starting with red at the top left. Returns the number of pixels that differ.
int checkerboard_mismatches(const cv::Mat& image, std::string* first) {
  const bool deep = image.depth() == CV_16U;
  const int low = deep ? 81 * 257 : 81;
  const int high = deep ? 145 * 257 : 145;
  int bad = 0;
  for (int y = 0; y < image.rows; ++y) {
    for (int x = 0; x < image.cols; ++x) {
      const int want = ((x / 8 + y / 8) % 2 == 0) ? low : high;
      const int got = deep ? image.at<std::uint16_t>(y, x) : image.at<std::uint8_t>(y, x);
      if (got != want && bad++ == 0) {
        *first = "(" + std::to_string(x) + "," + std::to_string(y) + ") = " + std::to_string(got) +
                 ", want " + std::to_string(want);
      }
    }
  }
  return bad;
}

TEST(V4l2ShimChild, Run) {
  const std::string mode = child_env("STATION_V4L2_SHIM_CHILD");
  if (mode.empty()) GTEST_SKIP() << "runs only under pw-v4l2, started by the V4l2Shim tests";
  const std::string pixel = child_env("STATION_V4L2_CHILD_PIXEL");
  const std::string fourcc = child_env("STATION_V4L2_CHILD_FOURCC");
  const PixelFormat format = pixel == "Mono16" ? PixelFormat::kMono16 : PixelFormat::kMono8;

  auto camera = open_camera("v4l2", "/dev/video0");
  auto* device = dynamic_cast<v4l2::V4l2Camera*>(camera.get());
  ASSERT_NE(device, nullptr);
  const CameraInfo info = camera->info();
  EXPECT_EQ(info.backend, "v4l2");
  EXPECT_EQ(info.vendor, "PipeWire");  // V4L2 driver name, as the shim reports it.
  EXPECT_EQ(info.model, PipeWireSession::kNodeName);

  CameraConfig config;
  config.pixel_format = format;
  config.roi = {0, 0, kWidth, kHeight};
  config.trigger = mode == "trigger" ? TriggerMode::kSoftware : TriggerMode::kFreeRun;

  if (mode == "wrong-format") {
    try {
      camera->configure(config);
      FAIL() << "a " << fourcc << " source accepted " << pixel;
    } catch (const DeviceError& e) {
      EXPECT_EQ(e.kind(), ErrorKind::kConfig);
      EXPECT_NE(std::string(e.what()).find("offers: " + fourcc), std::string::npos) << e.what();
      std::cout << "figures: " << pixel << " on a " << fourcc << " source: " << e.what() << "\n";
    }
    return;
  }

  camera->configure(config);
  EXPECT_EQ(v4l2::fourcc_name(device->fourcc()), fourcc);
  EXPECT_EQ(camera->frame_size(), cv::Size(kWidth, kHeight));
  const std::int64_t started_ns = monotonic_now_ns();
  camera->start();

  if (mode == "trigger") {
    camera->grab(std::chrono::milliseconds(5000));  // Streaming.
    for (int i = 0; i < 3; ++i) {
      std::this_thread::sleep_for(std::chrono::milliseconds(150));  // Older frames queue up.
      const std::int64_t trigger_ns = monotonic_now_ns();
      camera->software_trigger();
      const Frame f = camera->grab(std::chrono::milliseconds(5000));
      const std::int64_t after_ns = f.host_timestamp_ns - trigger_ns;
      EXPECT_GE(after_ns, 0) << "frame stamped before the trigger";
      // The next frame of a 30 fps source comes within 33 ms; a loaded host delays it, so the
      // bound is only a guard against taking some later frame (the time is a printed figure).
      EXPECT_LT(after_ns, 2'000'000'000) << "frame far after the trigger";
      std::cout << "figures: trigger " << i << ": frame " << f.frame_id << " stamped "
                << after_ns / 1000 << " us after the trigger\n";
    }
    camera->stop();
    return;
  }

  constexpr int kFrames = 20;
  std::vector<Frame> frames;
  for (int i = 0; i < kFrames; ++i) frames.push_back(camera->grab(std::chrono::milliseconds(5000)));
  const std::int64_t finished_ns = monotonic_now_ns();
  const CameraStatistics stats = camera->statistics();
  camera->stop();

  const int type = format == PixelFormat::kMono16 ? CV_16UC1 : CV_8UC1;
  for (std::size_t i = 0; i < frames.size(); ++i) {
    const Frame& f = frames[i];
    SCOPED_TRACE("frame " + std::to_string(i) + " id " + std::to_string(f.frame_id));
    ASSERT_EQ(f.image.size(), cv::Size(kWidth, kHeight));
    ASSERT_EQ(f.image.type(), type);
    EXPECT_EQ(f.pixel_format, format);
    std::string first;
    EXPECT_EQ(checkerboard_mismatches(f.image, &first), 0) << "first difference at " << first;
    // Host stamps are CLOCK_MONOTONIC, taken while this test ran.
    EXPECT_GE(f.host_timestamp_ns, started_ns);
    EXPECT_LE(f.host_timestamp_ns, finished_ns);
    if (i > 0) {
      EXPECT_GT(f.frame_id, frames[i - 1].frame_id);
      EXPECT_GT(f.host_timestamp_ns, frames[i - 1].host_timestamp_ns);
      EXPECT_GE(f.camera_timestamp_ns, frames[i - 1].camera_timestamp_ns);
    }
  }
  EXPECT_EQ(stats.completed, static_cast<std::uint64_t>(kFrames));
  EXPECT_EQ(stats.failed, 0u);

  const Frame& a = frames.front();
  const Frame& b = frames.back();
  const double period_ms = (b.host_timestamp_ns - a.host_timestamp_ns) / 1e6 /
                           static_cast<double>(std::max<std::uint64_t>(b.frame_id - a.frame_id, 1));
  double low = 0, high = 0;
  cv::minMaxLoc(b.image, &low, &high);
  std::cout << "figures: " << fourcc << " -> " << pixel << " " << b.image.cols << "x"
            << b.image.rows << ": " << frames.size() << " frames, ids " << a.frame_id << ".."
            << b.frame_id << ", " << period_ms << " ms per frame id (source " << kFps
            << " fps), underruns " << stats.underruns << ", camera stamps "
            << (a.camera_timestamp_ns != 0 ? "set" : "zero") << ", pixel values " << low << ".."
            << high << ", checkerboard exact\n";
  // The source is live at kFps: frame ids cannot advance faster than that rate, however the host
  // is loaded. A loaded host can make them advance slower (the live source's frames come late),
  // so the period itself is a printed figure, not a limit.
  EXPECT_GT(period_ms, 1000.0 / kFps * 0.5);
}

#else

TEST(V4l2Camera, NotBuilt) { GTEST_SKIP() << "configured with STATION_WITH_V4L2=OFF"; }

#endif

}  // namespace
}  // namespace station::drivers

// Aravis backend against Aravis's own fake GigE Vision camera, over real GVCP/GVSP on loopback.
//
// Every test process moves into a private network namespace first (so that ctest -j runs
// share no ports) with 127.0.0.2 on its loopback: one fake camera per address. Where namespaces
// are refused, single-camera tests still run on 127.0.0.1 and stereo tests skip with the reason.
//
// The fake camera answers a software trigger on a 40 ms tick (its 25 Hz trigger clock), and its
// first frame after the acquisition starts on a 100 ms idle loop. So a pair's two host timestamps
// are up to one tick apart when the two triggers straddle a tick, and further on a loaded host
// that delays one of the fake camera processes. No test here is about the skew: they rely on the
// frame-id check and the stale-frame check for pairing, allow a skew that load does not reach,
// and print the skews they saw as figures. The skew check itself is tested with constructed
// stamps (tests/drivers/test_stereo_capture.cpp). Times (disconnect detection, resume) are
// printed figures; the assertions on them are guards far above any load. The tests take one
// warm-up pair after start, since that first frame is late and now and then incomplete.
#include <signal.h>
#include <unistd.h>

#include <algorithm>
#include <atomic>
#include <chrono>
#include <cstdio>
#include <cstdlib>
#include <filesystem>
#include <fstream>
#include <iterator>
#include <memory>
#include <string>
#include <thread>
#include <vector>

#include <gtest/gtest.h>

#include "drivers/error.h"
#include "drivers/recording_laser.h"
#include "drivers/registry.h"
#include "drivers/stereo_capture.h"

#if STATION_DRIVERS_WITH_ARAVIS
#include "tests/support/child_process.h"
#include "tests/support/fake_gv_camera.h"
#endif
#include "tests/support/network_environment.h"

namespace station::drivers {
namespace {

using std::chrono::milliseconds;
using Clock = std::chrono::steady_clock;

const test_support::PrivateNetworkEnvironment* const kNetwork =
    test_support::add_private_network_environment(
        {"127.0.0.2/8"}, "single-camera tests run on 127.0.0.1, stereo tests are skipped");

#if STATION_DRIVERS_WITH_ARAVIS

double ms_since(Clock::time_point t0) {
  return std::chrono::duration<double, std::milli>(Clock::now() - t0).count();
}

// The packet socket sees no loopback traffic. The socket buffer is 16 MB (the kernel caps it at
// net.core.rmem_max) rather than one payload: a stream thread that a loaded host does not run for
// a while otherwise loses packets from the socket, and this fake camera never resends them.
constexpr const char* kSocketBuffer = "16777216";

BackendOptions loopback_options() {
  return {{"packet_socket", "off"}, {"socket_buffer", kSocketBuffer}, {"packet_resend", "on"}};
}

CameraConfig test_config() {
  CameraConfig config;
  config.pixel_format = PixelFormat::kMono8;
  config.roi = {0, 0, 640, 480};
  config.exposure_us = 2000;
  config.trigger = TriggerMode::kSoftware;
  return config;
}

// Far above one 40 ms tick plus the scheduling delays of a loaded host (see the file comment).
constexpr int kMaxSkewMs = 500;
// Guards for what is only a time: far above the figures (about 1 s to see a disconnect, 1 to 2 s
// to resume) on any host.
constexpr double kGuardMs = 10000.0;

StereoCaptureConfig stereo_config() {
  StereoCaptureConfig config;
  // Only a guard: a frame comes within a tick or two, or is reported dropped by Aravis; a late
  // frame after a timeout is stale and discarded, so a long wait cannot mispair.
  config.grab_timeout = milliseconds(5000);
  config.max_skew = milliseconds(kMaxSkewMs);
  return config;
}

class AravisFake : public ::testing::Test {
 protected:
  void SetUp() override {
    const auto backends = camera_backends();
    if (std::find(backends.begin(), backends.end(), "aravis") == backends.end()) {
      GTEST_SKIP() << "this build has no aravis backend";
    }
    if (test_support::fake_gv_camera_program().empty()) {
      GTEST_SKIP() << "arv-fake-gv-camera-0.8 not found on PATH or /usr/bin "
                      "(Debian package aravis-tools-cli)";
    }
  }

  void start_left(int lost_per_thousand = 0) {
    left_fake_ =
        std::make_unique<test_support::FakeGvCamera>("127.0.0.1", "LEFT01", lost_per_thousand);
  }

  // False (with the reason recorded as a skip) where only one address exists.
  bool start_pair(int lost_per_thousand = 0) {
    if (!kNetwork->ok()) return false;
    start_left(lost_per_thousand);
    right_fake_ =
        std::make_unique<test_support::FakeGvCamera>("127.0.0.2", "RIGHT01", lost_per_thousand);
    return true;
  }

  std::unique_ptr<Camera> open(const std::string& id, const CameraConfig& config) {
    auto camera = open_camera("aravis", id, loopback_options());
    camera->configure(config);
    camera->start();
    return camera;
  }

  // Pairs until two in a row succeed, to get past the fake camera's first frames (see the file
  // comment).
  static void warm_up(StereoCapture& stereo) {
    int in_a_row = 0;
    for (int attempt = 0; attempt < 8 && in_a_row < 2; ++attempt) {
      try {
        stereo.capture();
        ++in_a_row;
      } catch (const DeviceError& e) {
        // The fake camera's first frames after a start are late (desync) or, now and then,
        // incomplete.
        ASSERT_TRUE(e.kind() == ErrorKind::kDesync || e.kind() == ErrorKind::kDroppedFrame)
            << e.what();
        in_a_row = 0;
      }
    }
    ASSERT_EQ(in_a_row, 2) << "no two pairs in a row within 8 warm-up attempts";
  }

  // n pairs, repeating a pair that slipped a tick (kDesync) at most max_slips times in all.
  static void capture_pairs(StereoCapture& stereo, int n, int max_slips) {
    int delivered = 0, slips = 0;
    while (delivered < n) {
      try {
        stereo.capture();
        ++delivered;
      } catch (const DeviceError& e) {
        ASSERT_EQ(e.kind(), ErrorKind::kDesync) << e.what();
        ASSERT_LE(++slips, max_slips) << e.what();
      }
    }
  }

  // Destroyed in reverse order: cameras (declared by the tests) go before the fake servers.
  std::unique_ptr<test_support::FakeGvCamera> left_fake_;
  std::unique_ptr<test_support::FakeGvCamera> right_fake_;
};

TEST_F(AravisFake, OpensByIpSerialAndDeviceId) {
  start_left();
  for (const std::string id : {"127.0.0.1", "LEFT01", "Aravis-Fake-LEFT01"}) {
    auto camera = open_camera("aravis", id, loopback_options());
    const CameraInfo info = camera->info();
    EXPECT_EQ(info.backend, "aravis");
    EXPECT_EQ(info.id, id);
    EXPECT_EQ(info.vendor, "Aravis");
    EXPECT_EQ(info.model, "Fake");
    EXPECT_EQ(info.serial, "LEFT01");
    EXPECT_EQ(info.address, "127.0.0.1");
  }
}

TEST_F(AravisFake, MissingCameraIsNotFoundAndNamesTheId) {
  start_left();
  const auto t0 = Clock::now();
  try {
    open_camera("aravis", "NOSUCHSERIAL", loopback_options());
    FAIL() << "opened a camera that does not exist";
  } catch (const DeviceError& e) {
    EXPECT_EQ(e.kind(), ErrorKind::kNotFound);
    const std::string message = e.what();
    EXPECT_NE(message.find("NOSUCHSERIAL"), std::string::npos) << message;
    // The cameras that do answer are listed, so the technician sees the typo.
    EXPECT_NE(message.find("LEFT01"), std::string::npos) << message;
  }
  EXPECT_LT(ms_since(t0), kGuardMs);
}

TEST_F(AravisFake, RefusesUnknownOptionsAndImpossibleSettings) {
  start_left();
  try {
    open_camera("aravis", "127.0.0.1", {{"packet_sise", "1400"}});
    FAIL() << "accepted a misspelt option";
  } catch (const DeviceError& e) {
    EXPECT_EQ(e.kind(), ErrorKind::kConfig);
    EXPECT_NE(std::string(e.what()).find("packet_sise"), std::string::npos);
  }
  auto camera = open_camera("aravis", "127.0.0.1", loopback_options());
  CameraConfig config = test_config();
  config.roi = {0, 0, 4096, 4096};  // The fake sensor is 2048 x 2048.
  try {
    camera->configure(config);
    FAIL() << "accepted an ROI larger than the sensor";
  } catch (const DeviceError& e) {
    EXPECT_EQ(e.kind(), ErrorKind::kConfig);
    EXPECT_NE(std::string(e.what()).find("2048x2048"), std::string::npos) << e.what();
  }
}

TEST_F(AravisFake, SingleCameraDeliversConfiguredFormatAndCounts) {
  start_left();
  CameraConfig config = test_config();
  config.pixel_format = PixelFormat::kMono16;
  config.roi = {64, 32, 320, 240};
  auto camera = open("127.0.0.1", config);
  EXPECT_EQ(camera->frame_size(), cv::Size(320, 240));
  std::vector<std::uint64_t> ids;
  // Loopback under CPU load can overflow the socket buffer and this fake camera never resends,
  // so an incomplete frame may come: it must be reported, counted, and not handed out.
  std::uint64_t dropped = 0;
  std::uint64_t delivered = 0;
  for (int i = 0; i < 10; ++i) {
    camera->software_trigger();
    Frame frame;
    try {
      frame = camera->grab(milliseconds(2000));
    } catch (const DeviceError& e) {
      ASSERT_EQ(e.kind(), ErrorKind::kDroppedFrame) << e.what();
      ASSERT_LE(++dropped, 2u) << e.what();
      ids.clear();
      --i;
      continue;
    }
    ++delivered;
    EXPECT_EQ(frame.image.type(), CV_16UC1);
    EXPECT_EQ(frame.image.cols, 320);
    EXPECT_EQ(frame.image.rows, 240);
    EXPECT_EQ(frame.pixel_format, PixelFormat::kMono16);
    EXPECT_GT(frame.host_timestamp_ns, 0);
    ids.push_back(frame.frame_id);
  }
  for (size_t i = 1; i < ids.size(); ++i) EXPECT_EQ(ids[i], ids[i - 1] + 1);
  // Without a trigger there is no frame: a timeout, counted, and not a hang (the guard is far
  // above the 200 ms asked, for a loaded host).
  const auto t0 = Clock::now();
  try {
    camera->grab(milliseconds(200));
    FAIL() << "a frame came without a trigger";
  } catch (const DeviceError& e) {
    EXPECT_EQ(e.kind(), ErrorKind::kTimeout);
  }
  EXPECT_GE(ms_since(t0), 199.0);  // It waited for the frame, as asked.
  EXPECT_LT(ms_since(t0), kGuardMs);
  const CameraStatistics stats = camera->statistics();
  EXPECT_EQ(stats.completed, delivered);
  EXPECT_EQ(stats.failed, dropped);
  EXPECT_EQ(stats.timeouts, 1u);
}

TEST_F(AravisFake, HundredStereoCyclesLoseNothing) {
  if (!start_pair()) GTEST_SKIP() << "needs two addresses: " << kNetwork->reason();
  auto left = open("127.0.0.1", test_config());
  auto right = open("127.0.0.2", test_config());
  StereoCapture stereo(*left, *right, stereo_config());
  warm_up(stereo);
  const auto left_before = left->statistics();
  const auto right_before = right->statistics();
  const auto pairs_before = stereo.statistics().pairs;
  const auto desyncs_before = stereo.statistics().desyncs;

  RecordingLaser laser("cycle");
  constexpr int kCycles = 100;
  std::vector<double> skews_ms;
  const auto t0 = Clock::now();
  // A desync here is a timing slip, not a lost frame: on a loaded 2-core host the fake camera's
  // process can miss its 40 ms trigger tick. The cycle is repeated, as the station loop does, and
  // counted; lost frames are not tolerated at all (failed == 0 below).
  int retries = 0;
  for (int cycle = 0; cycle < kCycles; ++cycle) {
    MeasurementFrames frames;
    try {
      frames = capture_measurement(stereo, laser);
    } catch (const DeviceError& e) {
      ASSERT_EQ(laser.state(), LaserState::kOff);
      ASSERT_EQ(e.kind(), ErrorKind::kDesync) << e.what();
      ASSERT_LE(++retries, 5) << e.what();
      --cycle;
      continue;
    }
    ASSERT_EQ(laser.state(), LaserState::kOff);
    for (const StereoPair* pair : {&frames.lit, &frames.dark}) {
      skews_ms.push_back(static_cast<double>(pair->skew_ns) / 1e6);
      EXPECT_EQ(pair->left.image.size(), cv::Size(640, 480));
      EXPECT_EQ(pair->right.image.size(), cv::Size(640, 480));
    }
    EXPECT_EQ(frames.dark.left.frame_id, frames.lit.left.frame_id + 1);
    EXPECT_EQ(frames.dark.right.frame_id, frames.lit.right.frame_id + 1);
  }
  const double seconds = ms_since(t0) / 1000.0;
  const auto left_after = left->statistics();
  const auto right_after = right->statistics();

  const std::uint64_t desyncs = stereo.statistics().desyncs - desyncs_before;
  const std::uint64_t pairs = stereo.statistics().pairs - pairs_before;
  EXPECT_EQ(desyncs, static_cast<std::uint64_t>(retries));
  // Each retried cycle may have delivered its lit pair before the dark pair slipped.
  EXPECT_GE(pairs, 2u * kCycles);
  EXPECT_LE(pairs, 2u * kCycles + retries);
  // Every trigger gave one whole frame on each camera: the delivered pairs plus the desynced ones.
  // A resync may also drain a frame that had arrived whole.
  for (const auto* stats : {&left_after, &right_after}) {
    const auto& before = stats == &left_after ? left_before : right_before;
    EXPECT_GE(stats->completed - before.completed, pairs + desyncs);
    EXPECT_LE(stats->completed - before.completed, pairs + 2 * desyncs);
  }
  EXPECT_EQ(left_after.failed - left_before.failed, 0u);
  EXPECT_EQ(right_after.failed - right_before.failed, 0u);
  EXPECT_EQ(left_after.underruns + right_after.underruns, 0u);
  // Two switchings a cycle plus the guard's off at the end of each cycle.
  const auto events = laser.events();
  EXPECT_EQ(std::count_if(events.begin(), events.end(),
                          [](const auto& e) { return e.state == LaserState::kOn; }),
            kCycles + retries);

  std::sort(skews_ms.begin(), skews_ms.end(),
            [](double a, double b) { return std::abs(a) < std::abs(b); });
  const double median = std::abs(skews_ms[skews_ms.size() / 2]);
  const double worst = std::abs(skews_ms.back());
  const auto within_5ms =
      std::count_if(skews_ms.begin(), skews_ms.end(), [](double s) { return std::abs(s) < 5.0; });
  std::printf(
      "[  FIGURES ] %d cycles in %.2f s: %.2f cycles/s; skew median %.3f ms, worst %.3f ms,"
      " %ld of %zu pairs within 5 ms\n",
      kCycles, seconds, kCycles / seconds, median, worst, static_cast<long>(within_5ms),
      skews_ms.size());
  RecordProperty("cycles_per_second", std::to_string(kCycles / seconds));
  RecordProperty("worst_skew_ms", std::to_string(worst));
  // The skews are figures (a loaded host stretches them); what holds on any host is that no pair
  // past the limit was delivered, and that the statistics saw the same worst pair.
  EXPECT_LE(worst, static_cast<double>(kMaxSkewMs));
  EXPECT_LE(worst, stereo.statistics().worst_skew_ns / 1e6 + 1e-9);
}

// At 1% GVSP loss every lost packet is counted and asked for again, a frame that stays incomplete
// is reported as kDroppedFrame (never handed out, never paired with the wrong partner), and the
// capture goes on.
TEST_F(AravisFake, PacketLossIsCountedResentForAndNeverMispairs) {
  if (!start_pair(10)) GTEST_SKIP() << "needs two addresses: " << kNetwork->reason();
  auto left = open("127.0.0.1", test_config());
  auto right = open("127.0.0.2", test_config());
  StereoCapture stereo(*left, *right, stereo_config());
  constexpr int kTriggers = 100;
  int good = 0, dropped = 0, other = 0;
  for (int i = 0; i < kTriggers; ++i) {
    try {
      const StereoPair pair = stereo.capture();
      EXPECT_LT(std::abs(pair.skew_ns), kMaxSkewMs * 1'000'000LL);
      ++good;
    } catch (const DeviceError& e) {
      if (e.kind() == ErrorKind::kDroppedFrame) {
        ++dropped;
      } else {
        ++other;  // A desync or timeout here is a whole frame gone, not a packet.
      }
      EXPECT_NE(e.kind(), ErrorKind::kDisconnected) << e.what();
    }
  }
  const auto l = left->statistics();
  const auto r = right->statistics();
  std::printf(
      "[  FIGURES ] 1%% GVSP loss, %d triggers of 640x480 pairs: %d pairs, %d dropped, "
      "%d other; left %llu completed %llu failed, %llu resend requests, %llu resent, %llu "
      "missing; right %llu completed %llu failed, %llu requests, %llu resent, %llu "
      "missing\n",
      kTriggers, good, dropped, other, (unsigned long long)l.completed,
      (unsigned long long)l.failed, (unsigned long long)l.resend_requests,
      (unsigned long long)l.resent_packets, (unsigned long long)l.missing_packets,
      (unsigned long long)r.completed, (unsigned long long)r.failed,
      (unsigned long long)r.resend_requests, (unsigned long long)r.resent_packets,
      (unsigned long long)r.missing_packets);
  EXPECT_EQ(good + dropped + other, kTriggers);
  EXPECT_LE(other, kTriggers / 10);
  // ~220 packets a frame at 1%: about two lost per frame, so well over 100 on each side.
  EXPECT_GT(l.missing_packets, 100u);
  EXPECT_GT(r.missing_packets, 100u);
  EXPECT_GT(l.resend_requests, 100u);
  EXPECT_GT(r.resend_requests, 100u);
  // Every frame the cameras sent is either delivered or counted as failed.
  EXPECT_GE(l.completed + l.failed, static_cast<std::uint64_t>(kTriggers - other));
}

// With a server that answers resend requests, 1% loss must cost no frame. Aravis 0.8's
// arv-fake-gv-camera ignores PACKETRESEND_CMD (it logs "Unknown command"), which this test detects
// and reports as a skip; the project's own fake cameras serve resends through their relay
// (tests/sim/test_fake_gv_server.cpp, FakeGv.PacketResendCompletesEveryFrameAtOnePercentLoss).
TEST_F(AravisFake, PacketResendCompletesEveryFrameAtOnePercentLoss) {
  if (!start_pair(10)) GTEST_SKIP() << "needs two addresses: " << kNetwork->reason();
  auto left = open("127.0.0.1", test_config());
  auto right = open("127.0.0.2", test_config());
  StereoCapture stereo(*left, *right, stereo_config());
  for (int i = 0; i < 10; ++i) {
    try {
      stereo.capture();
    } catch (const DeviceError&) {
    }
  }
  const auto probe = left->statistics();
  if (probe.resend_requests > 0 && probe.resent_packets == 0) {
    GTEST_SKIP()
        << "the fake camera sent no packet again after " << probe.resend_requests
        << " resend requests: arv-fake-gv-camera-0.8 does not implement GVCP "
           "PACKETRESEND, so completion under loss cannot be shown with it (the project's fake "
           "cameras show it: sim.FakeGv.PacketResendCompletesEveryFrameAtOnePercentLoss)";
  }
  constexpr int kPairs = 100;
  int good = 0;
  for (int i = 0; i < kPairs; ++i) {
    try {
      stereo.capture();
      ++good;
    } catch (const DeviceError& e) {
      ADD_FAILURE() << "pair " << i << ": " << e.what();
    }
  }
  EXPECT_EQ(good, kPairs);
  EXPECT_GT(left->statistics().resent_packets, 50u);
  EXPECT_GT(right->statistics().resent_packets, 50u);
}

TEST_F(AravisFake, DisconnectIsReportedFastAndCaptureResumesAfterRestart) {
  if (!start_pair()) GTEST_SKIP() << "needs two addresses: " << kNetwork->reason();
  auto left = open("127.0.0.1", test_config());
  auto right = open("127.0.0.2", test_config());
  StereoCapture stereo(*left, *right, stereo_config());
  warm_up(stereo);
  capture_pairs(stereo, 5, 3);

  std::atomic<std::int64_t> reported_ns{0};
  right->set_disconnect_callback(
      [&](const DeviceError&) { reported_ns.store(Clock::now().time_since_epoch().count()); });
  const auto t_kill = Clock::now();
  right_fake_->kill();
  // The station loop keeps capturing; it must see kDisconnected, not hang.
  bool saw_disconnect = false;
  while (!saw_disconnect && ms_since(t_kill) < kGuardMs) {
    try {
      stereo.capture();
    } catch (const DeviceError& e) {
      saw_disconnect = e.kind() == ErrorKind::kDisconnected;
    }
  }
  const double exception_ms = ms_since(t_kill);
  ASSERT_TRUE(saw_disconnect);
  ASSERT_TRUE(right->disconnected());
  EXPECT_FALSE(left->disconnected());
  // The callback runs on the thread that saw the disconnect, maybe just after the capture did.
  while (reported_ns.load() == 0 && ms_since(t_kill) < kGuardMs) {
    std::this_thread::sleep_for(milliseconds(5));
  }
  ASSERT_NE(reported_ns.load(), 0) << "no disconnect callback within " << kGuardMs << " ms";
  const double callback_ms = std::chrono::duration<double, std::milli>(
                                 Clock::time_point(Clock::duration(reported_ns.load())) - t_kill)
                                 .count();

  const auto t_restart = Clock::now();
  right_fake_->restart();
  stereo.reconnect(milliseconds(static_cast<int>(kGuardMs)));
  bool resumed = false;
  while (!resumed && ms_since(t_restart) < kGuardMs) {
    try {
      stereo.capture();
      resumed = true;
    } catch (const DeviceError& e) {
      ASSERT_NE(e.kind(), ErrorKind::kDisconnected) << e.what();
    }
  }
  const double resume_ms = ms_since(t_restart);
  std::printf(
      "[  FIGURES ] disconnect callback %.0f ms and capture error %.0f ms after the kill; "
      "first pair %.0f ms after the restart\n",
      callback_ms, exception_ms, resume_ms);
  EXPECT_TRUE(resumed) << "no pair within " << kGuardMs << " ms of the restart";
  EXPECT_EQ(right->statistics().reconnects, 1u);
  // And it keeps going; the restarted fake camera's first frames may still slip a tick (a
  // desync, repeated), but no frame is lost.
  capture_pairs(stereo, 10, 3);
}

// The station-capture tool end to end: the report's figures and the four PNG files.
TEST_F(AravisFake, StationCaptureReportsAndWritesFrames) {
  if (!start_pair()) GTEST_SKIP() << "needs two addresses: " << kNetwork->reason();
  const std::string tool = std::string(STATION_BINARY_DIR) + "/drivers/station-capture";
  if (access(tool.c_str(), X_OK) != 0) GTEST_SKIP() << "build station-capture first: " << tool;
  const std::string dir = ::testing::TempDir() + "/station-capture-" + std::to_string(getpid());
  const std::string report = dir + ".json";
  const int code = test_support::run_program(
      {"/bin/sh", "-c",
       tool +
           " --backend aravis --left 127.0.0.1 --right RIGHT01 --laser recording --cycles 5"
           " --roi 320x240 --max-skew-us " +
           std::to_string(kMaxSkewMs * 1000) +
           " --option packet_socket=off --option socket_buffer=" + kSocketBuffer +
           " --json --out " + dir + " > " + report},
      std::chrono::seconds(60));
  // 0: every cycle good; 1: a cycle lost to the fake camera's tick slip (a desync), reported.
  EXPECT_TRUE(code == 0 || code == 1) << code;
  std::ifstream in(report);
  const std::string json((std::istreambuf_iterator<char>(in)), std::istreambuf_iterator<char>());
  for (const char* key : {"\"model\": \"Fake\"", "\"serial\": \"RIGHT01\"", "\"width\": 320",
                          "\"height\": 240", "\"frames_failed\": 0", "\"cycles_per_second\"",
                          "\"worst_skew_ms\"", "\"missing_packets\": 0"}) {
    EXPECT_NE(json.find(key), std::string::npos) << key << " not in " << json;
  }
  const auto good_at = json.find("\"cycles_good\": ");
  ASSERT_NE(good_at, std::string::npos) << json;
  const int good = std::stoi(json.substr(good_at + 15));
  EXPECT_GE(good, 4) << json;
  EXPECT_EQ(code == 0, good == 5);
  for (const char* name : {"left_lit.png", "right_lit.png", "left_dark.png", "right_dark.png"}) {
    EXPECT_TRUE(std::filesystem::exists(dir + "/" + name)) << name;
  }
  // A camera that is not there: exit 2 and a message naming it.
  const int missing = test_support::run_program(
      {"/bin/sh", "-c", tool + " --backend aravis --left 127.0.0.1 --right NOSUCH >/dev/null 2>&1"},
      std::chrono::seconds(60));
  EXPECT_EQ(missing, 2);
  std::filesystem::remove_all(dir);
  std::filesystem::remove(report);
}

#else

TEST(AravisFake, NotBuilt) { GTEST_SKIP() << "configured with STATION_WITH_ARAVIS=OFF"; }

#endif  // STATION_DRIVERS_WITH_ARAVIS

}  // namespace
}  // namespace station::drivers

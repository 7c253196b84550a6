// StereoCapture and the measurement cycle against scripted test-double cameras.
#include "drivers/stereo_capture.h"

#include <deque>
#include <memory>
#include <string>
#include <vector>

#include <gtest/gtest.h>

#include "drivers/recording_laser.h"

namespace station::drivers {
namespace {

using std::chrono::milliseconds;

// A camera whose frames come from a script: each trigger produces the next scripted frame.
class ScriptedCamera : public Camera {
 public:
  explicit ScriptedCamera(std::string id, std::uint64_t first_id = 1)
      : id_(std::move(id)), next_id_(first_id) {}

  // What the next triggers do: deliver a frame `late_ns` after the trigger, drop the frame
  // (camera never sends it), or send an incomplete one.
  enum class Action { kDeliver, kMissTrigger, kIncomplete, kDuplicate, kSkipId };
  std::deque<Action> script;
  std::int64_t late_ns = 0;
  std::int64_t clock_ns = 1'000'000'000;
  int triggers = 0;
  bool gone = false;

  CameraInfo info() const override { return {"test", id_, "v", "m", "s", ""}; }
  void configure(const CameraConfig& c) override { config_ = c; }
  CameraConfig config() const override { return config_; }
  cv::Size frame_size() const override { return {4, 3}; }
  void start() override { started_ = true; }
  void stop() override { started_ = false; }
  bool started() const override { return started_; }
  Frame grab(milliseconds) override {
    if (gone) throw DeviceError(ErrorKind::kDisconnected, id_, "gone");
    if (queue_.empty()) throw DeviceError(ErrorKind::kTimeout, id_, "no frame");
    Frame f = queue_.front();
    queue_.pop_front();
    if (f.image.empty()) throw DeviceError(ErrorKind::kDroppedFrame, id_, "incomplete");
    return f;
  }
  int drain() override {
    const int n = static_cast<int>(queue_.size());
    queue_.clear();
    return n;
  }
  void software_trigger() override { on_trigger(); }
  void on_trigger() {
    ++triggers;
    clock_ns += 40'000'000;
    const Action action = script.empty() ? Action::kDeliver : script.front();
    if (!script.empty()) script.pop_front();
    if (action == Action::kMissTrigger) return;
    Frame f;
    if (action == Action::kSkipId) ++next_id_;  // The camera lost a frame of its own.
    f.frame_id = next_id_++;
    f.host_timestamp_ns = clock_ns + late_ns;
    f.camera_timestamp_ns = f.host_timestamp_ns;
    if (action != Action::kIncomplete) f.image = cv::Mat(3, 4, CV_8UC1, cv::Scalar(7));
    queue_.push_back(f);
    if (action == Action::kDuplicate) {
      f.frame_id = next_id_++;
      queue_.push_back(f);
    }
  }
  CameraStatistics statistics() const override { return {}; }
  bool disconnected() const override { return gone; }
  void set_disconnect_callback(DisconnectCallback) override {}
  void reconnect(milliseconds) override {
    gone = false;
    ++reconnects;
    next_id_ = 1;
  }
  int reconnects = 0;

 private:
  std::string id_;
  std::uint64_t next_id_;
  CameraConfig config_;
  bool started_ = false;
  std::deque<Frame> queue_;
};

// Both cameras wired to one output: a pulse triggers both.
class WiredTriggerOutput : public TriggerOutput {
 public:
  WiredTriggerOutput(ScriptedCamera& a, ScriptedCamera& b) : a_(a), b_(b) {}
  void pulse(std::chrono::microseconds width) override {
    widths.push_back(width);
    a_.on_trigger();
    b_.on_trigger();
  }
  std::string description() const override { return "wired"; }
  std::vector<std::chrono::microseconds> widths;

 private:
  ScriptedCamera& a_;
  ScriptedCamera& b_;
};

TEST(StereoCapture, PairsFramesWhoseCountersStartApart) {
  ScriptedCamera left("L", 100), right("R", 7);
  right.late_ns = 300'000;  // 0.3 ms behind.
  StereoCapture stereo(left, right, {});
  for (int i = 0; i < 5; ++i) {
    const StereoPair pair = stereo.capture();
    EXPECT_EQ(pair.left.frame_id, 100u + i);
    EXPECT_EQ(pair.right.frame_id, 7u + i);
    EXPECT_EQ(pair.skew_ns, 300'000);
    EXPECT_EQ(pair.sequence, static_cast<std::uint64_t>(i));
  }
  EXPECT_EQ(stereo.statistics().pairs, 5u);
  EXPECT_EQ(stereo.statistics().worst_skew_ns, 300'000);
  EXPECT_EQ(left.triggers, 5);
  EXPECT_EQ(right.triggers, 5);
}

TEST(StereoCapture, MissedTriggerIsDesyncThenResyncs) {
  ScriptedCamera left("L"), right("R");
  StereoCapture stereo(left, right, {});
  stereo.capture();
  stereo.capture();
  // Right misses one trigger: its next frame belongs to the trigger after.
  right.script = {ScriptedCamera::Action::kMissTrigger};
  // The left frame waits for a partner that never comes: timeout.
  EXPECT_THROW(
      {
        try {
          stereo.capture();
        } catch (const DeviceError& e) {
          EXPECT_EQ(e.kind(), ErrorKind::kTimeout);
          throw;
        }
      },
      DeviceError);
  // Next call drains the stale left frame first, then pairs cleanly.
  const StereoPair pair = stereo.capture();
  EXPECT_EQ(pair.left.frame_id, 4u);
  EXPECT_EQ(pair.right.frame_id, 3u);
  EXPECT_GE(stereo.statistics().resyncs, 1u);
}

TEST(StereoCapture, ExtraFrameIsDesyncAndNextPairIsClean) {
  ScriptedCamera left("L"), right("R");
  StereoCapture stereo(left, right, {});
  stereo.capture();
  right.script = {ScriptedCamera::Action::kDuplicate};  // A spurious extra frame on the right.
  stereo.capture();  // Takes right's first of the two: still matched.
  try {
    // The extra frame has the next id, so only its timestamp (one trigger old) gives it away.
    stereo.capture();
    FAIL() << "a mismatched pair was delivered";
  } catch (const DeviceError& e) {
    EXPECT_EQ(e.kind(), ErrorKind::kDesync);
    EXPECT_NE(std::string(e.what()).find("timestamps -40000 us apart"), std::string::npos)
        << e.what();
  }
  EXPECT_EQ(stereo.statistics().desyncs, 1u);
  const StereoPair pair = stereo.capture();
  EXPECT_EQ(pair.right.frame_id - pair.left.frame_id, 1u);  // New offset learnt after resync.
  EXPECT_EQ(pair.skew_ns, 0);
  EXPECT_NO_THROW(stereo.capture());
}

TEST(StereoCapture, FrameIdSlipIsDesync) {
  ScriptedCamera left("L", 10), right("R", 20);
  StereoCapture stereo(left, right, {});
  stereo.capture();
  left.script = {ScriptedCamera::Action::kSkipId};
  try {
    stereo.capture();
    FAIL() << "ids 12 and 21 paired";
  } catch (const DeviceError& e) {
    EXPECT_EQ(e.kind(), ErrorKind::kDesync);
    EXPECT_NE(std::string(e.what()).find("frame ids 12 and 21 are 9 apart instead of 10"),
              std::string::npos)
        << e.what();
  }
  const StereoPair pair = stereo.capture();
  EXPECT_EQ(pair.left.frame_id, 13u);
  EXPECT_EQ(pair.right.frame_id, 22u);
}

TEST(StereoCapture, SkewBeyondLimitIsDesync) {
  ScriptedCamera left("L"), right("R");
  right.late_ns = 15'000'000;
  StereoCaptureConfig config;
  config.max_skew = milliseconds(10);
  StereoCapture stereo(left, right, config);
  try {
    stereo.capture();
    FAIL() << "15 ms skew accepted with a 10 ms limit";
  } catch (const DeviceError& e) {
    EXPECT_EQ(e.kind(), ErrorKind::kDesync);
    EXPECT_NE(std::string(e.what()).find("15000 us"), std::string::npos) << e.what();
  }
  right.late_ns = 9'000'000;
  EXPECT_EQ(stereo.capture().skew_ns, 9'000'000);
}

TEST(StereoCapture, HardwareTriggerPulsesOncePerPair) {
  ScriptedCamera left("L"), right("R");
  WiredTriggerOutput output(left, right);
  StereoCaptureConfig config;
  config.trigger = StereoTrigger::kHardware;
  config.trigger_output = &output;
  config.pulse_width = std::chrono::microseconds(50);
  StereoCapture stereo(left, right, config);
  for (int i = 0; i < 3; ++i) stereo.capture();
  ASSERT_EQ(output.widths.size(), 3u);
  EXPECT_EQ(output.widths[0].count(), 50);
  EXPECT_EQ(left.triggers, 3);
}

TEST(StereoCapture, HardwareTriggerWithoutOutputIsConfigError) {
  ScriptedCamera left("L"), right("R");
  StereoCaptureConfig config;
  config.trigger = StereoTrigger::kHardware;
  try {
    StereoCapture stereo(left, right, config);
    FAIL();
  } catch (const DeviceError& e) {
    EXPECT_EQ(e.kind(), ErrorKind::kConfig);
  }
}

TEST(StereoCapture, DisconnectedCameraFailsFastAndReconnects) {
  ScriptedCamera left("L"), right("R");
  StereoCapture stereo(left, right, {});
  stereo.capture();
  right.gone = true;
  try {
    stereo.capture();
    FAIL();
  } catch (const DeviceError& e) {
    EXPECT_EQ(e.kind(), ErrorKind::kDisconnected);
    EXPECT_EQ(e.device(), "R");
  }
  EXPECT_EQ(left.triggers, 1);  // No trigger sent into a broken pair.
  stereo.reconnect(milliseconds(100));
  EXPECT_EQ(right.reconnects, 1);
  EXPECT_EQ(left.reconnects, 0);
  const StereoPair pair = stereo.capture();  // Right's counter restarted at 1.
  EXPECT_EQ(pair.right.frame_id, 1u);
  EXPECT_NO_THROW(stereo.capture());
}

// The laser is off after every way out of a measurement cycle.
class MeasurementCycle : public ::testing::Test {
 protected:
  ScriptedCamera left{"L"}, right{"R"};
  RecordingLaser laser{"test"};
};

TEST_F(MeasurementCycle, NormalCycleSwitchesOnOnceAndEndsOff) {
  StereoCapture stereo(left, right, {});
  const MeasurementFrames frames = capture_measurement(stereo, laser);
  EXPECT_EQ(laser.state(), LaserState::kOff);
  const auto events = laser.events();
  ASSERT_EQ(events.size(), 3u);  // on, off between the pairs, the guard's off.
  EXPECT_EQ(events[0].state, LaserState::kOn);
  EXPECT_EQ(events[1].state, LaserState::kOff);
  EXPECT_EQ(events[2].state, LaserState::kOff);
  EXPECT_EQ(frames.dark.left.frame_id, frames.lit.left.frame_id + 1);
}

TEST_F(MeasurementCycle, LitPairFailureLeavesLaserOff) {
  StereoCapture stereo(left, right, {});
  right.script = {ScriptedCamera::Action::kIncomplete};
  EXPECT_THROW(capture_measurement(stereo, laser), DeviceError);
  EXPECT_EQ(laser.state(), LaserState::kOff);
  EXPECT_EQ(laser.events().back().state, LaserState::kOff);
}

TEST_F(MeasurementCycle, DarkPairFailureLeavesLaserOff) {
  StereoCapture stereo(left, right, {});
  left.script = {ScriptedCamera::Action::kDeliver, ScriptedCamera::Action::kMissTrigger};
  EXPECT_THROW(capture_measurement(stereo, laser), DeviceError);
  EXPECT_EQ(laser.state(), LaserState::kOff);
}

TEST_F(MeasurementCycle, DisconnectLeavesLaserOff) {
  StereoCapture stereo(left, right, {});
  left.gone = true;
  EXPECT_THROW(capture_measurement(stereo, laser), DeviceError);
  EXPECT_EQ(laser.state(), LaserState::kOff);
  EXPECT_EQ(laser.events().front().state, LaserState::kOn);
}

TEST_F(MeasurementCycle, FailedSwitchOffBetweenPairsIsRetriedByTheGuard) {
  StereoCapture stereo(left, right, {});
  laser.fail_next_off(DeviceError(ErrorKind::kIo, "laser", "ioctl failed"));
  EXPECT_THROW(capture_measurement(stereo, laser), DeviceError);
  EXPECT_EQ(laser.state(), LaserState::kOff);  // The guard's second off went through.
}

TEST_F(MeasurementCycle, FailedSwitchOnStillEndsOff) {
  StereoCapture stereo(left, right, {});
  laser.fail_next_on(DeviceError(ErrorKind::kIo, "laser", "line busy"));
  EXPECT_THROW(capture_measurement(stereo, laser), DeviceError);
  EXPECT_EQ(laser.state(), LaserState::kOff);
  EXPECT_EQ(left.triggers, 0);  // No lit pair without the laser.
}

TEST_F(MeasurementCycle, OnTimeIsBoundedByTheCycle) {
  StereoCapture stereo(left, right, {});
  for (int i = 0; i < 10; ++i) capture_measurement(stereo, laser);
  EXPECT_EQ(laser.state(), LaserState::kOff);
  EXPECT_LT(laser.on_time(), milliseconds(100));
}

}  // namespace
}  // namespace station::drivers

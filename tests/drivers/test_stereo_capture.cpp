// StereoCapture and the measurement cycle against scripted test-double cameras.
#include "drivers/stereo_capture.h"

#include <chrono>
#include <deque>
#include <functional>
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
  // (camera never sends it), or send an incomplete one. kLate exposes and stamps the frame at
  // its trigger but delivers it only when the next trigger comes, after that trigger's frame
  // was asked for: a straggler that completes after its grab timed out.
  enum class Action { kDeliver, kMissTrigger, kIncomplete, kDuplicate, kSkipId, kLate };
  std::deque<Action> script;
  static constexpr std::int64_t kTickNs = 40'000'000;  // Camera clock step per trigger.
  std::int64_t late_ns = 0;
  std::int64_t clock_ns = 1'000'000'000;
  int triggers = 0;
  bool gone = false;
  std::function<void()> on_trigger_hook;  // Called at each trigger, before its frame is made.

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
    if (on_trigger_hook) on_trigger_hook();
    clock_ns += kTickNs;
    // A straggler lands just as the host triggers again, after any drain.
    for (Frame& late : held_) queue_.push_back(std::move(late));
    held_.clear();
    const Action action = script.empty() ? Action::kDeliver : script.front();
    if (!script.empty()) script.pop_front();
    if (action == Action::kMissTrigger) return;
    Frame f;
    if (action == Action::kSkipId) ++next_id_;  // The camera lost a frame of its own.
    f.frame_id = next_id_++;
    f.host_timestamp_ns = clock_ns + late_ns;
    f.camera_timestamp_ns = f.host_timestamp_ns;
    if (action != Action::kIncomplete) f.image = cv::Mat(3, 4, CV_8UC1, cv::Scalar(7));
    if (action == Action::kLate) {
      held_.push_back(f);
      return;
    }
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
  std::deque<Frame> held_;  // kLate frames, delivered at the next trigger.
};

// The host clock the scripted cameras stamp on, as StereoCapture reads it before a trigger: the
// cameras stamp a trigger's frames half a tick after it, so a frame of the trigger before is
// half a tick older than the trigger. Both cameras tick once per trigger, so the left one's
// clock serves for both.
StereoCaptureConfig on_script_clock(const ScriptedCamera& left, StereoCaptureConfig config = {}) {
  config.host_clock_ns = [&left] { return left.clock_ns + ScriptedCamera::kTickNs / 2; };
  return config;
}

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
  StereoCapture stereo(left, right, on_script_clock(left));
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
  StereoCapture stereo(left, right, on_script_clock(left));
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

TEST(StereoCapture, ExtraFrameIsDiscardedAsStaleThenDesyncAndNextPairIsClean) {
  ScriptedCamera left("L"), right("R");
  StereoCapture stereo(left, right, on_script_clock(left));
  stereo.capture();
  right.script = {ScriptedCamera::Action::kDuplicate};  // A spurious extra frame on the right.
  stereo.capture();  // Takes right's first of the two: still matched.
  EXPECT_EQ(stereo.statistics().stale_frames, 0u);
  try {
    // The extra frame (id 3) is stamped one trigger before this one: discarded. Right's next
    // frame (id 4) is of this trigger, but its counter has moved one on.
    stereo.capture();
    FAIL() << "a mismatched pair was delivered";
  } catch (const DeviceError& e) {
    EXPECT_EQ(e.kind(), ErrorKind::kDesync);
    EXPECT_NE(std::string(e.what()).find("frame ids 3 and 4 are 1 apart instead of 0"),
              std::string::npos)
        << e.what();
  }
  EXPECT_EQ(stereo.statistics().stale_frames, 1u);
  EXPECT_EQ(stereo.statistics().desyncs, 1u);
  const StereoPair pair = stereo.capture();
  EXPECT_EQ(pair.right.frame_id - pair.left.frame_id, 1u);  // New offset learnt after resync.
  EXPECT_EQ(pair.skew_ns, 0);
  EXPECT_NO_THROW(stereo.capture());
  EXPECT_EQ(stereo.statistics().stale_frames, 1u);
}

// A frame that misses its grab's timeout and completes later keeps its old stamp. With a skew
// limit longer than the trigger period (here 50 ms, triggers 40 ms apart) neither the skew nor
// the frame-id check (re-learnt after the timeout's resync) would catch it paired with the next
// trigger's frame of the other camera: only its stamp being older than the trigger does. Both
// sides, since a late left frame leaves the right one queued and a late right one does not.
TEST(StereoCapture, LateFrameAfterTimeoutIsNeverPaired) {
  for (const bool late_left : {false, true}) {
    SCOPED_TRACE(late_left ? "left frame late" : "right frame late");
    ScriptedCamera left("L"), right("R");
    ScriptedCamera& late = late_left ? left : right;
    StereoCaptureConfig config;
    config.max_skew = milliseconds(50);
    StereoCapture stereo(left, right, on_script_clock(left, config));
    stereo.capture();                               // Ids 1 and 1.
    late.script = {ScriptedCamera::Action::kLate};  // Its frame 2 comes after the timeout.
    try {
      stereo.capture();
      FAIL() << "a pair was delivered for the trigger whose frame is late";
    } catch (const DeviceError& e) {
      EXPECT_EQ(e.kind(), ErrorKind::kTimeout) << e.what();
    }
    // Frame 2 arrives as trigger 3 goes out, ahead of frame 3: discarded, frame 3 paired.
    for (std::uint64_t id = 3; id <= 6; ++id) {
      const StereoPair pair = stereo.capture();
      EXPECT_EQ(pair.left.frame_id, id);
      EXPECT_EQ(pair.right.frame_id, id);
      EXPECT_EQ(pair.skew_ns, 0);
    }
    EXPECT_EQ(stereo.statistics().stale_frames, 1u);
    EXPECT_EQ(stereo.statistics().desyncs, 0u);
    EXPECT_EQ(stereo.statistics().pairs, 5u);
    EXPECT_EQ(stereo.statistics().failed_pairs, 1u);
  }
}

// Only frames the straggler camera sends count; with nothing of this trigger behind the stale
// frame, the call times out (here at once: the scripted camera's queue is empty) and says why.
TEST(StereoCapture, OnlyStaleFramesIsTimeoutNamingThem) {
  ScriptedCamera left("L"), right("R");
  StereoCaptureConfig config;
  config.max_skew = milliseconds(50);
  StereoCapture stereo(left, right, on_script_clock(left, config));
  stereo.capture();
  right.script = {ScriptedCamera::Action::kLate, ScriptedCamera::Action::kMissTrigger};
  EXPECT_THROW(stereo.capture(), DeviceError);  // Frame 2 late: timeout.
  try {
    stereo.capture();  // Frame 2 arrives, stale; the camera misses trigger 3.
    FAIL() << "a pair with the stale frame was delivered";
  } catch (const DeviceError& e) {
    EXPECT_EQ(e.kind(), ErrorKind::kTimeout) << e.what();
  }
  EXPECT_EQ(stereo.statistics().stale_frames, 1u);
  const StereoPair pair = stereo.capture();  // Right's counter is at 3 for trigger 4.
  EXPECT_EQ(pair.left.frame_id, 4u);
  EXPECT_EQ(pair.right.frame_id, 3u);
}

// The allowance: a frame stamped a little before the trigger (clock conversion) is kept, one
// stamped more than that before it is not.
TEST(StereoCapture, StaleAllowanceBoundary) {
  ScriptedCamera left("L"), right("R");
  StereoCaptureConfig config;
  config.stale_allowance = milliseconds(1);
  config.max_skew = milliseconds(30);  // Lets the skews below through.
  StereoCapture stereo(left, right, on_script_clock(left, config));
  // Frames are stamped half a tick after the trigger; this puts right's 0.9 ms before it.
  constexpr std::int64_t kToTrigger = -ScriptedCamera::kTickNs / 2;
  right.late_ns = kToTrigger - 900'000;
  EXPECT_EQ(stereo.capture().skew_ns, kToTrigger - 900'000);
  EXPECT_EQ(stereo.statistics().stale_frames, 0u);
  right.late_ns = kToTrigger - 1'100'000;  // 1.1 ms before: stale, and nothing else comes.
  EXPECT_THROW(stereo.capture(), DeviceError);
  EXPECT_EQ(stereo.statistics().stale_frames, 1u);
}

TEST(StereoCapture, FrameIdSlipIsDesync) {
  ScriptedCamera left("L", 10), right("R", 20);
  StereoCapture stereo(left, right, on_script_clock(left));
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
  StereoCapture stereo(left, right, on_script_clock(left, config));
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

// The limit's edge, on constructed stamps (no host timing involved): a skew of exactly max_skew
// is accepted, one nanosecond more is a desync, either way round, and the pairing recovers. The
// tests that stream from real or simulated cameras allow skews far above this check's subject,
// so this is where it is tested.
TEST(StereoCapture, SkewLimitIsInclusiveAndSymmetric) {
  ScriptedCamera left("L"), right("R");
  StereoCaptureConfig config;
  config.max_skew = milliseconds(10);
  StereoCapture stereo(left, right, on_script_clock(left, config));
  right.late_ns = 10'000'000;
  EXPECT_EQ(stereo.capture().skew_ns, 10'000'000);
  right.late_ns = 10'000'001;
  EXPECT_THROW(stereo.capture(), DeviceError);
  right.late_ns = 0;
  left.late_ns = 10'000'001;  // The left frame late: a negative skew.
  try {
    stereo.capture();
    FAIL() << "-10.000001 ms skew accepted with a 10 ms limit";
  } catch (const DeviceError& e) {
    EXPECT_EQ(e.kind(), ErrorKind::kDesync);
    EXPECT_NE(std::string(e.what()).find("-10000 us"), std::string::npos) << e.what();
  }
  left.late_ns = 10'000'000;
  EXPECT_EQ(stereo.capture().skew_ns, -10'000'000);
  EXPECT_EQ(stereo.statistics().desyncs, 2u);
  EXPECT_EQ(stereo.statistics().worst_skew_ns, 10'000'000);
}

TEST(StereoCapture, HardwareTriggerPulsesOncePerPair) {
  ScriptedCamera left("L"), right("R");
  WiredTriggerOutput output(left, right);
  StereoCaptureConfig config;
  config.trigger = StereoTrigger::kHardware;
  config.trigger_output = &output;
  config.pulse_width = std::chrono::microseconds(50);
  StereoCapture stereo(left, right, on_script_clock(left, config));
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
    StereoCapture stereo(left, right, on_script_clock(left, config));
    FAIL();
  } catch (const DeviceError& e) {
    EXPECT_EQ(e.kind(), ErrorKind::kConfig);
  }
}

TEST(StereoCapture, DisconnectedCameraFailsFastAndReconnects) {
  ScriptedCamera left("L"), right("R");
  StereoCapture stereo(left, right, on_script_clock(left));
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
  StereoCapture stereo(left, right, on_script_clock(left));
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
  StereoCapture stereo(left, right, on_script_clock(left));
  right.script = {ScriptedCamera::Action::kIncomplete};
  EXPECT_THROW(capture_measurement(stereo, laser), DeviceError);
  EXPECT_EQ(laser.state(), LaserState::kOff);
  EXPECT_EQ(laser.events().back().state, LaserState::kOff);
}

TEST_F(MeasurementCycle, DarkPairFailureLeavesLaserOff) {
  StereoCapture stereo(left, right, on_script_clock(left));
  left.script = {ScriptedCamera::Action::kDeliver, ScriptedCamera::Action::kMissTrigger};
  EXPECT_THROW(capture_measurement(stereo, laser), DeviceError);
  EXPECT_EQ(laser.state(), LaserState::kOff);
}

TEST_F(MeasurementCycle, DisconnectLeavesLaserOff) {
  StereoCapture stereo(left, right, on_script_clock(left));
  left.gone = true;
  EXPECT_THROW(capture_measurement(stereo, laser), DeviceError);
  EXPECT_EQ(laser.state(), LaserState::kOff);
  EXPECT_EQ(laser.events().front().state, LaserState::kOn);
}

TEST_F(MeasurementCycle, FailedSwitchOffBetweenPairsIsRetriedByTheGuard) {
  StereoCapture stereo(left, right, on_script_clock(left));
  laser.fail_next_off(DeviceError(ErrorKind::kIo, "laser", "ioctl failed"));
  EXPECT_THROW(capture_measurement(stereo, laser), DeviceError);
  EXPECT_EQ(laser.state(), LaserState::kOff);  // The guard's second off went through.
}

TEST_F(MeasurementCycle, FailedSwitchOnStillEndsOff) {
  StereoCapture stereo(left, right, on_script_clock(left));
  laser.fail_next_on(DeviceError(ErrorKind::kIo, "laser", "line busy"));
  EXPECT_THROW(capture_measurement(stereo, laser), DeviceError);
  EXPECT_EQ(laser.state(), LaserState::kOff);
  EXPECT_EQ(left.triggers, 0);  // No lit pair without the laser.
}

// The laser is on only around the lit pair's trigger: each on interval starts before the lit
// trigger and ends before the dark one. Checked on the order of events, not on how long they
// took, so a loaded host cannot change the verdict.
TEST_F(MeasurementCycle, OnTimeIsBoundedByTheCycle) {
  using SteadyClock = std::chrono::steady_clock;
  struct Trigger {
    LaserState laser;
    SteadyClock::time_point at;
  };
  std::vector<Trigger> triggers;
  left.on_trigger_hook = [&] { triggers.push_back({laser.state(), SteadyClock::now()}); };
  StereoCapture stereo(left, right, on_script_clock(left));
  constexpr int kCycles = 10;
  const auto t0 = SteadyClock::now();
  for (int i = 0; i < kCycles; ++i) capture_measurement(stereo, laser);
  const auto elapsed = SteadyClock::now() - t0;
  EXPECT_EQ(laser.state(), LaserState::kOff);
  ASSERT_EQ(triggers.size(), 2u * kCycles);
  // The on intervals, from the record.
  std::vector<std::pair<SteadyClock::time_point, SteadyClock::time_point>> lit;
  bool on = false;
  for (const auto& e : laser.events()) {
    if (e.state == LaserState::kOn && !on) {
      lit.push_back({e.time, e.time});
      on = true;
    } else if (e.state == LaserState::kOff && on) {
      lit.back().second = e.time;
      on = false;
    }
  }
  EXPECT_FALSE(on);
  ASSERT_EQ(lit.size(), static_cast<std::size_t>(kCycles));
  for (int k = 0; k < kCycles; ++k) {
    SCOPED_TRACE("cycle " + std::to_string(k));
    const Trigger& lit_trigger = triggers[2 * k];
    const Trigger& dark_trigger = triggers[2 * k + 1];
    EXPECT_EQ(lit_trigger.laser, LaserState::kOn);
    EXPECT_EQ(dark_trigger.laser, LaserState::kOff);
    EXPECT_LE(lit[k].first, lit_trigger.at);
    EXPECT_LE(lit_trigger.at, lit[k].second);
    EXPECT_LE(lit[k].second, dark_trigger.at);
  }
  // So the time on is a part of the cycles' time, however long a loaded host made them.
  EXPECT_LE(laser.on_time(), elapsed);
}

}  // namespace
}  // namespace station::drivers

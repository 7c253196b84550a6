// StereoCapture: one trigger, two frames, checked to belong together; the measurement cycle.
#pragma once

#include <chrono>
#include <cstdint>
#include <functional>
#include <optional>
#include <string>

#include "drivers/camera.h"
#include "drivers/laser.h"
#include "drivers/trigger_output.h"

namespace station::drivers {

enum class StereoTrigger {
  kSoftware,  // software_trigger() on the left camera, then at once on the right one.
  kHardware,  // One pulse on a TriggerOutput wired to both cameras' trigger inputs.
};

// Which timestamps must agree within StereoCaptureConfig::max_skew.
enum class SkewClock {
  kHost,    // Frame::host_timestamp_ns: always comparable, includes transfer jitter.
  kCamera,  // Frame::camera_timestamp_ns: only for cameras with synchronised clocks (PTP).
};

struct StereoCaptureConfig {
  StereoTrigger trigger = StereoTrigger::kSoftware;
  TriggerOutput* trigger_output = nullptr;  // Required for kHardware; not owned.
  std::chrono::microseconds pulse_width{100};
  std::chrono::milliseconds grab_timeout{1000};
  SkewClock skew_clock = SkewClock::kHost;
  // Largest timestamp difference of one pair. The frame-id check catches a whole-frame slip, so
  // this only has to exceed the transfer jitter and stay below the trigger period.
  std::chrono::nanoseconds max_skew = std::chrono::milliseconds(10);
  // A frame whose host timestamp is earlier than the trigger it is grabbed for, by more than
  // this, was exposed for an earlier trigger (a straggler after a timeout, a spurious extra
  // frame): it is discarded and counted in StereoStatistics::stale_frames. The allowance covers
  // the backends' conversion of their stamps onto CLOCK_MONOTONIC; it must stay below the
  // trigger period.
  std::chrono::nanoseconds stale_allowance = std::chrono::milliseconds(1);
  // The host clock the cameras' Frame::host_timestamp_ns are on, read just before each trigger.
  // Empty: CLOCK_MONOTONIC, as every backend stamps. Test doubles with a time line of their own
  // give theirs.
  std::function<std::int64_t()> host_clock_ns;
};

struct StereoPair {
  Frame left;
  Frame right;
  std::int64_t skew_ns = 0;    // right minus left, on the configured clock.
  std::uint64_t sequence = 0;  // Pairs delivered by this StereoCapture, from 0.
};

struct StereoStatistics {
  std::uint64_t pairs = 0;
  std::uint64_t desyncs = 0;
  std::uint64_t resyncs = 0;
  std::uint64_t failed_pairs = 0;  // capture() calls that threw.
  std::int64_t worst_skew_ns = 0;  // Largest |skew| of a delivered pair.
  // Frames stamped before the trigger they were grabbed for, discarded (see
  // StereoCaptureConfig::stale_allowance). Frames thrown away by a resync's drain are not counted.
  std::uint64_t stale_frames = 0;
};

class StereoCapture {
 public:
  // Both cameras must be configured for the matching TriggerMode and started. Not owned.
  StereoCapture(Camera& left, Camera& right, StereoCaptureConfig config);

  // Triggers once and returns the pair of that trigger. A frame stamped before the trigger is
  // an earlier trigger's (a straggler) and is discarded, counted in stale_frames, and the next one
  // taken within grab_timeout. On a mismatch (frame ids out of step with the first pair since
  // the last sync, or timestamps further apart than max_skew) it resyncs and throws
  // DeviceError(kDesync); the next call starts clean. Also throws kTimeout, kDroppedFrame and
  // kDisconnected from the cameras; after those the next call resyncs first.
  StereoPair capture();

  // Drains both cameras and re-arms the pairing: the next pair sets the frame-id offset again.
  void resync();

  // Reconnects whichever camera reported a disconnect (Camera::reconnect), then resyncs.
  void reconnect(std::chrono::milliseconds timeout);

  const StereoStatistics& statistics() const { return statistics_; }
  Camera& left() { return left_; }
  Camera& right() { return right_; }

 private:
  void trigger();
  std::int64_t host_now_ns() const;
  // The camera's first frame stamped no earlier than `trigger_ns` (less the allowance).
  Frame grab_for_trigger(Camera& camera, std::int64_t trigger_ns);
  std::int64_t skew_of(const Frame& left, const Frame& right) const;
  [[noreturn]] void desync(const std::string& why);

  Camera& left_;
  Camera& right_;
  StereoCaptureConfig config_;
  StereoStatistics statistics_;
  // right.frame_id - left.frame_id of the first pair after a sync: stays constant while no
  // camera skips a trigger, whatever each camera's counter started at.
  std::optional<std::int64_t> id_offset_;
  bool needs_resync_ = false;
};

struct MeasurementFrames {
  StereoPair lit;   // Laser on: the stripe.
  StereoPair dark;  // Laser off: background for subtraction, and the calibration target view.
};

struct MeasurementOptions {
  // Wait after switching on before the lit pair: laser driver rise time; 0 for TTL-modulated
  // lasers.
  std::chrono::microseconds laser_settle{0};
};

// Laser on, pair, laser off, pair. The laser is off when this returns or throws, whatever
// failed, through a LaserOffGuard.
MeasurementFrames capture_measurement(StereoCapture& stereo, Laser& laser,
                                      const MeasurementOptions& options = {});

}  // namespace station::drivers

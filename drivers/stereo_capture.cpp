// StereoCapture: triggering, pairing by frame id and timestamp, resync; the measurement cycle.
#include "drivers/stereo_capture.h"

#include <algorithm>
#include <cstdlib>
#include <string>
#include <thread>
#include <utility>

namespace station::drivers {

StereoCapture::StereoCapture(Camera& left, Camera& right, StereoCaptureConfig config)
    : left_(left), right_(right), config_(config) {
  if (config_.trigger == StereoTrigger::kHardware && config_.trigger_output == nullptr) {
    throw DeviceError(ErrorKind::kConfig, "stereo",
                      "hardware trigger selected but no trigger output configured "
                      "(give the GPIO line that drives both cameras' trigger inputs)");
  }
}

void StereoCapture::trigger() {
  if (config_.trigger == StereoTrigger::kHardware) {
    config_.trigger_output->pulse(config_.pulse_width);
  } else {
    // Back to back so that the two exposures start as close together as the link allows.
    left_.software_trigger();
    right_.software_trigger();
  }
}

std::int64_t StereoCapture::host_now_ns() const {
  return config_.host_clock_ns ? config_.host_clock_ns() : monotonic_ns();
}

Frame StereoCapture::grab_for_trigger(Camera& camera, std::int64_t trigger_ns) {
  using Clock = std::chrono::steady_clock;
  const auto deadline = Clock::now() + config_.grab_timeout;
  const std::int64_t earliest_ns = trigger_ns - config_.stale_allowance.count();
  std::uint64_t stale = 0;
  for (;;) {
    const auto remaining = std::chrono::ceil<std::chrono::milliseconds>(deadline - Clock::now());
    if (stale > 0 && remaining.count() <= 0) {
      throw DeviceError(ErrorKind::kTimeout, camera.info().id,
                        "no frame of this trigger within " +
                            std::to_string(config_.grab_timeout.count()) + " ms, only " +
                            std::to_string(stale) +
                            " stamped before it (stale, discarded): check that the camera is "
                            "triggered and that the exposure is shorter than the timeout");
    }
    Frame frame = camera.grab(std::max(remaining, std::chrono::milliseconds(0)));
    // Host stamps are taken when the frame started to arrive, so a frame of an earlier trigger
    // completed late still carries a time before this trigger: never pair it.
    if (frame.host_timestamp_ns >= earliest_ns) return frame;
    ++stale;
    ++statistics_.stale_frames;
  }
}

std::int64_t StereoCapture::skew_of(const Frame& left, const Frame& right) const {
  return config_.skew_clock == SkewClock::kHost
             ? right.host_timestamp_ns - left.host_timestamp_ns
             : right.camera_timestamp_ns - left.camera_timestamp_ns;
}

void StereoCapture::desync(const std::string& why) {
  ++statistics_.desyncs;
  ++statistics_.failed_pairs;
  resync();
  throw DeviceError(ErrorKind::kDesync, left_.info().id + "+" + right_.info().id,
                    "the left and right images are not from the same trigger (" + why +
                        "); resynchronised, the next pair starts clean. If this repeats, check "
                        "that both cameras get every trigger and none is free-running");
}

StereoPair StereoCapture::capture() {
  for (Camera* camera : {&left_, &right_}) {
    if (camera->disconnected()) {
      ++statistics_.failed_pairs;
      needs_resync_ = true;
      throw DeviceError(ErrorKind::kDisconnected, camera->info().id,
                        "camera is disconnected; check its cable and power (reconnect pending)");
    }
  }
  if (needs_resync_) resync();

  StereoPair pair;
  try {
    // Read before triggering: every frame of this trigger is stamped after it.
    const std::int64_t trigger_ns = host_now_ns();
    trigger();
    pair.left = grab_for_trigger(left_, trigger_ns);
    pair.right = grab_for_trigger(right_, trigger_ns);
  } catch (const DeviceError&) {
    // The other camera's frame of this trigger may still arrive: clear it before the next pair.
    ++statistics_.failed_pairs;
    needs_resync_ = true;
    throw;
  }

  const auto id_offset = static_cast<std::int64_t>(pair.right.frame_id) -
                         static_cast<std::int64_t>(pair.left.frame_id);
  pair.skew_ns = skew_of(pair.left, pair.right);
  if (std::abs(pair.skew_ns) > config_.max_skew.count()) {
    desync("timestamps " + std::to_string(pair.skew_ns / 1000) + " us apart, limit " +
           std::to_string(config_.max_skew.count() / 1000) + " us");
  }
  if (id_offset_ && *id_offset_ != id_offset) {
    desync("frame ids " + std::to_string(pair.left.frame_id) + " and " +
           std::to_string(pair.right.frame_id) + " are " + std::to_string(id_offset) +
           " apart instead of " + std::to_string(*id_offset_));
  }
  id_offset_ = id_offset;
  pair.sequence = statistics_.pairs++;
  statistics_.worst_skew_ns = std::max(statistics_.worst_skew_ns, std::abs(pair.skew_ns));
  return pair;
}

void StereoCapture::resync() {
  ++statistics_.resyncs;
  // A frame in flight when we drain lands after it; give it one short wait to arrive.
  left_.drain();
  right_.drain();
  std::this_thread::sleep_for(std::chrono::milliseconds(5));
  left_.drain();
  right_.drain();
  id_offset_.reset();
  needs_resync_ = false;
}

void StereoCapture::reconnect(std::chrono::milliseconds timeout) {
  const auto deadline = std::chrono::steady_clock::now() + timeout;
  for (Camera* camera : {&left_, &right_}) {
    if (!camera->disconnected()) continue;
    const auto left_ms = std::chrono::duration_cast<std::chrono::milliseconds>(
        deadline - std::chrono::steady_clock::now());
    camera->reconnect(std::max(left_ms, std::chrono::milliseconds(0)));
  }
  // Counters restart on a reopened camera, so the frame-id offset must be learnt again.
  resync();
}

MeasurementFrames capture_measurement(StereoCapture& stereo, Laser& laser,
                                      const MeasurementOptions& options) {
  LaserOffGuard guard(laser);
  MeasurementFrames frames;
  laser.on();
  if (options.laser_settle.count() > 0) std::this_thread::sleep_for(options.laser_settle);
  frames.lit = stereo.capture();
  laser.off();
  frames.dark = stereo.capture();
  return frames;
}

}  // namespace station::drivers

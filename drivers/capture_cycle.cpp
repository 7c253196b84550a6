// The capture cycle with its recovery: errors a line sees from time to time become values.
#include "drivers/capture_cycle.h"

namespace station::drivers {

CycleResult run_capture_cycle(StereoCapture& stereo, Laser* laser, const CycleOptions& options) {
  CycleResult result;
  try {
    if (laser != nullptr) {
      result.frames = capture_measurement(stereo, *laser, options.measurement);
    } else {
      MeasurementFrames frames;
      frames.lit = stereo.capture();
      frames.dark = stereo.capture();
      result.frames = std::move(frames);
    }
    return result;
  } catch (const DeviceError& e) {
    const ErrorKind kind = e.kind();
    if (kind != ErrorKind::kDisconnected && kind != ErrorKind::kDesync &&
        kind != ErrorKind::kDroppedFrame && kind != ErrorKind::kTimeout) {
      throw;
    }
    result.error_kind = kind;
    result.error = e.what();
  }
  if (result.error_kind == ErrorKind::kDisconnected) {
    try {
      stereo.reconnect(options.reconnect_timeout);
      result.reconnected = true;
    } catch (const DeviceError& e) {
      result.still_disconnected = true;
      result.error += std::string("; reconnecting failed: ") + e.what();
    }
  }
  return result;
}

}  // namespace station::drivers

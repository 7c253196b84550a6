// The capture cycle of a measurement (laser on, pair, laser off, pair) with the recovery a line
// needs: shared by stationd's station loop and station-capture.
#pragma once

#include <chrono>
#include <optional>
#include <string>

#include "drivers/error.h"
#include "drivers/laser.h"
#include "drivers/stereo_capture.h"

namespace station::drivers {

struct CycleOptions {
  MeasurementOptions measurement;
  // How long a disconnected camera is given to come back within one cycle.
  std::chrono::milliseconds reconnect_timeout{5000};
};

// How one cycle ended: the frames, or the error that ended it (as a value, so that a loop can
// count, log and carry on).
struct CycleResult {
  std::optional<MeasurementFrames> frames;
  ErrorKind error_kind = ErrorKind::kIo;  // Meaningful only without frames.
  std::string error;                      // What failed, naming the device; empty with frames.
  // A camera had gone: the cycle reconnected it (reconnected) or could not (still_disconnected;
  // error_kind is kDisconnected and the next cycle tries again).
  bool reconnected = false;
  bool still_disconnected = false;
  bool ok() const { return frames.has_value(); }
};

// Laser on, pair, laser off, pair (without a laser, two pairs). The laser is off when this
// returns or throws. Desyncs, dropped frames and timeouts end the cycle with their kind; a
// disconnect ends it too, after StereoCapture::reconnect within options.reconnect_timeout. Other
// errors (a laser that cannot be driven, a configuration refused) are thrown as DeviceError.
CycleResult run_capture_cycle(StereoCapture& stereo, Laser* laser,
                              const CycleOptions& options = {});

}  // namespace station::drivers

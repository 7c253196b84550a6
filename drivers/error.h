// DeviceError: the one exception type of the drivers, with a kind a program can branch on.
#pragma once

#include <string>
#include <string_view>

#include "core/error.h"

namespace station::drivers {

// What went wrong, coarse enough for a caller to choose a reaction (retry, resync, reconnect,
// give up) without parsing the message.
enum class ErrorKind {
  kTimeout,       // No frame (or no answer) within the time allowed.
  kDisconnected,  // The device went away: cable, power, crash of the camera.
  kDroppedFrame,  // A frame arrived incomplete (missing packets after resends) or was skipped.
  kDesync,        // The two images of a pair do not come from the same trigger.
  kNotFound,      // No device with that id, path, chip or line.
  kConfig,        // The device refused a setting, or the setting makes no sense.
  kBusy,          // Another program controls the device.
  kPermission,    // The OS refused access (udev rules, group membership).
  kUnsupported,   // The backend or device cannot do what was asked.
  kIo,            // Any other transport or system-call failure.
};

std::string_view to_string(ErrorKind kind);

// Thrown by every driver call that fails for a reason outside the program: the message names the
// device and says what a technician can check or change. Its code is ErrorCode::kDevice.
class DeviceError : public Error {
 public:
  DeviceError(ErrorKind kind, std::string device, const std::string& message);

  ErrorKind kind() const { return kind_; }
  // Which device: "aravis:192.168.1.20", "gpiod:gpiochip0:17", ... (empty if none applies).
  const std::string& device() const { return device_; }

 private:
  ErrorKind kind_;
  std::string device_;
};

}  // namespace station::drivers

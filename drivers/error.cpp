// DeviceError: kinds, names and message layout.
#include "drivers/error.h"

#include <utility>

namespace station::drivers {

std::string_view to_string(ErrorKind kind) {
  switch (kind) {
    case ErrorKind::kTimeout:
      return "timeout";
    case ErrorKind::kDisconnected:
      return "disconnected";
    case ErrorKind::kDroppedFrame:
      return "dropped-frame";
    case ErrorKind::kDesync:
      return "desync";
    case ErrorKind::kNotFound:
      return "not-found";
    case ErrorKind::kConfig:
      return "config";
    case ErrorKind::kBusy:
      return "busy";
    case ErrorKind::kPermission:
      return "permission";
    case ErrorKind::kUnsupported:
      return "unsupported";
    case ErrorKind::kIo:
      return "io";
  }
  return "unknown";
}

namespace {
std::string compose(const std::string& device, const std::string& message) {
  return device.empty() ? message : device + ": " + message;
}
}  // namespace

DeviceError::DeviceError(ErrorKind kind, std::string device, const std::string& message)
    : Error(ErrorCode::kDevice, compose(device, message)),
      kind_(kind),
      device_(std::move(device)) {}

}  // namespace station::drivers

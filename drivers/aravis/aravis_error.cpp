// Aravis GError -> DeviceError: which errors mean what on a production line.
#include "drivers/aravis/aravis_error.h"

#include <arv.h>

namespace station::drivers::aravis {
namespace {

struct Mapped {
  ErrorKind kind;
  const char* hint;
};

Mapped map_device_error(int code) {
  switch (code) {
    case ARV_DEVICE_ERROR_NOT_FOUND:
      return {ErrorKind::kNotFound,
              "check the camera's power and cable, that its IP address is in this host's subnet, "
              "and the id (arv-tool-0.8 lists the cameras this host sees)"};
    case ARV_DEVICE_ERROR_TIMEOUT:
    case ARV_DEVICE_ERROR_NOT_CONNECTED:
    case ARV_DEVICE_ERROR_TRANSFER_ERROR:
      return {ErrorKind::kDisconnected,
              "the camera does not answer: check its cable, switch port and power"};
    case ARV_DEVICE_ERROR_NOT_CONTROLLER:
    case ARV_DEVICE_ERROR_PROTOCOL_ERROR_ACCESS_DENIED:
    case ARV_DEVICE_ERROR_PROTOCOL_ERROR_BUSY:
      return {ErrorKind::kBusy,
              "another program controls the camera (arv-viewer, a second stationd): close it; "
              "a crashed controller is released after the camera's heartbeat timeout (a few s)"};
    case ARV_DEVICE_ERROR_FEATURE_NOT_FOUND:
    case ARV_DEVICE_ERROR_WRONG_FEATURE:
    case ARV_DEVICE_ERROR_PROTOCOL_ERROR_NOT_IMPLEMENTED:
      return {ErrorKind::kUnsupported, "this camera model does not offer that setting"};
    case ARV_DEVICE_ERROR_PROTOCOL_ERROR_INVALID_PARAMETER:
    case ARV_DEVICE_ERROR_PROTOCOL_ERROR_INVALID_ADDRESS:
    case ARV_DEVICE_ERROR_PROTOCOL_ERROR_WRITE_PROTECT:
    case ARV_DEVICE_ERROR_INVALID_PARAMETER:
      return {ErrorKind::kConfig,
              "the camera refused the value; stop acquisition before changing it, and check "
              "the camera's limits"};
    case ARV_DEVICE_ERROR_GENICAM_NOT_FOUND:
    case ARV_DEVICE_ERROR_NO_STREAM_CHANNEL:
      return {ErrorKind::kUnsupported,
              "the camera's description file is missing or it has no stream channel: update its "
              "firmware or use another model"};
    default:
      return {ErrorKind::kIo, "check the network link and the camera's event log"};
  }
}

Mapped map_gc_error(int code) {
  switch (code) {
    case ARV_GC_ERROR_OUT_OF_RANGE:
      return {ErrorKind::kConfig, "the value is outside the camera's range"};
    case ARV_GC_ERROR_ENUM_ENTRY_NOT_FOUND:
      return {ErrorKind::kConfig, "the camera does not offer that choice"};
    case ARV_GC_ERROR_NODE_NOT_FOUND:
    case ARV_GC_ERROR_PROPERTY_NOT_DEFINED:
      return {ErrorKind::kUnsupported, "this camera model does not offer that setting"};
    case ARV_GC_ERROR_READ_ONLY:
      return {ErrorKind::kConfig, "the setting is read-only now (stop acquisition first?)"};
    default:
      return {ErrorKind::kConfig, "the camera's description file rejected the value"};
  }
}

}  // namespace

DeviceError to_device_error(const GError* error, const std::string& device,
                            const std::string& action) {
  Mapped mapped{ErrorKind::kIo, "check the network link and the camera"};
  std::string detail = "unknown error";
  if (error != nullptr) {
    detail = error->message != nullptr ? error->message : "no message";
    if (error->domain == ARV_DEVICE_ERROR) {
      mapped = map_device_error(error->code);
    } else if (error->domain == ARV_GC_ERROR) {
      mapped = map_gc_error(error->code);
    } else if (error->domain == G_IO_ERROR && error->code == G_IO_ERROR_PERMISSION_DENIED) {
      mapped = {ErrorKind::kPermission, "the OS refused access to the network or USB device"};
    }
  }
  return DeviceError(mapped.kind, device, action + " failed: " + detail + "; " + mapped.hint);
}

}  // namespace station::drivers::aravis

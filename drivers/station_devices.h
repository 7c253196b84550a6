// The devices of a stereo station opened from their backend specs: the trigger output, the laser,
// both cameras configured and started, and the stereo capture over them, warmed up. stationd
// (daemon/station_devices.cpp) and station-capture (drivers/station_capture_main.cpp) use it.
#pragma once

#include <functional>
#include <memory>
#include <string>

#include "drivers/camera.h"
#include "drivers/error.h"
#include "drivers/laser.h"
#include "drivers/registry.h"
#include "drivers/stereo_capture.h"
#include "drivers/trigger_output.h"

namespace station::drivers {

// The device an opening failure is about.
enum class StationDevice { kTriggerOutput, kLaser, kLeftCamera, kRightCamera };

struct StationDeviceSpecs {
  std::string camera_backend;  // "aravis", "v4l2", "sim", ... (drivers/registry.h)
  std::string left, right;     // the cameras' ids for that backend
  BackendOptions left_options, right_options;
  std::string laser;           // "<backend>[:<args>]"; "" = no laser
  std::string trigger_output;  // "" = software trigger; else the hardware trigger's output spec
  CameraConfig camera;         // both cameras' settings; the trigger mode follows trigger_output
  StereoCaptureConfig stereo;  // the trigger and its output follow trigger_output
  bool laser_off_at_open = false;  // switch the laser off as soon as it is open
  // Pairs taken and thrown away before use: many cameras deliver their first frame after
  // AcquisitionStart late or with old settings. Desyncs and dropped frames among them are ignored.
  int warmup_pairs = 0;
  // Called with a DeviceError from opening one device (for the laser, also from switching it off
  // at open), to throw one that names where the spec came from; if it returns, the error goes on
  // unchanged.
  std::function<void(StationDevice, const DeviceError&)> on_open_error;
};

// Destroyed in reverse order: the capture, the cameras, then the laser (off in its destructor).
struct StationDevices {
  std::unique_ptr<TriggerOutput> trigger_output;
  std::unique_ptr<Laser> laser;
  std::unique_ptr<Camera> left, right;
  std::unique_ptr<StereoCapture> stereo;
};

// Opens in this order: trigger output, laser, left camera, right camera; then configures and
// starts both cameras and takes the warm-up pairs. Throws DeviceError (or what on_open_error
// throws); what was opened before the failure is closed again.
StationDevices open_station_devices(const StationDeviceSpecs& specs);

}  // namespace station::drivers

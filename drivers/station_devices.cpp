// Opening a stereo station's devices from their specs, in one order for every program.
#include "drivers/station_devices.h"

#include <utility>

namespace station::drivers {

namespace {

// Runs open(), handing a DeviceError to the specs' hook before it goes on.
template <typename Open>
void opening(const StationDeviceSpecs& specs, StationDevice which, Open open) {
  try {
    open();
  } catch (const DeviceError& e) {
    if (specs.on_open_error) specs.on_open_error(which, e);
    throw;
  }
}

}  // namespace

StationDevices open_station_devices(const StationDeviceSpecs& specs) {
  StationDevices d;
  CameraConfig camera_config = specs.camera;
  StereoCaptureConfig stereo_config = specs.stereo;
  if (!specs.trigger_output.empty()) {
    opening(specs, StationDevice::kTriggerOutput,
            [&] { d.trigger_output = open_trigger_output(specs.trigger_output); });
    camera_config.trigger = TriggerMode::kHardware;
    stereo_config.trigger = StereoTrigger::kHardware;
    stereo_config.trigger_output = d.trigger_output.get();
  } else {
    camera_config.trigger = TriggerMode::kSoftware;
  }
  // The laser first: if it cannot be driven there is no point in opening cameras.
  if (!specs.laser.empty()) {
    opening(specs, StationDevice::kLaser, [&] {
      d.laser = open_laser(specs.laser);
      if (specs.laser_off_at_open) d.laser->off();
    });
  }
  opening(specs, StationDevice::kLeftCamera,
          [&] { d.left = open_camera(specs.camera_backend, specs.left, specs.left_options); });
  opening(specs, StationDevice::kRightCamera,
          [&] { d.right = open_camera(specs.camera_backend, specs.right, specs.right_options); });
  for (Camera* camera : {d.left.get(), d.right.get()}) {
    camera->configure(camera_config);
    camera->start();
  }
  d.stereo = std::make_unique<StereoCapture>(*d.left, *d.right, stereo_config);
  for (int i = 0; i < specs.warmup_pairs; ++i) {
    try {
      d.stereo->capture();
    } catch (const DeviceError& e) {
      if (e.kind() != ErrorKind::kDesync && e.kind() != ErrorKind::kDroppedFrame) throw;
    }
  }
  return d;
}

}  // namespace station::drivers

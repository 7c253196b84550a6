// The station's devices, opened from the [cameras] and [laser] sections and reconnected, and
// the calibration file that goes with the cameras.
#include <chrono>
#include <cstdio>
#include <exception>
#include <filesystem>
#include <optional>
#include <string>
#include <utility>

#include "calib/calib_file.h"
#include "daemon/log.h"
#include "daemon/station.h"
#include "daemon/station_util.h"
#include "drivers/error.h"
#include "drivers/station_devices.h"

namespace station::daemon {

namespace {

using Clock = std::chrono::steady_clock;

constexpr auto kDeviceRetry = std::chrono::seconds(2);

// A laser that could not be opened (or switched off at its opening): fault 4, whatever the
// kind of its error, which would otherwise read as a camera's (kIo is camera-disconnected).
class LaserOpenError : public drivers::DeviceError {
 public:
  using drivers::DeviceError::DeviceError;
};

// The fault of a failure to open the devices: the laser's, a DeviceError's by its kind, any
// other error one of configuration.
FaultCode opening_fault(const std::exception& e) {
  if (dynamic_cast<const LaserOpenError*>(&e)) return FaultCode::kLaser;
  if (const auto* device = dynamic_cast<const drivers::DeviceError*>(&e)) {
    return detail::fault_of(device->kind());
  }
  return FaultCode::kConfiguration;
}

// The camera options the config gives, with the [sim] section for the sim backend.
drivers::BackendOptions camera_options(const Config& c, bool left) {
  drivers::BackendOptions o;
  if (c.cameras.backend == "sim") {
    // Every digit of a double, so the sim backend reads back the configured value.
    const auto number = [](double v) {
      char text[64];
      std::snprintf(text, sizeof text, "%.17g", v);
      return std::string(text);
    };
    o["diameter_mm"] = number(c.sim.diameter_mm);
    o["laser_tilt_deg"] = number(c.sim.laser_tilt_deg);
    o["noise_scale"] = number(c.sim.noise_scale);
    if (c.sim.speckle) o["speckle"] = number(*c.sim.speckle);
    o["seed"] = std::to_string(c.sim.seed);
    o["speckle_pool"] = std::to_string(c.sim.speckle_pool);
    if (!c.sim.rig.empty()) o["rig"] = c.sim.rig;
  }
  for (const auto& [k, v] : c.cameras.options) o[k] = v;
  for (const auto& [k, v] : left ? c.cameras.left_options : c.cameras.right_options) o[k] = v;
  return o;
}

}  // namespace

namespace detail {

FaultCode fault_of(drivers::ErrorKind kind) {
  switch (kind) {
    case drivers::ErrorKind::kTimeout:
      return FaultCode::kCameraTimeout;
    case drivers::ErrorKind::kDesync:
    case drivers::ErrorKind::kDroppedFrame:
      return FaultCode::kCaptureDesync;
    case drivers::ErrorKind::kConfig:
    case drivers::ErrorKind::kPermission:
    case drivers::ErrorKind::kUnsupported:
    case drivers::ErrorKind::kBusy:
      return FaultCode::kConfiguration;
    case drivers::ErrorKind::kDisconnected:
    case drivers::ErrorKind::kNotFound:
    case drivers::ErrorKind::kIo:
      return FaultCode::kCameraDisconnected;
  }
  return FaultCode::kInternal;
}

}  // namespace detail

void Station::open_devices() {
  const CamerasConfig& c = config_.cameras;
  drivers::StationDeviceSpecs specs;
  specs.camera_backend = c.backend;
  specs.left = c.left;
  specs.right = c.right;
  specs.left_options = camera_options(config_, true);
  specs.right_options = camera_options(config_, false);
  specs.laser = config_.laser.spec;
  specs.laser_off_at_open = true;
  if (c.trigger == "hardware") specs.trigger_output = c.trigger_output;
  specs.camera.pixel_format = drivers::parse_pixel_format(c.pixel_format);
  specs.camera.exposure_us = c.exposure_us;
  specs.camera.gain_db = c.gain_db;
  specs.stereo.grab_timeout = std::chrono::milliseconds(c.grab_timeout_ms);
  specs.stereo.max_skew = std::chrono::microseconds(c.max_skew_us);
  specs.warmup_pairs = c.warmup_pairs;
  specs.on_open_error = [this](drivers::StationDevice which, const drivers::DeviceError& e) {
    if (which != drivers::StationDevice::kLaser) return;
    throw LaserOpenError(drivers::ErrorKind::kIo, e.device(),
                         std::string("laser ") + config_.laser.spec + ": " + e.what());
  };
  auto d = std::make_unique<Devices>(drivers::open_station_devices(specs));
  const cv::Size size = d->left->frame_size();
  pipeline_->prepare(size, drivers::cv_type(specs.camera.pixel_format));
  log(Priority::kInfo, "cameras " + d->left->info().id + " and " + d->right->info().id + " (" +
                           c.backend + ", " + std::to_string(size.width) + "x" +
                           std::to_string(size.height) + ", " + c.pixel_format + "), laser " +
                           d->laser->description());
  devices_ = std::move(d);
}

void Station::close_devices() {
  if (!devices_) return;
  if (devices_->laser) {
    try {
      devices_->laser->off();
    } catch (const std::exception& e) {
      log(Priority::kErr, std::string("laser off failed: ") + e.what());
    }
  }
  for (drivers::Camera* camera : {devices_->left.get(), devices_->right.get()}) {
    if (!camera) continue;
    try {
      camera->stop();
    } catch (const std::exception&) {
      // Stopping a camera that has gone is not an error worth more than the fault already logged.
    }
  }
  devices_.reset();
}

void Station::load_calibration_file() {
  std::optional<calib::Camera> left, right;
  MeasureCalibration extra;
  std::string created, problem;
  const std::string& path = config_.calibration.file;
  std::error_code ec;
  if (!std::filesystem::exists(path, ec)) {
    problem = "no calibration at " + path + ": run stationctl calibrate";
  } else {
    try {
      const calib::CalibrationData data = calib::load_calibration(path);
      const calib::CameraRecord* l = data.find("left");
      const calib::CameraRecord* r = data.find("right");
      if (!l || !r) {
        problem = path + " holds no 'left' and 'right' cameras: run stationctl calibrate";
      } else if (devices_ && (l->camera.image_size.width != devices_->left->frame_size().width ||
                              l->camera.image_size.height != devices_->left->frame_size().height)) {
        problem = path + " is for " + std::to_string(l->camera.image_size.width) + "x" +
                  std::to_string(l->camera.image_size.height) + " images but the cameras give " +
                  std::to_string(devices_->left->frame_size().width) + "x" +
                  std::to_string(devices_->left->frame_size().height) +
                  ": recalibrate with stationctl calibrate";
      } else {
        left = l->camera;
        right = r->camera;
        extra.frame = data.world_frame;
        extra.laser_plane = data.laser_plane;
        extra.left_covariance = l->covariance;
        extra.right_covariance = r->covariance;
        created = data.created;
      }
    } catch (const std::exception& e) {
      problem = e.what();  // The loader's message says what to do.
    }
  }
  if (problem.empty()) {
    try {
      detail::pipeline_options(config_.measure, config_.cameras, extra);  // what it refuses
    } catch (const std::exception& e) {
      problem = path + ": " + e.what() + "; recalibrate with stationctl calibrate";
      left.reset();
      right.reset();
      extra = {};
    }
  }
  {
    std::lock_guard lock(mutex_);
    left_camera_ = std::move(left);
    right_camera_ = std::move(right);
    calibration_created_ = created;
    calibration_problem_ = problem;
  }
  // The pipeline holds what it takes from the file (the frame the configured axis is mirrored
  // into, the laser plane, the covariances): made again for each file loaded.
  measure_calibration_ = extra;
  apply_measure_config();
  if (problem.empty()) {
    log(Priority::kInfo,
        "calibration " + path + " (created " + created + ")" +
            (extra.laser_plane ? ", with the laser plane" : "") +
            (extra.left_covariance && extra.right_covariance ? ", with the cameras' covariances"
                                                             : ""));
    if (config_.measure.one_camera && !extra.laser_plane) {
      log(Priority::kWarning,
          "measure.one_camera is on but " + path +
              " has no laser plane, so a profile that one camera does not see stays invalid: "
              "calibrate the plane with stationctl calibrate --laser (docs/calibration.md)");
    }
  } else {
    log(Priority::kWarning, "not calibrated: " + problem);
  }
}

// Opens the devices if they are not, reconnects a camera that went, and decides the state.
void Station::check_devices() {
  const auto now = Clock::now();
  if (!devices_) {
    if (now < next_device_retry_) return;
    next_device_retry_ = now + kDeviceRetry;
    try {
      open_devices();
    } catch (const std::exception& e) {
      close_devices();
      set_fault(opening_fault(e), e.what());
      return;
    }
    load_calibration_file();
    consecutive_capture_failures_ = 0;
    clear_fault();
    return;
  }
  const bool gone = devices_->left->disconnected() || devices_->right->disconnected();
  if (gone) {
    if (state_ != StationState::kFault || fault_ != FaultCode::kCameraDisconnected) {
      set_fault(FaultCode::kCameraDisconnected,
                std::string("camera ") +
                    (devices_->left->disconnected() ? devices_->left->info().id
                                                    : devices_->right->info().id) +
                    " disconnected; reconnecting");
    }
    if (now < next_device_retry_) return;
    next_device_retry_ = now + std::chrono::milliseconds(500);
    try {
      devices_->stereo->reconnect(std::chrono::milliseconds(200));
      log(Priority::kNotice, "cameras reconnected");
      consecutive_capture_failures_ = 0;
      clear_fault();
    } catch (const std::exception&) {
      // Still gone; the fault stays and the next tick tries again.
    }
  }
}

}  // namespace station::daemon

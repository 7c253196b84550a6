// SimCameraDevice: configuration, the exposing worker thread, grabbing, disconnects and
// reconnects.
#include "sim/sim_camera.h"

#include <algorithm>
#include <cmath>
#include <cstdint>
#include <thread>

#include "sim/error.h"
#include "sim/seed.h"

namespace station::sim {
namespace {

using drivers::DeviceError;
using drivers::ErrorKind;

}  // namespace

SimCameraDevice::SimCameraDevice(std::string id, SimCameraOptions options, SimWiring wiring,
                                 std::shared_ptr<const ViewPool> pool, ViewRenderer render)
    : id_(std::move(id)),
      options_(std::move(options)),
      wiring_(std::move(wiring)),
      own_pool_(std::move(pool)),
      render_(render ? std::move(render) : ViewRenderer(render_pool)),
      faults_(options_.faults) {
  CV_Assert(own_pool_ && !own_pool_->views.empty() && !own_pool_->views.front().ambient.empty());
  if (!wiring_.light) wiring_.light = std::make_shared<LaserLight>();
  if (!wiring_.trigger_line) wiring_.trigger_line = std::make_shared<TriggerLine>();
  if (!wiring_.scenes) wiring_.scenes = std::make_shared<SceneSwitch>();
  if (options_.serial.empty())
    options_.serial = options_.camera == "left" ? "SIM-LEFT" : "SIM-RIGHT";
  pools_[options_.scene.scene] = own_pool_;
  epoch_ns_ = now_ns();
  apply(config_);
  scene_handle_ = wiring_.scenes->connect(device_name(), [this](SceneKind scene) { views(scene); });
  try {
    // A station that already shows another scene: ready for it now, as its other cameras are.
    if (const auto shown = wiring_.scenes->shown()) views(*shown);
  } catch (const std::exception& e) {
    wiring_.scenes->disconnect(scene_handle_);
    throw DeviceError(ErrorKind::kConfig, device_name(),
                      std::string("cannot show the scene its station shows: ") + e.what());
  }
}

SimCameraDevice::~SimCameraDevice() {
  // First, so that no preparation for a scene runs on a camera that is going.
  wiring_.scenes->disconnect(scene_handle_);
  stop();
}

std::int64_t SimCameraDevice::now_ns() { return drivers::monotonic_ns(); }

drivers::CameraInfo SimCameraDevice::info() const {
  drivers::CameraInfo info;
  info.backend = "sim";
  info.id = id_;
  info.vendor = "stationd";
  info.model = "sim " + scene_name(options_.scene.scene);
  info.serial = options_.serial;
  info.address = "sim:" + options_.station + "/" + options_.camera;
  return info;
}

std::shared_ptr<const ViewPool> SimCameraDevice::views(SceneKind scene) const {
  std::lock_guard lock(views_mutex_);
  if (const auto it = pools_.find(scene); it != pools_.end()) return it->second;
  SimSceneSpec spec = options_.scene;
  spec.scene = scene;
  auto pool = render_(spec, options_.camera);
  const cv::Size size = own_pool_->views.front().ambient.size();
  if (!pool || pool->views.empty() || pool->views.front().ambient.size() != size) {
    throw SimError("the " + scene_name(scene) + " rendered for " + device_name() +
                   " does not have the camera's " + std::to_string(size.width) + "x" +
                   std::to_string(size.height) + " pixels: was the rig file " +
                   (spec.rig_path.empty() ? std::string("(default)") : spec.rig_path) +
                   " changed since the camera was opened? Reopen the camera");
  }
  pools_[scene] = pool;
  return pool;
}

SceneKind SimCameraDevice::shown_scene() const {
  return wiring_.scenes->shown().value_or(options_.scene.scene);
}

void SimCameraDevice::apply(const drivers::CameraConfig& config) {
  const cv::Size sensor_size = view().ambient.size();
  drivers::Roi roi = config.roi;
  if (roi.full_sensor()) roi = {0, 0, sensor_size.width, sensor_size.height};
  if (roi.x < 0 || roi.y < 0 || roi.x + roi.width > sensor_size.width ||
      roi.y + roi.height > sensor_size.height) {
    throw DeviceError(ErrorKind::kConfig, device_name(),
                      "ROI " + std::to_string(roi.width) + "x" + std::to_string(roi.height) + "+" +
                          std::to_string(roi.x) + "+" + std::to_string(roi.y) +
                          " does not fit the " + std::to_string(sensor_size.width) + "x" +
                          std::to_string(sensor_size.height) + " sensor");
  }
  if (config.exposure_us && !(*config.exposure_us > 0.0 && *config.exposure_us <= 1e7)) {
    throw DeviceError(
        ErrorKind::kConfig, device_name(),
        "exposure " + std::to_string(*config.exposure_us) + " us is outside (0, 10 000 000] us");
  }
  if (config.gain_db && !(*config.gain_db >= 0.0 && *config.gain_db <= 48.0)) {
    throw DeviceError(ErrorKind::kConfig, device_name(),
                      "gain " + std::to_string(*config.gain_db) + " dB is outside [0, 48] dB");
  }
  if (config.trigger == drivers::TriggerMode::kHardware && config.trigger_line != "Line0") {
    throw DeviceError(ErrorKind::kConfig, device_name(),
                      "trigger input '" + config.trigger_line +
                          "' does not exist: the sim camera has one, Line0, wired to the sim "
                          "trigger output");
  }
  auto optics = std::make_shared<Optics>();
  const SensorModel& rig_sensor = view().sensor;
  optics->sensor = rig_sensor;
  optics->pixel_format = config.pixel_format;
  // The frame's bit depth follows the pixel format; the read noise keeps its size in electrons.
  const int bits = config.pixel_format == drivers::PixelFormat::kMono8 ? 8 : 16;
  optics->sensor.bit_depth = bits;
  optics->sensor.read_noise_dn =
      rig_sensor.read_noise_dn * ((1 << bits) - 1) / static_cast<double>(rig_sensor.max_dn());
  if (config.exposure_us) optics->sensor.exposure_us = *config.exposure_us;
  if (config.gain_db) optics->sensor.gain = rig_sensor.gain * std::pow(10.0, *config.gain_db / 20);
  if (config.pixel_format == drivers::PixelFormat::kMono12)
    optics->scale_to_12_bits = 4095.0 / 65535;
  optics->roi = cv::Rect(roi.x, roi.y, roi.width, roi.height);
  // The options' scene is cropped now, another scene's pool when it is first shown.
  auto own = crop(own_pool_, optics->roi);
  std::lock_guard lock(mutex_);
  config_ = config;
  optics_ = std::move(optics);
  scene_optics_.clear();
  scene_optics_[options_.scene.scene] = std::move(own);
}

std::shared_ptr<const SimCameraDevice::SceneOptics> SimCameraDevice::crop(
    std::shared_ptr<const ViewPool> pool, const cv::Rect& roi) {
  auto cropped = std::make_shared<SceneOptics>();
  const RenderedScene& v0 = pool->views.front();
  cropped->radiance_off = v0.ambient(roi);
  if (pool->views.size() == 1) {
    cropped->radiance_on =
        v0.laser.empty() ? cropped->radiance_off : cv::Mat(cropped->radiance_off + v0.laser(roi));
  }
  cropped->pool = std::move(pool);
  return cropped;
}

std::shared_ptr<const SimCameraDevice::SceneOptics> SimCameraDevice::scene_optics(
    const std::shared_ptr<const Optics>& optics, SceneKind scene) const {
  {
    std::lock_guard lock(mutex_);
    if (optics == optics_) {
      if (const auto it = scene_optics_.find(scene); it != scene_optics_.end()) return it->second;
    }
  }
  std::shared_ptr<const ViewPool> pool;
  try {
    pool = views(scene);
  } catch (const std::exception& e) {
    throw DeviceError(ErrorKind::kConfig, device_name(),
                      "cannot show the " + scene_name(scene) + ": " + e.what());
  }
  auto cropped = crop(std::move(pool), optics->roi);
  std::lock_guard lock(mutex_);
  if (optics == optics_) scene_optics_[scene] = cropped;
  return cropped;
}

void SimCameraDevice::configure(const drivers::CameraConfig& config) {
  if (started()) {
    throw DeviceError(ErrorKind::kConfig, device_name(),
                      "configure() while streaming: stop the camera first");
  }
  apply(config);
}

drivers::CameraConfig SimCameraDevice::config() const {
  std::lock_guard lock(mutex_);
  return config_;
}

cv::Size SimCameraDevice::frame_size() const {
  std::lock_guard lock(mutex_);
  return optics_->roi.size();
}

bool SimCameraDevice::started() const {
  std::lock_guard lock(mutex_);
  return started_;
}

void SimCameraDevice::start() {
  drivers::TriggerMode mode;
  std::shared_ptr<const Optics> optics;
  {
    std::lock_guard lock(mutex_);
    if (started_) return;
    optics = optics_;
  }
  // The first exposure in a process costs ten times the next (OpenCV's lazy set-up, fresh pages):
  // paid here, as a camera's start-up, so that the first frame comes as fast as the others.
  // The options' scene is cropped already: no render here.
  expose_frame(*optics, *scene_optics(optics, options_.scene.scene), drivers::LaserState::kOff, 0,
               0, options_.noise_scale);
  {
    std::lock_guard lock(mutex_);
    if (started_) return;
    if (disconnected_) {
      throw DeviceError(ErrorKind::kDisconnected, device_name(),
                        "cannot start: the camera is disconnected (" + disconnect_reason_ +
                            "); reconnect() first");
    }
    started_ = true;
    pending_.clear();
    ready_.clear();
    mode = config_.trigger;
  }
  if (mode == drivers::TriggerMode::kHardware) {
    trigger_handle_ =
        wiring_.trigger_line->connect([this](std::int64_t time_ns) { queue_exposure(time_ns); });
  }
  worker_ = std::jthread([this](std::stop_token stop) { worker(stop); });
}

void SimCameraDevice::stop() {
  // The trigger line first, without our lock: its pulse() calls us under its own lock.
  if (trigger_handle_ != 0) {
    wiring_.trigger_line->disconnect(trigger_handle_);
    trigger_handle_ = 0;
  }
  if (worker_.joinable()) {
    worker_.request_stop();
    worker_.join();
  }
  std::lock_guard lock(mutex_);
  started_ = false;
  pending_.clear();
  ready_.clear();
}

void SimCameraDevice::queue_exposure(std::int64_t trigger_ns) {
  std::lock_guard lock(mutex_);
  if (!started_ || disconnected_) return;
  // The light and the scene as they are at the trigger are what the exposure sees.
  pending_.push_back({trigger_ns, wiring_.light->state(), shown_scene()});
  work_cv_.notify_all();
}

void SimCameraDevice::software_trigger() {
  drivers::TriggerMode mode;
  {
    std::lock_guard lock(mutex_);
    if (disconnected_) {
      throw DeviceError(ErrorKind::kDisconnected, device_name(),
                        "software trigger not delivered: the camera is disconnected (" +
                            disconnect_reason_ + ")");
    }
    mode = config_.trigger;
  }
  // A real camera ignores TriggerSoftware unless its trigger source is Software.
  if (mode == drivers::TriggerMode::kSoftware) queue_exposure(now_ns());
}

cv::Mat SimCameraDevice::expose_frame(const Optics& optics, const SceneOptics& scene,
                                      drivers::LaserState laser, std::uint64_t view,
                                      std::uint64_t seed, double noise_scale) const {
  cv::Mat radiance = scene.radiance_off;
  if (laser == drivers::LaserState::kOn) {
    if (!scene.radiance_on.empty()) {
      radiance = scene.radiance_on;
    } else if (const RenderedScene& v = scene.pool->view(view); !v.laser.empty()) {
      // A Mat, not the expression: assigned to the header, that would write into the ambient.
      radiance = cv::Mat(scene.radiance_off + v.laser(optics.roi));
    }
  }
  cv::Mat image = expose_radiance(radiance, optics.sensor, seed, noise_scale);
  if (optics.scale_to_12_bits > 0.0) image.convertTo(image, CV_16U, optics.scale_to_12_bits);
  return image;
}

cv::Mat SimCameraDevice::noise_free_frame(drivers::LaserState laser, std::uint64_t view) const {
  std::shared_ptr<const Optics> optics;
  {
    std::lock_guard lock(mutex_);
    optics = optics_;
  }
  return expose_frame(*optics, *scene_optics(optics, shown_scene()), laser, view, 0, 0.0);
}

SimCameraDevice::DisconnectCallback SimCameraDevice::go_away(std::chrono::milliseconds down,
                                                             const std::string& why) {
  disconnected_ = true;
  back_at_ns_ = now_ns() + std::chrono::duration_cast<std::chrono::nanoseconds>(down).count();
  disconnect_reason_ = why;
  pending_.clear();
  ready_.clear();
  frame_cv_.notify_all();
  if (callback_fired_ || !callback_) return {};
  callback_fired_ = true;
  return callback_;
}

void SimCameraDevice::fire(const DisconnectCallback& callback, const std::string& why) {
  if (callback) callback(DeviceError(ErrorKind::kDisconnected, device_name(), why));
}

void SimCameraDevice::worker(std::stop_token stop) {
  using Clock = std::chrono::steady_clock;
  drivers::TriggerMode mode;
  {
    std::lock_guard lock(mutex_);
    mode = config_.trigger;
  }
  const auto period = std::chrono::nanoseconds(
      static_cast<std::int64_t>(std::llround(1e9 / options_.frame_rate_hz)));
  auto next_tick = Clock::now();
  std::uint64_t connection = 0;
  while (!stop.stop_requested()) {
    Exposure exposure;
    std::shared_ptr<const Optics> optics;
    std::uint64_t n = 0, frame_id = 0, view = 0;
    std::int64_t epoch_ns = 0;
    bool stall = false, drop = false;
    DisconnectCallback to_fire;
    std::string why;
    {
      std::unique_lock lock(mutex_);
      if (mode == drivers::TriggerMode::kFreeRun) {
        // Falling behind (a loaded host) skips ticks instead of bursting to catch up.
        next_tick = std::max(next_tick + period, Clock::now() - period);
        work_cv_.wait_until(lock, stop, next_tick, [] { return false; });
        if (stop.stop_requested()) return;
        if (disconnected_) continue;
        // The camera's own clock sets the exposure: the tick, not when this thread woke up.
        exposure = {
            std::chrono::duration_cast<std::chrono::nanoseconds>(next_tick.time_since_epoch())
                .count(),
            wiring_.light->state(), shown_scene()};
      } else {
        if (!work_cv_.wait(lock, stop, [&] { return !pending_.empty(); })) return;
        exposure = pending_.front();
        pending_.pop_front();
        if (disconnected_) continue;
      }
      n = ++exposures_;
      if (exposure.laser == drivers::LaserState::kOn) view = laser_exposures_++;
      bool skip_id = false;
      for (auto it = faults_.begin(); it != faults_.end();) {
        if (it->frame != n) {
          ++it;
          continue;
        }
        switch (it->kind) {
          case FaultKind::kDrop:
            drop = true;
            break;
          case FaultKind::kStall:
            stall = true;
            break;
          case FaultKind::kDesync:
            skip_id = true;
            break;
          case FaultKind::kBlind:
            blind_ = true;
            break;
          case FaultKind::kDisconnect:
            why = "injected disconnect at exposure " + std::to_string(n) + ", back after " +
                  std::to_string(it->down.count()) + " ms";
            to_fire = go_away(it->down, why);
            break;
        }
        it = faults_.erase(it);
      }
      if (blind_) exposure.laser = drivers::LaserState::kOff;  // the stripe unseen
      if (!disconnected_) {
        if (skip_id) ++next_frame_id_;
        frame_id = next_frame_id_++;
        optics = optics_;
        epoch_ns = epoch_ns_;
        connection = stats_.reconnects;
      }
    }
    if (!why.empty()) {
      fire(to_fire, why);
      continue;
    }
    if (stall) continue;  // The frame id is spent: a later frame shows the gap.

    drivers::Frame frame;
    frame.pixel_format = optics->pixel_format;
    std::string error;
    if (!drop) {
      try {
        // Rendered here only for a scene that no SceneSwitch preparation rendered before.
        const auto scene = scene_optics(optics, exposure.scene);
        frame.image =
            expose_frame(*optics, *scene, exposure.laser, view,
                         frame_seed(options_.scene.seed, options_.camera, n), options_.noise_scale);
      } catch (const std::exception& e) {
        error = e.what();  // Reported by grab(); a worker thread must not throw.
      }
    }
    const cv::Size size = optics->roi.size();
    const double bytes =
        static_cast<double>(size.area()) * drivers::bytes_per_pixel(frame.pixel_format);
    const auto transfer_ns = options_.link_mbps > 0.0
                                 ? static_cast<std::int64_t>(bytes * 8e3 / options_.link_mbps)
                                 : std::int64_t{0};
    const std::int64_t ready_ns = exposure.trigger_ns +
                                  static_cast<std::int64_t>(optics->sensor.exposure_us * 1e3) +
                                  transfer_ns;
    frame.frame_id = frame_id;
    frame.camera_timestamp_ns = options_.ptp ? exposure.trigger_ns : exposure.trigger_ns - epoch_ns;
    frame.host_timestamp_ns = ready_ns;

    std::unique_lock lock(mutex_);
    // A frame is not there before the exposure and its transfer are over.
    work_cv_.wait_until(lock, stop, Clock::time_point(std::chrono::nanoseconds(ready_ns)),
                        [] { return false; });
    if (stop.stop_requested()) return;
    if (disconnected_ || stats_.reconnects != connection) continue;  // Lost with the link.
    if (static_cast<int>(ready_.size()) >= options_.buffers) {
      ++stats_.underruns;
      continue;
    }
    if (drop || !error.empty()) {
      ++stats_.failed;
    } else {
      ++stats_.completed;
    }
    ready_.push_back({std::move(frame), drop, std::move(error)});
    frame_cv_.notify_all();
  }
}

drivers::Frame SimCameraDevice::grab(std::chrono::milliseconds timeout) {
  std::unique_lock lock(mutex_);
  if (!started_) {
    throw DeviceError(ErrorKind::kConfig, device_name(), "grab() before start(): start it first");
  }
  const bool ready =
      frame_cv_.wait_for(lock, timeout, [&] { return !ready_.empty() || disconnected_; });
  if (disconnected_) {
    throw DeviceError(
        ErrorKind::kDisconnected, device_name(),
        "camera is disconnected (" + disconnect_reason_ + "); reconnect() when it is back");
  }
  if (!ready) {
    ++stats_.timeouts;
    throw DeviceError(ErrorKind::kTimeout, device_name(),
                      "no frame within " + std::to_string(timeout.count()) + " ms (trigger mode " +
                          std::string(to_string(config_.trigger)) +
                          "): check that a trigger was sent and the exposure is shorter than the "
                          "timeout");
  }
  Delivery delivery = std::move(ready_.front());
  ready_.pop_front();
  if (!delivery.error.empty()) {
    throw DeviceError(
        ErrorKind::kConfig, device_name(),
        "frame " + std::to_string(delivery.frame.frame_id) + " was not exposed: " + delivery.error);
  }
  if (delivery.incomplete) {
    throw DeviceError(ErrorKind::kDroppedFrame, device_name(),
                      "frame " + std::to_string(delivery.frame.frame_id) +
                          " arrived incomplete; skip this cycle and watch the failed-frame count");
  }
  return std::move(delivery.frame);
}

int SimCameraDevice::drain() {
  std::lock_guard lock(mutex_);
  const int n = static_cast<int>(ready_.size());
  ready_.clear();
  return n;
}

drivers::CameraStatistics SimCameraDevice::statistics() const {
  std::lock_guard lock(mutex_);
  return stats_;
}

bool SimCameraDevice::disconnected() const {
  std::lock_guard lock(mutex_);
  return disconnected_;
}

void SimCameraDevice::set_disconnect_callback(DisconnectCallback callback) {
  std::lock_guard lock(mutex_);
  callback_ = std::move(callback);
}

void SimCameraDevice::reconnect(std::chrono::milliseconds timeout) {
  using Clock = std::chrono::steady_clock;
  const auto deadline = Clock::now() + timeout;
  auto delay = std::chrono::milliseconds(20);
  for (;;) {
    std::int64_t wait_ns = 0;
    {
      std::lock_guard lock(mutex_);
      if (!disconnected_) return;
      wait_ns = back_at_ns_ - now_ns();
      if (wait_ns <= 0) {
        // Back like a power-cycled camera: counters and clock restart, settings are re-applied.
        disconnected_ = false;
        callback_fired_ = false;
        next_frame_id_ = 1;
        epoch_ns_ = now_ns();
        pending_.clear();
        ready_.clear();
        ++stats_.reconnects;
        return;
      }
    }
    const auto now = Clock::now();
    if (now >= deadline) {
      throw DeviceError(ErrorKind::kDisconnected, device_name(),
                        "still unreachable after trying for " + std::to_string(timeout.count()) +
                            " ms (" + disconnect_reason_ + "); check its cable and power");
    }
    const auto sleep =
        std::min({std::chrono::duration_cast<std::chrono::nanoseconds>(delay),
                  std::chrono::nanoseconds(wait_ns),
                  std::chrono::duration_cast<std::chrono::nanoseconds>(deadline - now)});
    std::this_thread::sleep_for(sleep);
    delay = std::min(delay * 2, std::chrono::milliseconds(1000));
  }
}

void SimCameraDevice::inject(const Fault& fault) {
  std::lock_guard lock(mutex_);
  faults_.push_back(fault);
}

void SimCameraDevice::unplug(std::chrono::milliseconds down) {
  const std::string why = "unplugged for " + std::to_string(down.count()) + " ms";
  DisconnectCallback callback;
  {
    std::lock_guard lock(mutex_);
    callback = go_away(down, why);
  }
  fire(callback, why);
}

std::uint64_t SimCameraDevice::exposures() const {
  std::lock_guard lock(mutex_);
  return exposures_;
}

std::uint64_t SimCameraDevice::laser_exposures() const {
  std::lock_guard lock(mutex_);
  return laser_exposures_;
}

}  // namespace station::sim

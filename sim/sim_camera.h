// SimCameraDevice: a camera of the simulated rig behind drivers::Camera, serving exposures of
// scenes rendered once, with the sim laser's light, trigger modes and injected faults. Its parts
// have headers of their own, included here: the views (sim/sim_views.h), the faults
// (sim/sim_faults.h), the wiring of a station (sim/sim_wiring.h) and the options
// (sim/sim_camera_options.h).
#pragma once

#include <chrono>
#include <condition_variable>
#include <cstdint>
#include <deque>
#include <functional>
#include <map>
#include <memory>
#include <mutex>
#include <stop_token>
#include <string>
#include <thread>
#include <vector>

#include <opencv2/core.hpp>

#include "drivers/camera.h"
#include "sim/render.h"
#include "sim/render_command.h"
#include "sim/sim_camera_options.h"
#include "sim/sim_faults.h"
#include "sim/sim_views.h"
#include "sim/sim_wiring.h"

namespace station::sim {

// Renders a camera's pool of views of a scene (render_pool, or a ViewCache's get).
using ViewRenderer =
    std::function<std::shared_ptr<const ViewPool>(const SimSceneSpec& spec, const std::string&)>;

// A camera of the simulated rig. (Not called SimCamera: that is the rig file's camera, model and
// sensor, in sim/rig_file.h.) Its views are rendered once per scene; every frame is a fresh
// exposure of one (sim/render.h's expose) with the laser's light as it was at the trigger,
// cropped to the ROI, at the configured exposure time, gain and pixel format. A worker thread
// exposes, so that the two cameras of a pair work in parallel as real ones do.
//
// Scenes: the camera shows its station's SceneSwitch scene as it is at the trigger (the scene of
// its own options until the switch is first set). The pool of the options' scene is given at
// construction; another scene's (the target for a calibration) is rendered when the switch
// prepares the camera for it, or at the first exposure that needs it, and kept. A laser-on
// exposure shows view k of the cylinder's pool, k counting the camera's laser-on exposures from
// 0 (faulty ones included: the part moves on whether a frame arrives or not); laser-off
// exposures show the ambient layer, which all views share.
//
// Timing model: the camera clock counts from power-on (open or reconnect; CLOCK_MONOTONIC with
// `ptp`); a frame's host timestamp is its trigger time plus the exposure plus the transfer at
// `link_mbps`, and it is not delivered earlier than that. Frame ids start at 1 and restart at 1
// after a reconnect, as a power-cycled camera's do.
class SimCameraDevice final : public drivers::Camera {
 public:
  // `pool`: the views of options.scene (render_pool(options.scene, options.camera)); `render`
  // renders the other scene's when it is needed.
  SimCameraDevice(std::string id, SimCameraOptions options, SimWiring wiring,
                  std::shared_ptr<const ViewPool> pool, ViewRenderer render = render_pool);
  ~SimCameraDevice() override;

  drivers::CameraInfo info() const override;
  void configure(const drivers::CameraConfig& config) override;
  drivers::CameraConfig config() const override;
  cv::Size frame_size() const override;
  void start() override;
  void stop() override;
  bool started() const override;
  drivers::Frame grab(std::chrono::milliseconds timeout) override;
  int drain() override;
  void software_trigger() override;
  drivers::CameraStatistics statistics() const override;
  bool disconnected() const override;
  void set_disconnect_callback(DisconnectCallback callback) override;
  void reconnect(std::chrono::milliseconds timeout) override;

  // Adds a fault at run time; `fault.frame` counts as in SimCameraOptions::faults (a frame
  // already taken is never reached, so use exposures() + 1 for "the next one").
  void inject(const Fault& fault);
  // The camera vanishes now, for `down`, as if its cable were pulled.
  void unplug(std::chrono::milliseconds down);
  // Exposures taken since open (triggers answered, including faulty ones).
  std::uint64_t exposures() const;
  // Laser-on exposures taken since open: the next one shows view(laser_exposures()) of the pool.
  std::uint64_t laser_exposures() const;

  // View 0 of the options' scene.
  const RenderedScene& view() const { return own_pool_->views.front(); }
  // The pool of `scene`, rendered on first use (SimError if that fails) and kept.
  std::shared_ptr<const ViewPool> views(SceneKind scene) const;
  // The scene an exposure triggered now shows.
  SceneKind shown_scene() const;
  const SimCameraOptions& options() const { return options_; }
  // What a frame shows without noise (noise_scale 0) for the current configuration, with the
  // laser on or off, of the scene shown now, and for the laser on of view `view` of its pool: the
  // reference tests compare frames with.
  cv::Mat noise_free_frame(drivers::LaserState laser, std::uint64_t view = 0) const;

 private:
  struct Exposure {
    std::int64_t trigger_ns = 0;
    drivers::LaserState laser = drivers::LaserState::kOff;
    SceneKind scene = SceneKind::kCylinder;
  };
  struct Delivery {
    drivers::Frame frame;
    bool incomplete = false;
    std::string error;  // Set: the camera could not show its scene; grab() throws kConfig.
  };
  // The configuration turned into what exposing needs; fixed while started.
  struct Optics {
    SensorModel sensor;
    drivers::PixelFormat pixel_format = drivers::PixelFormat::kMono8;
    cv::Rect roi;
    double scale_to_12_bits = 0.0;  // Mono12: 16-bit exposure rescaled; 0 otherwise.
  };
  // A scene's pool inside the ROI of one configuration.
  struct SceneOptics {
    std::shared_ptr<const ViewPool> pool;
    cv::Mat radiance_off;  // Ambient inside the ROI, e-/us.
    // Ambient + laser inside the ROI for a pool of one view, summed once. A larger pool's sum is
    // made per exposure, so that its N laser layers are not held twice.
    cv::Mat radiance_on;
  };

  void apply(const drivers::CameraConfig& config);
  void worker(std::stop_token stop);
  void queue_exposure(std::int64_t trigger_ns);
  static std::shared_ptr<const SceneOptics> crop(std::shared_ptr<const ViewPool> pool,
                                                 const cv::Rect& roi);
  // The pool of `scene` inside the ROI of `optics`; renders the pool if needed (call it without
  // mutex_). Throws DeviceError(kConfig) if the render fails.
  std::shared_ptr<const SceneOptics> scene_optics(const std::shared_ptr<const Optics>& optics,
                                                  SceneKind scene) const;
  cv::Mat expose_frame(const Optics& optics, const SceneOptics& scene, drivers::LaserState laser,
                       std::uint64_t view, std::uint64_t seed, double noise_scale) const;
  // Under mutex_: marks the camera gone and returns the callback to fire (outside the lock).
  DisconnectCallback go_away(std::chrono::milliseconds down, const std::string& why);
  void fire(const DisconnectCallback& callback, const std::string& why);
  std::string device_name() const { return "sim:" + id_; }
  static std::int64_t now_ns();

  std::string id_;
  SimCameraOptions options_;
  SimWiring wiring_;
  std::shared_ptr<const ViewPool> own_pool_;
  ViewRenderer render_;

  // Pools by scene; held while one renders, so that a scene is rendered once. Never taken while
  // holding mutex_.
  mutable std::mutex views_mutex_;
  mutable std::map<SceneKind, std::shared_ptr<const ViewPool>> pools_;

  mutable std::mutex mutex_;
  std::condition_variable_any work_cv_;  // Worker: an exposure is pending, or stop.
  std::condition_variable frame_cv_;     // grab(): a delivery is ready, or a disconnect.
  drivers::CameraConfig config_;
  std::shared_ptr<const Optics> optics_;
  // Per scene for optics_; cleared when the configuration changes.
  mutable std::map<SceneKind, std::shared_ptr<const SceneOptics>> scene_optics_;
  bool started_ = false;
  std::deque<Exposure> pending_;
  std::deque<Delivery> ready_;
  std::vector<Fault> faults_;
  std::uint64_t exposures_ = 0;
  std::uint64_t laser_exposures_ = 0;
  std::uint64_t next_frame_id_ = 1;
  std::int64_t epoch_ns_ = 0;  // Power-on, on CLOCK_MONOTONIC.
  bool disconnected_ = false;
  bool blind_ = false;           // a blind fault fired: laser-on exposures show no stripe
  std::int64_t back_at_ns_ = 0;  // When a disconnected camera answers again.
  std::string disconnect_reason_;
  bool callback_fired_ = false;
  DisconnectCallback callback_;
  drivers::CameraStatistics stats_;
  std::uint64_t trigger_handle_ = 0;
  std::uint64_t scene_handle_ = 0;  // On wiring_.scenes.
  std::jthread worker_;             // Last: stopped and joined before the members it uses go.
};

}  // namespace station::sim

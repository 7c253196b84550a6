// SimCameraDevice: a camera of the simulated rig behind drivers::Camera, serving exposures of
// scenes rendered once, with the sim laser's light, trigger modes and injected faults.
#pragma once

#include <chrono>
#include <condition_variable>
#include <cstdint>
#include <deque>
#include <functional>
#include <list>
#include <map>
#include <memory>
#include <mutex>
#include <optional>
#include <stop_token>
#include <string>
#include <string_view>
#include <thread>
#include <utility>
#include <vector>

#include <opencv2/core.hpp>

#include "calib/target.h"
#include "drivers/camera.h"
#include "drivers/registry.h"
#include "drivers/trigger_output.h"
#include "sim/render.h"
#include "sim/render_command.h"
#include "sim/sim_laser.h"

namespace station::sim {

// What a simulated camera looks at: the rig and the scene, as station-sim render takes them.
struct SimSceneSpec {
  std::string rig_path;  // Empty: default_rig().
  SceneKind scene = SceneKind::kCylinder;
  calib::TargetFeature target = calib::TargetFeature::kDots;  // Target scene.
  double diameter_mm = 101.417;                               // Cylinder scene.
  double laser_tilt_deg = 0.0;                                // Cylinder scene.
  std::optional<double> speckle_contrast;                     // Cylinder; default: the scene's.
  std::uint64_t seed = 1;  // Speckle (scene) and per-frame noise streams derive from it.
  // Cylinder: views of the part with independent speckle (1 to kMaxSpecklePool), which the
  // laser-on exposures cycle through as if the part moved between them; 1 is a static part.
  int speckle_pool = 1;
};

inline constexpr int kMaxSpecklePool = 64;

// One camera's views of a scene: what its k-th laser-on exposure shows is view(k). All views
// share one ambient layer (the same pixels, not copies) and differ in their laser layer's speckle.
struct ViewPool {
  std::vector<RenderedScene> views;  // views[0] is render_view's; at least one.

  const RenderedScene& view(std::uint64_t k) const { return views[k % views.size()]; }
};

// One camera's clean view of the scene (render_clean): the expensive part, a few hundred ms, done
// once per camera and scene. `camera` is "left" or "right". The speckle is seeded as station-sim
// render seeds it, so the same spec gives the same clean layers as its PNG files. Throws SimError
// for a bad rig file or camera name, with the file and the fix.
// spec.speckle_pool is ignored: this is view 0 of render_pool.
std::shared_ptr<const RenderedScene> render_view(const SimSceneSpec& spec,
                                                 const std::string& camera);

// The scene as render_view renders it but without speckle (render_clean of the scene with its
// speckle contrast set to 0): what speckle_views multiplies. Throws as render_view.
std::shared_ptr<const RenderedScene> render_unspeckled(const SimSceneSpec& spec,
                                                       const std::string& camera);

// The pool of spec.speckle_pool views made from `unspeckled` (render_unspeckled of the same spec
// and camera) by multiplying its laser layer with speckle_pattern, seeded
// derive_seed(spec.seed, "speckle/" + camera) for view 0, as render_view seeds it, and
// derive_seed(spec.seed, "speckle/" + camera + "/" + k) for view k >= 1. The geometry is traced
// once for all views; each more costs one speckle pattern (tens of ms) and 4 bytes a pixel. A
// scene without laser or speckle has one view. Throws SimError for a pool size out of range.
std::shared_ptr<const ViewPool> speckle_views(const RenderedScene& unspeckled,
                                              const SimSceneSpec& spec, const std::string& camera);

// render_unspeckled, then speckle_views.
std::shared_ptr<const ViewPool> render_pool(const SimSceneSpec& spec, const std::string& camera);

// Pools already rendered, so that reopening a camera costs an exposure, not a render. A pool is
// keyed by everything that changes it (rig, scene and its parameters, seed, pool size); a pool
// not cached is made from a cached unspeckled render of the same geometry when there is one,
// which costs its speckle patterns instead of a render. Thread-safe; keeps the `capacity` most
// recently used pools and as many unspeckled renders (at 1280 x 1024: 5 MB for the ambient layer
// that a render and its pools share, and 5 MB for each laser layer).
class ViewCache {
 public:
  explicit ViewCache(std::size_t capacity = 4) : capacity_(capacity) {}
  std::shared_ptr<const ViewPool> get(const SimSceneSpec& spec, const std::string& camera);

 private:
  template <typename T>
  using Entries = std::list<std::pair<std::string, std::shared_ptr<const T>>>;  // MRU first.
  template <typename T>
  std::shared_ptr<const T> find(Entries<T>& entries, const std::string& key);
  template <typename T>
  void keep(Entries<T>& entries, const std::string& key, std::shared_ptr<const T> value);

  std::mutex mutex_;
  std::size_t capacity_;
  Entries<ViewPool> pools_;
  Entries<RenderedScene> unspeckled_;
};

// The seed of the n-th exposure (from 1) of `camera` in a run seeded with `seed`: every frame has
// fresh noise, and the same seed gives the same sequence of frames.
std::uint64_t frame_seed(std::uint64_t seed, const std::string& camera, std::uint64_t n);

// Faults a sim camera injects on request, each reported by StereoCapture as its own error kind.
enum class FaultKind {
  kDrop,        // The frame arrives incomplete: grab() throws kDroppedFrame (counted as failed).
  kStall,       // The frame never arrives: grab() runs out of time (kTimeout).
  kDisconnect,  // The camera goes away instead of exposing (kDisconnected, callback fired);
                // reconnect() succeeds once Fault::down has passed.
  kDesync,      // The camera's frame counter skips one id (a frame lost inside the camera):
                // the pair's ids no longer fit (kDesync) until StereoCapture resyncs.
};

std::string_view to_string(FaultKind kind);

struct Fault {
  FaultKind kind = FaultKind::kDrop;
  // Which exposure: the camera's n-th since it was opened, counting from 1 (reconnects do not
  // restart the count; SimCameraDevice::exposures() tells where it stands).
  std::uint64_t frame = 1;
  std::chrono::milliseconds down{0};  // kDisconnect only: how long the camera stays unreachable.
};

// "drop@5,stall@10,disconnect@20:500ms,desync@30": KIND@FRAME, and for disconnect an optional
// ":DURATION" (ms or s, default 0: back as soon as reconnect() is called). A count of frames
// cannot say when a camera comes back, since no frame is taken while it is gone, so the return is
// timed. Throws drivers::DeviceError(kConfig) naming the bad item.
std::vector<Fault> parse_faults(std::string_view text);
std::string to_string(const std::vector<Fault>& faults);

// The hardware trigger line wired to the sim cameras' trigger inputs ("Line0"): each pulse starts
// one exposure on every started camera configured for TriggerMode::kHardware.
class TriggerLine {
 public:
  using Listener = std::function<void(std::int64_t time_ns)>;

  // Returns a handle for disconnect(). Listeners run on the pulsing thread and must be quick.
  std::uint64_t connect(Listener listener);
  void disconnect(std::uint64_t handle);
  // A rising edge at `time_ns` (CLOCK_MONOTONIC).
  void pulse(std::int64_t time_ns);
  std::uint64_t pulses() const;

 private:
  mutable std::mutex mutex_;
  std::map<std::uint64_t, Listener> listeners_;
  std::uint64_t next_handle_ = 1;
  std::uint64_t pulses_ = 0;
};

// A drivers::TriggerOutput that drives a TriggerLine: the cameras trigger on the rising edge,
// and the pulse lasts `width` like a GPIO pulse does.
class SimTriggerOutput final : public drivers::TriggerOutput {
 public:
  SimTriggerOutput(std::shared_ptr<TriggerLine> line, std::string name = "sim");
  void pulse(std::chrono::microseconds width) override;
  std::string description() const override { return "sim:" + name_; }
  const std::shared_ptr<TriggerLine>& line() const { return line_; }

 private:
  std::shared_ptr<TriggerLine> line_;
  std::string name_;
};

// Which scene the sim cameras of one station show (sim_backend.h's show_scene): the part, or the
// calibration target that a technician would put in its place. Until show() is first called each
// camera shows the scene of its own options.
class SceneSwitch {
 public:
  // A camera's preparation for `scene`: renders what it needs to show it (its views are then
  // kept). Runs on show()'s thread; may throw.
  using Preparer = std::function<void(SceneKind scene)>;

  // Prepares every connected camera for `scene`, the cameras in parallel, then switches, so that
  // an exposure triggered after the return shows `scene` without waiting for a render. Throws
  // SimError naming the camera that could not prepare; the scene shown is then unchanged.
  void show(SceneKind scene);
  std::optional<SceneKind> shown() const;

  // Returns a handle for disconnect(). A camera connected while show() runs is connected when it
  // has finished, and then finds the new scene in shown().
  std::uint64_t connect(std::string name, Preparer preparer);
  // Waits for a preparation of this camera that is running: none runs after the return.
  void disconnect(std::uint64_t handle);

 private:
  mutable std::mutex mutex_;    // shown_.
  std::mutex preparers_mutex_;  // preparers_ and next_handle_; held through show().
  std::optional<SceneKind> shown_;
  std::map<std::uint64_t, std::pair<std::string, Preparer>> preparers_;
  std::uint64_t next_handle_ = 1;
};

// What joins the sim cameras of one simulated station to the rest of it: the laser light they
// see, the trigger line on their inputs and the scene they show.
struct SimWiring {
  std::shared_ptr<LaserLight> light = std::make_shared<LaserLight>();
  std::shared_ptr<TriggerLine> trigger_line = std::make_shared<TriggerLine>();
  std::shared_ptr<SceneSwitch> scenes = std::make_shared<SceneSwitch>();
};

struct SimCameraOptions {
  std::string camera = "left";  // Which camera of the rig: "left" or "right".
  SimSceneSpec scene;
  double noise_scale = 1.0;     // 0: noise-free frames (still rounded and saturated).
  double frame_rate_hz = 25.0;  // TriggerMode::kFreeRun.
  int buffers = 8;              // Frames held for grab(); beyond that they are underruns.
  std::vector<Fault> faults;
  // Transfer time of a frame over a link of this rate, added to the frame's arrival; 0: none.
  double link_mbps = 0.0;
  bool ptp = false;    // Camera clock = host CLOCK_MONOTONIC (PTP-synchronised cameras).
  std::string serial;  // Default "SIM-LEFT" / "SIM-RIGHT".
  std::string station = "default";  // The simulated station whose wiring the camera is on.
};

// Options of open_camera("sim", id, options): id is "left" or "right"; the keys are in
// docs/simulator.md ("The sim backend"). Unknown keys and bad values throw DeviceError(kConfig).
SimCameraOptions parse_sim_camera_options(const std::string& id,
                                          const drivers::BackendOptions& options);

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
